"""Aria Gen2: the upright turn from the calibration, and a synthetic recording rendered
through the real Gen2 RGB calibration (2016x1512 stream, 10 fps) ingested upright.

``fixtures/aria/gen2/factory_calibration.json`` is a real Gen2 device's factory
calibration; Gen1 calibrations come from the fixture VRS files.
"""

from __future__ import annotations

import json

import numpy as np
import pyarrow.parquet as pq
import pytest
from projectaria_tools.core import calibration, data_provider
from test_synthetic_ingest import _corner_errors

from and_dataset import synthetic as S
from and_dataset.geometry.camera import (
    TURN_NAMES,
    Fisheye624,
    Pinhole,
    UndistortMap,
    turn_R,
    upright_turn,
)
from and_dataset.geometry.se3 import inverse
from and_dataset.ingest.ingested import read_ingested
from and_dataset.ingest.recording import IngestConfig, ingest_recording, upright_camera
from and_dataset.sources.folder import calibration_from_json, open_synthetic_recording
from and_dataset.synthetic import SceneOptions
from and_dataset.synthetic import devices as D
from and_dataset.synthetic.primitives import people_state, primitives_at
from and_dataset.synthetic.raycast import cast_culled
from and_dataset.synthetic.shading import shade
from conftest import ARIA, VRS_FILES, _require

GEN2_JSON = ARIA / "gen2" / "factory_calibration.json"


def _device_calibration(name: str):
    """projectaria-tools' DeviceCalibration of a fixture device (Gen1 VRS or Gen2 JSON)."""
    if name == "gen2":
        text = _require(GEN2_JSON).read_text()
        return calibration.device_calibration_from_json_string(text)
    provider = data_provider.create_vrs_data_provider(str(_require(VRS_FILES[name])))
    return provider.get_device_calibration()


def test_embedded_gen2_calibration_is_the_fixture():
    device = _device_calibration("gen2")
    rgb = device.get_camera_calib("camera-rgb")
    f = D.ARIA_GEN2_RGB_FACTORY
    assert f["params"] == list(rgb.get_projection_params())
    assert [f["width"], f["height"]] == list(rgb.get_image_size()) == [4032, 3024]
    assert f["valid_radius"] == rgb.get_valid_radius()
    assert f["max_solid_angle"] == rgb.get_max_solid_angle()
    assert np.array_equal(f["device_T_camera"], rgb.get_transform_device_camera().to_matrix())
    assert np.array_equal(D.ARIA_GEN2_DEVICE_T_CPF, device.get_transform_device_cpf().to_matrix())


@pytest.mark.parametrize("width", [2016, 1008, 512])
def test_gen2_stream_calibration_is_projectaria_rescale(width):
    """As the VRS data provider hands it out: the 4032x3024 calibration rescaled to the
    stream (at 2016x1512: f = 878.17, principal point 992.05, 752.38, fixtures README)."""
    rgb = _device_calibration("gen2").get_camera_calib("camera-rgb")
    height = width * 3 // 4
    ref = rgb.rescale(np.array([width, height]), width / 4032)
    mine = D.rgb_calibration(width, "gen2")
    np.testing.assert_allclose(mine["params"], ref.get_projection_params(), rtol=0, atol=1e-9)
    assert [mine["width"], mine["height"]] == list(ref.get_image_size())
    assert mine["valid_radius"] == pytest.approx(ref.get_valid_radius(), abs=1e-9)
    if width == 2016:
        np.testing.assert_allclose(mine["params"][:3], [878.17, 992.05, 752.38], atol=0.01)
    with pytest.raises(ValueError, match="multiple of 4"):
        D.rgb_calibration(width + 2, "gen2")


def _image_down_error_deg(camera_T_cpf: np.ndarray) -> tuple[float, float]:
    """(angle in the image plane, full 3D angle) between the camera's image-down axis (+Y)
    and the wearer's down (-Y of the CPF), degrees."""
    down = camera_T_cpf[:3, :3] @ np.array([0.0, -1.0, 0.0])
    roll = np.degrees(np.arctan2(down[0], down[1]))
    return abs(float(roll)), float(np.degrees(np.arccos(np.clip(down[1], -1, 1))))


