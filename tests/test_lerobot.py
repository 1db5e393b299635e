"""and-build export --format lerobot: a LeRobot v3 dataset whose windows are the AND clips."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner

from and_cli.build import main
from and_dataset.interop.lerobot import LEROBOT
from and_dataset.shards.reader import AndDataset, fixed_to_numpy
from conftest import assert_overwrite_keeps_users_files


@pytest.fixture(scope="module")
def paper_clips(synthetic_dataset, tmp_path_factory) -> Path:
    """The synthetic recording segmented with the paper's clips: 8 + 8 frames, 6 apart."""
    from and_dataset.clips.segment import ClipConfig
    from and_dataset.ingest.ingested import find_recordings
    from and_dataset.shards.writer import SegmentConfig, build_dataset

    work, _ = find_recordings(synthetic_dataset.parent / "work")
    out = tmp_path_factory.mktemp("paper_clips") / "ds"
    cfg = SegmentConfig(
        clip=ClipConfig(8, 8, 0.3, 0.3),
        allow_unblurred=True,
        row_group_frames=16,
        shard_bytes=20_000,
    )
    build_dataset(work, out, cfg, progress=False)
    return out


def _segment(work: list[Path], out: Path, stride_s: float = 0.3) -> Path:
    """``work`` segmented with the paper's 8 + 8 frames 0.3 s apart, clips ``stride_s`` apart."""
    from and_dataset.clips.segment import ClipConfig
    from and_dataset.shards.writer import SegmentConfig, build_dataset

    cfg = SegmentConfig(ClipConfig(8, 8, 0.3, stride_s), allow_unblurred=True)
    build_dataset(work, out, cfg, progress=False)
    return out


