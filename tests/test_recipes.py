"""The recipes in docs/recipes.md run as written and give what plain pyarrow reads."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

ROOT = Path(__file__).resolve().parents[1]


def recipe(name: str) -> str:
    """The python block of docs/recipes.md whose first line is ``# recipe: <name>``."""
    text = (ROOT / "docs" / "recipes.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    found = [b for b in blocks if b.startswith(f"# recipe: {name}\n")]
    assert len(found) == 1, f"docs/recipes.md has {len(found)} '{name}' recipes"
    return found[0]


@pytest.fixture()
def in_dataset_parent(synthetic_dataset, tmp_path, monkeypatch) -> Path:
    """A folder holding ``my_dataset`` (the synthetic dataset), made the current folder."""
    (tmp_path / "my_dataset").symlink_to(synthetic_dataset, target_is_directory=True)
    monkeypatch.chdir(tmp_path)
    return tmp_path


def run_recipe(name: str) -> dict:
    scope: dict = {}
    exec(compile(recipe(name), f"docs/recipes.md[{name}]", "exec"), scope)
    return scope


def shard_tables(root: Path, table: str) -> list[tuple[int, object]]:
    files = sorted((root / "shards").glob(f"*.{table}.parquet"))
    return [(int(f.name.split(".")[0]), pq.read_table(f)) for f in files]


def test_hf_datasets_recipe(in_dataset_parent, synthetic_dataset, tmp_path, monkeypatch):
    datasets = pytest.importorskip("datasets", reason="datasets is not installed (interop extra)")
    monkeypatch.setattr(datasets.config, "HF_DATASETS_CACHE", tmp_path / "hf_cache")
    scope = run_recipe("hf-datasets")
    want_poses, want_goals = [], []
    for _, clips in shard_tables(synthetic_dataset, "clips"):
        for c in clips.to_pylist():
            if c["split"] == "train":
                want_poses.append(np.reshape(c["canon_T_camera"], (-1, 4, 4)))
                want_goals.append(c["goal"])
    assert len(want_goals) > 0
    np.testing.assert_array_equal(scope["poses"], np.stack(want_poses))
    np.testing.assert_array_equal(scope["goals"], np.array(want_goals))
    assert scope["T"] == want_poses[0].shape[0]


def test_duckdb_recipe(in_dataset_parent, synthetic_dataset):
    pytest.importorskip("duckdb", reason="duckdb is not installed (interop extra)")
    got = run_recipe("duckdb")["per_clip"]
    # Independent path: the clips' frame_rows into the same shard's frames table.
    want = []
    frames_by_shard = dict(shard_tables(synthetic_dataset, "frames"))
    for number, clips in shard_tables(synthetic_dataset, "clips"):
        frames = frames_by_shard[number].to_pylist()
        for c in clips.to_pylist():
            fr = [frames[r] for r in c["frame_rows"]]
            assert [f["frame_index"] for f in fr] == c["frame_indices"]
            t = [f["t_ns"] for f in fr]
            want.append(
                (
                    c["clip_id"],
                    c["split"],
                    len(fr),
                    sum(len(f["jpeg"]) for f in fr),
                    max(t) - min(t),
                    sum(f["blur_boxes"] for f in fr if f["blur_boxes"] is not None)
                    if any(f["blur_boxes"] is not None for f in fr)
                    else None,
                    fr[0]["gaze_yaw"],
                )
            )
    want.sort(key=lambda row: row[0])
    assert len(got) == len(want) == 100
    assert [tuple(row) for row in got] == want


def test_polars_recipe(in_dataset_parent, synthetic_dataset):
    pytest.importorskip("polars", reason="polars is not installed (interop extra)")
    got = run_recipe("polars")["goal_by_split"].to_dicts()
    by_split: dict[str, list[float]] = {}
    for _, clips in shard_tables(synthetic_dataset, "clips"):
        for c in clips.to_pylist():
            by_split.setdefault(c["split"], []).append(np.hypot(c["goal"][0], c["goal"][2]))
    assert [g["split"] for g in got] == sorted(by_split)
    for g in got:
        assert g["clips"] == len(by_split[g["split"]])
        assert g["mean_goal_m"] == pytest.approx(np.mean(by_split[g["split"]]), rel=1e-12)


def test_the_last_past_pose_is_a_half_turn_as_the_recipe_says(synthetic_dataset):
    """recipes.md: poses[:, past - 1] has zero translation, a zero heading, its camera Y
    (down) tilted from gravity by what the ingested world pose of that frame says, and
    camera X / Y against canonical X / Y (a half turn), not the identity."""
    from and_dataset.ingest.ingested import find_recordings, read_ingested
    from and_dataset.shards.reader import AndDataset, fixed_to_numpy

    ds = AndDataset(synthetic_dataset)
    clips = ds.clips()
    poses = fixed_to_numpy(clips["canon_T_camera"], (ds.T, 4, 4))[:, ds.past - 1]
    frames = fixed_to_numpy(clips["frame_indices"], (ds.T,))[:, ds.past - 1]
    (work,), _ = find_recordings(synthetic_dataset.parent / "work")
    rec = read_ingested(work)
    row = {int(f): i for i, f in enumerate(rec.frame_index)}
    assert set(clips["recording_id"].to_pylist()) == {work.name}
    for pose, frame in zip(poses, frames, strict=True):
        R = pose[:3, :3]
        np.testing.assert_allclose(pose[:3, 3], 0.0, atol=1e-12)
        assert abs(R[0, 2]) < 1e-12  # viewing direction: no X (left) component
        assert R[0, 0] < -0.9 and R[1, 1] < -0.9  # camera X right vs X left, Y down vs Y up
        world_y = rec.world_T_camera[row[int(frame)], :3, 1]  # camera Y in the world (Z up)
        tilt_world = np.arccos(np.clip(-world_y[2], -1, 1))
        tilt_canon = np.arccos(np.clip(-R[1, 1], -1, 1))
        assert abs(tilt_canon - tilt_world) < 1e-9
