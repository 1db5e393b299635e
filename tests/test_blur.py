"""``blur`` and ``blur-vrs`` on real data: the EgoBlur demo face and the Aria Gen1 fixtures.

Faces are pasted into real Aria frames (the fixture recordings show no one): the photo's
face, found by the detector itself, is cut out and resized into the frame.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from importlib import metadata
from pathlib import Path

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner

from and_cli.blur_cmd import blur, blur_vrs
from and_dataset.blur.anonymize import BlurStyle, anonymize, scale_boxes
from and_dataset.blur.centerface import CenterFaceSpec, default_model_path
from and_dataset.blur.engine import Engine
from and_dataset.blur.recording import BlurConfig, blur_work
from and_dataset.blur.records import (
    frame_has_blur_record,
    log_path,
    read_blur_records,
    summary_path,
    unblurred_frames,
)
from and_dataset.core.errors import InputError
from and_dataset.core.provenance import sha256_file

# The blurred face's variance of Laplacian (high-frequency energy) must drop at least this
# much. Measured on the fixture face with the default strength: 420x (gaussian) and 8.8x
# (pixelate: what is left is the edges between the 5 x 5 blocks).
MIN_ENERGY_DROP = {"gaussian": 100.0, "pixelate": 5.0}


# -- helpers -------------------------------------------------------------------------------


def iou(a, b) -> float:
    x1, y1 = max(a[0], b[0]), max(a[1], b[1])
    x2, y2 = min(a[2], b[2]), min(a[3], b[3])
    inter = max(0.0, x2 - x1) * max(0.0, y2 - y1)
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0


def overlapping(dets, box) -> list:
    return [b for b in dets.boxes if iou(b, box) > 0.0]


def laplacian_energy(bgr: np.ndarray, box) -> float:
    """Variance of the Laplacian inside the ellipse inscribed in ``box``, shrunk by 10 %."""
    grey = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY) if bgr.ndim == 3 else bgr
    lap = cv2.Laplacian(grey, cv2.CV_64F)
    mask = np.zeros(grey.shape, np.uint8)
    centre = (int((box[0] + box[2]) / 2), int((box[1] + box[3]) / 2))
    axes = (int((box[2] - box[0]) * 0.45), int((box[3] - box[1]) * 0.45))
    cv2.ellipse(mask, centre, axes, 0, 0, 360, 255, -1)
    return float(lap[mask > 0].var())


def paste(frame: np.ndarray, patch: np.ndarray, width: int, x: int, y: int):
    """``frame`` with ``patch`` resized to ``width`` at (x, y); returns it and the region."""
    height = round(width * patch.shape[0] / patch.shape[1])
    out = frame.copy()
    out[y : y + height, x : x + width] = cv2.resize(
        patch, (width, height), interpolation=cv2.INTER_AREA
    )
    return out, (x, y, x + width, y + height)


@pytest.fixture(scope="session")
def detector():
    return CenterFaceSpec().build()


@pytest.fixture(scope="session")
def face_photo(fixtures_dir) -> np.ndarray:
    path = fixtures_dir / "faces" / "one_face.jpg"
    if not path.is_file():
        pytest.skip(f"fixture {path} is absent")
    return cv2.imread(str(path))


@pytest.fixture(scope="session")
def face_patch(face_photo, detector) -> np.ndarray:
    """The photo's face (as the detector boxes it) with a 15 % margin, BGR."""
    (box,) = detector.detect([face_photo])[0].boxes
    x1, y1, x2, y2 = scale_boxes(box[None], 1.15, *face_photo.shape[:2])[0].round().astype(int)
    return face_photo[y1:y2, x1:x2].copy()


@pytest.fixture(scope="session")
def aria_frames(aea_vrs):
    """Real RGB frames of the aea fixture: raw fisheye and undistorted 512x512 pinhole,
    both upright (turned 90 degrees clockwise), BGR."""
    from projectaria_tools.core import calibration, data_provider
    from projectaria_tools.core.stream_id import StreamId

    provider = data_provider.create_vrs_data_provider(str(aea_vrs))
    src = provider.get_device_calibration().get_camera_calib("camera-rgb")
    pinhole = calibration.get_linear_camera_calibration(
        512, 512, 150.0, "camera-rgb", src.get_transform_device_camera()
    )
    raw, undistorted = [], []
    for i in (0, 3, 6):
        rgb = provider.get_image_data_by_index(StreamId("214-1"), i)[0].to_numpy_array()
        und = calibration.distort_by_calibration(rgb, pinhole, src)
        raw.append(cv2.cvtColor(np.rot90(rgb, k=3), cv2.COLOR_RGB2BGR))
        undistorted.append(cv2.cvtColor(np.rot90(und, k=3), cv2.COLOR_RGB2BGR))
    return raw, undistorted


