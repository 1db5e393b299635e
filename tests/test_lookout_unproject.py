"""Unprojection geometry, checked against the numpy Pinhole camera and SE(3) helpers.

A feature at a known pixel must land in exactly the voxels whose centres project into that
pixel (or feature cell); voxels behind the camera or outside the image get nothing; the
temporal mean divides by the frames that see each voxel. The SimpleBEV normalisation mix-up
and a missing half-pixel term are both shown to fail these checks.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from and_dataset.geometry.camera import Pinhole
from and_dataset.geometry.se3 import inverse, make_T, transform_points
from and_dataset.lookout.model import unproject
from and_dataset.lookout.model.config import ModelConfig
from and_dataset.lookout.model.network import build_model

# an upright camera looking along canonical +Z: camera X right = canonical -X (X is left),
# camera Y down = canonical -Y (Y is up)
R_FORWARD = np.diag([-1.0, -1.0, 1.0])


def camera_pose(yaw_deg: float, pitch_deg: float, t) -> np.ndarray:
    R = Rotation.from_euler("yx", [yaw_deg, pitch_deg], degrees=True).as_matrix() @ R_FORWARD
    return make_T(R, np.asarray(t, dtype=np.float64))


def grid_points(n_zyx, lo_zyx, hi_zyx) -> np.ndarray:
    """Voxel centres (N, 3) as (x, y, z), flattened in Z, Y, X order."""
    axes = [
        lo + (np.arange(n) + 0.5) * (hi - lo) / n
        for n, lo, hi in zip(n_zyx, lo_zyx, hi_zyx, strict=True)
    ]
    z, y, x = np.meshgrid(*axes, indexing="ij")
    return np.stack([x.ravel(), y.ravel(), z.ravel()], axis=1)


XYZ = grid_points((40, 12, 40), (-1.0, -1.5, -3.0), (5.0, 0.9, 3.0))
POSES = [camera_pose(8.0, -5.0, (0.1, 0.05, -0.5)), camera_pose(-20.0, 3.0, (-0.3, 0.0, 0.4))]


def visibility(xyz: np.ndarray, canon_T_camera: np.ndarray, cam: Pinhole):
    """Pixels (N, 2) and whether each point is in front of the camera and inside the image."""
    xyz_cam = transform_points(inverse(canon_T_camera), xyz)
    front = xyz_cam[:, 2] > 1e-3
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = cam.project(np.where(front[:, None], xyz_cam, 1.0))
    inside = (uv >= -0.5).all(1) & (uv[:, 0] <= cam.width - 0.5) & (uv[:, 1] <= cam.height - 0.5)
    return uv, front & inside


def run(feats: np.ndarray, cam: Pinhole, align_corners: bool, mode: str, xyz=XYZ, poses=POSES):
    """unproject_mean on one clip: feats (T, C, h, w) -> mean (C, N), count (N,)."""
    T = feats.shape[0]
    mean, count = unproject.unproject_mean(
        torch.tensor(feats, dtype=torch.float32)[None],
        torch.tensor(cam.K, dtype=torch.float32).expand(1, T, 3, 3),
        torch.tensor(np.stack(poses[:T]), dtype=torch.float32)[None],
        torch.tensor(xyz, dtype=torch.float32),
        cam.width,
        align_corners=align_corners,
        mode=mode,
    )
    return mean[0].numpy(), count[0, 0].numpy()


def hot_map(T: int, h: int, w: int, cell: tuple[int, int]) -> np.ndarray:
    """Features (T, 1, h, w): 1 at ``cell`` (row, column) of frame 0, zero elsewhere."""
    feats = np.zeros((T, 1, h, w))
    feats[0, 0, cell[0], cell[1]] = 1.0
    return feats


def nearest_mismatches(S: int, cells: int, focal: float, cell, align_corners: bool) -> int:
    """Voxels where nearest sampling disagrees with the pixels each feature cell covers."""
    cam = Pinhole.centered(S, S, focal)
    p = S // cells  # pixels per cell: cell (i, j) covers pixels [p i, p i + p) x [p j, p j + p)
    uv, valid0 = visibility(XYZ, POSES[0], cam)
    _, valid1 = visibility(XYZ, POSES[1], cam)
    pixel = np.floor(uv + 0.5).astype(int)  # the pixel whose area holds the projection
    hot = valid0 & (pixel[:, 1] // p == cell[0]) & (pixel[:, 0] // p == cell[1])
    assert hot.sum() >= 10, "the test grid must put voxels into the hot cell"
    count = valid0.astype(int) + valid1
    expected = np.where(count > 0, hot / np.maximum(count, 1), 0.0)
    mean, got_count = run(hot_map(2, cells, cells, cell), cam, align_corners, "nearest")
    return int((np.abs(mean[0] - expected) > 1e-6).sum() + (got_count != count).sum())


@pytest.mark.parametrize("align_corners", [False, True])
@pytest.mark.parametrize(
    "S, cells, focal, cell",
    [(16, 16, 8.0, (9, 5)), (16, 4, 8.0, (1, 2)), (224, 16, 150.0, (9, 13))],
    ids=["pixel-ray", "4x4-cells", "paper-16x16"],
)
def test_feature_lands_in_exactly_the_voxels_on_its_ray(S, cells, focal, cell, align_corners):
    assert nearest_mismatches(S, cells, focal, cell, align_corners) == 0


def test_simplebev_normalisation_mix_is_caught(monkeypatch):
    """align_corners=True normalisation with align_corners=False sampling: half a cell off."""

    def simplebev(uv_f, feature_hw, align_corners):
        h, w = feature_hw
        size = torch.tensor([w, h], dtype=uv_f.dtype)
        return 2.0 * uv_f / (size - 1) - 1.0  # always the align_corners=True formula

    assert nearest_mismatches(224, 16, 150.0, (9, 13), align_corners=False) == 0
    monkeypatch.setattr(unproject, "normalize_coords", simplebev)
    assert nearest_mismatches(224, 16, 150.0, (9, 13), align_corners=False) > 20


def test_missing_half_pixel_term_is_caught(monkeypatch):
    def no_half_pixel(K, image_size, feature_hw):
        Kf = K.clone()
        Kf[..., :2, :] = K[..., :2, :] * feature_hw[1] / image_size
        return Kf

    monkeypatch.setattr(unproject, "feature_intrinsics", no_half_pixel)
    assert nearest_mismatches(224, 16, 150.0, (9, 13), align_corners=False) > 20


@pytest.mark.parametrize("align_corners", [False, True])
def test_bilinear_weights_fall_off_over_one_cell(align_corners):
    """Bilinear: the tent of the hot cell's centre (pixels, one cell wide) times its frame share."""
    S, cells, cell = 224, 16, (9, 11)
    p = S // cells
    cam = Pinhole.centered(S, S, 150.0)
    uv, valid0 = visibility(XYZ, POSES[0], cam)
    _, valid1 = visibility(XYZ, POSES[1], cam)
    centre_u, centre_v = p * cell[1] + (p - 1) / 2, p * cell[0] + (p - 1) / 2  # pixel coords
    wx = np.clip(1 - np.abs(uv[:, 0] - centre_u) / p, 0, None)
    wy = np.clip(1 - np.abs(uv[:, 1] - centre_v) / p, 0, None)
    count = valid0.astype(int) + valid1
    expected = np.where(valid0, wx * wy, 0.0) / np.maximum(count, 1)
    assert (expected > 0).sum() >= 20 and (expected > 0.5).sum() >= 2
    mean, _ = run(hot_map(2, cells, cells, cell), cam, align_corners, "bilinear")
    np.testing.assert_allclose(mean[0], expected, atol=1e-5)


