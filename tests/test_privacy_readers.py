"""Every reader of a dataset's frames holds the privacy guard the loader holds, and
``validate`` reports what they refuse.

Before, ``and-build validate`` (also ``--deep``) said ok to a dataset the loader and the
exports refuse for privacy (a frame without a blur record that meta/info.json does not
count, counts that are not the frames', a JPEG that is not its blur record's), although
their messages send the user to validate; ``and-build viz --rerun`` put unblurred frames
into a shareable .rrd with no ``--allow-unblurred``, and wrote it inside its input;
``and-train viz`` and ``and-train people`` showed a JPEG that is not the blurred one.
Each case damages a copy of a real blurred build (``test_hostile_reads.blurred``).
"""

from __future__ import annotations

import io
import json
import shutil

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner
from PIL import Image
from test_hostile_reads import blurred  # noqa: F401 (the fixture)

from and_cli.build import main as build
from and_cli.train import main as train
from and_dataset.blur import unblurred_frames
from and_dataset.core.errors import AndError, InputError
from and_dataset.loader import ClipDataset, SampleConfig
from and_dataset.shards.reader import AndDataset
from and_dataset.shards.validate import validate_dataset
from conftest import relist

RED = (255, 0, 0)
MISMATCH = "JPEG is not the one its blur record names"


def _red_jpeg(w: int, h: int) -> bytes:
    buf = io.BytesIO()
    Image.new("RGB", (w, h), RED).save(buf, "JPEG", quality=95)
    return buf.getvalue()


def _tamper(ds, noblur: bool = False) -> tuple[str, int]:
    """The first clip's last past frame replaced by a solid red JPEG (``noblur``: its blur
    record and backend dropped too), meta/shards.json listing the shard as it is now (what
    a tool rewriting a shard on purpose does); returns (recording, frame index)."""
    d = AndDataset(ds)
    shard = d.shards[0]
    clip = d.read_table(shard.clips, "clips").to_pylist()[0]
    row = clip["frame_rows"][d.past - 1]
    t = pq.read_table(shard.frames)
    w, h = t["width"][row].as_py(), t["height"][row].as_py()
    for c in ["jpeg"] + (["blur_record", "blur_backend"] if noblur else []):
        v = t[c].to_pylist()
        v[row] = _red_jpeg(w, h) if c == "jpeg" else None
        t = t.set_column(t.schema.get_field_index(c), c, pa.array(v, type=t.schema.field(c).type))
    pq.write_table(t, shard.frames, row_group_size=8)
    relist(ds, shard.frames.relative_to(ds).as_posix())
    return clip["recording_id"], int(t["frame_index"][row].as_py())


def _load_all(ds) -> None:
    d = ClipDataset(ds, config=SampleConfig(image_size=64))
    [d[i] for i in range(len(d))]


@pytest.fixture()
def copy(blurred, tmp_path):  # noqa: F811
    return shutil.copytree(blurred, tmp_path / "ds")


def test_the_blurred_build_passes_the_privacy_check(blurred):  # noqa: F811
    report = validate_dataset(blurred, deep=True)
    assert report.ok, report.problems
    assert report.checked["privacy"] == len(AndDataset(blurred).shards)


def test_validate_reports_a_frame_without_blur_record_that_the_loader_refuses(copy):
    rid, fi = _tamper(copy, noblur=True)
    with pytest.raises(AndError, match="holds frames without a blur record"):
        _load_all(copy)  # the loader refuses it ...
    report = validate_dataset(copy)  # ... and validate, which its messages name, too
    assert report.failed_class == "privacy"
    assert any(f"({rid} frame {fi}): frame has no blur record" in p for p in report.problems)
    assert any("privacy.unblurred_frames is 0, the frames tables hold 1" in p
               for p in report.problems)  # fmt: skip


def test_validate_deep_reports_a_jpeg_that_is_not_its_blur_record(copy):
    rid, fi = _tamper(copy)
    with pytest.raises(InputError, match=f"{rid} frame {fi}: {MISMATCH}"):
        _load_all(copy)
    assert validate_dataset(copy).ok  # the counts agree: only hashing the frames finds it
    report = validate_dataset(copy, deep=True)
    assert report.failed_class == "privacy"
    assert report.problems == [f"shard 00000 frame row {_row(copy, rid, fi)} ({rid} frame {fi}): "
                               f"{MISMATCH}"]  # fmt: skip
    res = CliRunner().invoke(build, ["validate", "--deep", str(copy)])
    assert res.exit_code == 1 and "in the privacy check" in res.output


def _row(ds, rid: str, fi: int) -> int:
    t = pq.read_table(AndDataset(ds).shards[0].frames, columns=["recording_id", "frame_index"])
    pairs = list(zip(t["recording_id"].to_pylist(), t["frame_index"].to_pylist(), strict=True))
    return pairs.index((rid, fi))


