"""and-build viz --rerun: the .rrd read back holds the frames, poses, gaze, boxes, tracks."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner

from and_cli.build import main
from and_dataset.shards.reader import AndDataset, fixed_to_numpy

rr = pytest.importorskip("rerun", reason="rerun-sdk is not installed (viz extra)")


def entity_rows(rrd: Path) -> dict[str, list[pa.RecordBatch]]:
    """Every chunk of the recording as Arrow record batches, by entity path."""
    out: dict[str, list] = {}
    for chunk in rr.experimental.RrdReader(str(rrd)).store().stream():
        out.setdefault(chunk.entity_path, []).append(chunk.to_record_batch())
    return out


def column(batches: list[pa.RecordBatch], name: str, timeline: str) -> list[tuple[int, object]]:
    """(time, value) of one component over every batch that has it, sorted by time."""
    rows = []
    for b in batches:
        if name in b.schema.names:
            times = b.column(timeline).to_pylist()
            rows += [(t, v) for t, v in zip(times, b.column(name).to_pylist(), strict=True) if v]
    return sorted(rows, key=lambda r: r[0])


def run_viz(*args: str) -> None:
    res = CliRunner().invoke(main, ["viz", *args, "--allow-unblurred"])  # test data: unblurred
    assert res.exit_code == 0, res.output


@pytest.fixture()
def recording(synthetic_dataset, tmp_path) -> tuple[Path, np.ndarray]:
    """The synthetic recording with a blur record (one box) and gaze at a known world point
    on frame 0; returns the folder and that point."""
    from projectaria_tools.core import mps  # noqa: F401 (the gaze model viz uses)

    from and_dataset.blur.records import append_records
    from and_dataset.ingest.ingested import read_ingested

    src = synthetic_dataset.parent / "work" / "synth_seed3"
    rec_dir = shutil.copytree(src, tmp_path / "synth_seed3")
    rec = read_ingested(rec_dir)
    # A world point 2 m in front of the camera and off-centre, seen from the CPF.
    T = rec.world_T_camera[0]
    P = T @ np.array([0.3, -0.2, 2.0, 1.0])
    p_cpf = np.linalg.inv(T @ rec.camera_T_cpf) @ P
    yaw, pitch = np.arctan2(p_cpf[0], p_cpf[2]), np.arctan2(p_cpf[1], p_cpf[2])
    t = pq.read_table(rec_dir / "frames.parquet")
    n = t.num_rows
    for name, value in (("gaze_yaw", yaw), ("gaze_pitch", pitch),
                        ("gaze_depth_m", np.linalg.norm(p_cpf[:3]))):  # fmt: skip
        col = np.full(n, np.nan)
        col[0] = value
        i = t.schema.get_field_index(name)
        t = t.append_column(name, pa.array(col)) if i < 0 else t.set_column(i, name, pa.array(col))
    valid = np.zeros(n, bool)
    valid[0] = True
    t = t.set_column(t.schema.get_field_index("gaze_valid"), "gaze_valid", pa.array(valid))
    pq.write_table(t, rec_dir / "frames.parquet")
    box = {"label": "face", "score": 0.9, "xyxy": [4.0, 5.0, 20.0, 30.0]}
    append_records(rec_dir, [{
        "frame_index": int(rec.frame_index[0]), "file": t["file"][0].as_py(),
        "backend": "centerface", "models": {}, "thresholds": {}, "boxes": [box],
        "sha256_before": "", "sha256_after": "",
    }])  # fmt: skip
    return rec_dir, P[:3]


def test_ingested_view(recording, tmp_path):
    from and_dataset.ingest.ingested import read_ingested

    rec_dir, P = recording
    rec = read_ingested(rec_dir)
    out = tmp_path / "rec.rrd"
    run_viz(str(rec_dir), "--rerun", str(out))
    rows = entity_rows(out)
    root = "/world/synth_seed3"
    for e in ("points", "trajectory", "camera", "camera/image", "camera/image/blur_boxes",
              "camera/image/gaze", "gaze"):  # fmt: skip
        assert f"{root}/{e}" in rows, e
    images = column(rows[f"{root}/camera/image"], "EncodedImage:blob", "frame")
    valid = np.flatnonzero(rec.pose_valid)
    assert len(images) == len(valid)
    first = int(rec.frame_index[valid[0]])
    assert images[0][0] == first
    assert bytes(images[0][1][0]) == rec.image_path(valid[0]).read_bytes()
    moves = column(rows[f"{root}/camera"], "Transform3D:translation", "frame")
    got = np.array([m[1][0] for m in moves])
    np.testing.assert_allclose(got, rec.world_T_camera[valid][:, :3, 3], atol=1e-5)
    cloud = rows[f"{root}/points"][0].column("Points3D:positions").to_pylist()[0]
    np.testing.assert_allclose(np.array(cloud), rec.points, atol=1e-6)
    (box,) = column(rows[f"{root}/camera/image/blur_boxes"], "Boxes2D:half_sizes", "frame")[:1]
    assert box[0] == first and np.allclose(box[1][0], [8.0, 12.5])
    (centre,) = column(rows[f"{root}/camera/image/blur_boxes"], "Boxes2D:centers", "frame")[:1]
    assert np.allclose(centre[1][0], [12.0, 17.5])
    # The gaze: the arrow ends at the looked-at world point; the 2D point is its projection.
    (arrow,) = column(rows[f"{root}/gaze"], "Arrows3D:vectors", "frame")
    (origin,) = column(rows[f"{root}/gaze"], "Arrows3D:origins", "frame")
    np.testing.assert_allclose(np.add(origin[1][0], arrow[1][0]), P, atol=1e-4)
    (uv,) = column(rows[f"{root}/camera/image/gaze"], "Points2D:positions", "frame")
    cam = np.linalg.inv(rec.world_T_camera[0]) @ np.append(P, 1.0)
    want = (rec.K @ cam[:3])[:2] / cam[2]
    np.testing.assert_allclose(uv[1][0], want, atol=1e-3)


def _clip_poses(ds: AndDataset, clip: dict, shard: int) -> np.ndarray:
    """World camera centres of a clip's frames, from the frames table (not the clip's poses)."""
    t = ds.read_table(ds.shards_by_number[shard].frames, "frames", ["world_T_camera"])
    T = fixed_to_numpy(t["world_T_camera"], (4, 4))
    return T[clip["frame_rows"]][:, :3, 3]


def _first_clip(ds: AndDataset) -> tuple[dict, int]:
    shard = ds.shards[0]
    return ds.read_table(shard.clips, "clips").to_pylist()[0], shard.number


def test_clips_and_predictions_view(synthetic_dataset, tmp_path):
    from and_dataset.lookout.evaluate.report import KIND

    ds = AndDataset(synthetic_dataset)
    clip, shard = _first_clip(ds)
    centres = _clip_poses(ds, clip, shard)
    # An evaluation output whose method predicts the ground-truth future, shifted 1 m up
    # in the canonical frame (Y up).
    ev = tmp_path / "eval"
    (ev / "predictions").mkdir(parents=True)
    (ev / "results.json").write_text(json.dumps({"kind": KIND, "dataset": str(synthetic_dataset)}))
    future = np.reshape(clip["canon_T_camera"], (-1, 4, 4))[ds.past :].copy()
    future[:, 1, 3] += 1.0
    T2 = ds.future
    table = pa.table(
        {"clip_id": [clip["clip_id"]],
         "poses": pa.FixedSizeListArray.from_arrays(pa.array(future.ravel()), T2 * 16)},
        metadata={"and.kind": KIND, "and.T2": str(T2), "and.frame": "canonical"},
    )  # fmt: skip
    pq.write_table(table, ev / "predictions" / "shifted.parquet")
    out = tmp_path / "pred.rrd"
    run_viz(str(ev), "--rerun", str(out), "--clips", "3")
    rows = entity_rows(out)
    root = f"/world/{clip['recording_id']}"
    past = column(rows[f"{root}/past"], "LineStrips3D:strips", "clip")
    assert [p[0] for p in past] == [0, 1, 2]
    np.testing.assert_allclose(np.array(past[0][1][0]), centres[: ds.past], atol=1e-5)
    fut = column(rows[f"{root}/future"], "LineStrips3D:strips", "clip")
    np.testing.assert_allclose(np.array(fut[0][1][0]), centres[ds.past - 1 :], atol=1e-5)
    (pred,) = column(rows[f"{root}/predicted/shifted"], "LineStrips3D:strips", "clip")
    up = np.reshape(clip["world_T_canon"], (4, 4))[:3, 1]  # canonical Y in the world
    np.testing.assert_allclose(np.array(pred[1][0])[1:], centres[ds.past :] + up, atol=1e-5)
    images = column(rows[f"{root}/camera/image"], "EncodedImage:blob", "clip_frame")
    assert len(images) == 3 * ds.T


def test_viz_refuses(synthetic_dataset, tmp_path):
    runner = CliRunner()
    notes = tmp_path / "notes.rrd"
    notes.write_text("mine")
    res = runner.invoke(main, ["viz", str(synthetic_dataset), "--rerun", str(notes), "--overwrite",
                         "--allow-unblurred"])  # fmt: skip
    assert res.exit_code == 1 and "exists and was not written by this command" in res.output
    assert notes.read_text() == "mine"
    res = runner.invoke(main, ["viz", str(tmp_path), "--rerun", str(tmp_path / "x.rrd")])
    assert (
        res.exit_code == 1 and "not an ingested recording, a dataset or an evaluation" in res.output
    )
    res = runner.invoke(
        main,
        [
            "viz",
            str(synthetic_dataset),
            "--rerun",
            str(tmp_path / "y.rrd"),
            "--clip",
            "nope/1",
            "--allow-unblurred",
        ],  # fmt: skip
    )
    assert res.exit_code == 1 and "no clip nope/1 in the dataset" in res.output
    assert not (tmp_path / "y.rrd").exists() and not (tmp_path / ".y.rrd.tmp").exists()


def test_a_clip_outside_the_evaluated_split_is_refused(synthetic_dataset, tmp_path):
    """``viz EVAL --clip`` of a clip the evaluation did not cover (another split) would
    show it without predictions: refused, naming both splits."""
    from and_dataset.lookout.evaluate.report import KIND

    ds = AndDataset(synthetic_dataset)
    clip, _ = _first_clip(ds)
    other = "val" if clip["split"] != "val" else "test"
    ev = tmp_path / "eval"
    (ev / "predictions").mkdir(parents=True)
    results = {"kind": KIND, "dataset": str(synthetic_dataset), "split": other}
    (ev / "results.json").write_text(json.dumps(results))
    future = np.reshape(clip["canon_T_camera"], (-1, 4, 4))[ds.past :]
    table = pa.table(
        {"clip_id": [clip["clip_id"]],
         "poses": pa.FixedSizeListArray.from_arrays(pa.array(future.ravel()), ds.future * 16)},
        metadata={"and.kind": KIND, "and.T2": str(ds.future), "and.frame": "canonical"},
    )  # fmt: skip
    pq.write_table(table, ev / "predictions" / "gt.parquet")
    out = tmp_path / "v.rrd"
    args = ["viz", str(ev), "--rerun", str(out), "--clip", clip["clip_id"], "--allow-unblurred"]
    res = CliRunner().invoke(main, args)
    assert res.exit_code == 1, res.output
    assert (
        f"clip {clip['clip_id']} is in split {clip['split']!r}, but the evaluation is of split "
        f"{other!r}: it has no predictions to show"
    ) in res.output
    assert not out.exists()
