"""The model's projection agrees with the loader's K and past_poses on a synthetic walk.

A surface point of the recording's point cloud has the same colour in every frame that sees
it (the synthetic scene's shading does not depend on the viewpoint), so colours sampled by the
unprojection at the canonical points agree across past frames; turning one frame's pose by
2 degrees makes them disagree clearly. The model then runs on the real sample.
"""

from __future__ import annotations

import pytest
import torch
from scipy.spatial.transform import Rotation

from and_dataset import synthetic as S
from and_dataset.ingest.recording import IngestConfig, ingest_recording
from and_dataset.loader import ClipDataset, SampleConfig
from and_dataset.lookout.model.config import ModelConfig
from and_dataset.lookout.model.network import build_model
from and_dataset.lookout.model.unproject import unproject_mean
from and_dataset.shards.writer import SegmentConfig, build_dataset
from and_dataset.sources.folder import open_synthetic_recording

SIZE = 96


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("lookout_data")
    opts = S.SynthOptions(seed=8, duration_s=6.0, image_size=128, frame_stride=6)
    synth = S.synthesize(tmp / "synth", opts, progress=False)
    rec = open_synthetic_recording(synth.path)
    cfg = IngestConfig(width=128, height=128, focal=37.5, every_s=0.3)
    work = ingest_recording(rec, tmp / "work", cfg, progress=False).path
    build_dataset([work], tmp / "ds", SegmentConfig(allow_unblurred=True), progress=False)
    return tmp / "ds"


def colours(sample: dict, t: int, pose: torch.Tensor, xyz: torch.Tensor):
    """Colours (3, P) of frame t at the canonical points, and which points it sees."""
    images = sample["images"][None, t : t + 1].float()  # 1, 1, 3, S, S
    mean, count = unproject_mean(images, sample["K"][None, t : t + 1], pose[None, None], xyz, SIZE)
    return mean[0], count[0, 0] > 0


def median_difference(sample, i: int, j: int, pose_i: torch.Tensor, xyz) -> tuple[float, int]:
    ci, vi = colours(sample, i, pose_i, xyz)
    cj, vj = colours(sample, j, sample["past_poses"][j], xyz)
    both = vi & vj
    return float((ci - cj).abs().mean(0)[both].median()), int(both.sum())


def test_points_look_alike_in_every_past_frame(dataset):
    ds = ClipDataset(
        dataset, config=SampleConfig(image_size=SIZE, points=4000), allow_unblurred=True
    )
    sample = ds[len(ds) - 1]
    xyz = sample["points"][sample["points_mask"]]
    for i in (3, 6):  # against the last past frame (7)
        pose = sample["past_poses"][i]
        right, seen = median_difference(sample, i, 7, pose, xyz)
        turned = pose.clone()
        R = torch.tensor(Rotation.from_euler("y", 2, degrees=True).as_matrix(), dtype=pose.dtype)
        turned[:3, :3] = R @ pose[:3, :3]
        wrong, _ = median_difference(sample, i, 7, turned, xyz)
        assert seen > 500
        assert right < 0.8 * wrong, (i, right, wrong)


def test_model_runs_on_a_loader_sample_with_points(dataset):
    cfg = ModelConfig(
        backbone="rgb",
        image_size=SIZE,
        feature_size=16,
        grid_zyx=(24, 8, 24),
        voxel_m=(0.4, 0.24, 0.4),
        bev_dim=8,
        head_dim=16,
        occupancy=True,
        goal=True,
    )
    ds = ClipDataset(
        dataset,
        config=SampleConfig(image_size=SIZE, normalize=True, points=2000),
        allow_unblurred=True,
    )
    batch = torch.utils.data.default_collate([ds[0], ds[1]])
    model = build_model(cfg)
    vol = model.volume(
        model.encode_frames(batch["images"]),
        batch["K"],
        batch["past_poses"],
        batch["points"],
        batch["points_mask"],
    )
    assert vol.shape == (2, 4, 8, 24, 24)
    assert vol[:, 3].sum() > 50  # the point cloud occupies voxels of a grid of the default extent
    out = model(batch)
    assert out.shape == (2, 8, 9) and torch.isfinite(out).all()