def write_ingested(root: Path, name: str, frames: list[np.ndarray], complete: bool = True):
    """A minimal ingested recording folder (the layout `and-build ingest` writes)."""
    rec = root / name
    (rec / "frames").mkdir(parents=True)
    files = []
    for i, frame in enumerate(frames):
        files.append(f"frames/{i * 6:06d}.jpg")
        cv2.imwrite(str(rec / files[-1]), frame, [cv2.IMWRITE_JPEG_QUALITY, 90])
    h, w = frames[0].shape[:2]
    (rec / "camera.json").write_text(
        json.dumps(
            {
                "width": w,
                "height": h,
                "fx": 150.0,
                "fy": 150.0,
                "cx": (w - 1) / 2,
                "cy": (h - 1) / 2,
            }
        )
    )
    pq.write_table(
        pa.table(
            {
                "frame_index": pa.array([i * 6 for i in range(len(frames))], pa.int64()),
                "t_ns": pa.array([i * 300_000_000 for i in range(len(frames))], pa.int64()),
                "file": pa.array(files, pa.string()),
                "pose_valid": pa.array([True] * len(frames), pa.bool_()),
            }
        ),
        rec / "frames.parquet",
    )
    pq.write_table(pa.table({"x": pa.array([], pa.float32())}), rec / "points.parquet")
    if complete:
        (rec / "manifest.json").write_text(json.dumps({"name": name, "complete": True}))
    return rec


def file_bytes(rec: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted((rec / "frames").iterdir())}


# -- environment ---------------------------------------------------------------------------


def test_one_opencv_build_and_the_centerface_model_installed():
    """deface asks for opencv-python; it is installed --no-deps so only the headless build
    is there (two cv2 builds in one environment overwrite each other's files)."""
    names = {d.metadata["Name"].lower() for d in metadata.distributions()}
    assert {n for n in names if n.startswith("opencv")} == {"opencv-python-headless"}
    assert default_model_path().stat().st_size > 1_000_000


# -- detector and blur ---------------------------------------------------------------------


def test_real_face_found_then_gone_after_blur(face_photo, detector):
    dets = detector.detect([face_photo])[0]
    assert len(dets) == 1
    box = dets.boxes[0]
    w, h = box[2] - box[0], box[3] - box[1]
    assert 0.1 < w / face_photo.shape[1] < 0.6 and 1.0 < h / w < 2.0  # a face, upright
    before = laplacian_energy(face_photo, box)
    for method in ("gaussian", "pixelate"):
        blurred = anonymize(face_photo, dets.boxes, BlurStyle(method=method))
        assert overlapping(detector.detect([blurred])[0], box) == [], method
        drop = before / laplacian_energy(blurred, box)
        assert drop >= MIN_ENERGY_DROP[method], (method, drop)
    # outside the scaled ellipse's bounding box nothing changed
    x1, y1, x2, y2 = scale_boxes(dets.boxes, BlurStyle().box_scale, *face_photo.shape[:2])[0]
    outside = np.ones(face_photo.shape[:2], bool)
    outside[int(y1) : int(np.ceil(y2)), int(x1) : int(np.ceil(x2))] = False
    assert np.array_equal(blurred[outside], face_photo[outside])


def test_pasted_face_found_in_raw_and_undistorted_aria_frames(aria_frames, face_patch, detector):
    raw, undistorted = aria_frames
    assert all(len(d) == 0 for d in detector.detect(raw + undistorted))  # nobody there
    # raw 1408 px frame, detection at the 512 px working size: the face is 36 px there
    frame, region = paste(raw[0], face_patch, 100, 700, 500)
    dets = detector.detect([frame])[0]
    assert detector.input_size(*frame.shape[:2]) == (512, 512)
    assert len(dets) == 1 and iou(dets.boxes[0], region) > 0.4, dets
    # undistorted 512 px frame, as ingest stores it: a face 40 px wide
    frame, region = paste(undistorted[1], face_patch, 40, 300, 180)
    dets = detector.detect([frame])[0]
    assert len(dets) == 1 and iou(dets.boxes[0], region) > 0.4, dets


