"""Clips, shards, meta/ and validation on real fixture frames.

The fixture VRS holds 8 frames, so these tests use short clips (the default 16-frame,
0.3 s-step clips are tested on synthetic recordings); poses come from the real MPS
sample re-timed to the VRS frame times (conftest.write_retimed_mps).
"""

from __future__ import annotations

import json
import shutil

import numpy as np
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner

from and_cli.build import main
from and_dataset import read_ingested
from and_dataset.clips.segment import ClipConfig
from and_dataset.core.errors import InputError
from and_dataset.core.provenance import sha256_file
from and_dataset.geometry.rotations import rotation_6d_to_matrix
from and_dataset.geometry.se3 import inverse
from and_dataset.ingest.recording import IngestConfig, ingest_recording
from and_dataset.shards.reader import AndDataset, fixed_to_numpy
from and_dataset.shards.validate import validate_dataset
from and_dataset.shards.writer import SegmentConfig, build_dataset
from and_dataset.sources.vrs_mps import open_vrs_recording
from conftest import write_retimed_mps

SHORT = ClipConfig(past=2, future=2, step_s=0.05, stride_s=0.05)  # 1 frame at 20 fps


@pytest.fixture(scope="module")
def work(aea_vrs, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("seg")
    mps_dir, _ = write_retimed_mps(aea_vrs, tmp / "mps")
    rec = open_vrs_recording(aea_vrs, mps_dir, location="bedroom")
    ingest_recording(rec, tmp / "work", IngestConfig(), progress=False)
    return tmp / "work"


@pytest.fixture(scope="module")
def dataset(work, tmp_path_factory):
    out = tmp_path_factory.mktemp("ds") / "ds"
    cfg = SegmentConfig(clip=SHORT, allow_unblurred=True, row_group_frames=4)
    build_dataset([work / "aea_recording"], out, cfg, progress=False)
    return out


def expected_starts(n, length, step, stride):
    span = (length - 1) * step
    return [s for s in range(0, n, stride) if s + span <= n - 1]


@pytest.mark.parametrize(
    "cfg, step, stride",  # the fixture is 20 fps: 0.05 s per frame
    [
        (SHORT, 1, 1),
        (ClipConfig(2, 2, 0.1, 0.05), 2, 1),
        (ClipConfig(3, 2, 0.05, 0.1), 1, 2),
        (ClipConfig(1, 1, 0.15, 0.15), 3, 3),
    ],
)
def test_clip_indices_follow_the_formula(work, tmp_path, cfg, step, stride):
    out = tmp_path / "ds"
    summary = build_dataset(
        [work / "aea_recording"], out, SegmentConfig(clip=cfg, allow_unblurred=True), progress=False
    )
    starts = expected_starts(8, cfg.length, step, stride)
    assert summary.clips == {"train": len(starts)}
    clips = AndDataset(out).clips()
    idx = fixed_to_numpy(clips["frame_indices"], (cfg.length,))
    assert idx.tolist() == [[s + k * step for k in range(cfg.length)] for s in starts]
    assert clips["clip_id"].to_pylist() == [f"aea_recording/{s:06d}" for s in starts]


def test_unblurred_frames_are_refused_by_default(work, tmp_path):
    code = CliRunner().invoke(
        main,
        [
            "segment",
            str(work),
            "--out",
            str(tmp_path / "d"),
            "--past",
            "2",
            "--future",
            "2",
            "--step",
            "0.05",
            "--stride",
            "0.05",
            "--quiet",
        ],
    )
    assert code.exit_code == 1
    assert "unblurred" in code.stderr and "and-build blur" in code.stderr
    assert not (tmp_path / "d").exists()


def test_privacy_choice_is_recorded(dataset):
    info = json.loads((dataset / "meta" / "info.json").read_text())
    assert info["privacy"]["allow_unblurred"] is True
    assert info["privacy"]["unblurred_frames"] == 8
    frames = pq.read_table(dataset / "shards" / "00000.frames.parquet")
    assert frames["blur_record"].null_count == frames.num_rows


def test_invalid_poses_drop_clips(aea_vrs, tmp_path):
    # Trajectory starts 0.12 s after the first frame: frames 0-2 have no pose.
    mps_dir, _ = write_retimed_mps(aea_vrs, tmp_path / "mps", lead_s=-0.12)
    rec = open_vrs_recording(aea_vrs, mps_dir, location="bedroom")
    res = ingest_recording(rec, tmp_path / "work", IngestConfig(), progress=False)
    valid = read_ingested(res.path).pose_valid
    assert valid.tolist() == [False] * 3 + [True] * 5
    s = build_dataset(
        [res.path], tmp_path / "ds", SegmentConfig(clip=SHORT, allow_unblurred=True), progress=False
    )
    assert s.clips == {"train": 2} and s.drops["pose_invalid"] == 3
    rec_meta = json.loads((tmp_path / "ds" / "meta" / "recordings.json").read_text())
    assert rec_meta["aea_recording"]["dropped"]["pose_invalid"] == 3


def test_canonical_poses_in_shards(dataset, work):
    ds = AndDataset(dataset)
    clips = ds.clips()
    T = ds.T
    P = fixed_to_numpy(clips["canon_T_camera"], (T, 4, 4))
    h = fixed_to_numpy(clips["poses_9d"], (T, 9))
    W = fixed_to_numpy(clips["world_T_canon"], (4, 4))
    ing = read_ingested(work / "aea_recording")
    for c, idx in enumerate(fixed_to_numpy(clips["frame_indices"], (T,))):
        anchor = P[c, ds.past - 1]
        assert np.allclose(anchor[:3, 3], 0, atol=1e-12)
        assert abs(anchor[0, 2]) < 1e-9 and anchor[2, 2] > 0  # heading: view along +Z
        up = -ing.gravity_world[idx[ds.past - 1]] / 9.81
        assert np.allclose(W[c, :3, 1], up)  # Y against gravity
        assert np.allclose(W[c] @ P[c], ing.world_T_camera[idx], atol=1e-9)
        R = rotation_6d_to_matrix(h[c, :, 3:].astype(np.float64))
        assert np.allclose(R, P[c, :, :3, :3], atol=1e-6)  # 6D round trip
        assert np.allclose(h[c, :, :3], P[c, :, :3, 3], atol=1e-6)
        assert np.allclose(fixed_to_numpy(clips["goal"], (3,))[c], P[c, -1, :3, 3])


def test_frames_stored_once_and_points_once(dataset):
    frames = pq.read_table(dataset / "shards" / "00000.frames.parquet")
    assert frames.num_rows == 8  # 5 overlapping clips, 8 unique frames
    assert len(frames["frame_index"].unique()) == 8
    pf = pq.ParquetFile(dataset / "shards" / "00000.frames.parquet")
    assert pf.metadata.num_row_groups == 2
    clips = AndDataset(dataset).clips()
    rows = fixed_to_numpy(clips["frame_rows"], (4,))
    assert all(len({r // 4 for r in clip}) <= 2 for clip in rows)
    assert sorted(p.name for p in (dataset / "points").iterdir()) == ["aea_recording.parquet"]


def test_builds_are_byte_identical(work, tmp_path):
    cfg = SegmentConfig(clip=SHORT, allow_unblurred=True)
    a, b = tmp_path / "a", tmp_path / "b"
    build_dataset([work / "aea_recording"], a, cfg, progress=False)
    build_dataset([work / "aea_recording"], b, cfg, progress=False)
    for sub in ("shards", "points"):
        for f in sorted((a / sub).iterdir()):
            assert f.read_bytes() == (b / sub / f.name).read_bytes(), f.name
    assert (a / "meta/shards.json").read_bytes() == (b / "meta/shards.json").read_bytes()


def test_info_and_validate_cli(dataset):
    r = CliRunner().invoke(main, ["info", str(dataset), "--json"])
    assert r.exit_code == 0
    s = json.loads(r.stdout)
    assert s["clips"] == {"train": 5} and s["frames_stored"] == 8 and s["shards"] == 1
    r = CliRunner().invoke(main, ["info", str(dataset)])
    assert "clips train" in r.stdout and "frames stored" in r.stdout
    r = CliRunner().invoke(main, ["validate", str(dataset)])
    assert r.exit_code == 0 and r.stdout.startswith("ok:")


def _copy(dataset, tmp_path):
    dst = tmp_path / "copy"
    shutil.copytree(dataset, dst)
    return dst


def _write_column(ds, shard: str, column: str, values: np.ndarray, width: int, **write):
    """Shard ``shard`` of ``ds`` with ``column`` (fixed-size lists of ``width``) replaced by
    ``values``, its size and checksum in meta/shards.json updated to match: only what the
    column holds is wrong. Returns the table written."""
    import pyarrow as pa

    path = ds / "shards" / shard
    table = pq.read_table(path)
    col = pa.FixedSizeListArray.from_arrays(pa.array(values.ravel()), width)
    table = table.set_column(table.schema.get_field_index(column), table.schema.field(column), col)
    pq.write_table(table, path, **write)
    files = json.loads((ds / "meta" / "shards.json").read_text())
    for f in files:
        if f["file"] == f"shards/{shard}":
            f["bytes"], f["sha256"] = path.stat().st_size, sha256_file(path)
    (ds / "meta" / "shards.json").write_text(json.dumps(files))
    return table


def test_truncated_shard(dataset, tmp_path):
    ds = _copy(dataset, tmp_path)
    shard = ds / "shards" / "00000.frames.parquet"
    shard.write_bytes(shard.read_bytes()[:5000])
    with pytest.raises(InputError, match="5000 bytes where meta/shards.json lists"):
        AndDataset(ds).read_table(shard, "frames")
    r = CliRunner().invoke(main, ["validate", str(ds)])
    assert r.exit_code == 1 and "in the files check" in r.stderr and "bytes" in r.stderr


def test_checksum_mismatch(dataset, tmp_path):
    ds = _copy(dataset, tmp_path)
    shard = ds / "shards" / "00000.clips.parquet"
    data = bytearray(shard.read_bytes())
    data[len(data) // 2] ^= 0xFF
    shard.write_bytes(bytes(data))
    report = validate_dataset(ds)
    assert report.failed_class == "files"
    assert report.problems == ["shards/00000.clips.parquet: sha256 does not match meta/shards.json"]


def test_schema_version_mismatch(dataset, tmp_path):
    ds = _copy(dataset, tmp_path)
    path = ds / "shards" / "00000.clips.parquet"
    table = pq.read_table(path)
    meta = dict(table.schema.metadata)
    meta[b"and.schema_version"] = b"2.0.0"
    pq.write_table(table.replace_schema_metadata(meta), path)
    files = json.loads((ds / "meta" / "shards.json").read_text())
    for f in files:  # listed as written: the schema check, not the checksum, refuses it
        if f["file"] == "shards/00000.clips.parquet":
            f["bytes"], f["sha256"] = path.stat().st_size, sha256_file(path)
    (ds / "meta" / "shards.json").write_text(json.dumps(files))
    with pytest.raises(InputError, match="schema version 2.0.0 is not readable"):
        AndDataset(ds).read_table(path, "clips")
    info = json.loads((ds / "meta" / "info.json").read_text())
    info["schema_version"] = "2.0.0"
    (ds / "meta" / "info.json").write_text(json.dumps(info))
    with pytest.raises(InputError, match="dataset schema version 2.0.0"):
        AndDataset(ds)


def test_bad_pose_is_caught(dataset, tmp_path):
    ds = _copy(dataset, tmp_path)
    table = pq.read_table(ds / "shards" / "00000.frames.parquet")
    T = fixed_to_numpy(table["world_T_camera"], (4, 4))
    T[3, 0, 0] = np.nan
    shard = "00000.frames.parquet"
    _write_column(ds, shard, "world_T_camera", T, 16, compression="zstd", row_group_size=4)
    report = validate_dataset(ds)
    assert report.failed_class == "poses"
    assert "frame row 3" in report.problems[0]


def test_export_embeds_frames(dataset, tmp_path):
    r = CliRunner().invoke(
        main, ["export", str(dataset), "--out", str(tmp_path / "ex"), "--embed-frames", "--quiet"]
    )
    assert r.exit_code == 0, r.stderr
    table = pq.read_table(tmp_path / "ex" / "00000.parquet")
    frames = pq.read_table(dataset / "shards" / "00000.frames.parquet")
    assert table.num_rows == 5
    rows = fixed_to_numpy(table["frame_rows"], (4,))
    for c in range(5):
        assert table["jpegs"][c].as_py() == [frames["jpeg"][int(r)].as_py() for r in rows[c]]


def test_stats_merge_exactly(dataset):
    from and_dataset.shards.stats import FieldStats, merge_stats

    recs = json.loads((dataset / "meta" / "recordings.json").read_text())
    stats = json.loads((dataset / "meta" / "stats.json").read_text())["all"]
    parts = [{k: FieldStats.from_json(v) for k, v in r["stats"].items()} for r in recs.values()]
    merged = merge_stats(parts + parts)
    speed = merged["speed_mps"].to_json()
    assert speed["count"] == 2 * stats["speed_mps"]["count"] == 2 * 5 * 3
    assert speed["histogram"]["counts"] == {
        k: 2 * v for k, v in stats["speed_mps"]["histogram"]["counts"].items()
    }
    assert np.isclose(speed["mean"], stats["speed_mps"]["mean"])
    assert (
        stats["speed_mps"]["min"]
        <= stats["speed_mps"]["quantiles"]["q50"]
        <= stats["speed_mps"]["max"]
    )


def test_loaded_sample_projects_like_the_ingested_frame(dataset, work):
    """A point projected with the sample's (resized) K and canonical pose lands on the pixel
    the ingested frame's own calibration gives, rescaled with the half-pixel term."""
    torch = pytest.importorskip("torch")
    from and_dataset.loader import ClipDataset

    ds = ClipDataset(dataset, allow_unblurred=True)
    ing = read_ingested(work / "aea_recording")
    index = ds.index
    for c in range(len(ds)):
        sample = ds[c]
        assert sample["images"].shape == (2, 3, 224, 224) and sample["images"].dtype == torch.uint8
        canon_T_world = inverse(index.world_T_canon[c])
        for k in range(2):
            row = int(np.flatnonzero(ing.frame_index == index.frame_indices[c, k])[0])
            cam_T_world = inverse(ing.world_T_camera[row])
            xyz_cam = ing.points @ cam_T_world[:3, :3].T + cam_T_world[:3, 3]
            vis = xyz_cam[:, 2] > 0.5
            xyz_world = ing.points[vis][:50].astype(np.float64)
            uv512 = (ing.K @ (xyz_cam[vis][:50] / xyz_cam[vis][:50, 2:3]).T).T[:, :2]
            expected = (uv512 + 0.5) * 224 / 512 - 0.5
            P = sample["past_poses"][k].double().numpy()
            xyz_canon = xyz_world @ canon_T_world[:3, :3].T + canon_T_world[:3, 3]
            cam_T_canon = inverse(P)
            xc = xyz_canon @ cam_T_canon[:3, :3].T + cam_T_canon[:3, 3]
            uv = (sample["K"][k].double().numpy() @ (xc / xc[:, 2:3]).T).T[:, :2]
            assert np.abs(uv - expected).max() < 1e-3


def test_docs_pyarrow_snippet_reads_a_clip(dataset):
    """docs/format.md's plain-pyarrow example runs and gives the clip's frames and poses."""
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "docs" / "format.md").read_text()
    code = text.split("## Reading a clip with plain pyarrow")[1].split("```python")[1]
    code = code.split("```")[0].replace("DATASET", str(dataset))
    assert len([ln for ln in code.splitlines() if ln.strip()]) < 15
    scope: dict = {}
    exec(code, scope)  # noqa: S102
    assert len(scope["images"]) == 4 and scope["images"][0].shape == (512, 512, 3)
    assert scope["poses"].shape == (4, 4, 4)
    assert np.allclose(scope["poses"][1, :3, 3], 0)  # anchor of a 2+2 clip


def test_splits_by_location(work, tmp_path, aea_vrs):
    from and_dataset.clips.segment import SplitConfig

    timecode = next(aea_vrs.parent.glob("timecode*.vrs"))
    mps_t, _ = write_retimed_mps(timecode, tmp_path / "mps_t")
    other = ingest_recording(
        open_vrs_recording(timecode, mps_t, location="office"),
        tmp_path / "work",
        IngestConfig(),
        progress=False,
    ).path
    both = [work / "aea_recording", other]
    # 0.1 s: 2 frames of the 20 fps recording, 3 of the 30 fps one (8 and 4 frames long).
    clip = ClipConfig(past=1, future=1, step_s=0.1, stride_s=0.1)
    cfg = SegmentConfig(
        clip=clip, allow_unblurred=True, split=SplitConfig(test_locations=("office",))
    )
    s = build_dataset(both, tmp_path / "a", cfg, progress=False)
    assert s.clips == {"train": 3, "test": 1}
    ds = AndDataset(tmp_path / "a")
    clips = ds.clips()
    by_rec = dict(zip(clips["recording_id"].to_pylist(), clips["split"].to_pylist(), strict=False))
    assert by_rec == {"aea_recording": "train", "timecode_calib": "test"}
    assert ds.clips("test").num_rows == 1
    idx = fixed_to_numpy(clips["frame_indices"], (2,)).tolist()
    assert idx == [[0, 2], [2, 4], [4, 6], [0, 3]]
    # Statistics per split: train holds only the train recording's clips.
    per_rec = {k: v["stats"]["speed_mps"]["count"] for k, v in ds.recordings.items()}
    assert ds.stats("train")["speed_mps"]["count"] == per_rec["aea_recording"] == 3
    assert ds.stats("test")["speed_mps"]["count"] == per_rec["timecode_calib"] == 1
    assert ds.stats("val")["speed_mps"]["count"] == 0
    assert ds.stats("all")["speed_mps"]["count"] == 4
    test_speed = ds.stats("test")["speed_mps"]["mean"]
    assert test_speed == ds.recordings["timecode_calib"]["stats"]["speed_mps"]["mean"]
    # Rates are measured and stored; info lists clips per split and location, and warns.
    assert round(ds.recordings["aea_recording"]["fps"], 1) == 20.0
    assert round(ds.recordings["timecode_calib"]["fps"], 1) == 30.0
    r = CliRunner().invoke(main, ["info", str(tmp_path / "a")])
    assert r.exit_code == 0
    lines = r.stdout.splitlines()
    assert any(ln.split() == ["clips", "train", "3", "(bedroom", "3)"] for ln in lines)
    assert any(ln.split() == ["clips", "test", "1", "(office", "1)"] for ln in lines)
    assert any(ln.split() == "frame rate 20 fps (1 rec.), 30 fps (1 rec.)".split() for ln in lines)
    assert r.stderr.count("warning: the dataset mixes frame rates") == 1
    assert "1 at 20 fps (step 2 frames, 0.100 s)" in r.stderr
    assert "1 at 30 fps (step 3 frames, 0.100 s)" in r.stderr
    j = json.loads(CliRunner().invoke(main, ["info", str(tmp_path / "a"), "--json"]).stdout)
    assert j["clips_by_location"] == {"train": {"bedroom": 3}, "test": {"office": 1}}
    # A seeded hash holds out whole locations, the same way on every build.
    picks = {SplitConfig(heldout_fraction=0.5, seed=k).split_of("office", None) for k in range(20)}
    assert picks == {"train", "test"}
    again = [SplitConfig(heldout_fraction=0.5, seed=3).split_of(loc, None) for loc in "abcdef"]
    assert again == [
        SplitConfig(heldout_fraction=0.5, seed=3).split_of(loc, None) for loc in "abcdef"
    ]
    # A recording's own split (from its recordings manifest) wins.
    assert SplitConfig(test_locations=("office",)).split_of("office", "val") == "val"


def test_a_recording_too_short_for_one_clip_is_explained(work, tmp_path):
    r = CliRunner().invoke(
        main, ["segment", str(work), "--out", str(tmp_path / "d"), "--allow-unblurred", "--quiet"]
    )
    assert r.exit_code == 1 and r.stderr.count("\n") == 1
    assert r.stderr == (
        f"error: {work}: no recording is long enough for one clip: a clip of 16 frames 0.3 s "
        "apart needs 4.5 s (91 frames at 20.0 fps); the longest, aea_recording, has 8 frames "
        "(0.40 s)\n"
    )
    assert not (tmp_path / "d").exists()


@pytest.mark.parametrize(
    ("field", "value", "words"),
    [
        ("name", "../../user/notes", "name holds a path separator"),
        ("name", ".hidden", "name starts with '.'"),
        ("name", "a\nok: forged", "name holds a control or invisible character"),
        ("split", "bogus", "split must be one of train, val, test, got 'bogus'"),
    ],
)
def test_an_edited_recording_name_or_split_is_refused(work, tmp_path, field, value, words):
    """A recording's name becomes file names in the dataset (points/<name>.parquet): an
    edited manifest naming it ../../user/notes must not write over the user's notes."""
    import json
    import shutil

    copy = tmp_path / "work"
    shutil.copytree(work, copy)
    manifest = copy / "aea_recording" / "manifest.json"
    data = json.loads(manifest.read_text())
    data[field] = value
    manifest.write_text(json.dumps(data))
    out = tmp_path / "a" / "ds"
    (tmp_path / "a" / "user").mkdir(parents=True)
    notes = tmp_path / "a" / "user" / "notes.parquet"  # where points/../../user/notes lands
    notes.write_text("user text\n")
    args = ["segment", str(copy), "--out", str(out), "--past", "2", "--future", "2"]
    args += ["--step", "0.05", "--stride", "0.05", "--quiet", "--allow-unblurred"]
    r = CliRunner().invoke(main, args)
    assert r.exit_code == 1 and words in r.stderr, r.output
    assert "manifest.json" in r.stderr and "Traceback" not in r.output
    assert notes.read_text() == "user text\n" and not out.exists()


@pytest.mark.parametrize(
    ("line", "words"),
    [
        ('name = "../../elsewhere"', "entry 1: name holds a path separator"),
        ('name = "a\\nchecked   b: pass"', "entry 1: name holds a control or invisible"),
        ('split = "bogus"', "entry 1: split must be one of train, val, test, got 'bogus'"),
    ],
)
def test_a_manifest_entry_with_a_climbing_name_or_unknown_split_is_refused(tmp_path, line, words):
    from and_dataset.core.errors import InputError
    from and_dataset.sources.manifest import read_manifest

    (tmp_path / "rec").mkdir()
    m = tmp_path / "m.toml"
    m.write_text(f'[[recording]]\nfolder = "rec"\nlocation = "here"\n{line}\n')
    with pytest.raises(InputError, match=words):
        read_manifest(m)


@pytest.mark.parametrize("column", ["goal", "world_T_canon"])
def test_a_nan_in_a_clips_geometry_is_caught(dataset, tmp_path, column):
    """NaN compares false with every tolerance: a clip whose goal or canonical frame is NaN
    must fail validation, not pass it."""
    ds = _copy(dataset, tmp_path)
    width = 3 if column == "goal" else 16
    values = fixed_to_numpy(pq.read_table(ds / "shards" / "00000.clips.parquet")[column], (width,))
    values = values.copy()
    values[0, 0] = np.nan
    table = _write_column(ds, "00000.clips.parquet", column, values, width)
    report = validate_dataset(ds)
    assert report.failed_class == "geometry", (report.failed_class, report.problems)
    assert report.problems[0].startswith(table["clip_id"][0].as_py())


def test_a_manifest_path_with_a_nul_is_one_line(tmp_path):
    from and_dataset.core.errors import InputError
    from and_dataset.sources.manifest import read_manifest

    m = tmp_path / "m.toml"
    m.write_text('[[recording]]\nfolder = "a\\u0000b"\nlocation = "here"\n')
    with pytest.raises(InputError, match="entry 1: folder holds a NUL character"):
        read_manifest(m)


@pytest.mark.parametrize("damage", ["empty", "cut", "other columns", "nan"])
def test_a_damaged_point_cloud_is_one_line(work, tmp_path, damage):
    import shutil

    import pyarrow as pa

    copy = tmp_path / "work"
    shutil.copytree(work, copy)
    points = copy / "aea_recording" / "points.parquet"
    data = points.read_bytes()
    if damage == "empty":
        points.write_bytes(b"")
    elif damage == "cut":
        points.write_bytes(data[: len(data) // 2])
    elif damage == "other columns":
        pq.write_table(pa.table({"a": [1, 2]}), points)
    else:
        xyz = pq.read_table(points).to_pydict()
        xyz["x"][0] = float("nan")
        pq.write_table(pa.table(xyz), points)
    out = tmp_path / "ds"
    args = ["segment", str(copy), "--out", str(out), "--past", "2", "--future", "2"]
    args += ["--step", "0.05", "--stride", "0.05", "--quiet", "--allow-unblurred"]
    r = CliRunner().invoke(main, args)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.exit_code == 1 and len(lines) == 1, r.output
    assert "points.parquet" in lines[0] and "point cloud" in lines[0]
    assert not out.exists()
