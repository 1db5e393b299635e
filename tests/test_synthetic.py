"""Synthetic recordings: calibration, MPS files, orientation, walker behaviour, ground truth.

The geometric checks through the real ingest path are in ``test_synthetic_ingest.py``.
"""

from __future__ import annotations

import csv
import gzip
import json
from datetime import timedelta
from pathlib import Path

import cv2
import numpy as np
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner
from projectaria_tools.core import data_provider, mps
from scipy.spatial.transform import Rotation

from and_cli.build import main as and_build
from and_dataset import synthetic as S
from and_dataset.core.errors import AndError, OutputError
from and_dataset.geometry.camera import R_CAM_CW90
from and_dataset.geometry.se3 import inverse, transform_points
from and_dataset.sources.folder import calibration_from_json, open_synthetic_recording
from and_dataset.synthetic import SceneOptions
from and_dataset.synthetic import devices as D
from and_dataset.synthetic.behaviour import MODES, SIM_DT, wrap_angle
from and_dataset.synthetic.primitives import people_state
from and_dataset.synthetic.render import FisheyeRenderer, fisheye_from_dict
from and_dataset.synthetic.walker import walker_lane

SMALL = S.SynthOptions(seed=11, duration_s=2.0, image_size=128, frame_stride=2)


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    out = tmp_path_factory.mktemp("synth")
    result = S.synthesize(out, SMALL, progress=False)
    return result.path


@pytest.fixture(scope="module")
def long_world():
    """A minute of walking (no frames rendered): behaviour and trajectory statistics."""
    return S.build_world(S.SynthOptions(seed=4, duration_s=60.0))


def _factory_rgb(vrs: Path):
    provider = data_provider.create_vrs_data_provider(str(vrs))
    calib = provider.get_device_calibration()
    return calib.get_camera_calib("camera-rgb"), calib.get_transform_device_cpf().to_matrix()


def test_embedded_factory_calibration_is_the_fixtures(aea_vrs):
    rgb, device_T_cpf = _factory_rgb(aea_vrs)
    f = D.ARIA_RGB_FACTORY
    assert f["params"] == list(rgb.get_projection_params())
    assert [f["width"], f["height"]] == list(rgb.get_image_size())
    assert f["valid_radius"] == rgb.get_valid_radius()
    assert f["max_solid_angle"] == rgb.get_max_solid_angle()
    assert np.array_equal(f["device_T_camera"], rgb.get_transform_device_camera().to_matrix())
    assert np.array_equal(D.ARIA_DEVICE_T_CPF, device_T_cpf)


@pytest.mark.parametrize("size", [128, 512, 704, 1408])
def test_scaled_calibration_is_projectaria_rescale(aea_vrs, size):
    rgb, _ = _factory_rgb(aea_vrs)
    ref = rgb.rescale(np.array([size, size]), size / 1408)
    mine = D.rgb_calibration(size)
    np.testing.assert_allclose(mine["params"], ref.get_projection_params(), rtol=0, atol=1e-9)
    assert [mine["width"], mine["height"]] == list(ref.get_image_size())
    assert mine["valid_radius"] == pytest.approx(ref.get_valid_radius(), abs=1e-9)


