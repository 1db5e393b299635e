"""``blur-vrs`` on damaged input: a VRS cut short, one JPEG frame that does not decode,
and what the user sees when it stops (one line, not VRS's own log)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from test_blur import (  # noqa: F401 (detector, face_photo, face_patch: fixtures)
    detector,
    face_patch,
    face_photo,
    iou,
    overlapping,
    paste,
    run_cli,
    vrs_records,
)

from and_cli.blur_cmd import blur_vrs
from conftest import ARIA

RGB = "214-1"
FACE_FRAMES = (1, 5)  # RGB frames of the aea fixture that get the fixture face
BAD_FRAME = 3  # its JPEG cut to 200 bytes: the record reads, the image does not decode
REGION_AT = (120, 600, 520)  # pasted face: width, x, y in upright pixels


def rgb_data(records: list[dict]) -> list[int]:
    """Positions of the RGB data records in ``vrs_records``' list (= record indices)."""
    return [
        i for i, r in enumerate(records) if r["stream_id"] == RGB and r["record_type"] == "data"
    ]


def upright(jpeg: bytes) -> np.ndarray:
    raw = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
    return cv2.rotate(raw, cv2.ROTATE_90_CLOCKWISE)  # Gen1 RGB is stored sideways


@pytest.fixture(scope="module")
def bad_frame_vrs(aea_vrs, face_patch, tmp_path_factory):  # noqa: F811
    """The aea fixture with the fixture face in RGB frames 1 and 5 and frame 3's JPEG
    cut short, written with pyvrs's filter; returns the file and the face's region."""
    import vrsbindings

    out = tmp_path_factory.mktemp("bad") / "bad_frame.vrs"
    filt = vrsbindings.AsyncImageFilter(vrsbindings.FilteredFileReader(str(aea_vrs)))
    assert filt.create_output_file(str(out)) == 0
    region, k = None, 0
    for buf in filt:
        if filt.get_image_record_info(buf.record_index).streamId.get_numeric_name() == RGB:
            data = bytes(buf.bytes)
            if k in FACE_FRAMES:
                image, region = paste(upright(data), face_patch, *REGION_AT)
                raw = cv2.rotate(image, cv2.ROTATE_90_COUNTERCLOCKWISE)
                data = cv2.imencode(".jpg", raw, [cv2.IMWRITE_JPEG_QUALITY, 95])[1].tobytes()
            elif k == BAD_FRAME:
                data = data[:200]
            buf = vrsbindings.ImageBuffer(buf.spec, buf.record_index, data)
            k += 1
        filt.write_processed_image(buf)
    assert filt.close_file() == 0
    return out, region


def bad_record(source: Path) -> tuple[int, float]:
    """Record index and timestamp of the bad frame, read from the file itself."""
    records = vrs_records(source)
    i = rgb_data(records)[BAD_FRAME]
    assert cv2.imdecode(np.frombuffer(records[i]["blocks"][0], np.uint8), 1) is None
    return i, records[i]["timestamp"]


def cli(*args) -> subprocess.CompletedProcess:
    """``and-build`` in a process of its own: what VRS writes to fd 2 is seen too."""
    code = "from and_cli.build import main; main()"
    cmd = [sys.executable, "-c", code, *map(str, args)]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=300)


@pytest.mark.parametrize(
    ("vrs", "keep"),
    [
        (ARIA / "gen1" / "aea_recording.vrs", 2_000_000),
        (ARIA / "gen2" / "gen2_unit.vrs", 1_200_000),
    ],
    ids=["gen1", "gen2"],
)
def test_a_truncated_vrs_is_refused_and_nothing_is_written(tmp_path, vrs, keep):
    if not vrs.is_file():
        pytest.skip(f"fixture {vrs} is absent (set AND_FIXTURES to the fixtures folder)")
    cut = tmp_path / "in" / "cut.vrs"  # an interrupted copy
    cut.parent.mkdir()
    cut.write_bytes(vrs.read_bytes()[:keep])
    out = tmp_path / "out"
    out.mkdir()
    code, text = run_cli(blur_vrs, [cut, out / "o.vrs", "--no-progress", "--slam"])
    assert code == 1 and text.count("\n") == 1, text
    assert text.startswith(f"error: {cut}: truncated VRS file: ") and "beyond the end" in text
    assert list(out.iterdir()) == []  # no output, no temporary file, no lock left


