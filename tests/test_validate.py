"""``validate``: each geometric property of the clips, corrupted one at a time, is named;
``--deep`` decodes every frame and names the one that is corrupt."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner

from and_cli.build import main
from and_dataset.clips.segment import ClipConfig
from and_dataset.core.provenance import sha256_file
from and_dataset.geometry.rotations import poses_to_9d
from and_dataset.ingest.recording import IngestConfig, ingest_recording
from and_dataset.shards.reader import fixed_to_numpy
from and_dataset.shards.validate import validate_dataset
from and_dataset.shards.writer import SegmentConfig, build_dataset
from and_dataset.sources.vrs_mps import open_vrs_recording
from conftest import write_retimed_mps

T = 4  # 2 past + 2 future frames, 0.05 s apart (1 frame of the 20 fps fixture)
CLIPS = "shards/00000.clips.parquet"
FRAMES = "shards/00000.frames.parquet"


@pytest.fixture(scope="module")
def dataset(aea_vrs, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("validate")
    mps_dir, _ = write_retimed_mps(aea_vrs, tmp / "mps")
    rec = open_vrs_recording(aea_vrs, mps_dir, location="bedroom")
    ingest_recording(rec, tmp / "work", IngestConfig(), progress=False)
    cfg = SegmentConfig(clip=ClipConfig(2, 2, 0.05, 0.05), allow_unblurred=True, row_group_frames=4)
    build_dataset([tmp / "work" / "aea_recording"], tmp / "ds", cfg, progress=False)
    return tmp / "ds"


@pytest.fixture()
def copy(dataset, tmp_path):
    dst = tmp_path / "ds"
    shutil.copytree(dataset, dst)
    return dst


def rewrite(ds, rel: str, **columns) -> None:
    """Replace columns (numpy values) of one shard file and update its checksum."""
    path = ds / rel
    table = pq.read_table(path)
    for name, values in columns.items():
        field = table.schema.field(name)
        if pa.types.is_fixed_size_list(field.type):
            typ, n = field.type.value_type, field.type.list_size
            col = pa.FixedSizeListArray.from_arrays(pa.array(values.ravel(), typ), n)
        else:
            col = pa.array(values, field.type)
        table = table.set_column(table.schema.get_field_index(name), field, col)
    pq.write_table(table, path, compression="zstd", row_group_size=4)
    files = json.loads((ds / "meta" / "shards.json").read_text())
    for f in files:
        if f["file"] == rel:
            f["bytes"], f["sha256"] = path.stat().st_size, sha256_file(path)
    (ds / "meta" / "shards.json").write_text(json.dumps(files))


def clip_arrays(ds):
    clips = pq.read_table(ds / CLIPS)
    P = fixed_to_numpy(clips["canon_T_camera"], (T, 4, 4))
    W = fixed_to_numpy(clips["world_T_canon"], (4, 4))
    return P, W, clips["clip_id"].to_pylist()


def turn(axis: int, deg: float) -> np.ndarray:
    """4x4 right-handed rotation by ``deg`` about canonical axis ``axis`` (0 X, 1 Y, 2 Z)."""
    a = np.radians(deg)
    c, s = np.cos(a), np.sin(a)
    i, j = (axis + 1) % 3, (axis + 2) % 3
    R = np.eye(4)
    R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
    return R


def reframe(ds, R: np.ndarray) -> None:
    """Move every clip's canonical frame by R, keeping world_T_canon @ canon_T_camera, the
    goal and poses_9d consistent: only the frame's orientation becomes wrong."""
    P, W, _ = clip_arrays(ds)
    P2 = np.linalg.inv(R)[None, None] @ P
    rewrite(
        ds,
        CLIPS,
        world_T_canon=W @ R,
        canon_T_camera=P2,
        poses_9d=poses_to_9d(P2).astype(np.float32),
        goal=P2[:, -1, :3, 3].copy(),
    )


def only_problem(ds, text: str) -> None:
    report = validate_dataset(ds)
    assert report.failed_class == "geometry", report.problems
    _, _, ids = clip_arrays(ds)
    assert len(report.problems) == len(ids) == 5
    for cid, problem in zip(ids, report.problems, strict=True):
        assert problem.startswith(f"{cid}: {text}"), problem


def test_the_built_dataset_is_valid(dataset):
    report = validate_dataset(dataset, deep=True)
    assert report.ok, report.problems
    assert set(report.checked) == {
        *("files", "schema", "references", "privacy", "poses", "geometry", "depth", "frames")
    }


def test_world_T_canon_that_misses_the_frames_poses(copy):
    P, W, _ = clip_arrays(copy)
    W[:, 0, 3] += 0.01  # 1 cm
    rewrite(copy, CLIPS, world_T_canon=W)
    only_problem(copy, "world_T_canon @ canon_T_camera differs from the frames' world_T_camera")
    assert "0.01 m" in validate_dataset(copy).problems[0]


def test_canonical_y_not_up(copy):
    reframe(copy, turn(0, 1.0))  # tilted 1 deg about X: Y leaves the up direction
    only_problem(copy, "canonical Y axis is 1 deg from up (against gravity)")


def test_anchor_heading_not_zero(copy):
    # The frame turned 2 deg to the left about Y (up): the view is 2 deg to its right.
    reframe(copy, turn(1, 2.0))
    only_problem(copy, "anchor heading is -2 deg, expected 0")


def test_goal_not_the_last_future_translation(copy):
    P, _, _ = clip_arrays(copy)
    goal = P[:, -1, :3, 3] + np.array([0.0, 0.0, 0.25])
    rewrite(copy, CLIPS, goal=goal)
    only_problem(copy, "goal is 0.25 m from the last future translation")


def test_poses_9d_that_differ_from_the_poses(copy):
    P, _, ids = clip_arrays(copy)
    h = poses_to_9d(P).astype(np.float32)
    h[2, 3, 0] += 0.01
    rewrite(copy, CLIPS, poses_9d=h)
    report = validate_dataset(copy)
    assert report.failed_class == "poses"
    assert report.problems == [f"{ids[2]}: poses_9d differ from canon_T_camera"]


def test_deep_decodes_every_frame(copy):
    frames = pq.read_table(copy / FRAMES)
    jpegs = frames["jpeg"].to_pylist()
    jpegs[5] = jpegs[5][: len(jpegs[5]) // 2]  # truncated
    rewrite(copy, FRAMES, jpeg=jpegs)
    assert validate_dataset(copy).ok  # the shallow check does not decode
    report = validate_dataset(copy, deep=True)
    assert report.failed_class == "frames"
    assert len(report.problems) == 1
    assert report.problems[0].startswith("shard 00000 frame row 5 (aea_recording frame 5): JPEG")
    assert "truncated" in report.problems[0]
    r = CliRunner().invoke(main, ["validate", str(copy), "--deep"])
    assert r.exit_code == 1
    assert "1 problem in the frames check" in r.stderr and "frame row 5" in r.stderr
    assert "Premature end" not in r.stderr + r.stdout