@pytest.mark.parametrize(
    "device, turn",
    [("aea", 90), ("timecode", 90), ("gen2", 0)],
    ids=["gen1-aea", "gen1-tc", "gen2"],
)
@pytest.mark.parametrize("size", [(512, 512, 150.0), (640, 480, 200.0)], ids=["512", "640x480"])
def test_stored_camera_looks_down_with_the_wearer(device, turn, size):
    """The turn chosen from the calibration puts image down within a degree of the
    wearer's down (-Y of projectaria's device_T_cpf) in the image plane; the camera pitches
    5-8 degrees below the CPF. Every other turn is at least 80 degrees off."""
    cal = _device_calibration(device)
    rgb = cal.get_camera_calib("camera-rgb")
    device_T_cpf = cal.get_transform_device_cpf().to_matrix()
    w, h, f = size
    up = upright_camera(rgb, device_T_cpf, IngestConfig(width=w, height=h, focal=f))
    assert up.turn_cw_deg == turn
    stored = up.sensor_target.turned(turn)
    assert (stored.width, stored.height, stored.fx, stored.fy) == (w, h, f, f)
    roll, angle = _image_down_error_deg(inverse(up.device_T_camera) @ device_T_cpf)
    assert roll < 1.0 and angle < 10.0
    # The same camera as projectaria-tools builds it: linear, rotated cw90 where turned.
    ref = calibration.get_linear_camera_calibration(
        up.sensor_target.width,
        up.sensor_target.height,
        f,
        "camera-rgb",
        rgb.get_transform_device_camera(),
    )
    if turn == 90:
        ref = calibration.rotate_camera_calib_cw90deg(ref)
    np.testing.assert_allclose(
        up.device_T_camera, ref.get_transform_device_camera().to_matrix(), rtol=0, atol=1e-12
    )
    assert [stored.width, stored.height] == list(ref.get_image_size())
    np.testing.assert_allclose(
        [stored.fx, stored.fy, stored.cx, stored.cy], ref.get_projection_params(), atol=1e-12
    )
    device_T_sensor = rgb.get_transform_device_camera().to_matrix()
    for other in set(TURN_NAMES) - {turn}:
        turned = device_T_sensor.copy()
        turned[:3, :3] = turned[:3, :3] @ turn_R(other)
        assert _image_down_error_deg(inverse(turned) @ device_T_cpf)[1] > 80.0


@pytest.mark.parametrize("mounted", sorted(TURN_NAMES))
def test_every_mounting_gets_its_turn(mounted):
    """A sensor mounted turned by any quarter turn (the Gen2 camera rotated about its
    optical axis) is turned back upright."""
    cal = _device_calibration("gen2")
    device_T_upright = cal.get_camera_calib("camera-rgb").get_transform_device_camera().to_matrix()
    device_T_sensor = device_T_upright.copy()
    device_T_sensor[:3, :3] = device_T_sensor[:3, :3] @ turn_R(mounted).T
    turn = upright_turn(inverse(device_T_sensor) @ cal.get_transform_device_cpf().to_matrix())
    assert turn == mounted


# --- a synthetic Gen2 recording, through the real ingest path --------------------------------

# 2.7 s at 10 fps, every 9th frame (0, 0.9, 1.8 s) rendered at the full 2016x1512 stream.
GEN2 = S.SynthOptions(
    seed=21,
    duration_s=2.7,
    camera="gen2",
    image_size=2016,
    fps=10.0,
    frame_stride=9,
    scene=SceneOptions(length_m=30.0, block_m=12.0, road_width_m=6.0),
)
STORED = (640, 480, 300.0)  # non-square stored frames (--width 640 --height 480 --focal 300)