def test_onnxruntime_and_opencv_runtimes_agree(face_photo, aria_frames, face_patch):
    frame, _ = paste(aria_frames[1][2], face_patch, 40, 100, 300)
    images = [face_photo, frame, aria_frames[1][0]]
    ort = CenterFaceSpec(runtime="onnxruntime").build()
    ocv = CenterFaceSpec(runtime="opencv").build()
    assert ort.describe()["runtime"].startswith("onnxruntime")
    for a, b in zip(ort.detect(images), ocv.detect(images), strict=True):
        assert len(a) == len(b)
        np.testing.assert_allclose(a.boxes, b.boxes, atol=0.05)
        np.testing.assert_allclose(a.scores, b.scores, atol=1e-4)


def _has_bf16() -> bool:
    from and_dataset.blur.centerface import openvino_core

    return "BF16" in openvino_core().get_property("CPU", "OPTIMIZATION_CAPABILITIES")


# Two detectors dropped first-made-first, then a signal with a Python handler (a child's
# exit); in a fresh interpreter, as a user's process would be.
_DROPPED_IN_ORDER = """
import faulthandler, gc, signal, subprocess, sys
import numpy as np
from and_dataset.blur.centerface import CenterFaceSpec
faulthandler.enable()
image = np.zeros((64, 64, 3), np.uint8)
first = CenterFaceSpec(runtime="openvino", precision="f32", threads=1).build()
first.detect([image])
second = CenterFaceSpec(runtime="openvino", precision="f32", threads=1, nms_iou=0.5).build()
second.detect([image])
del first
gc.collect()
del second
gc.collect()
signal.signal(signal.SIGCHLD, lambda *_: None)
for _ in range(3):
    subprocess.run([sys.executable, "-c", "pass"], check=True)
print("signals delivered")
"""


def test_detectors_dropped_in_any_order_leave_signals_working():
    """OpenVINO's CPU plugin swaps the compiling thread's alternate signal stack per Core;
    with one Core per detector, dropping them out of order left the main thread on a freed
    stack and the next SIGCHLD killed the process (-11, no traceback)."""
    out = subprocess.run(
        [sys.executable, "-c", _DROPPED_IN_ORDER], capture_output=True, text=True, timeout=300
    )
    assert (out.returncode, out.stdout.strip()) == (0, "signals delivered"), out.stderr[-2000:]


def test_openvino_against_onnxruntime_float32(face_photo, aria_frames, face_patch):
    """OpenVINO float32 gives onnxruntime's boxes; bf16 (the default where the CPU has it)
    the same faces with box corners within 1 % of the face's size (measured on two Xeons
    with bf16 units: 0.58 px on every face of one; 0.80 % at most on the other, 2.45 px on
    the 380 px photo face, IoU 0.982 and scores within 0.0063), on the photo, a 100 px face
    in a raw frame, 24-80 px faces in undistorted frames and the empty frames."""
    raw, und = aria_frames
    images = [face_photo, paste(raw[0], face_patch, 100, 700, 500)[0], *raw, *und]
    for k, (w, x, y) in enumerate([(24, 60, 300), (32, 300, 180), (40, 100, 300), (80, 200, 380)]):
        images.append(paste(und[k % 3], face_patch, w, x, y)[0])
    ref = CenterFaceSpec(runtime="onnxruntime").build().detect(images)
    assert [len(d) for d in ref] == [1, 1, 0, 0, 0, 0, 0, 0, 1, 1, 1, 1]
    f32 = CenterFaceSpec(runtime="openvino", precision="f32").build()
    assert f32.describe()["runtime"].endswith("cpu f32")
    for a, b in zip(ref, f32.detect(images), strict=True):
        assert len(a) == len(b)
        # measured 6e-5 px on an Intel Xeon (AVX-512); within 1e-3 on an AMD EPYC (AVX2)
        np.testing.assert_allclose(a.boxes, b.boxes, atol=1e-3)
        np.testing.assert_allclose(a.scores, b.scores, atol=1e-5)
    if not _has_bf16():
        pytest.skip("this CPU has no bf16 units: OpenVINO would run bf16 in float32")
    bf16 = CenterFaceSpec(runtime="openvino", precision="bf16").build()
    assert CenterFaceSpec().build().describe()["runtime"].endswith("cpu bf16")  # auto
    for a, b in zip(ref, bf16.detect(images), strict=True):
        assert len(a) == len(b)
        size = (a.boxes[:, 2:] - a.boxes[:, :2]).max(axis=1, keepdims=True)
        assert (np.abs(a.boxes - b.boxes) <= 0.01 * size).all(), (a.boxes, b.boxes)
        np.testing.assert_allclose(a.scores, b.scores, atol=0.0075)
        assert all(iou(p, q) >= 0.98 for p, q in zip(a.boxes, b.boxes, strict=True))