def _export(ds: Path, out: Path) -> Path:
    res = CliRunner().invoke(
        main,
        ["export", str(ds), "--format", "lerobot", "--out", str(out), "--quiet",
         "--allow-unblurred"],
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    return out


@pytest.fixture(scope="module")
def exported(paper_clips, tmp_path_factory) -> Path:
    return _export(paper_clips, tmp_path_factory.mktemp("lerobot") / "lr")


def assert_every_clip_comes_back(out: Path, ds_root: Path) -> None:
    """Every AND clip is, at its anchor, a window of LeRobot's own indexing
    (``row + round(delta * fps)``) that lies inside the anchor's episode."""
    info = json.loads((out / "meta" / "info.json").read_text())
    files = sorted((out / "data").glob("chunk-*/file-*.parquet"))
    table = pa.concat_tables([pq.read_table(f) for f in files])
    assert table["index"].to_pylist() == list(range(table.num_rows))
    eps = pq.read_table(out / "meta" / "episodes" / "chunk-000" / "file-000.parquet").to_pylist()
    episode = table["episode_index"].to_numpy()
    rid = np.array([eps[e]["recording_id"] for e in episode])
    src = table["source_frame_index"].to_numpy()
    poses = fixed_to_numpy(table["observation.world_T_camera"], (4, 4))
    images = [cell["bytes"] for cell in table["observation.images.rgb"].to_pylist()]
    deltas, fps = info["and"]["delta_timestamps"], info["fps"]
    ds = AndDataset(ds_root)
    n = 0
    for shard in ds.shards:
        frames = pq.read_table(shard.frames, columns=["jpeg"])["jpeg"].to_pylist()
        for clip in pq.read_table(shard.clips).to_pylist():
            anchor = clip["frame_indices"][ds.past - 1]
            (row,) = np.flatnonzero((src == anchor) & (rid == clip["recording_id"]))
            ep = eps[episode[row]]
            idx = [row + round(d * fps) for d in deltas["observation.world_T_camera"]]
            assert ep["dataset_from_index"] <= min(idx) and max(idx) < ep["dataset_to_index"]
            assert src[idx].tolist() == clip["frame_indices"]
            want = np.reshape(clip["world_T_canon"], (4, 4)) @ np.reshape(
                clip["canon_T_camera"], (-1, 4, 4)
            )
            np.testing.assert_allclose(poses[idx], want, atol=1e-9)
            past = [row + round(d * fps) for d in deltas["observation.images.rgb"]]
            assert [images[i] for i in past] == [frames[r] for r in clip["frame_rows"][: ds.past]]
            n += 1
    assert n == sum(ds.info["counts"]["clips"].values()) >= 2


def _data(out: Path):
    files = sorted((out / "data").glob("chunk-*/file-*.parquet"))
    return pq.ParquetFile(files[0]).read() if len(files) == 1 else None, files


def test_layout_and_info(exported, paper_clips):
    info = json.loads((exported / "meta" / "info.json").read_text())
    assert info["codebase_version"] == "v3.0"
    assert info["fps"] == pytest.approx(20 / 6)  # the stored frames: every 6th of 20 fps
    ds = AndDataset(paper_clips)
    stored = {
        (r["recording_id"], r["frame_index"])
        for s in ds.shards
        for r in ds.read_table(s.frames, "frames", ["recording_id", "frame_index"]).to_pylist()
    }
    assert len(ds.shards) > 1  # frames at shard boundaries are stored in both shards
    assert info["total_frames"] == len(stored) < ds.info["counts"]["frames_stored"]
    assert info["total_episodes"] == 1 and info["splits"] == {"train": "0:1"}
    window = [round(0.3 * k, 6) for k in range(-7, 9)]
    assert info["and"]["delta_timestamps"] == {
        "observation.images.rgb": window[:8],
        "observation.state": window,
        "observation.world_T_camera": window,
    }
    table, files = _data(exported)
    assert [f.relative_to(exported).as_posix() for f in files] == [
        "data/chunk-000/file-000.parquet"
    ]
    assert set(table.column_names) == set(info["features"])
    eps = pq.read_table(exported / "meta" / "episodes" / "chunk-000" / "file-000.parquet")
    ep = eps.to_pylist()[0]
    assert (ep["dataset_from_index"], ep["dataset_to_index"]) == (0, info["total_frames"])
    assert ep["tasks"] == ["walk"] and ep["recording_id"] == "synth_seed3"
    tasks = pq.read_table(exported / "meta" / "tasks.parquet").to_pandas()
    assert tasks.loc["walk"].task_index == 0 and tasks.iloc[0].name == "walk"


def test_delta_windows_are_the_and_clips(exported, paper_clips):
    """Each AND clip is the window the documented delta_timestamps give at its anchor."""
    info = json.loads((exported / "meta" / "info.json").read_text())
    deltas = info["and"]["delta_timestamps"]
    for d in deltas["observation.state"]:  # LeRobot's check_delta_timestamps, tolerance 1e-4 s
        assert abs(d * info["fps"] - round(d * info["fps"])) / info["fps"] <= 1e-4
    assert_every_clip_comes_back(exported, paper_clips)


def test_stats(exported, paper_clips):
    stats = json.loads((exported / "meta" / "stats.json").read_text())
    ds = AndDataset(paper_clips)
    T = np.concatenate(
        [
            fixed_to_numpy(ds.read_table(s.frames, "frames")["world_T_camera"], (16,))
            for s in ds.shards
        ]
    )
    T = np.unique(T, axis=0)  # frames at shard boundaries are stored in both shards
    got = stats["observation.world_T_camera"]
    assert got["count"] == [len(T)]
    np.testing.assert_allclose(got["mean"], T.mean(0), atol=1e-12)
    np.testing.assert_allclose(got["std"], T.std(0), atol=1e-12)
    np.testing.assert_allclose(got["q50"], np.median(T, axis=0), atol=1e-12)
    img = stats["observation.images.rgb"]
    assert np.shape(img["mean"]) == (3, 1, 1)
    assert (np.array(img["min"]) <= np.array(img["mean"])).all()
    assert (np.array(img["mean"]) <= np.array(img["max"])).all()
    assert set(img) == {"min", "max", "mean", "std", "count", "q01", "q10", "q50", "q90", "q99"}


def test_hf_datasets_reads_the_images(exported, paper_clips):
    datasets = pytest.importorskip("datasets", reason="datasets is not installed (interop extra)")
    import cv2

    files = sorted(str(p) for p in (exported / "data").glob("*/*.parquet"))
    d = datasets.Dataset.from_parquet(files, cache_dir=str(exported.parent / "hf"))
    assert isinstance(d.features["observation.images.rgb"], datasets.Image)
    first = np.asarray(d[0]["observation.images.rgb"])
    ds = AndDataset(paper_clips)
    jpeg = ds.read_table(ds.shards[0].frames, "frames", ["jpeg"])["jpeg"][0].as_py()
    bgr = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
    assert np.abs(first.astype(int) - bgr[..., ::-1].astype(int)).max() <= 2  # two decoders


def _lerobot_dataset_class():
    try:
        from lerobot.datasets.lerobot_dataset import LeRobotDataset
    except Exception as exc:  # ImportError, or torchvision's ops failing to register
        pytest.skip(f"LeRobot's loader cannot be imported here: {type(exc).__name__}: {exc}")
    return LeRobotDataset


def test_lerobot_loader(exported, paper_clips):
    LeRobotDataset = _lerobot_dataset_class()
    info = json.loads((exported / "meta" / "info.json").read_text())
    lr = LeRobotDataset(
        "local/and", root=exported, delta_timestamps=info["and"]["delta_timestamps"]
    )
    assert len(lr) == info["total_frames"]
    clip = AndDataset(paper_clips).clips().to_pylist()[0]
    table, _ = _data(exported)
    (row,) = np.flatnonzero(table["source_frame_index"].to_numpy() == clip["frame_indices"][7])
    item = lr[int(row)]
    want = np.reshape(clip["world_T_canon"], (4, 4)) @ np.reshape(
        clip["canon_T_camera"], (-1, 4, 4)
    )
    got = np.asarray(item["observation.world_T_camera"]).reshape(-1, 4, 4)
    np.testing.assert_allclose(got, want, atol=1e-9)
    assert not np.asarray(item["observation.world_T_camera_is_pad"]).any()
    assert tuple(item["observation.images.rgb"].shape)[:2] == (8, 3)


def test_export_refuses(exported, paper_clips, tmp_path):
    runner = CliRunner()
    again = runner.invoke(
        main, ["export", str(paper_clips), "--format", "lerobot", "--out", str(exported)]
    )
    assert again.exit_code == 1 and "a LeRobot export is already here" in again.output
    both = runner.invoke(
        main,
        ["export", str(paper_clips), "--embed-frames", "--format", "lerobot", "--out", "x"],
    )
    assert both.exit_code == 2 and "two formats" in both.output
    other = tmp_path / "notes"
    other.mkdir()
    (other / "mine.txt").write_text("keep")
    res = runner.invoke(
        main, ["export", str(paper_clips), "--format", "lerobot", "--out", str(other)]
    )
    assert res.exit_code == 1 and "is not a LeRobot export" in res.output
    assert (other / "mine.txt").read_text() == "keep"
    rerun = ["export", str(paper_clips), "--format", "lerobot", "--out", str(exported)]
    rerun += ["--overwrite", "--quiet", "--allow-unblurred"]
    assert_overwrite_keeps_users_files(lambda: runner.invoke(main, rerun), exported, LEROBOT)


def _lerobot_sources() -> dict[str, str]:
    """The text of LeRobot's datasets/{utils,lerobot_dataset,compute_stats}.py: from the
    wheel `make test` downloads to .venv/sources (requirements/sources.txt), else from an
    installed lerobot (its source is read, never imported: that needs torchvision)."""
    import importlib.util
    import sys
    import zipfile

    names = ("utils.py", "lerobot_dataset.py", "compute_stats.py")
    wheels = sorted((Path(sys.prefix) / "sources").glob("lerobot-*.whl"))
    if wheels:
        with zipfile.ZipFile(wheels[-1]) as whl:
            return {n: whl.read(f"lerobot/datasets/{n}").decode() for n in names}
    spec = importlib.util.find_spec("lerobot")
    if spec is None or not spec.submodule_search_locations:
        pytest.skip("lerobot's source is absent (make test downloads it to .venv/sources)")
    base = Path(next(iter(spec.submodule_search_locations))) / "datasets"
    return {n: (base / n).read_text() for n in names}


def _lerobot_constants() -> dict:
    """LeRobot's format constants, parsed from its source without importing it."""
    import ast

    values: dict = {}

    def value(node):
        if isinstance(node, ast.BinOp) and isinstance(node.op, ast.Add):
            return value(node.left) + value(node.right)
        if isinstance(node, ast.Name):
            return values[node.id]
        return ast.literal_eval(node)

    for text in _lerobot_sources().values():
        for node in ast.parse(text).body:
            if isinstance(node, ast.Assign) and isinstance(node.targets[0], ast.Name):
                try:
                    values[node.targets[0].id] = value(node.value)
                except (ValueError, KeyError, TypeError):
                    pass
    return values


def test_layout_matches_lerobot_source(exported):
    c = _lerobot_constants()
    info = json.loads((exported / "meta" / "info.json").read_text())
    assert info["codebase_version"] == c["CODEBASE_VERSION"]
    assert info["data_path"] == c["DEFAULT_DATA_PATH"]
    assert info["chunks_size"] == c["DEFAULT_CHUNK_SIZE"]
    assert info["data_files_size_in_mb"] == c["DEFAULT_DATA_FILE_SIZE_IN_MB"]
    for rel in (c["INFO_PATH"], c["STATS_PATH"], c["DEFAULT_TASKS_PATH"],
                c["DEFAULT_EPISODES_PATH"].format(chunk_index=0, file_index=0),
                c["DEFAULT_DATA_PATH"].format(chunk_index=0, file_index=0)):  # fmt: skip
        assert (exported / rel).is_file(), rel
    for key, ft in c["DEFAULT_FEATURES"].items():
        got = info["features"][key]
        assert (got["dtype"], tuple(got["shape"])) == (ft["dtype"], ft["shape"]), key
    stats = json.loads((exported / "meta" / "stats.json").read_text())
    quantiles = {f"q{round(q * 100):02d}" for q in c["DEFAULT_QUANTILES"]}
    for key in info["features"]:
        assert set(stats[key]) == {"min", "max", "mean", "std", "count"} | quantiles, key


@pytest.mark.parametrize("stride_s", [0.3, 0.1, 0.45])
def test_every_clip_comes_back_at_any_stride(synthetic_dataset, tmp_path, stride_s):
    """A stride that is not a multiple of the step (0.1 s: every 2nd frame stored; 0.45 s:
    two phases of the 6-frame step) still gives back every clip through the window."""
    from and_dataset.ingest.ingested import find_recordings

    work, _ = find_recordings(synthetic_dataset.parent / "work")
    ds = _segment(work, tmp_path / "ds", stride_s)
    out = _export(ds, tmp_path / "lr")
    info = json.loads((out / "meta" / "info.json").read_text())
    assert info["fps"] == pytest.approx({0.3: 20 / 6, 0.1: 10.0, 0.45: 20 / 6}[stride_s])
    assert_every_clip_comes_back(out, ds)


def test_mixed_frame_rates_export_one_window(synthetic_dataset, tmp_path):
    """20 and 30 fps recordings, both storing frames 0.3 s apart (6 and 9 frames): one fps."""
    from and_dataset.ingest.ingested import find_recordings
    from and_dataset.ingest.recording import IngestConfig, ingest_recording
    from and_dataset.sources.folder import open_synthetic_recording
    from and_dataset.synthetic import SynthOptions, synthesize

    opts = SynthOptions(seed=4, duration_s=5.05, image_size=128, fps=30.0, frame_stride=3)
    rec = synthesize(tmp_path / "rec30", opts, progress=False).path
    cfg = IngestConfig(width=48, height=48, focal=15.0, every_s=0.3)
    rec30 = ingest_recording(open_synthetic_recording(rec, location="loc30"), tmp_path / "w30",
                             cfg, progress=False).path  # fmt: skip
    work, _ = find_recordings(synthetic_dataset.parent / "work")
    ds = _segment([*work, rec30], tmp_path / "ds")
    out = _export(ds, tmp_path / "lr")
    info = json.loads((out / "meta" / "info.json").read_text())
    assert info["fps"] == pytest.approx(10 / 3) and info["and"]["recording_fps"] is None
    assert sorted(r["stored_frame_step"] for r in info["and"]["recordings"].values()) == [6, 9]
    assert_every_clip_comes_back(out, ds)


def _clips_table(*recs: dict) -> pa.Table:
    """The clips columns ``timing`` reads, of recordings given as (n, T) arrays."""
    width = recs[0]["frame_indices"].shape[1]
    return pa.table({
        "recording_id": [rid for r in recs for rid in r["recording_id"]],
        **{k: pa.FixedSizeListArray.from_arrays(np.concatenate([r[k] for r in recs]).ravel(), width)
           for k in ("frame_indices", "t_ns")},
    })  # fmt: skip


def test_different_stored_rates_are_refused(tmp_path):
    """Recordings storing 3.333 and 3.75 frames a second cannot share one LeRobot fps."""
    from types import SimpleNamespace

    from and_dataset.core.errors import InputError
    from and_dataset.interop.lerobot_timing import timing

    def clips(rid, fps, step, n):
        fi = np.array([[k * step, (k + 1) * step] for k in range(n)], np.int64)
        t = np.round(fi * 1e9 / fps).astype(np.int64)
        return {"recording_id": [rid] * n, "frame_indices": fi, "t_ns": t}

    table = _clips_table(clips("rec20", 20.0, 6, 3), clips("rec15", 15.0, 4, 3))
    ds = SimpleNamespace(T=2, past=1, root=tmp_path, recordings={})
    with pytest.raises(InputError, match=r"rec20 at 3\.333 fps; rec15 at 3\.75 fps"):
        timing(ds, table)


def test_recordings_whose_clips_span_other_frames_are_refused(tmp_path):
    """One window serves every recording: clips of one that span other stored frames (a
    merged or edited dataset) would be read through the other's window."""
    from types import SimpleNamespace

    from and_dataset.core.errors import InputError
    from and_dataset.interop.lerobot_timing import timing

    def clips(rid, rel, n):  # 30 fps, clip frames 3 apart; anchors 3 apart
        fi = np.array([[3 * (k + 2) + r for r in rel] for k in range(n)], np.int64)
        return {"recording_id": [rid] * n, "frame_indices": fi, "t_ns": fi * 10**9 // 30}

    table = _clips_table(clips("even", [-3, 0, 3, 6], 8), clips("skewed", [-6, 0, 3, 6], 8))
    ds = SimpleNamespace(T=4, past=2, root=tmp_path, recordings={})
    with pytest.raises(InputError, match=r"clips of skewed span other stored frames \(\[-2, 0"):
        timing(ds, table)
