"""The depth modality: depth maps unprojected into an occupancy channel of the voxel grid."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from and_dataset.lookout.model.config import ConfigError, ModelConfig
from and_dataset.lookout.model.network import build_model
from and_dataset.lookout.model.unproject import depth_points, voxelize_points
from and_dataset.lookout.train.config import TrainConfig
from and_dataset.lookout.train.data import sample_config

S, F, C0 = 32, 20.0, 15.5  # image side, focal, principal point (pixel centres at integers)
GRID = (24, 8, 16)  # Z, Y, X
VOXEL = (0.25, 0.25, 0.25)
LO = (-1.0, -2.0, -2.0)  # Z, Y, X: Y covers [-2, 0]
GROUND_Y = -1.625  # canonical height of the ground (m): the middle of a voxel layer


def _ground_depth(height: float = -GROUND_Y) -> np.ndarray:
    """z-depth (S, S) of a level camera over a ground plane ``height`` m below it; 0 (no
    depth) where a pixel's ray does not meet the ground."""
    v = np.arange(S, dtype=np.float64)[:, None].repeat(S, 1)
    down = (v - C0) / F  # camera y per unit z
    with np.errstate(divide="ignore"):
        z = np.where(down > 0, height / down, 0.0)
    return z


def _expected_voxels(z: np.ndarray, shift_z: float = 0.0) -> set[tuple[int, int, int]]:
    """Voxels (iz, iy, ix) holding the ground points, built pixel by pixel: camera
    (x right, y down, z ahead) -> canonical (x left, y up, z ahead) by flipping x and y."""
    out = set()
    for v in range(S):
        for u in range(S):
            d = z[v, u]
            if d <= 0:
                continue
            cam = np.array([(u - C0) / F * d, (v - C0) / F * d, d])
            canon = np.array([-cam[0], -cam[1], cam[2] + shift_z])  # x, y, z
            iz, iy, ix = (
                int(np.floor((canon[k] - LO[j]) / VOXEL[j])) for j, k in enumerate((2, 1, 0))
            )
            if 0 <= iz < GRID[0] and 0 <= iy < GRID[1] and 0 <= ix < GRID[2]:
                out.add((iz, iy, ix))
    return out


def _level_pose(z: float = 0.0) -> torch.Tensor:
    P = torch.eye(4)
    P[:3, :3] = torch.diag(torch.tensor([-1.0, -1.0, 1.0]))  # camera X right, Y down
    P[2, 3] = z
    return P


K = torch.tensor([[F, 0.0, C0], [0.0, F, C0], [0.0, 0.0, 1.0]])


def _occupied(depth: np.ndarray, poses: list[torch.Tensor]) -> set[tuple[int, int, int]]:
    d = torch.tensor(depth, dtype=torch.float32)[None].expand(len(poses), S, S)[None]
    pts, valid = depth_points(d, K.expand(1, len(poses), 3, 3), torch.stack(poses)[None])
    occ = voxelize_points(pts, valid, GRID, VOXEL, LO)[0, 0]  # Z, Y, X
    return {tuple(int(i) for i in idx) for idx in torch.nonzero(occ)}


def test_a_ground_plane_fills_its_voxel_layer_and_nothing_else():
    z = _ground_depth()
    got = _occupied(z, [_level_pose()])
    want = _expected_voxels(z)
    assert got == want
    layer = int(np.floor((GROUND_Y - LO[1]) / VOXEL[1]))
    assert {iy for _, iy, _ in got} == {layer}
    # straight ahead: every voxel from 2.25 m (the nearest ground in view is 2.1 m ahead)
    # to 3.5 m (beyond, the 32 px rows land more than a voxel apart); nothing behind
    ix0 = int(np.floor((0.0 - LO[2]) / VOXEL[2]))
    ahead = {iz for iz, _, ix in got if ix == ix0}
    assert set(range(int((2.25 - LO[0]) / VOXEL[0]), int((3.5 - LO[0]) / VOXEL[0]))) <= ahead
    assert not any(iz < int((0.0 - LO[0]) / VOXEL[0]) for iz, _, _ in got)