def test_openvino_detection_starts_without_importing_onnx():
    """A process that blurs with OpenVINO (the default) reads the CenterFace file with
    OpenVINO's own ONNX reader: ``onnx`` and its ``ml_dtypes`` (with them, start-up took
    0.6 s more CPU in ``bench/detector_startup.py``, paid by every frame worker) are never
    loaded, and the faces are those onnxruntime finds
    (test_openvino_against_onnxruntime_float32)."""
    code = (
        "import sys, numpy as np\n"
        "from and_dataset.blur.centerface import CenterFaceSpec\n"
        "image = np.zeros((64, 96, 3), np.uint8)\n"
        "found = CenterFaceSpec(precision='f32').build().detect([image])\n"
        "print(len(found[0]), 'onnx' in sys.modules, 'ml_dtypes' in sys.modules)\n"
    )
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert run.stdout.split() == ["0", "False", "False"], run.stdout + run.stderr


class NoBf16Core:
    """OpenVINO's Core as a CPU without bf16 units shows it: BF16 not among its
    capabilities (everything else the real Core's)."""

    def __init__(self, core):
        self.core = core

    def get_property(self, device, name):
        value = self.core.get_property(device, name)
        return [c for c in value if c != "BF16"] if name == "OPTIMIZATION_CAPABILITIES" else value

    def __getattr__(self, name):
        return getattr(self.core, name)


def test_bf16_is_refused_where_the_cpu_has_none_and_auto_runs_float32(monkeypatch):
    """On a CPU without bf16 units ``--precision bf16`` cannot run natively, and the blur
    log would name it as the precision run: it is refused, and ``auto`` says float32."""
    import and_dataset.blur.centerface as centerface

    core = centerface.openvino_core()
    monkeypatch.setattr(centerface, "openvino_core", lambda: NoBf16Core(core))
    with pytest.raises(InputError, match="precision bf16 needs a CPU with bf16 units"):
        CenterFaceSpec(precision="bf16").build()
    assert CenterFaceSpec().build().describe()["runtime"].endswith("cpu f32")


def test_bad_models_and_parameters_fail_with_input_errors(tmp_path):
    with pytest.raises(InputError, match="not found"):
        CenterFaceSpec(model=tmp_path / "missing.onnx").build()
    (tmp_path / "junk.onnx").write_bytes(b"not a model")
    for runtime in ("openvino", "onnxruntime", "opencv"):
        with pytest.raises(InputError, match="ONNX"):
            CenterFaceSpec(model=tmp_path / "junk.onnx", runtime=runtime).build()
    with pytest.raises(InputError, match="needs --runtime openvino"):
        CenterFaceSpec(runtime="onnxruntime", precision="bf16").build()
    with pytest.raises(InputError, match="precision must be"):
        CenterFaceSpec(precision="int4").build()
    with pytest.raises(InputError, match="threshold"):
        CenterFaceSpec(score_threshold=1.5).build()
    with pytest.raises(InputError, match="strength"):
        BlurConfig(style=BlurStyle(strength=0.0)).check()


# -- ingested recordings -------------------------------------------------------------------


@pytest.fixture()
def work(tmp_path, aria_frames, face_patch):
    _, undistorted = aria_frames
    with_face, region = paste(undistorted[0], face_patch, 48, 250, 200)
    rec = write_ingested(tmp_path / "work", "walk", [with_face, undistorted[1], undistorted[2]])
    write_ingested(tmp_path / "work", "half_done", [undistorted[1]], complete=False)
    return tmp_path / "work", rec, region