def test_render_rays_follow_the_projectaria_camera_model():
    """Each pixel's ray, projected by projectaria-tools' own Fisheye624, lands on that pixel."""
    calib_dict = D.rgb_calibration(96)
    renderer = FisheyeRenderer(fisheye_from_dict(calib_dict))
    path = Path(__file__).parent / "_calib_tmp.json"
    try:
        path.write_text(json.dumps(calib_dict))
        calib = calibration_from_json(path)
    finally:
        path.unlink(missing_ok=True)
    rng = np.random.default_rng(0)
    pick = rng.choice(renderer.rays_cam.shape[1], 300, replace=False)
    worst = 0.0
    for k in pick:
        uv = calib.project(renderer.rays_cam[:, k].astype(np.float64))
        assert uv is not None, "a rendered pixel's ray is outside the camera's view"
        pix = renderer.pixel[k]
        worst = max(worst, float(np.hypot(uv[0] - pix % 96, uv[1] - pix // 96)))
    assert worst < 1e-3  # float32 rays


def test_mps_files_read_back_exactly(small):
    """projectaria-tools' MPS readers return what the generator holds in memory."""
    world = S.build_world(SMALL)
    traj = mps.read_closed_loop_trajectory(str(small / "mps/slam/closed_loop_trajectory.csv"))
    assert len(traj) == len(world.traj_t_ns) == int((SMALL.duration_s + 1.0) * 1000) + 1
    t_ns = np.array([p.tracking_timestamp // timedelta(microseconds=1) * 1000 for p in traj])
    assert np.array_equal(t_ns, world.traj_t_ns)
    assert np.all(np.diff(world.traj_t_ns) == 1_000_000)  # 1 kHz
    T = np.stack([p.transform_world_device.to_matrix() for p in traj])
    # Equal to the written decimals (9 for translations) up to the reader's parsing, which
    # is not always correctly rounded (a few ulp).
    np.testing.assert_allclose(T[:, :3, 3], world.world_T_device[:, :3, 3], rtol=1e-14, atol=1e-14)
    assert np.abs(T[:, :3, :3] - world.world_T_device[:, :3, :3]).max() < 1e-14
    assert {p.graph_uid for p in traj} == {world.graph_uid}
    assert all(np.array_equal(p.gravity_world, [0.0, 0.0, -9.81]) for p in traj)
    assert all(p.quality_score == 1.0 for p in traj)
    # Reported velocities are those of the poses.
    v_world = np.stack(
        [
            p.transform_world_device.rotation().to_matrix() @ p.device_linear_velocity_device
            for p in traj
        ]
    )
    v_fd = np.gradient(T[:, :3, 3], 1e-3, axis=0)
    assert np.abs(v_world - v_fd).max() < 1e-5

    points = mps.read_global_point_cloud(str(small / "mps/slam/semidense_points.csv.gz"))
    gt = pq.read_table(small / "ground_truth/points.parquet")
    assert len(points) == gt.num_rows > 1000
    assert [p.uid for p in points] == gt["uid"].to_pylist()
    xyz = np.array([p.position_world for p in points])
    expected = np.stack([gt[k].to_numpy() for k in ("x", "y", "z")], 1)
    np.testing.assert_allclose(xyz, expected, rtol=1e-14, atol=1e-14)
    # The reader keeps the std columns as float32.
    inv, dist = gt["inv_dist_std"].to_numpy(), gt["dist_std"].to_numpy()
    np.testing.assert_allclose([p.inverse_distance_std for p in points], inv, rtol=1e-6)
    np.testing.assert_allclose([p.distance_std for p in points], dist, rtol=1e-6)
    # Uncertainties like the fixture MPS sample's (median 0.003), dist_std = inv * d^2.
    assert 0.0015 < np.median(inv) < 0.006
    d = np.linalg.norm(xyz - world.frame_world_T_device[0, :3, 3], axis=1)
    assert np.median(np.sqrt(dist / inv)) == pytest.approx(np.median(d), rel=0.5)
    assert {p.graph_uid for p in points} == {world.graph_uid}


def test_trajectory_columns_are_those_of_real_mps(small, mps_sample):
    ours = (small / "mps/slam/closed_loop_trajectory.csv").read_text().split("\n", 2)
    real = (mps_sample / "trajectory/closed_loop_trajectory.csv").read_text().split("\n", 2)
    assert ours[0] == real[0]
    assert len(ours[1].split(",")) == len(real[1].split(","))
    ours_pts = gzip.open(small / "mps/slam/semidense_points.csv.gz", "rt").readline()
    real_pts = gzip.open(mps_sample / "trajectory/global_points.csv.gz", "rt").readline()
    assert ours_pts == real_pts


def test_folder_layout_and_frame_times(small):
    rec = open_synthetic_recording(small)
    frames = (small / "rgb/frames.csv").read_text().split()
    assert frames[0] == "index,t_ns"
    index = np.array([int(r.split(",")[0]) for r in frames[1:]])
    t_ns = np.array([int(r.split(",")[1]) for r in frames[1:]])
    assert np.array_equal(index, np.arange(0, 40, 2))  # stream indices of 20 fps frames
    assert np.array_equal(t_ns, 1_000_000_000 + index * 50_000_000)
    assert np.array_equal(rec.frames.t_ns, t_ns)
    assert sorted(p.name for p in (small / "rgb").glob("*.jpg")) == [f"{i:06d}.jpg" for i in index]
    img = rec.frames.decode(4)
    assert img.shape == (128, 128, 3) and img.dtype == np.uint8
    # Outside the valid radius the fisheye image is black.
    u, v = np.meshgrid(np.arange(128), np.arange(128))
    c = D.rgb_calibration(128)
    outside = np.hypot(u - c["params"][1], v - c["params"][2]) > c["valid_radius"] + 3
    assert img[outside].mean() < 1.0 and np.percentile(img[outside], 99) <= 6  # JPEG ringing
    assert rec.trajectory.t_ns[0] < t_ns[0] and rec.trajectory.t_ns[-1] > t_ns[-1]
    meta = json.loads((small / "ground_truth/scene.json").read_text())
    assert meta["complete"] is True and meta["seed"] == SMALL.seed
    assert meta["counts"]["frames"] == 20
    assert len(meta["scene"]["boxes"]) > 10 and len(meta["scene"]["people"]) >= 1


def test_same_seed_same_bytes_other_seed_other_recording(small, tmp_path):
    again = S.synthesize(tmp_path / "a", SMALL, progress=False).path
    files = sorted(p.relative_to(small) for p in small.rglob("*") if p.is_file())
    assert files == sorted(p.relative_to(again) for p in again.rglob("*") if p.is_file())
    for f in files:
        assert (small / f).read_bytes() == (again / f).read_bytes(), f
    other = S.synthesize(tmp_path / "b", S.replace(SMALL, seed=12), progress=False).path
    assert (other / "rgb/000000.jpg").read_bytes() != (small / "rgb/000000.jpg").read_bytes()
    traj = "mps/slam/closed_loop_trajectory.csv"
    assert (other / traj).read_bytes() != (small / traj).read_bytes()


def test_frames_are_in_sensor_orientation(small):
    """Raw Aria RGB frames are rotated: the sky is on the left of the raw image and on top
    once turned 90 degrees clockwise, as ingest does."""
    rec = open_synthetic_recording(small)
    img = rec.frames.decode(0).astype(np.float32)
    sky = (img[..., 2] > img[..., 0] + 25) & (img[..., 2] > 150)
    v, u = np.nonzero(sky)
    assert sky.sum() > 200
    assert u.mean() < 0.4 * 128 and abs(v.mean() - 64) < 25
    vu, _ = np.nonzero(np.rot90(sky, k=3))
    assert vu.mean() < 0.4 * 128
    # The camera looks along the walk, level-ish: the camera's upright "down" axis points
    # down in the world, and its optical axis is within 25 degrees of horizontal.
    world = S.build_world(SMALL)
    world_T_cam = world.frame_world_T_device[0] @ world.device_T_camera
    down_cam = world_T_cam[:3, :3] @ R_CAM_CW90 @ np.array([0.0, 1.0, 0.0])
    assert down_cam[2] < -0.9
    assert abs(np.degrees(np.arcsin(world_T_cam[2, 2]))) < 25


def test_device_sits_on_the_head_as_on_the_real_walk(long_world, mps_sample):
    """Device axes against gravity and the RGB camera's pitch match the real MPS sample."""
    with (mps_sample / "trajectory/closed_loop_trajectory.csv").open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    keys = ("qx_world_device", "qy_world_device", "qz_world_device", "qw_world_device")
    real_R = Rotation.from_quat([[float(r[k]) for k in keys] for r in rows]).as_matrix()
    ours_R = long_world.world_T_device[:, :3, :3]

    def gravity_in_device(Rs):
        g = np.einsum("nji,j->ni", Rs, [0.0, 0.0, -1.0])
        m = np.median(g, axis=0)
        return m / np.linalg.norm(m)

    angle = np.degrees(np.arccos(gravity_in_device(real_R) @ gravity_in_device(ours_R)))
    assert angle < 10.0
    dTc = long_world.device_T_camera[:3, :3]
    pitch_ours = np.degrees(np.arcsin(np.median((ours_R @ dTc)[:, 2, 2])))
    pitch_real = np.degrees(np.arcsin(np.median((real_R @ dTc)[:, 2, 2])))
    assert -20 < pitch_ours < 0 and abs(pitch_ours - pitch_real) < 6


def test_walker_moves_like_a_pedestrian(long_world):
    walk, world = long_world.walk, long_world
    mode = np.array(MODES)[walk.mode]
    walking = np.isin(mode, ["walk", "reroute"])
    assert 1.0 <= np.median(walk.speed[walking]) <= 1.6
    assert walk.speed.max() < 2.0
    # Head bob: a vertical oscillation of 1-4 cm at the step rate (1.5-2.4 Hz).
    z = world.world_T_device[:, 2, 3]
    t = (world.traj_t_ns - world.traj_t_ns[0]) * 1e-9
    sim_walk = np.interp(t, walk.sim_t_s, walking.astype(float)) > 0.99
    runs = np.split(
        np.flatnonzero(sim_walk), np.flatnonzero(np.diff(np.flatnonzero(sim_walk)) > 1) + 1
    )
    longest = max(runs, key=len)
    assert len(longest) > 4000
    seg = z[longest] - np.convolve(z[longest], np.ones(1001) / 1001, mode="same")
    seg = seg[600:-600]
    spectrum = np.abs(np.fft.rfft(seg * np.hanning(len(seg))))
    freqs = np.fft.rfftfreq(len(seg), 1e-3)
    peak = freqs[np.argmax(spectrum[1:]) + 1]
    assert 1.5 <= peak <= 2.4
    amplitude = np.sqrt(2) * seg.std()
    assert 0.01 <= amplitude <= 0.04


def test_walker_looks_left_and_right_before_each_road(long_world):
    walk, scene = long_world.walk, long_world.scene
    mode = np.array(MODES)[walk.mode]
    look = mode == "look"
    starts = np.flatnonzero(np.diff(look.astype(int)) == 1) + 1
    ends = np.flatnonzero(np.diff(look.astype(int)) == -1) + 1
    assert len(starts) >= 1
    # The GT yaw (from the poses) relative to the body, at 20 Hz.
    cpf = long_world.world_T_device @ D.ARIA_DEVICE_T_CPF
    t_sim = walk.sim_t_s
    idx = np.clip(np.round(t_sim * 1000).astype(int), 0, len(cpf) - 1)
    fwd = cpf[idx, :3, 2]
    yaw = np.degrees(wrap_angle(np.arctan2(fwd[:, 1], fwd[:, 0]) - walk.body_heading))
    for a, b in zip(starts, ends, strict=False):
        assert yaw[a:b].max() > 45 and yaw[a:b].min() < -45  # left (+) and right (-)
        assert np.argmax(yaw[a:b]) < np.argmin(yaw[a:b])  # left first (traffic from the left)
        assert walk.speed[a:b].max() < 0.15 and walk.speed[a + 5 : b].max() < 0.01
        assert (b - a) * SIM_DT > 2.5
        # The stop is at the kerb, just before the road.
        x = walk.body_xy[a, 0]
        d = np.min(np.abs(scene.roads - x))
        assert d < 1.0
    # And nobody walks onto a road without having looked.
    on_road = np.zeros(len(t_sim), bool)
    for x0, x1 in scene.roads:
        on_road |= (walk.body_xy[:, 0] > x0 + 0.5) & (walk.body_xy[:, 0] < x1 - 0.5)
    entries = np.flatnonzero(np.diff(on_road.astype(int)) == 1) + 1
    assert len(entries) == len(starts)
    for e in entries:
        assert look[max(0, e - 100) : e].any()


def test_walker_yields_to_crossers_and_reroutes(long_world):
    walk, scene = long_world.walk, long_world.scene
    mode = np.array(MODES)[walk.mode]
    kinds = np.array([p.kind for p in scene.people])
    yielding = (mode == "yield") & (walk.conflict >= 0)
    assert yielding.any()
    assert (kinds[walk.conflict[yielding]] == "crosser").any()
    assert walk.speed[yielding].min() < 0.2  # slows down or stops and waits
    # Rerouting: off the lane by more than half a metre around obstacles, never into one.
    lane = walker_lane(scene)
    assert np.abs(np.abs(walk.body_xy[:, 1]) - lane).max() > 0.5
    rects = scene.obstacle_footprints()
    xy = walk.body_xy
    inside = (
        (xy[:, None, 0] > rects[None, :, 0] - 0.2)
        & (xy[:, None, 0] < rects[None, :, 2] + 0.2)
        & (xy[:, None, 1] > rects[None, :, 1] - 0.2)
        & (xy[:, None, 1] < rects[None, :, 3] + 0.2)
    )
    assert not inside.any()
    t = walk.sim_t_s
    gap = min(
        float((np.linalg.norm(p.state(t)[0] - xy, axis=1) - p.radius).min()) for p in scene.people
    )
    assert gap > 0.1


def test_ground_truth_agrees_with_the_pixels(small):
    world = S.build_world(SMALL)
    people = pq.read_table(small / "ground_truth/people.parquet").to_pylist()
    frames = pq.read_table(small / "ground_truth/frames.parquet").to_pylist()
    assert len(frames) == 20 and len(people) == 20 * len(world.scene.people)
    for f in frames:
        rows = [p for p in people if p["index"] == f["index"]]
        assert f["nearest_person_m"] == pytest.approx(min(p["distance_m"] for p in rows))
        assert sorted(f["visible_person_ids"]) == sorted(
            p["person_id"] for p in rows if p["visible"]
        )
        assert all(p["visible"] == (p["pixels"] > 0) for p in rows)
        assert all((p["head_u0"] >= 0) == (p["head_pixels"] > 0) for p in rows)
    poses = np.array([f["world_T_camera"] for f in frames]).reshape(-1, 4, 4)
    assert np.array_equal(poses, world.frame_world_T_device @ world.device_T_camera)
    assert all(f["mode"] in MODES for f in frames)


def test_head_boxes_and_visibility_match_the_rendered_people(long_world):
    """Where a person's head is drawn, its true centre projects inside the drawn head's box."""
    world = long_world
    camera = fisheye_from_dict(D.rgb_calibration(256))
    renderer = FisheyeRenderer(camera)
    checked = 0
    for i in range(0, len(world.frame_t_ns), 20):
        t_s = float(world.walk_time(world.frame_t_ns[i]))
        world_T_cam = world.frame_world_T_device[i] @ world.device_T_camera
        state = people_state(world.scene.people, t_s)
        xyz_cam = transform_points(inverse(world_T_cam), state.head_center)
        near = (xyz_cam[:, 2] > 0.5) & (np.linalg.norm(xyz_cam, axis=1) < 6.0)
        if not near.any():
            continue
        out = renderer.render(world.scene, world_T_cam, t_s)
        for j in np.flatnonzero(near & (out.head_pixels >= 15)):
            u, v = camera.project(xyz_cam[j : j + 1])[0]
            u0, v0, u1, v1 = out.head_boxes[j]
            assert u0 - 1 <= u <= u1 + 1 and v0 - 1 <= v <= v1 + 1
            assert out.person_pixels[j] >= out.head_pixels[j]
            checked += 1
    assert checked >= 3


def test_options_are_validated():
    with pytest.raises(ValueError, match="image size"):
        S.SynthOptions(image_size=5000)
    with pytest.raises(AndError, match="walkway_width_m"):
        S.replace(SMALL, scene__walkway_width_m=2.0)
    with pytest.raises(ValueError, match="frame_stride"):
        S.SynthOptions(frame_stride=0)
    assert S.replace(SMALL, scene__crowd_per_100m2=3.0).scene == SceneOptions(crowd_per_100m2=3.0)


def test_a_foreign_folder_is_never_overwritten(tmp_path):
    (tmp_path / "synth_seed11").mkdir()
    (tmp_path / "synth_seed11" / "notes.txt").write_text("mine")
    with pytest.raises(OutputError, match="not a synthetic recording"):
        S.synthesize(tmp_path, SMALL, progress=False)
    assert (tmp_path / "synth_seed11" / "notes.txt").read_text() == "mine"


def test_cli_writes_skips_and_reports_errors(tmp_path):
    runner = CliRunner()
    args = ["synth", "--out", str(tmp_path), "--duration", "0.5", "--size", "64", "--quiet"]
    res = runner.invoke(and_build, args)
    assert res.exit_code == 0, res.output
    assert res.output.startswith("written ") and "(10 frames" in res.output
    first = (tmp_path / "synth_seed0/rgb/000000.jpg").read_bytes()
    res = runner.invoke(and_build, args)
    assert res.exit_code == 0 and res.output.startswith("skipped ")
    # Other options rebuild the recording, with --overwrite only.
    res = runner.invoke(and_build, [*args, "--crowd", "0"])
    assert res.exit_code == 1 and "use --overwrite" in res.output
    assert (tmp_path / "synth_seed0/rgb/000000.jpg").read_bytes() == first
    res = runner.invoke(and_build, [*args, "--crowd", "0", "--overwrite"])
    assert res.exit_code == 0 and res.output.startswith("written ")
    assert (tmp_path / "synth_seed0/rgb/000000.jpg").read_bytes() != first
    assert (
        json.loads((tmp_path / "synth_seed0/ground_truth/scene.json").read_text())["counts"][
            "people"
        ]
        == 0
    )
    res = runner.invoke(and_build, ["synth", "--out", str(tmp_path), "--size", "5000"])
    assert res.exit_code == 1
    assert res.output.strip().splitlines() == [
        "error: image size must be in [16, 1408] px, got 5000"
    ]
    help_text = runner.invoke(and_build, ["synth", "--help"]).output
    for option in (
        "--out",
        "--seed",
        "--duration",
        "--size",
        "--frame-stride",
        "--crowd",
        "--length",
        "--points-per-s",
        "--outlier-share",
        "--workers",
    ):
        assert option in help_text
    assert help_text.count("[default:") >= 15
    # the help's range is the one the options check: 1 was shown as allowed, then refused
    assert "[default: 0.05; 0<=x<1]" in " ".join(help_text.split())
    res = runner.invoke(and_build, ["synth", "--out", str(tmp_path / "o"), "--outlier-share", "1"])
    assert res.exit_code == 2 and "1.0 is not in the range 0<=x<1" in res.output
    assert not (tmp_path / "o").exists()


def test_rendering_with_workers_gives_the_same_frames(tmp_path):
    opts = S.replace(SMALL, duration_s=0.6, frame_stride=1, image_size=64)
    a = S.synthesize(tmp_path / "one", opts, workers=1, progress=False).path
    b = S.synthesize(tmp_path / "two", opts, workers=2, progress=False).path
    for f in sorted((a / "rgb").glob("*.jpg")):
        assert f.read_bytes() == (b / "rgb" / f.name).read_bytes()
    assert cv2.imread(str(a / "rgb/000000.jpg")).shape == (64, 64, 3)


@pytest.mark.parametrize("fps", [10.0, 20.0, 30.0])
def test_frame_times_follow_fps(fps):
    """Frame i of the stream is at 1 s + i / fps (no drift), frame_stride keeps every n-th."""
    world = S.build_world(S.SynthOptions(seed=3, duration_s=3.0, fps=fps, frame_stride=3))
    n = int(round(3.0 * fps))
    assert np.array_equal(world.frame_index, np.arange(0, n, 3))
    expected = 1_000_000_000 + np.array([round(i * 1e9 / fps) for i in range(0, n, 3)])
    assert np.array_equal(world.frame_t_ns, expected)
    step = np.diff(world.frame_t_ns)
    assert np.abs(step - 3e9 / fps).max() <= 1  # ns
    assert world.traj_t_ns[0] < world.frame_t_ns[0] and world.traj_t_ns[-1] > world.frame_t_ns[-1]


def test_cli_fps_option(tmp_path):
    args = ["synth", "--out", str(tmp_path), "--duration", "1.0", "--size", "64", "--quiet"]
    res = CliRunner().invoke(and_build, [*args, "--fps", "30"])
    assert res.exit_code == 0, res.output
    assert "(30 frames" in res.output
    t_ns = [
        int(r.split(",")[1])
        for r in (tmp_path / "synth_seed0/rgb/frames.csv").read_text().split()[1:]
    ]
    assert t_ns[:4] == [1_000_000_000, 1_033_333_333, 1_066_666_667, 1_100_000_000]
    res = CliRunner().invoke(and_build, [*args, "--fps", "0.5"])
    assert res.exit_code == 1
    assert res.output.strip().splitlines() == ["error: fps must be in [1, 120], got 0.5"]


def test_gen2_frames_are_upright_in_sensor_orientation(tmp_path):
    """Gen2's RGB sensor is mounted upright: the raw 4:3 frames have the sky on top, with
    no turn (Gen1's have it on the left, test above)."""
    opts = S.SynthOptions(seed=11, duration_s=0.2, camera="gen2", image_size=160, fps=10.0)
    root = S.synthesize(tmp_path, opts, progress=False).path
    rec = open_synthetic_recording(root)
    assert rec.frames.size == (160, 120)
    np.testing.assert_array_equal(rec.frames.device_T_cpf, D.ARIA_GEN2_DEVICE_T_CPF)
    img = rec.frames.decode(0).astype(np.float32)
    assert img.shape == (120, 160, 3)
    sky = (img[..., 2] > img[..., 0] + 25) & (img[..., 2] > 150)
    v, u = np.nonzero(sky)
    assert sky.sum() > 100
    assert v.mean() < 0.35 * 120 and abs(u.mean() - 80) < 30
    # The sensor camera's own image-down axis points down in the world.
    world = S.build_world(opts)
    world_T_cam = world.frame_world_T_device[0] @ world.device_T_camera
    assert world_T_cam[2, 1] < -0.9


def test_folder_without_device_T_cpf_is_refused(tmp_path):
    """The upright turn needs the device's CPF: a calibration.json without it is a one-line
    error naming the file, and nothing is ingested."""
    opts = S.SynthOptions(seed=2, duration_s=0.2, image_size=64)
    root = S.synthesize(tmp_path / "synth", opts, progress=False).path
    calib = root / "rgb" / "calibration.json"
    spec = json.loads(calib.read_text())
    del spec["device_T_cpf"]
    calib.write_text(json.dumps(spec))
    args = ["ingest", "--quiet", "--folder", str(root), "--out", str(tmp_path / "work")]
    res = CliRunner().invoke(and_build, args)
    assert res.exit_code == 1
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith(f"error: {calib}: no device_T_cpf"), lines
    assert not (tmp_path / "work" / root.name).exists()


def test_cli_camera_option(tmp_path):
    args = ["synth", "--out", str(tmp_path), "--duration", "0.3", "--fps", "10", "--quiet"]
    res = CliRunner().invoke(and_build, [*args, "--camera", "gen2", "--size", "64"])
    assert res.exit_code == 0, res.output
    assert "(3 frames" in res.output
    root = tmp_path / "synth_seed0"
    spec = json.loads((root / "rgb/calibration.json").read_text())
    assert (spec["width"], spec["height"]) == (64, 48)
    assert spec["device_T_camera"] == D.ARIA_GEN2_RGB_FACTORY["device_T_camera"]
    assert cv2.imread(str(root / "rgb/000000.jpg")).shape == (48, 64, 3)
    res = CliRunner().invoke(and_build, [*args, "--camera", "gen2", "--size", "66"])
    assert res.exit_code == 1
    assert res.output.strip().splitlines() == [
        "error: image size must be in [16, 2016] px and a multiple of 4 (gen2 frames are 4:3), "
        "got 66"
    ]
