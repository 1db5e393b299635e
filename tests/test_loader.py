"""The iterable loader: every clip once per epoch, deterministic order, workers, ranks, resume."""

from __future__ import annotations

import pytest

torch = pytest.importorskip("torch")

from and_dataset.ingest import IngestConfig, ingest_recording  # noqa: E402
from and_dataset.loader import ClipDataset, IterableClips, SampleConfig  # noqa: E402
from and_dataset.segment import ClipConfig  # noqa: E402
from and_dataset.shards.writer import SegmentConfig, build_dataset  # noqa: E402
from and_dataset.sources.vrs_mps import open_vrs_recording  # noqa: E402
from conftest import write_retimed_mps  # noqa: E402


@pytest.fixture(scope="module")
def dataset(aea_vrs, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("loader")
    mps_dir, _ = write_retimed_mps(aea_vrs, tmp / "mps")
    rec = open_vrs_recording(aea_vrs, mps_dir, location="bedroom")
    ingest_recording(
        rec, tmp / "work", IngestConfig(width=256, height=256, focal=75.0), progress=False
    )
    cfg = SegmentConfig(
        clip=ClipConfig(1, 1, 0.05, 0.05),
        allow_unblurred=True,
        row_group_frames=4,
        shard_bytes=30_000,
    )  # several shards from 8 frames
    build_dataset([tmp / "work" / "aea_recording"], tmp / "ds", cfg, progress=False)
    return tmp / "ds"


def ids(it):
    return [s["clip_id"] for s in it]


def test_several_shards(dataset):
    assert len(list((dataset / "shards").glob("*.clips.parquet"))) >= 3


def test_epoch_covers_every_clip_once_and_is_deterministic(dataset):
    it = IterableClips(dataset, block_clips=2, seed=7, allow_unblurred=True)
    everything = sorted(ClipDataset(dataset, allow_unblurred=True).index.clip_id)
    first = ids(it)
    assert sorted(first) == everything and len(first) == 7
    assert ids(IterableClips(dataset, block_clips=2, seed=7, allow_unblurred=True)) == first
    it.set_epoch(1)
    second = ids(it)
    assert sorted(second) == everything and second != first


def test_workers_split_blocks(dataset):
    it = IterableClips(dataset, block_clips=2, seed=3, allow_unblurred=True)
    loader = torch.utils.data.DataLoader(it, batch_size=None, num_workers=2)
    got = [s["clip_id"] for s in loader]
    assert sorted(got) == sorted(ids(it))


def test_ranks_are_disjoint_and_even(dataset):
    parts = [
        ids(
            IterableClips(
                dataset, block_clips=2, seed=1, rank=r, world_size=2, allow_unblurred=True
            )
        )
        for r in range(2)
    ]
    assert not set(parts[0]) & set(parts[1])
    assert len(parts[0]) == len(parts[1])
    whole = IterableClips(
        dataset, block_clips=2, seed=1, rank=0, world_size=2, even_ranks=False, allow_unblurred=True
    )
    assert len(whole) >= len(parts[0])


def test_resume_mid_epoch(dataset):
    it = IterableClips(dataset, block_clips=2, seed=5, allow_unblurred=True)
    it.set_epoch(2)
    full = ids(it)
    state = it.state_dict(samples_done=3)
    resumed = IterableClips(dataset, block_clips=2, seed=0, allow_unblurred=True)
    resumed.load_state_dict(state)
    assert ids(resumed) == full[3:]


def test_samples_match_map_style(dataset):
    cfg = SampleConfig(image_size=112, normalize=True)
    by_id = {
        s["clip_id"]: s
        for s in IterableClips(dataset, config=cfg, block_clips=3, allow_unblurred=True)
    }
    mapped = ClipDataset(dataset, config=cfg, allow_unblurred=True)
    for i in range(len(mapped)):
        s = mapped[i]
        other = by_id[s["clip_id"]]
        assert s["images"].dtype == torch.float32 and s["images"].shape == (1, 3, 112, 112)
        assert torch.equal(s["images"], other["images"])
        assert torch.equal(s["future_poses"], other["future_poses"])
        assert torch.allclose(s["K"][0, 0, 0], torch.tensor(75.0 * 112 / 256))


def test_unblurred_dataset_is_refused_without_opt_in(dataset):
    from and_dataset.errors import AndError

    with pytest.raises(AndError, match="8 frames have no blur record"):
        ClipDataset(dataset)
    with pytest.raises(AndError, match="allow_unblurred=True"):
        IterableClips(dataset)


def test_optional_fields(dataset):
    """Point crop in the canonical frame (from the recording's cloud), gaze, future frames."""
    import numpy as np

    from and_dataset.geometry.se3 import transform_points
    from and_dataset.shards.reader import AndDataset

    cfg = SampleConfig(points=2048, points_radius_m=3.0, gaze=True, future_images=True)
    ds = ClipDataset(dataset, config=cfg, allow_unblurred=True)
    s = ds[2]
    assert s["future_images"].shape == (1, 3, 224, 224)
    assert s["gaze"].shape == (1, 3) and torch.isfinite(s["gaze"][:, :2]).all()
    pts, mask = s["points"].numpy(), s["points_mask"].numpy()
    assert pts.shape == (2048, 3) and 0 < mask.sum() <= 2048
    kept = pts[mask].astype(np.float64)
    assert np.hypot(kept[:, 0], kept[:, 2]).max() <= 3.0 + 1e-5
    assert not pts[~mask].any()
    cloud = AndDataset(dataset).points("aea_recording").astype(np.float64)
    back = transform_points(ds.index.world_T_canon[2], kept)
    nearest = np.min(np.linalg.norm(back[:50, None] - cloud[None], axis=2), axis=1)
    assert nearest.max() < 1e-4  # every cropped point is a point of the recording