def test_blur_recording_logs_every_frame_and_is_idempotent(work, detector):
    root, rec, region = work
    before = file_bytes(rec)
    with Engine(CenterFaceSpec(), workers=1) as engine:
        results, incomplete = blur_work(root, engine, BlurConfig(), progress=False)
    assert incomplete == [root / "half_done"]
    (result,) = results
    assert (result.frames, result.checked, result.skipped) == (3, 3, 0)
    assert (result.frames_with_detections, result.boxes) == (1, 1)
    after = file_bytes(rec)
    assert after["000000.jpg"] != before["000000.jpg"]
    assert after["000006.jpg"] == before["000006.jpg"]  # no face: byte-identical
    assert after["000012.jpg"] == before["000012.jpg"]
    blurred = cv2.imread(str(rec / "frames" / "000000.jpg"))
    assert overlapping(detector.detect([blurred])[0], region) == []

    records = read_blur_records(rec)
    assert sorted(records) == [0, 6, 12]
    face = records[0]
    assert face.backend == "centerface" and face.n_boxes == 1
    assert face.models == {"face": sha256_file(default_model_path())}
    assert face.thresholds == {"face": 0.2, "nms_iou": 0.3}
    assert iou(face.boxes[0]["xyxy"], region) > 0.4
    assert face.sha256_after == sha256_file(rec / "frames" / "000000.jpg")
    assert records[6].boxes == [] and records[6].sha256_after == records[6].sha256_before
    assert unblurred_frames(rec) == []
    assert frame_has_blur_record(rec, 6) and not frame_has_blur_record(rec, 7)
    summary = json.loads(summary_path(rec).read_text())
    assert (summary["frames"], summary["frames_with_detections"], summary["boxes"]) == (3, 1, 1)
    assert summary["complete"] is True
    assert not (root / "half_done" / "blur").exists()

    # rerun: nothing is blurred twice, nothing is rewritten
    log_lines = log_path(rec).read_text().count("\n")
    with Engine(CenterFaceSpec(), workers=1) as engine:
        (again,), _ = blur_work(root, engine, BlurConfig(), progress=False)
    assert (again.checked, again.skipped, again.boxes) == (0, 3, 1)
    assert file_bytes(rec) == after
    assert log_path(rec).read_text().count("\n") == log_lines

    # a re-ingested (new, unblurred) frame no longer matches its record: blurred again
    shutil.copy(rec / "frames" / "000012.jpg", rec / "frames" / "000006.jpg")
    assert unblurred_frames(rec) == [6]
    assert frame_has_blur_record(rec, 6, verify=False) and not frame_has_blur_record(rec, 6)
    with Engine(CenterFaceSpec(), workers=1) as engine:
        (third,), _ = blur_work(rec, engine, BlurConfig(), progress=False)
    assert (third.checked, third.skipped) == (1, 2)
    assert unblurred_frames(rec) == []


def test_two_workers_give_the_same_result_as_one(work, tmp_path):
    root, rec, _ = work
    single = tmp_path / "single" / "walk"
    shutil.copytree(rec, single)
    with Engine(CenterFaceSpec(), workers=1) as engine:
        blur_work(single, engine, BlurConfig(), progress=False)
    with Engine(CenterFaceSpec(), workers=2) as engine:
        (result,), _ = blur_work(root, engine, BlurConfig(batch_size=1), progress=False)
    assert (result.checked, result.frames_with_detections) == (3, 1)

    def outcome(folder):
        return {i: (r.boxes, r.sha256_after) for i, r in read_blur_records(folder).items()}

    assert outcome(rec) == outcome(single)
    assert file_bytes(rec) == file_bytes(single)


def test_blur_log_torn_last_line_ignored_corrupt_line_refused(work):
    root, rec, _ = work
    with Engine(CenterFaceSpec(), workers=1) as engine:
        blur_work(rec, engine, BlurConfig(), progress=False)
    log = log_path(rec)
    text = log.read_text()
    log.write_text(text + '{"frame_index": 18, "fi')  # a crash while appending
    assert sorted(read_blur_records(rec)) == [0, 6, 12]
    log.write_text("garbage\n" + text)
    with pytest.raises(InputError, match="line 1"):
        read_blur_records(rec)


# -- command line --------------------------------------------------------------------------


def run_cli(command, args):
    result = CliRunner().invoke(command, [str(a) for a in args])
    return result.exit_code, result.output