def test_behind_camera_and_outside_image_contribute_nothing():
    # a camera at the origin looking along +Z: points at z < 0 mirror onto the image
    cam = Pinhole.centered(16, 16, 8.1)  # no voxel centre exactly on the image border
    pose = [camera_pose(0.0, 0.0, (0.0, 0.0, 0.0))]
    xyz = grid_points((20, 6, 20), (-3.0, -1.0, -3.0), (3.0, 1.0, 3.0))
    behind = xyz[:, 2] < 0
    xyz_cam = transform_points(inverse(pose[0]), xyz)
    mirrored = np.abs(xyz_cam[:, :2] / xyz_cam[:, 2:3] * 8.1).max(1) < 7.5
    assert (behind & mirrored).sum() >= 20  # these would be sampled without the depth test
    _, valid = visibility(xyz, pose[0], cam)
    assert (~valid & ~behind).sum() >= 20  # in front but outside the image (border padding)
    mean, count = run(np.ones((1, 1, 16, 16)), cam, False, "bilinear", xyz=xyz, poses=pose)
    np.testing.assert_array_equal(count, valid.astype(float))
    np.testing.assert_allclose(mean[0], valid.astype(float), atol=1e-6, rtol=0)
    assert not count[behind].any()


def test_temporal_mean_over_the_frames_that_see_each_voxel():
    cam = Pinhole.centered(16, 16, 8.0)
    feats = np.stack([np.full((2, 16, 16), 1.0), np.full((2, 16, 16), 3.0)])  # T, C, h, w
    feats[:, 1] *= -1
    _, v0 = visibility(XYZ, POSES[0], cam)
    _, v1 = visibility(XYZ, POSES[1], cam)
    assert (v0 & v1).any() and (v0 & ~v1).any() and (~v0 & v1).any()
    expected = np.where(v0 & v1, 2.0, np.where(v0, 1.0, np.where(v1, 3.0, 0.0)))
    mean, _ = run(feats, cam, False, "bilinear")
    np.testing.assert_allclose(mean[0], expected, atol=1e-6)
    np.testing.assert_allclose(mean[1], -expected, atol=1e-6)


