"""Camera models against projectaria-tools on the real fixture calibrations."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from projectaria_tools.core import calibration

from and_dataset.geometry.camera import (
    TURN_NAMES,
    Fisheye624,
    Pinhole,
    UndistortMap,
    turn_image,
    turn_R,
)
from and_dataset.sources.vrs_mps import VrsFrames
from conftest import ARIA, _require

# cv2's own rotations, the reference for turned images.
CV2_TURN = {90: cv2.ROTATE_90_CLOCKWISE, 180: cv2.ROTATE_180, 270: cv2.ROTATE_90_COUNTERCLOCKWISE}


GEN2_JSON = ARIA / "gen2" / "factory_calibration.json"


@pytest.fixture(scope="module", params=["vrs", "gen2"])
def rgb_calibs(request, vrs_path):
    """The Gen1 RGB calibrations of the fixture VRS files (1408x1408) and the Gen2 one
    rescaled to its 2016x1512 stream as the VRS data provider does."""
    if request.param == "vrs":
        return VrsFrames(vrs_path).calibration
    device = calibration.device_calibration_from_json_string(_require(GEN2_JSON).read_text())
    return device.get_camera_calib("camera-rgb").rescale(np.array([2016, 1512]), 0.5)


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
    w, h = model.width, model.height
    uv = rng.uniform([0.06 * w, 0.06 * h], [0.94 * w, 0.94 * h], size=(500, 2))
    rays = model.unproject(uv)
    assert np.abs(model.project(rays) - uv).max() < 1e-6
    ref = np.stack([rgb_calibs.unproject_no_checks(p) for p in uv])
    assert np.abs(rays - ref / ref[:, 2:3]).max() < 1e-9


def test_scaled_intrinsics_keep_half_pixel_term():
    pin = Pinhole.centered(512, 512, 150.0)
    small = pin.scaled(224, 224)
    xyz = np.array([[0.1, 0.2, 1.0], [-0.5, 0.3, 2.0]])
    s = 224 / 512
    expected = (pin.project(xyz) + 0.5) * s - 0.5
    assert np.allclose(small.project(xyz), expected)


def _cv2_turn(image: np.ndarray, turn: int) -> np.ndarray:
    return image if turn == 0 else cv2.rotate(image, CV2_TURN[turn])


@pytest.mark.parametrize("turn", sorted(TURN_NAMES))
def test_turned_pinhole_matches_projectaria(rgb_calibs, turn):
    """``Pinhole.turned`` and ``turn_R`` are projectaria's rotate_camera_calib_cw90deg
    applied once per quarter turn, on a non-square camera."""
    ref = calibration.get_linear_camera_calibration(
        640, 480, 200.0, "camera-rgb", rgb_calibs.get_transform_device_camera()
    )
    for _ in range(turn // 90):
        ref = calibration.rotate_camera_calib_cw90deg(ref)
    ours = Pinhole.centered(640, 480, 200.0).turned(turn)
    assert (ours.width, ours.height) == tuple(ref.get_image_size())
    np.testing.assert_allclose([ours.fx, ours.fy, ours.cx, ours.cy], ref.get_projection_params())
    T_ours = rgb_calibs.get_transform_device_camera().to_matrix()
    T_ours[:3, :3] = T_ours[:3, :3] @ turn_R(turn)
    np.testing.assert_allclose(T_ours, ref.get_transform_device_camera().to_matrix(), atol=1e-12)


@pytest.mark.parametrize("turn", sorted(TURN_NAMES))
def test_turn_moves_pixels_like_cv2_rotate(turn):
    """A point's pixel in the turned camera is where cv2.rotate puts the original pixel,
    and turn_image turns an image as cv2.rotate does."""
    pin = Pinhole.centered(64, 48, 40.0)
    img = np.zeros((48, 64), np.uint8)
    xyz = np.array([[0.3, -0.2, 1.0]])
    u, v = np.round(pin.project(xyz)[0]).astype(int)
    img[v, u] = 255
    turned = _cv2_turn(img, turn)
    assert np.array_equal(turn_image(img, turn), turned)
    ru, rv = pin.turned(turn).project(xyz @ turn_R(turn))[0]
    vv, uu = np.argwhere(turned == 255)[0]
    assert abs(ru - uu) < 0.51 and abs(rv - vv) < 0.51


@pytest.mark.parametrize("turn", sorted(TURN_NAMES))
def test_turned_undistortion_matches_projectaria(aea_vrs, turn):
    """Any turn, non-square output: our map is distort_by_calibration then cv2.rotate
    (floor rounding: mean <= 0.005, max 1, same black border)."""
    frames = VrsFrames(aea_vrs)
    src = frames.calibration
    dst = calibration.get_linear_camera_calibration(
        320, 240, 100.0, "camera-rgb", src.get_transform_device_camera()
    )
    undistort = UndistortMap(
        Fisheye624.from_calibration(src), Pinhole.centered(320, 240, 100.0), turn
    )
    image = frames.decode(0)
    ref = _cv2_turn(calibration.distort_by_calibration(image, dst, src), turn).astype(int)
    ours = undistort.apply(image).astype(int)
    assert ours.shape == ref.shape
    diff = np.abs(ours - ref)[undistort.valid]
    assert diff.mean() <= 0.005 and diff.max() <= 1
    assert not ours[~undistort.valid].any() and not ref[~undistort.valid].any()