def test_cli_blur_work_and_image_folder(work, tmp_path, face_photo, aria_frames, detector):
    root, rec, _ = work
    code, out = run_cli(blur, [root, "--no-progress"])
    assert code == 0, out
    assert "skipped" in out and "half_done" in out
    assert "walk: 3 frames, 3 checked, 0 already blurred; 1 frames with detections" in out

    images = tmp_path / "images"
    images.mkdir()
    cv2.imwrite(str(images / "face.png"), face_photo)
    cv2.imwrite(str(images / "room.jpg"), aria_frames[1][0])
    code, out = run_cli(
        blur, ["--image", images, "--out", tmp_path / "blurred", "--method", "pixelate"]
    )
    assert code == 0, out
    assert "face.png: 1 boxes" in out and "room.jpg: 0 boxes" in out
    assert (tmp_path / "blurred" / "room.jpg").read_bytes() == (images / "room.jpg").read_bytes()
    face = cv2.imread(str(tmp_path / "blurred" / "face.png"))
    assert len(detector.detect([face])[0]) == 0


@pytest.mark.parametrize(
    "args, message",
    [
        (["--image", "{tmp}/missing.jpg", "--out", "{tmp}/o.jpg"], "image or folder not found"),
        (["--image", "{tmp}/text.jpg", "--out", "{tmp}/o.jpg"], "not an 8-bit image"),
        (["--image", "{tmp}/text.jpg"], "--image needs --out"),
        (["{tmp}/nowhere"], "work folder not found"),
        (["{tmp}"], "no complete ingested recording"),
        ([], "give either WORK"),
        (["{tmp}", "--face-model", "{tmp}/none.onnx"], "face model file not found"),
        (["{tmp}", "--backend", "egoblur"], "needs --face-model and/or --lp-model"),
        (["{tmp}", "--backend", "egoblur", "--face-model", "{tmp}/f.jit"], "file not found"),
        (["{tmp}", "--lp-model", "{tmp}/text.jpg"], "--lp-model needs --backend egoblur"),
        (["{tmp}", "--strength", "3"], "strength must be"),
    ],
)
def test_cli_bad_input_is_one_line(tmp_path, args, message):
    (tmp_path / "text.jpg").write_text("this is not a JPEG")
    code, out = run_cli(blur, [a.format(tmp=tmp_path) for a in args])
    assert code == 1
    assert out.startswith("error: ") and out.count("\n") == 1 and message in out, out
    assert "Traceback" not in out


# -- blur-vrs ------------------------------------------------------------------------------

FACE_FRAME = 2  # the RGB frame of the aea fixture that gets a pasted face


def vrs_records(path: Path) -> list[dict]:
    """Every record of a VRS file: stream, type, timestamp and all its blocks."""
    import pyvrs

    reader = pyvrs.SyncVRSReader(str(path))
    out = []
    for rec in reader:
        out.append(
            {
                "stream_id": rec.stream_id,
                "record_type": rec.record_type,
                "timestamp": rec.timestamp,
                # as JSON text: metadata holds NaN (NaN != NaN)
                "metadata": json.dumps([dict(m) for m in rec.metadata_blocks], default=str),
                "blocks": [
                    bytes(b) for b in (*rec.image_blocks, *rec.audio_blocks, *rec.custom_blocks)
                ],
            }
        )
    reader.close()
    return out


def rgb_frames(path: Path) -> list[np.ndarray]:
    """RGB frames as projectaria-tools reads them, upright, BGR."""
    from projectaria_tools.core import data_provider
    from projectaria_tools.core.stream_id import StreamId

    provider = data_provider.create_vrs_data_provider(str(path))
    sid = StreamId("214-1")
    return [
        cv2.cvtColor(
            np.rot90(provider.get_image_data_by_index(sid, i)[0].to_numpy_array(), k=3),
            cv2.COLOR_RGB2BGR,
        )
        for i in range(provider.get_num_data(sid))
    ]


@pytest.fixture(scope="session")
def vrs_with_face(aea_vrs, face_patch, tmp_path_factory):
    """The aea fixture with a face pasted (upright once the frame is turned) into one RGB
    frame, written with the same pyvrs filter; returns the file and the upright region."""
    import vrsbindings

    out = tmp_path_factory.mktemp("vrs") / "with_face.vrs"
    filt = vrsbindings.AsyncImageFilter(vrsbindings.FilteredFileReader(str(aea_vrs)))
    assert filt.create_output_file(str(out)) == 0
    region, rgb_seen = None, 0
    for buf in filt:
        sid = filt.get_image_record_info(buf.record_index).streamId.get_numeric_name()
        if sid == "214-1":
            if rgb_seen == FACE_FRAME:
                raw = cv2.imdecode(np.frombuffer(bytes(buf.bytes), np.uint8), cv2.IMREAD_COLOR)
                upright, region = paste(
                    cv2.rotate(raw, cv2.ROTATE_90_CLOCKWISE), face_patch, 120, 600, 520
                )
                raw = cv2.rotate(upright, cv2.ROTATE_90_COUNTERCLOCKWISE)
                ok, enc = cv2.imencode(".jpg", raw, [cv2.IMWRITE_JPEG_QUALITY, 95])
                buf = vrsbindings.ImageBuffer(buf.spec, buf.record_index, enc.tobytes())
            rgb_seen += 1
        filt.write_processed_image(buf)
    assert filt.close_file() == 0
    return out, region