def small_model(**kw):
    cfg = ModelConfig(
        backbone="rgb",
        image_size=16,
        feature_size=16,
        T1=2,
        T2=2,
        grid_zyx=(12, 5, 10),
        voxel_m=(0.4, 0.3, 0.5),
        grid_min_m=(-0.5, -1.0, -2.5),
        sample_mode="nearest",
        bev_dim=4,
        head_dim=8,
        **kw,
    )
    return cfg, build_model(cfg)


def test_model_volume_layout_is_channels_then_y_z_x():
    cfg, model = small_model()
    cam = Pinhole.centered(16, 16, 8.0)
    Z, Y, X = cfg.grid_zyx
    hi = [lo + n * v for lo, n, v in zip(cfg.grid_min_m, cfg.grid_zyx, cfg.voxel_m, strict=True)]
    xyz = grid_points(cfg.grid_zyx, cfg.grid_min_m, hi)  # Z, Y, X order
    rng = np.random.default_rng(0)
    feats = rng.normal(size=(2, 3, 16, 16))
    expected, _ = run(feats, cam, False, "nearest", xyz=xyz)  # C, N
    vol = model.volume(
        torch.tensor(feats, dtype=torch.float32)[None],
        torch.tensor(cam.K, dtype=torch.float32).expand(1, 2, 3, 3),
        torch.tensor(np.stack(POSES), dtype=torch.float32)[None],
    )
    assert vol.shape == (1, 3, Y, Z, X)
    want = expected.reshape(3, Z, Y, X).transpose(0, 2, 1, 3)
    np.testing.assert_allclose(vol[0].numpy(), want, atol=1e-6)


def test_voxel_centres_are_cell_centres_from_the_minimum_corner():
    c = unproject.voxel_centres((3, 2, 4), (0.1, 0.2, 0.5), (1.0, -1.0, -2.0)).numpy()
    assert c.shape == (3, 2, 4, 3)
    np.testing.assert_allclose(c[0, 0, 0], [-1.75, -0.9, 1.05], atol=1e-6)  # x, y, z
    np.testing.assert_allclose(c[2, 1, 3], [-0.25, -0.7, 1.25], atol=1e-6)


def test_occupancy_marks_exactly_the_voxels_holding_points():
    cfg, model = small_model(occupancy=True)
    Z, Y, X = cfg.grid_zyx
    lo = np.array(cfg.grid_min_m[::-1])  # x, y, z
    size = np.array(cfg.voxel_m[::-1])
    cells = np.array([[0, 0, 0], [9, 4, 11], [3, 2, 5], [3, 2, 5]])  # (ix, iy, iz)
    inside = lo + (cells + rng_offsets(len(cells))) * size
    outside = np.array([lo - 0.01, lo + size * [X, Y, Z] + 0.01, [0.0, 5.0, 0.0]])
    masked = lo + np.array([[7, 1, 2]]) * size + 0.5 * size
    pts = np.concatenate([inside, outside, masked])
    mask = np.array([True] * (len(inside) + len(outside)) + [False])
    occ = unproject.voxelize_points(
        torch.tensor(pts, dtype=torch.float32)[None],
        torch.tensor(mask)[None],
        cfg.grid_zyx,
        cfg.voxel_m,
        cfg.grid_min_m,
    )[0, 0].numpy()
    want = np.zeros((Z, Y, X))
    for ix, iy, iz in cells:
        want[iz, iy, ix] = 1.0
    np.testing.assert_array_equal(occ, want)
    feats = torch.zeros(1, 2, 3, 16, 16)
    K = torch.tensor(Pinhole.centered(16, 16, 8.0).K, dtype=torch.float32).expand(1, 2, 3, 3)
    poses = torch.tensor(np.stack(POSES), dtype=torch.float32)[None]
    vol = model.volume(
        feats, K, poses, torch.tensor(pts, dtype=torch.float32)[None], torch.tensor(mask)[None]
    )
    assert vol.shape == (1, 4, Y, Z, X)
    np.testing.assert_array_equal(vol[0, 3].numpy(), want.transpose(1, 0, 2))


def rng_offsets(n: int) -> np.ndarray:
    return np.random.default_rng(1).uniform(0.05, 0.95, size=(n, 3))