@pytest.fixture(scope="module")
def gen2(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("gen2")
    synth = S.synthesize(tmp / "synth", GEN2, progress=False)
    rec = open_synthetic_recording(synth.path)
    w, h, f = STORED
    res = ingest_recording(
        rec, tmp / "work", IngestConfig(width=w, height=h, focal=f), progress=False
    )
    return S.build_world(GEN2), rec, read_ingested(res.path), synth.path


def test_gen2_recording_is_stored_unturned(gen2):
    world, rec, ing, root = gen2
    assert rec.frames.size == (2016, 1512)
    assert np.array_equal(rec.frames.t_ns, 1_000_000_000 + np.array([0, 900, 1800]) * 1_000_000)
    camera = json.loads((ing.path / "camera.json").read_text())
    assert camera["upright_turn_cw_deg"] == 0 and ing.upright_turn_cw_deg == 0
    assert camera["orientation"] == "upright (sensor image as recorded)"
    assert (ing.pinhole.width, ing.pinhole.height) == STORED[:2]
    assert ing.image(0).shape == (STORED[1], STORED[0], 3)
    gt = pq.read_table(root / "ground_truth/frames.parquet")
    gt_T = np.array(gt["world_T_camera"].to_pylist()).reshape(-1, 4, 4)
    np.testing.assert_allclose(ing.world_T_camera, gt_T, rtol=0, atol=1e-12)  # no turn
    # Image down is the wearer's down, and (walking, head about level) the world's down.
    gt_cpf = np.array(gt["world_T_cpf"].to_pylist()).reshape(-1, 4, 4)
    np.testing.assert_allclose(
        inverse(ing.world_T_camera) @ gt_cpf, [ing.camera_T_cpf] * 3, atol=1e-9
    )
    assert _image_down_error_deg(ing.camera_T_cpf)[0] < 1.0
    down_world = ing.world_T_camera[:, :3, 1]
    assert (down_world[:, 2] < -0.9).all()


def test_gen2_pixels_match_distort_by_calibration(gen2):
    """Our map against projectaria-tools' distort_by_calibration with the same turn (none)
    on every raw 2016x1512 frame, and the stored JPEGs against it."""
    _, rec, ing, root = gen2
    src = calibration_from_json(root / "rgb" / "calibration.json")
    w, h, f = STORED
    dst = calibration.get_linear_camera_calibration(
        w, h, f, "camera-rgb", src.get_transform_device_camera()
    )
    undistort = UndistortMap(Fisheye624.from_calibration(src), Pinhole.centered(w, h, f), 0)
    assert undistort.valid.mean() > 0.99  # the 4:3 sensor covers the whole 4:3 frame
    for i, index in enumerate(ing.frame_index):
        raw = rec.frames.decode(int(index))
        ref = calibration.distort_by_calibration(raw, dst, src).astype(int)
        ours = undistort.apply(raw)
        diff = np.abs(ours.astype(int) - ref)
        # Measured 0.011-0.012 (max 1) on these frames, 0.012 on Gen1 synthetic frames:
        # cv2.remap's 1/32 px weights flip a truncated value more often at the renderer's
        # sharp edges than in real photos (0.003-0.004 on the Gen1 fixtures, test_ingest).
        assert diff[undistort.valid].mean() <= 0.015 and diff.max() <= 1
        assert not ours[~undistort.valid].any() and not ref[~undistort.valid].any()
        stored = np.abs(ing.image(i).astype(int) - ref)[undistort.valid]
        assert stored.mean() <= 3.5 and np.percentile(stored, 99) <= 16


def test_gen2_scene_corners_reproject_onto_the_stored_frames(gen2):
    """Exact 3D paving corners, projected with the stored K and world_T_camera, land on the
    corners found in the stored frames (ground truth of the rendered scene)."""
    world, _, ing, _ = gen2
    errors = _corner_errors(world, ing, ing.pinhole)
    print(f"gen2 corners: n={len(errors)} median={np.median(errors):.3f} max={errors.max():.3f} px")
    # Measured: n = 127, median 0.26, p95 0.62, max 0.90 px (one sample per pixel in the
    # render, so corners alias a little more than in the 2x2-sampled Gen1 test).
    assert len(errors) >= 100
    assert np.median(errors) < 0.4 and np.percentile(errors, 95) < 0.8 and errors.max() < 1.5
    # The check has power: intrinsics off by 2 px are seen as such.
    p = ing.pinhole
    shifted = Pinhole(p.width, p.height, p.fx, p.fy, p.cx, p.cy + 2.0)
    assert np.median(_corner_errors(world, ing, shifted)) > 1.5


def _pinhole_render(world, ing, i: int, pinhole: Pinhole, world_T_cam: np.ndarray) -> np.ndarray:
    """The scene rendered straight into a pinhole camera (ground truth, no fisheye)."""
    rays = pinhole.rays().reshape(-1, 3)
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    d = np.ascontiguousarray((rays @ world_T_cam[:3, :3].T).T, np.float32)
    prims = primitives_at(
        world.scene, people_state(world.scene.people, float(world.walk_time(ing.t_ns[i])))
    )
    o = world_T_cam[:3, 3]
    t, pid = cast_culled(prims, o, d)
    rgb = shade(world.scene, prims, o, d, t, pid)
    return (
        np.clip(rgb * 255.0 + 0.5, 0, 255)
        .astype(np.uint8)
        .reshape(pinhole.height, pinhole.width, 3)
    )


def test_gen2_stored_frames_are_the_scene_seen_upright(gen2):
    """Every stored frame against the scene rendered directly through the stored pinhole
    at the ground-truth pose: close, and much closer than the same frame turned 180°."""
    world, _, ing, root = gen2
    gt = pq.read_table(root / "ground_truth/frames.parquet")
    gt_T = np.array(gt["world_T_camera"].to_pylist()).reshape(-1, 4, 4)
    for i in range(len(ing)):
        expected = _pinhole_render(world, ing, i, ing.pinhole, gt_T[i]).astype(int)
        stored = ing.image(i).astype(int)
        diff = np.abs(stored - expected).mean()
        turned = np.abs(stored[::-1, ::-1] - expected).mean()
        print(f"frame {i}: mean |stored - rendered| = {diff:.2f}, turned 180: {turned:.2f}")
        # Measured 3.05-3.20 gray levels (JPEG, resampling, the render's aliasing); 58-61
        # for the frame turned 180 degrees.
        assert diff < 4.0 and turned > 10 * diff