def test_blur_vrs_blurs_the_face_and_keeps_everything_else(vrs_with_face, tmp_path, detector):
    source, region = vrs_with_face
    before = rgb_frames(source)
    assert len(detector.detect([before[FACE_FRAME]])[0]) == 1  # the pasted face is there
    out = tmp_path / "blurred.vrs"
    code, text = run_cli(blur_vrs, [source, out, "--no-progress", "--log", tmp_path / "l.jsonl"])
    assert code == 0, text
    assert "214-1 (jpg): 8 frames, 1 with detections, 1 boxes blurred" in text
    assert "1201" not in text  # SLAM streams untouched without --slam

    after = rgb_frames(out)  # projectaria-tools reads the result
    assert overlapping(detector.detect([after[FACE_FRAME]])[0], region) == []
    drop = laplacian_energy(before[FACE_FRAME], region) / laplacian_energy(
        after[FACE_FRAME], region
    )
    assert drop >= MIN_ENERGY_DROP["gaussian"], drop
    for i, (a, b) in enumerate(zip(before, after, strict=True)):
        assert (i == FACE_FRAME) != np.array_equal(a, b), i

    old, new = vrs_records(source), vrs_records(out)
    assert len(old) == len(new)
    rgb_data = [
        i for i, r in enumerate(old) if r["stream_id"] == "214-1" and r["record_type"] == "data"
    ]
    changed = [i for i, (a, b) in enumerate(zip(old, new, strict=True)) if a != b]
    assert changed == [rgb_data[FACE_FRAME]]
    a, b = old[changed[0]], new[changed[0]]
    assert (a["timestamp"], a["metadata"]) == (b["timestamp"], b["metadata"])

    header, *log = [json.loads(x) for x in (tmp_path / "l.jsonl").read_text().splitlines()]
    assert header["detector"]["backend"] == "centerface" and header["slam"] is False
    assert len(log) == 8 and sum(len(r["boxes"]) for r in log) == 1
    (hit,) = [r for r in log if r["boxes"]]
    assert iou(hit["boxes"][0]["xyxy"], region) > 0.4


def test_blur_vrs_slam_streams_and_undecodable_streams(vrs_with_face, tmp_path, monkeypatch):
    import and_dataset.blur.vrs as vrs_mod

    source, _ = vrs_with_face
    code, text = run_cli(blur_vrs, [source, tmp_path / "slam.vrs", "--slam", "--no-progress"])
    assert code == 0, text
    assert "1201-1 (jpg): 4 frames" in text and "1201-2 (jpg): 4 frames" in text
    eye = [r for r in vrs_records(source) if r["stream_id"] == "211-1"]
    assert eye == [r for r in vrs_records(tmp_path / "slam.vrs") if r["stream_id"] == "211-1"]

    monkeypatch.setattr(vrs_mod, "DECODABLE", {})  # as if RGB were H.265 video (Aria Gen2)
    code, text = run_cli(blur_vrs, [source, tmp_path / "no.vrs", "--no-progress"])
    assert code == 1 and "stream 214-1: jpg images cannot be decoded here" in text
    assert "nothing was written" in text and text.count("\n") == 1
    assert not (tmp_path / "no.vrs").exists() and not list(tmp_path.glob(".*partial"))
    code, text = run_cli(
        blur_vrs, [source, tmp_path / "copy.vrs", "--copy-undecodable", "--no-progress"]
    )
    assert code == 0 and "214-1 (jpg): 8 frames copied UNBLURRED" in text
    assert vrs_records(tmp_path / "copy.vrs") == vrs_records(source)