def test_an_undecodable_frame_is_refused_by_record_and_time(bad_frame_vrs, tmp_path):
    source, _ = bad_frame_vrs
    index, t = bad_record(source)
    done = cli("blur-vrs", source, tmp_path / "o.vrs", "--no-progress")
    assert done.returncode == 1 and done.stdout == ""
    assert done.stderr == (
        f"error: {source}: stream {RGB}: record #{index} at {t:.6f} s: a jpg buffer did not "
        "decode, so it cannot be blurred; nothing was written (--copy-undecodable copies "
        "such frames unblurred)\n"
    )  # one line: VRS's log of the partial file's index is not printed after it
    assert list(tmp_path.iterdir()) == []


def test_ctrl_c_prints_one_line(bad_frame_vrs, tmp_path):
    """Ctrl-C while frames are held for the detector: one line, no VRS log after it."""
    source, _ = bad_frame_vrs
    code = (
        "import and_dataset.blur.vrs as v\n"
        "calls = []\n"
        "def turn(image, degrees):\n"
        "    calls.append(1)\n"
        "    if len(calls) == 3: raise KeyboardInterrupt\n"
        "    return image\n"
        "v.turn_image = turn\n"
        "from and_cli.build import main; main()"
    )
    args = ["blur-vrs", source, tmp_path / "o.vrs", "--no-progress"]
    done = subprocess.run(
        [sys.executable, "-c", code, *map(str, args)], capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 130, done.stderr[-2000:]
    assert done.stderr.startswith("interrupted: ") and done.stderr.count("\n") == 1, done.stderr
    assert list(tmp_path.iterdir()) == []


def test_copy_undecodable_copies_only_the_bad_frame(bad_frame_vrs, tmp_path, detector):  # noqa: F811
    source, region = bad_frame_vrs
    index, t = bad_record(source)
    out, log = tmp_path / "o.vrs", tmp_path / "o.jsonl"
    code, text = run_cli(blur_vrs, [source, out, "--copy-undecodable", "--log", log])
    assert code == 0, text
    assert (
        f"{RGB} (jpg): 8 frames, 2 with detections, 2 boxes blurred; 1 frame(s) copied "
        f"UNBLURRED, they did not decode: record #{index} at {t:.6f} s\n"
    ) in text

    old, new = vrs_records(source), vrs_records(out)
    assert [(r["stream_id"], r["timestamp"]) for r in old] == [
        (r["stream_id"], r["timestamp"]) for r in new
    ]
    frames = rgb_data(old)
    changed = [i for i, (a, b) in enumerate(zip(old, new, strict=True)) if a != b]
    assert changed == [frames[k] for k in FACE_FRAMES]  # the bad frame is copied as it was
    for k in FACE_FRAMES:  # the face after the bad frame is blurred as the one before it
        before, after = (upright(r[frames[k]]["blocks"][0]) for r in (old, new))
        assert len(overlapping(detector.detect([before])[0], region)) == 1, k
        assert overlapping(detector.detect([after])[0], region) == [], k

    _, *lines = [json.loads(x) for x in log.read_text().splitlines()]
    assert [r["record_index"] for r in lines] == frames
    assert lines[BAD_FRAME] == {
        "stream_id": RGB,
        "record_index": index,
        "timestamp_s": pytest.approx(t),
        "copied_unblurred": "a jpg buffer did not decode",
    }
    hits = [k for k, r in enumerate(lines) if r.get("boxes")]
    assert hits == list(FACE_FRAMES)
    assert all(iou(lines[k]["boxes"][0]["xyxy"], region) > 0.4 for k in hits)


def test_the_log_naming_the_output_is_refused_as_the_output(aea_vrs, tmp_path):
    out = tmp_path / "o.vrs"
    code, text = run_cli(blur_vrs, [aea_vrs, out, "--log", out, "--no-progress"])
    assert code == 1 and text.count("\n") == 1, text
    assert text == f"error: {out}: --log is the same file as OUTPUT {out}; choose a new file\n"
    code, text = run_cli(blur_vrs, [aea_vrs, out, "--log", aea_vrs, "--no-progress"])
    assert code == 1 and f"--log is the input {aea_vrs}" in text, text
    assert list(tmp_path.iterdir()) == []
