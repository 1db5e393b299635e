"""Gaze in the image: a synthetic MPS gaze aimed at known pixels of the resized frames comes
back from the loader as those pixels (``gaze_uv``) and the rays to them (``gaze_dir``)."""

from __future__ import annotations

import json

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

torch = pytest.importorskip("torch")

from projectaria_tools.core import mps  # noqa: E402

from and_dataset import read_ingested  # noqa: E402
from and_dataset.clips.segment import ClipConfig  # noqa: E402
from and_dataset.core.errors import AndError  # noqa: E402
from and_dataset.core.provenance import sha256_file  # noqa: E402
from and_dataset.ingest.recording import IngestConfig, ingest_recording  # noqa: E402
from and_dataset.loader import ClipDataset, SampleConfig  # noqa: E402
from and_dataset.shards.reader import AndDataset, fixed_to_numpy  # noqa: E402
from and_dataset.shards.writer import SegmentConfig, build_dataset  # noqa: E402
from and_dataset.sources.vrs_mps import open_vrs_recording  # noqa: E402
from conftest import write_retimed_mps  # noqa: E402

FRAMES = "shards/00000.frames.parquet"
S = 224  # loader size; frames are stored at 256


@pytest.fixture(scope="module")
def built(aea_vrs, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("gaze")
    mps_dir, _ = write_retimed_mps(aea_vrs, tmp / "mps")
    rec = open_vrs_recording(aea_vrs, mps_dir, location="bedroom")
    cfg = IngestConfig(width=256, height=256, focal=75.0)
    work = ingest_recording(rec, tmp / "work", cfg, progress=False).path
    clip = ClipConfig(1, 1, 0.05, 0.05)  # every frame but the last is a past frame
    build_dataset([work], tmp / "ds", SegmentConfig(clip=clip, allow_unblurred=True), False)
    return work, tmp / "ds"


def rewrite(ds, **columns) -> None:
    path = ds / FRAMES
    table = pq.read_table(path)
    for name, col in columns.items():
        i = table.schema.get_field_index(name)
        table = table.set_column(i, table.schema.field(name), col)
    pq.write_table(table, path, compression="zstd", row_group_size=64)
    files = json.loads((ds / "meta" / "shards.json").read_text())
    for f in files:
        if f["file"] == FRAMES:
            f["bytes"], f["sha256"] = path.stat().st_size, sha256_file(path)
    (ds / "meta" / "shards.json").write_text(json.dumps(files))


def resized_K(K: np.ndarray, s: float) -> np.ndarray:
    """Pixel centres at integer coordinates: f' = s f, c' = s (c + 0.5) - 0.5."""
    out = K.copy()
    out[:2, :2] *= s
    out[:2, 2] = s * (K[:2, 2] + 0.5) - 0.5
    return out


def test_gaze_at_known_pixels(built, tmp_path):
    import shutil

    work, src = built
    ds = tmp_path / "ds"
    shutil.copytree(src, ds)
    ing = read_ingested(work)
    camera_T_cpf = ing.camera_T_cpf
    stored = AndDataset(ds)
    assert np.allclose(
        fixed_to_numpy(pq.read_table(ds / FRAMES)["camera_T_cpf"], (4, 4)), camera_T_cpf
    )
    K = resized_K(ing.K, S / 256)
    n = 8
    uv_target = np.stack([30.0 + 21.3 * np.arange(n), 190.0 - 17.7 * np.arange(n)], axis=1)
    # Points 2.5 m in front of the camera on those pixels' rays, into the CPF, as MPS angles.
    xyz_cam = 2.5 * (np.linalg.inv(K) @ np.c_[uv_target, np.ones(n)].T).T
    xyz_cpf = (np.linalg.inv(camera_T_cpf) @ np.c_[xyz_cam, np.ones(n)].T).T[:, :3]
    yaw = np.arctan2(xyz_cpf[:, 0], xyz_cpf[:, 2])
    pitch = np.arctan2(xyz_cpf[:, 1], xyz_cpf[:, 2])
    depth = np.linalg.norm(xyz_cpf, axis=1)
    for k in range(n):  # projectaria's own convention gives back the same points
        ref = np.asarray(mps.get_eyegaze_point_at_depth(yaw[k], pitch[k], depth[k])).ravel()
        np.testing.assert_allclose(ref, xyz_cpf[k], atol=1e-9)
    # Frame 3: depth unknown (the 1 m point, projectaria's default); frame 5: no gaze.
    one_m = np.asarray(mps.get_eyegaze_point_at_depth(yaw[3], pitch[3], 1.0)).ravel()
    p = camera_T_cpf[:3, :3] @ one_m + camera_T_cpf[:3, 3]
    uv_3 = (K @ p)[:2] / (K @ p)[2]
    gd = [None if k == 3 else float(d) for k, d in enumerate(depth)]
    gy = [None if k == 5 else float(y) for k, y in enumerate(yaw)]
    gp = [None if k == 5 else float(x) for k, x in enumerate(pitch)]
    rewrite(
        ds,
        gaze_yaw=pa.array(gy, pa.float64()),
        gaze_pitch=pa.array(gp, pa.float64()),
        gaze_depth_m=pa.array(gd, pa.float64()),
    )
    loader = ClipDataset(ds, config=SampleConfig(image_size=S, gaze=True), allow_unblurred=True)
    assert len(loader) == 7 and stored.T == 2
    for c in range(7):
        sample = loader[c]
        k = int(sample["frame_indices"][0])
        uv = sample["gaze_uv"][0].numpy().astype(np.float64)
        direction = sample["gaze_dir"][0].numpy().astype(np.float64)
        assert sample["gaze_uv"].shape == (1, 2) and sample["gaze_dir"].shape == (1, 3)
        if k == 5:
            assert np.isnan(uv).all() and np.isnan(direction).all()
            continue
        want_uv = uv_3 if k == 3 else uv_target[k]
        want_dir = p if k == 3 else xyz_cam[k]
        np.testing.assert_allclose(uv, want_uv, atol=2e-3)  # float32 output
        np.testing.assert_allclose(direction, want_dir / np.linalg.norm(want_dir), atol=1e-6)
    assert abs(uv_3 - uv_target[3]).max() > 0.05  # the 1 m point is another pixel


def test_a_1_0_shard_without_camera_T_cpf(built, tmp_path):
    """Shards of schema 1.0 (before camera_T_cpf) still load; gaze_uv needs a rebuild."""
    import shutil

    _, src = built
    ds = tmp_path / "ds"
    shutil.copytree(src, ds)
    path = ds / FRAMES
    table = pq.read_table(path)
    table = table.drop_columns(["camera_T_cpf"])
    meta = dict(table.schema.metadata)
    meta[b"and.schema_version"] = b"1.0.0"
    pq.write_table(table.replace_schema_metadata(meta), path, row_group_size=64)
    files = json.loads((ds / "meta" / "shards.json").read_text())
    for f in files:
        if f["file"] == FRAMES:
            f["bytes"], f["sha256"] = path.stat().st_size, sha256_file(path)
    (ds / "meta" / "shards.json").write_text(json.dumps(files))
    assert ClipDataset(ds, allow_unblurred=True)[0]["images"].shape == (1, 3, 224, 224)
    with pytest.raises(AndError, match="no camera_T_cpf"):
        ClipDataset(ds, config=SampleConfig(gaze=True), allow_unblurred=True)[0]
    # A 1.1 shard that lacks the column is broken, not old.
    meta[b"and.schema_version"] = b"1.1.0"
    pq.write_table(table.replace_schema_metadata(meta), path, row_group_size=64)
    from and_dataset.core.errors import InputError

    with pytest.raises(InputError, match="column camera_T_cpf is missing"):
        AndDataset(ds).read_table(path, "frames")