def test_blur_vrs_bad_input(tmp_path, aea_vrs):
    (tmp_path / "x.vrs").write_text("not a vrs")
    for args, message in [
        ([tmp_path / "none.vrs", tmp_path / "o.vrs"], "VRS file not found"),
        ([tmp_path / "x.vrs", tmp_path / "o.vrs"], "not a VRS file"),
        ([aea_vrs, aea_vrs], "OUTPUT is the input"),
        ([aea_vrs, tmp_path / "x.vrs"], "exists; use --overwrite"),
        ([aea_vrs, tmp_path / "no" / "o.vrs"], "output folder does not exist"),
    ]:
        code, text = run_cli(blur_vrs, [*args, "--no-progress"])
        assert code == 1 and message in text and text.count("\n") == 1, text
    assert (tmp_path / "x.vrs").read_text() == "not a vrs"


def test_blur_after_the_real_ingest(aea_vrs, tmp_path):
    """The real `ingest` output (aea fixture with the MPS sample re-timed to it) is what
    `blur` reads: every stored frame gets a record; nobody is in these frames."""
    from and_dataset.ingest.ingested import read_ingested
    from and_dataset.ingest.recording import IngestConfig, ingest_recording
    from and_dataset.sources.vrs_mps import open_vrs_recording
    from conftest import write_retimed_mps

    mps_dir, _ = write_retimed_mps(aea_vrs, tmp_path / "mps")
    rec = open_vrs_recording(aea_vrs, mps_dir, location="fixture")
    ingested = ingest_recording(rec, tmp_path / "work", IngestConfig(), progress=False)
    before = file_bytes(ingested.path)
    assert unblurred_frames(ingested.path) == list(read_ingested(ingested.path).frame_index)
    code, out = run_cli(blur, [tmp_path / "work", "--no-progress"])
    assert code == 0, out
    assert unblurred_frames(ingested.path) == []
    assert file_bytes(ingested.path) == before  # no face found: frames byte-identical
    summary = json.loads(summary_path(ingested.path).read_text())
    assert summary["frames"] == ingested.frames == 8 and summary["boxes"] == 0


def test_quantized_centerface_runs_int8_and_finds_the_faces(
    tmp_path, face_photo, aria_frames, face_patch
):
    """``python -m and_dataset.blur.quantize``'s model: int8 weights in QDQ form that
    OpenVINO runs, finding the photo face and a 40 px face that calibration never saw
    where float32 finds them (IoU with float32's box measured 0.92 and 0.94 here)."""
    import onnx

    from and_dataset.blur.detector import box_iou
    from and_dataset.blur.quantize import quantize_centerface

    _, und = aria_frames
    calibration = [paste(und[0], face_patch, 60, 200, 200)[0], und[1]]
    out = quantize_centerface(default_model_path(), tmp_path / "cf_int8.onnx", calibration)
    model = onnx.load(str(out))
    ops = {n.op_type for n in model.graph.node}
    assert {"QuantizeLinear", "DequantizeLinear", "Conv"} <= ops
    int8 = [w for w in model.graph.initializer if w.data_type == onnx.TensorProto.INT8]
    assert len(int8) >= 60  # every convolution's weights (60 Conv, 3 ConvTranspose)
    f32 = CenterFaceSpec(runtime="openvino", precision="f32", threads=1).build()
    q = CenterFaceSpec(model=out, runtime="openvino", precision="f32", threads=1).build()
    unseen = paste(und[2], face_patch, 40, 300, 150)[0]
    for image in (face_photo, unseen):
        (ref,) = f32.detect([image])[0].boxes
        got = q.detect([image])[0].boxes
        assert len(got) == 1 and box_iou(ref, got)[0] >= 0.9
    before = out.read_bytes()
    with pytest.raises(InputError, match="already exists"):
        quantize_centerface(default_model_path(), out, calibration)
    assert out.read_bytes() == before


def test_a_precision_the_cpu_cannot_run_fails_the_spec_check(monkeypatch):
    """``run`` and ``ingest --blur`` check the detector before any work (``check_spec``):
    bf16 on a CPU without bf16 units fails there, with the detector's own message."""
    import and_dataset.blur.centerface as centerface
    from and_dataset.blur.engine import check_spec

    core = centerface.openvino_core()
    monkeypatch.setattr(centerface, "openvino_core", lambda: NoBf16Core(core))
    with pytest.raises(InputError, match="precision bf16 needs a CPU with bf16 units"):
        check_spec(CenterFaceSpec(precision="bf16"))
    check_spec(CenterFaceSpec(precision="f32"))