def test_validate_reports_privacy_counts_that_are_not_the_frames(copy):
    info = json.loads((copy / "meta" / "info.json").read_text())
    n = sum(info["privacy"]["blurred_frames"].values())
    info["privacy"].update(blurred_frames={"centerface": 1}, unblurred_frames=n - 1)
    (copy / "meta" / "info.json").write_text(json.dumps(info))
    report = validate_dataset(copy)
    assert report.failed_class == "privacy"
    assert report.problems == [
        f"meta/info.json: privacy.blurred_frames is {{'centerface': 1}}, the frames tables "
        f"hold {{'centerface': {n}}}",
        f"meta/info.json: privacy.unblurred_frames is {n - 1}, the frames tables hold 0 "
        "frames without a blur record",
    ]


def _viz(*args) -> object:
    return CliRunner().invoke(build, ["viz", *map(str, args)])


def test_rerun_view_of_a_recording_with_an_unblurred_frame_needs_allow_unblurred(
    blurred,  # noqa: F811
    tmp_path,
):
    rec = shutil.copytree(next((blurred.parent / "work").iterdir()), tmp_path / "rec")
    frame = sorted((rec / "frames").glob("*.jpg"))[0]
    frame.write_bytes(_red_jpeg(64, 64))  # not the file its blur record names
    assert unblurred_frames(rec)
    res = _viz(rec, "--rerun", tmp_path / "a.rrd")
    assert res.exit_code == 1 and "frames have no blur record matching the file" in res.output
    assert "pass --allow-unblurred" in res.output and not (tmp_path / "a.rrd").exists()
    assert _viz(rec, "--rerun", tmp_path / "a.rrd", "--allow-unblurred").exit_code == 0


def test_rerun_view_of_a_dataset_checks_each_frame_as_the_loader(copy, synthetic_dataset, tmp_path):
    out = tmp_path / "v.rrd"
    res = _viz(synthetic_dataset, "--rerun", out, "--clips", "1")  # built --allow-unblurred
    assert res.exit_code == 1 and "pass --allow-unblurred" in res.output and not out.exists()
    assert (
        _viz(synthetic_dataset, "--rerun", out, "--clips", "1", "--allow-unblurred").exit_code == 0
    )
    rid, fi = _tamper(copy)
    res = _viz(copy, "--rerun", tmp_path / "s.rrd", "--clips", "1")
    assert res.exit_code == 1 and f"{rid} frame {fi}: {MISMATCH}" in res.output
    _tamper(copy, noblur=True)
    res = _viz(copy, "--rerun", tmp_path / "s.rrd", "--clips", "1")
    assert res.exit_code == 1 and f"{rid} frame {fi}: frame has no blur record" in res.output
    assert not (tmp_path / "s.rrd").exists()


def test_rerun_view_inside_its_input_is_refused(blurred, tmp_path):  # noqa: F811
    before = sorted(p.relative_to(blurred) for p in blurred.rglob("*"))
    res = _viz(blurred, "--rerun", blurred / "meta" / "x.rrd", "--clips", "1")
    assert res.exit_code == 1 and "--rerun is inside the input" in res.output
    rec = next((blurred.parent / "work").iterdir())
    res = _viz(rec, "--rerun", rec / "in.rrd")
    assert res.exit_code == 1 and "--rerun is inside the input" in res.output
    assert sorted(p.relative_to(blurred) for p in blurred.rglob("*")) == before
    assert not list(rec.glob("*rrd*"))


def test_train_viz_refuses_a_jpeg_that_is_not_its_blur_record(copy, tmp_path):
    split = AndDataset(copy).read_table(AndDataset(copy).shards[0].clips, "clips")["split"][0]
    args = ["viz", "--data", str(copy), "--split", split.as_py(), "--method", "const_vel"]
    args += ["--video", "none", "--clips", "1", "--quiet"]
    res = CliRunner().invoke(train, [*args, "--out", str(tmp_path / "good")])
    assert res.exit_code == 0, res.output
    picture = next((tmp_path / "good" / "frame").glob("*.png"))
    rid, fi = _tamper(copy)
    res = CliRunner().invoke(train, [*args, "--out", str(tmp_path / "swap")])
    assert res.exit_code == 1 and f"{rid} frame {fi}: {MISMATCH}" in res.output
    assert not (tmp_path / "swap").exists()
    rgb = cv2.imread(str(picture))[..., ::-1].astype(int)  # the good picture is not red
    assert ((rgb[..., 0] > 200) & (rgb[..., 1] < 60) & (rgb[..., 2] < 60)).mean() < 0.05


def test_train_people_refuses_a_jpeg_that_is_not_its_blur_record(copy, tmp_path):
    pytest.importorskip("transformers")
    from test_people_models import _mask2former

    seg = _mask2former(tmp_path / "seg")
    rid, fi = _tamper(copy)
    res = CliRunner().invoke(
        train, ["people", str(copy), "--seg-model", str(seg), "--out", str(tmp_path / "p")]
    )
    assert res.exit_code == 1 and f"{rid} frame {fi}: {MISMATCH}" in res.output
    assert not (tmp_path / "p").exists()


def test_the_tamper_is_a_red_frame():
    rgb = cv2.imdecode(np.frombuffer(_red_jpeg(8, 8), np.uint8), cv2.IMREAD_COLOR)[..., ::-1]
    assert (np.abs(rgb.astype(int) - RED) < 8).all()
