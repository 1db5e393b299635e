"""Ingest of the real fixture VRS files: pixels, intrinsics and poses agree.

The fixture VRS files have no MPS output of their own: every test here pairs them with
the real MPS sample re-timed to their frame times (``write_retimed_mps`` in conftest).
"""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from projectaria_tools.core import calibration, data_provider, mps

from and_dataset import read_ingested
from and_dataset.geometry.camera import Fisheye624, Pinhole, UndistortMap
from and_dataset.geometry.se3 import inverse, transform_points
from and_dataset.ingest.recording import IngestConfig, ingest_recording
from and_dataset.sources.vrs_mps import VrsFrames, open_vrs_recording
from conftest import write_retimed_mps


@pytest.fixture(scope="module")
def ingested(vrs_path, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("ingest")
    mps_dir, _ = write_retimed_mps(vrs_path, tmp / "mps")
    rec = open_vrs_recording(vrs_path, mps_dir, location="fixture")
    result = ingest_recording(rec, tmp / "work", IngestConfig(), progress=False)
    return rec, read_ingested(result.path), mps_dir


RELEASE_F = 243.0  # ingest's default output camera: the release's 512 x 512 at f = 243 px


def _reference_upright(frames: VrsFrames, index: int, width=512, height=512, focal=RELEASE_F):
    """projectaria-tools' own undistortion + np.rot90(k=3), the reference of the issue."""
    src = frames.calibration
    dst = calibration.get_linear_camera_calibration(
        height, width, focal, "camera-rgb", src.get_transform_device_camera()
    )
    return np.rot90(calibration.distort_by_calibration(frames.decode(index), dst, src), k=3)


# floor (the default) truncates like the reference: measured mean 0.003-0.004, max 1 on
# both fixtures and both output shapes. nearest rounds, so about half the pixels differ by
# one level: measured mean 0.49-0.50, max 2.
@pytest.mark.parametrize("rounding, mean_max, max_max", [("floor", 0.005, 1), ("nearest", 0.52, 2)])
@pytest.mark.parametrize("size", [(512, 512, 150.0), (640, 480, 200.0)], ids=["512", "640x480"])
def test_undistortion_matches_projectaria_on_every_frame(
    vrs_path, rounding, mean_max, max_max, size
):
    frames = VrsFrames(vrs_path)
    w, h, f = size
    undistort = UndistortMap(
        Fisheye624.from_calibration(frames.calibration),
        Pinhole.centered(h, w, f),  # sensor orientation: turned, it is w x h
        turn_cw_deg=90,
        rounding=rounding,
    )
    assert (undistort.pinhole.width, undistort.pinhole.height) == (w, h)
    for i in range(len(frames)):
        ref = _reference_upright(frames, i, w, h, f).astype(int)
        ours = undistort.apply(frames.decode(i)).astype(int)
        assert ours.shape == ref.shape == (h, w, 3)
        diff = np.abs(ours - ref)[undistort.valid]
        assert diff.mean() <= mean_max
        assert diff.max() <= max_max
        # Outside the valid area both are black.
        assert not ours[~undistort.valid].any() and not ref[~undistort.valid].any()


def test_stored_jpeg_close_to_reference(ingested, vrs_path):
    rec, ing, _ = ingested
    frames = VrsFrames(vrs_path)
    valid = UndistortMap(
        Fisheye624.from_calibration(frames.calibration), Pinhole.centered(512, 512, RELEASE_F), 90
    ).valid
    assert valid.all()  # at f = 243 the whole frame sees the fisheye
    for i in range(len(ing)):
        ref = _reference_upright(frames, int(ing.frame_index[i])).astype(int)
        stored = ing.image(i).astype(int)
        assert stored.shape == (512, 512, 3)
        diff = np.abs(stored - ref)[valid]
        # JPEG quality 90; measured mean 1.8-2.0 (aea), 2.8-3.0 (timecode), p99 7-11.
        assert diff.mean() <= 3.5
        assert np.percentile(diff, 99) <= 16


def test_non_square_output(aea_vrs, tmp_path):
    """--width 640 --height 480: stored frames are 640 wide, 480 tall, upright, centred K,
    and match projectaria-tools' undistortion of the same shape."""
    mps_dir, _ = write_retimed_mps(aea_vrs, tmp_path / "mps")
    rec = open_vrs_recording(aea_vrs, mps_dir)
    cfg = IngestConfig(width=640, height=480, focal=200.0)
    ing = read_ingested(ingest_recording(rec, tmp_path / "work", cfg, progress=False).path)
    assert (ing.camera["width"], ing.camera["height"]) == (640, 480)
    np.testing.assert_allclose(ing.K, [[200, 0, 319.5], [0, 200, 239.5], [0, 0, 1]])
    valid = UndistortMap(
        Fisheye624.from_calibration(rec.frames.calibration), Pinhole.centered(480, 640, 200.0), 90
    ).valid
    for i in (0, len(ing) - 1):
        ref = _reference_upright(rec.frames, int(ing.frame_index[i]), 640, 480, 200.0)
        stored = ing.image(i)
        assert stored.shape == ref.shape == (480, 640, 3)
        assert np.abs(stored.astype(int) - ref.astype(int))[valid].mean() <= 3.5


def test_frames_times_and_counts(ingested, vrs_path):
    rec, ing, _ = ingested
    frames = VrsFrames(vrs_path)
    assert len(ing) == len(frames)
    assert np.array_equal(ing.t_ns, frames.t_ns)
    assert ing.t_ns.dtype == np.int64
    assert ing.pose_valid.all()
    assert np.allclose(ing.K, [[243, 0, 255.5], [0, 243, 255.5], [0, 0, 1]])
    assert ing.camera["valid_fraction"] == 1.0
    assert ing.manifest["counts"]["frames_stored"] == len(frames)


def test_poses_match_projectaria_interpolation(ingested):
    """world_T_camera = projectaria's interpolated closed-loop pose @ rotated extrinsics."""
    rec, ing, mps_dir = ingested
    provider = mps.MpsDataProvider(mps.MpsDataPathsProvider(str(mps_dir)).get_data_paths())
    src = rec.frames.calibration
    dst = calibration.rotate_camera_calib_cw90deg(
        calibration.get_linear_camera_calibration(
            512, 512, RELEASE_F, "camera-rgb", src.get_transform_device_camera()
        )
    )
    device_T_cam = dst.get_transform_device_camera().to_matrix()
    for i, t in enumerate(ing.t_ns):
        pose = provider.get_interpolated_closed_loop_pose(int(t))
        expected = pose.transform_world_device.to_matrix() @ device_T_cam
        assert np.allclose(ing.world_T_camera[i], expected, atol=1e-6)


def _invert_map(undistort: UndistortMap, uv_fisheye: np.ndarray) -> np.ndarray:
    """The output pixel the undistortion map sends to ``uv_fisheye`` (Newton on the map)."""
    mx, my = undistort.map_x.astype(np.float64), undistort.map_y.astype(np.float64)
    d = (mx - uv_fisheye[0]) ** 2 + (my - uv_fisheye[1]) ** 2
    d[~undistort.valid] = np.inf
    v, u = np.unravel_index(np.argmin(d), d.shape)
    q = np.array([u, v], dtype=np.float64)
    for _ in range(5):
        m = np.array(
            [
                cv2.getRectSubPix(mx.astype(np.float32), (1, 1), tuple(q))[0, 0],
                cv2.getRectSubPix(my.astype(np.float32), (1, 1), tuple(q))[0, 0],
            ]
        )
        J = np.array(
            [
                [mx[v, u + 1] - mx[v, u], mx[v + 1, u] - mx[v, u]],
                [my[v, u + 1] - my[v, u], my[v + 1, u] - my[v, u]],
            ]
        )
        q = q + np.linalg.solve(J, uv_fisheye - m)
        u, v = int(q[0]), int(q[1])
    return q


def test_projection_consistency_with_fisheye(ingested):
    """A 3D point projected with stored K + world_T_camera lands where the original
    Fisheye624 projection, mapped through the undistortion, lands: within 0.01 px
    (measured at most 0.0021 px on both fixtures, float32 map precision)."""
    rec, ing, _ = ingested
    src = rec.frames.calibration
    undistort = UndistortMap(
        Fisheye624.from_calibration(src), Pinhole.centered(512, 512, RELEASE_F), turn_cw_deg=90
    )
    world_T_device = ing.world_T_camera[0] @ inverse(ing.device_T_camera)
    rng = np.random.default_rng(3)
    checked = 0
    for xyz_world in rng.permutation(ing.points)[:400]:
        xyz_cam = transform_points(inverse(ing.world_T_camera[0]), xyz_world[None])[0]
        if xyz_cam[2] < 0.3:
            continue
        uv_pin = ing.K @ (xyz_cam / xyz_cam[2])
        u, v = int(uv_pin[0]), int(uv_pin[1])
        if not (
            3 <= u < 508 and 3 <= v < 508 and undistort.valid[v - 3 : v + 4, u - 3 : u + 4].all()
        ):
            continue  # the map's inversion needs valid neighbours
        cam_orig_T_world = inverse(world_T_device @ src.get_transform_device_camera().to_matrix())
        uv_fish = src.project(transform_points(cam_orig_T_world, xyz_world[None])[0])
        if uv_fish is None:
            continue
        q = _invert_map(undistort, np.asarray(uv_fish))
        assert np.abs(q - uv_pin[:2]).max() < 0.01
        checked += 1
    assert checked >= 50


def test_every_keeps_the_frames_of_a_time_step(vrs_path, tmp_path):
    # A 0.1 s step is 2 frames of the 20 fps fixture and 3 of the 30 fps one.
    mps_dir, _ = write_retimed_mps(vrs_path, tmp_path / "mps")
    rec = open_vrs_recording(vrs_path, mps_dir)
    res = ingest_recording(rec, tmp_path / "work", IngestConfig(every_s=0.1), progress=False)
    ing = read_ingested(res.path)
    n = len(rec.frames)
    d = {"aea_recording": 2, "timecode_calib": 3}[vrs_path.stem]
    assert ing.frame_index.tolist() == list(range(0, n, d))
    assert np.array_equal(ing.t_ns, rec.frames.t_ns[::d])
    names = sorted(p.name for p in (res.path / "frames").iterdir())
    assert names == [f"{i:06d}.jpg" for i in range(0, n, d)]


def test_real_mps_sample_counts(mps_sample):
    from and_dataset.ingest.pointcloud import PointFilterConfig, filter_points
    from and_dataset.sources import mps as mps_io

    traj = mps_io.read_trajectory(mps_sample / "trajectory" / "closed_loop_trajectory.csv")
    assert len(traj.t_ns) == 11517 and traj.rows_other_graphs == 0
    assert np.allclose(traj.gravity_world, [0, 0, -9.81])
    path = mps_sample / "trajectory" / "global_points.csv.gz"
    points = mps_io.read_points(path)
    assert len(points.xyz_world) == 99472
    kept = mps.utils.filter_points_from_confidence(mps.read_global_point_cloud(str(path)))
    filtered = filter_points(points, PointFilterConfig())
    assert filtered.counts["after_confidence"] == len(kept) == 22081
    ref = np.array([p.position_world for p in kept])
    assert 0.9 * len(ref) < filtered.counts["after_outliers"] < len(ref)
    # Every kept point is one of projectaria-tools' confidence-filtered points.
    ref_set = {tuple(p) for p in ref.astype(np.float32)}
    assert all(tuple(p) in ref_set for p in filtered.xyz_world)
    voxel = filter_points(points, PointFilterConfig(voxel_m=0.1))
    assert voxel.counts["after_voxel"] < voxel.counts["after_outliers"]


def test_online_calibration(aea_vrs, tmp_path):
    """--calibration online undistorts with the MPS online calibration nearest the middle
    frame, brought from 2880 px to 1408 px (projectaria-tools rescale, offset 32)."""
    mps_dir, _ = write_retimed_mps(aea_vrs, tmp_path / "mps")
    rec = open_vrs_recording(aea_vrs, mps_dir, online_calibration=True)
    res = ingest_recording(
        rec, tmp_path / "work", IngestConfig(calibration="online"), progress=False
    )
    ing = read_ingested(res.path)
    src = ing.camera["source"]
    assert src["source"] == "online" and src["width"] == 1408
    mid = int(np.median(rec.frames.t_ns))
    t_online = [t for t, _ in rec.online_calibrations]
    assert src["t_ns"] == min(t_online, key=lambda t: abs(t - mid))
    factory = rec.frames.calibration.get_projection_params()
    online = np.asarray(src["params"])
    assert not np.allclose(online, factory)
    assert abs(online[0] - factory[0]) / factory[0] < 0.02  # focal
    assert np.abs(online[1:3] - factory[1:3]).max() < 15  # principal point, px
    calib = next(c for t, c in rec.online_calibrations if t == src["t_ns"])
    assert np.allclose(calib.get_projection_params(), online)
    dst = calibration.get_linear_camera_calibration(
        512, 512, RELEASE_F, "camera-rgb", calib.get_transform_device_camera()
    )
    valid = UndistortMap(
        Fisheye624.from_calibration(calib), Pinhole.centered(512, 512, RELEASE_F), 90
    ).valid
    for i in range(len(ing)):
        ref = np.rot90(calibration.distort_by_calibration(rec.frames.decode(i), dst, calib), k=3)
        diff = np.abs(ing.image(i).astype(int) - ref.astype(int))[valid]
        assert diff.mean() <= 3.5


def test_cpf_stored_with_the_camera(ingested, vrs_path):
    """device_T_cpf is the VRS factory calibration's; camera_T_cpf is the CPF in the stored
    camera, which projectaria-tools' own cw90-rotated camera gives independently."""
    _, ing, _ = ingested
    provider = data_provider.create_vrs_data_provider(str(vrs_path))
    device = provider.get_device_calibration()
    device_T_cpf = device.get_transform_device_cpf().to_matrix()
    assert ing.device_T_cpf.shape == (4, 4) and ing.device_T_cpf.dtype == np.float64
    np.testing.assert_array_equal(ing.device_T_cpf, device_T_cpf)
    rotated = calibration.rotate_camera_calib_cw90deg(
        calibration.get_linear_camera_calibration(
            512,
            512,
            RELEASE_F,
            "camera-rgb",
            device.get_camera_calib("camera-rgb").get_transform_device_camera(),
        )
    )
    expected = rotated.get_transform_device_camera().inverse().to_matrix() @ device_T_cpf
    np.testing.assert_allclose(ing.camera_T_cpf, expected, rtol=0, atol=1e-12)
    assert ing.upright_turn_cw_deg == 90


def test_older_ingest_without_cpf_says_so(ingested, tmp_path):
    """An ingest from before the CPF keys: reading them is a clear error, not a KeyError."""
    import shutil

    from and_dataset.core.errors import InputError

    _, ing, _ = ingested
    old = tmp_path / "old"
    shutil.copytree(ing.path, old)
    camera = json.loads((old / "camera.json").read_text())
    for key in ("device_T_cpf", "camera_T_cpf", "upright_turn_cw_deg"):
        del camera[key]
    (old / "camera.json").write_text(json.dumps(camera))
    rec = read_ingested(old)
    for attr in ("device_T_cpf", "camera_T_cpf", "upright_turn_cw_deg"):
        with pytest.raises(InputError, match=f"camera.json has no {attr} .*older version"):
            getattr(rec, attr)