def test_the_frames_poses_place_their_depth_and_misses_stay_empty():
    """A second frame 1 m further ahead adds its footprint shifted by 1 m; a pixel of
    depth 0 adds nothing (an all-zero map leaves the grid empty)."""
    z = _ground_depth()
    got = _occupied(z, [_level_pose(), _level_pose(1.0)])
    assert got == _expected_voxels(z) | _expected_voxels(z, shift_z=1.0)
    assert _occupied(np.zeros((S, S)), [_level_pose()]) == set()


def _cfg(**kw) -> ModelConfig:
    base = dict(
        image_size=S, feature_size=4, T1=2, T2=3, grid_zyx=GRID, voxel_m=VOXEL,
        grid_min_m=LO, bev_dim=8, head_dim=32, depth=True,
    )  # fmt: skip
    return ModelConfig(**{**base, **kw})


def _batch(depth: np.ndarray) -> dict:
    d = torch.tensor(depth, dtype=torch.float32)
    return {
        "images": torch.zeros(1, 2, 3, S, S),
        "K": K.expand(1, 2, 3, 3).clone(),
        "past_poses": torch.stack([_level_pose(-0.5), _level_pose()])[None],
        "depth": d.expand(1, 2, S, S).clone(),
    }


@pytest.mark.parametrize("backbone", ["none", "rgb"], ids=["depth-only", "rgb+depth"])
def test_the_volume_gains_the_depth_channel_and_the_model_reads_it(backbone):
    torch.manual_seed(0)
    model = build_model(_cfg(backbone=backbone))
    b = _batch(_ground_depth())
    vol = model.volume(torch.zeros(1, 2, model.backbone.out_channels, 4, 4) if backbone == "none"
                       else model.encode_frames(b["images"]), b["K"], b["past_poses"],
                       depth=b["depth"])  # fmt: skip
    C = model.backbone.out_channels
    assert vol.shape == (1, C + 1, GRID[1], GRID[0], GRID[2])  # (C + 1, Y, Z, X)
    occ = vol[0, C].permute(1, 0, 2)  # Z, Y, X
    both = _expected_voxels(_ground_depth()) | _expected_voxels(_ground_depth(), -0.5)
    assert {tuple(int(i) for i in idx) for idx in torch.nonzero(occ)} == both
    with torch.no_grad():
        a = model(b)
        other = model(_batch(_ground_depth(height=1.0)))  # the ground 1 m below instead
    assert not torch.allclose(a, other)
    with pytest.raises(ValueError, match="'depth'"):
        model({k: v for k, v in b.items() if k != "depth"})


def test_depth_options_are_checked_and_the_loader_is_asked_for_depth():
    with pytest.raises(ConfigError, match="model.depth needs a 3D variant"):
        _cfg(backbone="rgb", variant="2d-only")
    with pytest.raises(ConfigError, match="egocast takes no depth"):
        _cfg(backbone="rgb", kind="egocast")
    assert sample_config(_cfg(backbone="none"), TrainConfig()).depth is True
    assert not sample_config(_cfg(backbone="rgb", depth=False), TrainConfig()).depth


def test_fit_reads_the_datasets_depth_column(train_dataset, tmp_path):
    """`Depth only` end to end: the synthetic dataset's stored depth through the loader into
    the occupancy channel of a fit."""
    from click.testing import CliRunner

    from and_cli.train import main
    from conftest import TINY

    run = tmp_path / "run"
    sets = [*TINY, "model.backbone=none", "model.depth=true", "train.steps=3"]
    args = ["fit", "--data", str(train_dataset), "--out", str(run), "--quiet"]
    r = CliRunner().invoke(main, args + [x for s in sets for x in ("--set", s)])
    assert r.exit_code == 0, r.output
    assert "fit: 3 steps, train loss" in r.output
