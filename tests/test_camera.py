"""Camera models against projectaria-tools on the real fixture calibrations."""

from __future__ import annotations

import numpy as np
import pytest
from projectaria_tools.core import calibration

from and_dataset.geometry.camera import R_CAM_CW90, Fisheye624, Pinhole
from and_dataset.sources.vrs_mps import VrsFrames


@pytest.fixture(scope="module")
def rgb_calibs(vrs_path):
    return VrsFrames(vrs_path).calibration


def test_fisheye624_projection_matches_projectaria(rgb_calibs):
    calib = rgb_calibs
    model = Fisheye624.from_calibration(calib)
    rng = np.random.default_rng(1)
    xyz = rng.normal(size=(3000, 3))
    xyz[:, 2] = np.abs(xyz[:, 2]) * 1.5 + 0.05
    uv = model.project(xyz)
    visible = model.visible(xyz, uv)
    assert 0.3 < visible.mean() < 1.0
    for p, q, vis in zip(xyz, uv, visible, strict=True):
        ref = calib.project(p)
        assert (ref is not None) == bool(vis)
        if ref is not None:
            assert np.abs(ref - q).max() < 1e-6


def test_fisheye624_unproject_round_trip(rgb_calibs):
    model = Fisheye624.from_calibration(rgb_calibs)
    rng = np.random.default_rng(2)
    uv = rng.uniform(80, 1320, size=(500, 2))
    rays = model.unproject(uv)
    assert np.abs(model.project(rays) - uv).max() < 1e-6
    ref = np.stack([rgb_calibs.unproject_no_checks(p) for p in uv])
    assert np.abs(rays - ref / ref[:, 2:3]).max() < 1e-9


def test_rotated_pinhole_matches_projectaria(rgb_calibs):
    pin = Pinhole.centered(640, 480, 200.0)
    dst = calibration.get_linear_camera_calibration(
        640, 480, 200.0, "camera-rgb", rgb_calibs.get_transform_device_camera()
    )
    rot = calibration.rotate_camera_calib_cw90deg(dst)
    ours = pin.rotated_cw90()
    fx, fy, cx, cy = rot.get_projection_params()
    assert (ours.width, ours.height) == tuple(rot.get_image_size())
    assert np.allclose([ours.fx, ours.fy, ours.cx, ours.cy], [fx, fy, cx, cy])
    T_ref = rot.get_transform_device_camera().to_matrix()
    T_ours = rgb_calibs.get_transform_device_camera().to_matrix()
    T_ours[:3, :3] = T_ours[:3, :3] @ R_CAM_CW90
    assert np.allclose(T_ref, T_ours, atol=1e-12)


def test_rotation_moves_pixels_like_rot90():
    """A point's pixel in the rotated camera is where np.rot90(k=3) puts the original pixel."""
    pin = Pinhole.centered(64, 48, 40.0)
    img = np.zeros((48, 64), np.uint8)
    xyz = np.array([[0.3, -0.2, 1.0]])
    u, v = np.round(pin.project(xyz)[0]).astype(int)
    img[v, u] = 255
    rotated = np.rot90(img, k=3)
    ru, rv = pin.rotated_cw90().project(xyz @ R_CAM_CW90)[0]
    vv, uu = np.argwhere(rotated == 255)[0]
    assert abs(ru - uu) < 0.51 and abs(rv - vv) < 0.51


def test_scaled_intrinsics_keep_half_pixel_term():
    pin = Pinhole.centered(512, 512, 150.0)
    small = pin.scaled(224, 224)
    xyz = np.array([[0.1, 0.2, 1.0], [-0.5, 0.3, 2.0]])
    s = 224 / 512
    expected = (pin.project(xyz) + 0.5) * s - 0.5
    assert np.allclose(small.project(xyz), expected)
