"""`import-release` on hand-made sessions: what it reads, and each check of the layout with
its own one-line refusal (nothing half-imported left behind)."""

from __future__ import annotations

import json
import os
import pickle
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner
from PIL import Image
from scipy.spatial.transform import Rotation

from and_cli.build import main
from and_dataset.blur.records import read_blur_records
from and_dataset.core.depth_png import decode_depth_png
from and_dataset.ingest.ingested import read_ingested
from and_dataset.interop.release import location_of
from and_dataset.synthetic.mps import TRAJECTORY_COLUMNS

SIZE, FOCAL, N = 32, 16.0, 12
T0_NS, FRAME_DT_NS, TRAJ_DT_NS = 2_000_000_000, 100_000_000, 10_000_000
# The upright camera walking along world +X (Z up): X right = -Y, Y down = -Z, Z = +X.
R_WORLD_UPRIGHT = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
R_CW90 = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # image turned CW


def _traj_rows(t_ns: np.ndarray) -> list[str]:
    q = [float(v) for v in Rotation.from_matrix(R_WORLD_UPRIGHT).as_quat()]
    rows = [TRAJECTORY_COLUMNS]
    for t in t_ns:
        x = float(t - T0_NS) * 1e-9  # 1 m/s along +X
        rows.append(
            f"g0,{t // 1000},{t},{x!r},0.0,1.6,{q[0]!r},{q[1]!r},{q[2]!r},{q[3]!r},"
            "0,0,0,0,0,0,0,0,-9.81,1.0,0,0,0,0,0,0,0,1"
        )
    return rows


def _picture(rng, size: int = SIZE) -> np.ndarray:
    """A smooth picture that tells its four turns apart (JPEG keeps it within a few levels)."""
    v, u = np.mgrid[0:size, 0:size] * (SIZE / size)
    img = np.stack([u * 7, v * 5, (u + 2 * v) * 2], -1) + rng.integers(0, 8, (size, size, 1))
    return np.clip(img, 0, 255).astype(np.uint8)


def make_session(
    root: Path,
    name: str = "Plaza_jan10",
    K4: bool = False,
    extra_fields: int = 0,
    frames_turned_cw: int = 0,
    frame_shift_ns: int = 0,
    drop_png: int | None = None,
    size: int = SIZE,
) -> Path:
    """A tiny release session made with numpy, PIL and pickle only: N frames at 10 fps of
    a camera walking 1 m/s along +X, trajectory at 100 Hz around them, metric depth."""
    s = root / name
    frames = s / "rgb_data" / "undistorted_aa"
    frames.mkdir(parents=True)
    (s / "slam").mkdir()
    rng = np.random.default_rng(0)
    info = []
    for i in range(N):
        t = T0_NS + i * FRAME_DT_NS + frame_shift_ns
        info.append((i, t, *(["x"] * extra_fields)))
        img = _picture(rng, size)
        stem = f"{i}_undistorted_{size}_{FOCAL:g}"
        if i != drop_png:
            Image.fromarray(img).save(frames / f"{stem}.png")
        Image.fromarray(img[..., 0]).save(frames / f"{stem}_depth.png")  # a visualisation
        depth = (1.0 + i + rng.uniform(0, 4, (size, size))).astype(np.float32)
        np.save(frames / f"{stem}_depth_metric.npy", depth)
    with open(s / "rgb_data" / "rgb_info.pkl", "wb") as fh:
        pickle.dump(info, fh)
    K = np.array([[FOCAL, 0, (size - 1) / 2], [0, FOCAL, (size - 1) / 2], [0, 0, 1]])
    if K4:
        K = np.block([[K, np.zeros((3, 1))], [np.zeros((1, 3)), np.ones((1, 1))]])
    np.save(s / "rgb_data" / "pix_T_rgbcam_ver_aa.npy", K)
    device_T_rgbcam = np.eye(4)  # the device is the upright camera, or, for frames stored
    # turned clockwise, the camera of the turned image (ingested.md: device_T_cam @ R^k).
    device_T_rgbcam[:3, :3] = np.linalg.matrix_power(R_CW90, frames_turned_cw // 90)
    np.save(s / "rgb_data" / "device_T_rgbcam.npy", device_T_rgbcam)
    t_traj = np.arange(T0_NS - 100_000_000, T0_NS + N * FRAME_DT_NS + 100_000_000, TRAJ_DT_NS)
    (s / "slam" / "closed_loop_trajectory.csv").write_text("\n".join(_traj_rows(t_traj)) + "\n")
    np.save(s / "xyz_world.npy", rng.normal(size=(40, 3)))
    return s


def _import(*args):
    return CliRunner().invoke(main, ["import-release", *map(str, args), "--quiet"])


def _nothing_left(out: Path):
    return not out.exists() or not [p for p in out.iterdir() if p.name != ".and-work.json"]


def test_import_a_session_as_ingest_writes_one(tmp_path):
    s = make_session(tmp_path / "release")
    r = _import(tmp_path / "release", "--out", tmp_path / "work")
    assert r.exit_code == 0, r.output + r.stderr
    assert "imported  Plaza_jan10 (Plaza): 12 frames, 12 posed, 12 with depth" in r.output
    # Every absent optional file named, once.
    assert r.output.count("not in the session:") == 1
    assert "open-loop trajectory" in r.output and "eye gaze (eye_gaze/)" in r.output
    assert f"focal length fx {FOCAL:g}, fy {FOCAL:g} px, not the release's 243" in r.output
    rec = read_ingested(tmp_path / "work" / "Plaza_jan10")
    assert rec.manifest["location"] == "Plaza" and len(rec) == N
    assert np.array_equal(rec.frame_index, np.arange(N))
    assert np.array_equal(rec.t_ns, T0_NS + np.arange(N) * FRAME_DT_NS)
    # Poses at frame times: the walk's own (x = t, R upright), from the 100 Hz trajectory.
    assert np.allclose(rec.world_T_camera[:, 0, 3], np.arange(N) * 0.1, atol=1e-12)
    assert np.allclose(rec.world_T_camera[:, :3, :3], R_WORLD_UPRIGHT, atol=1e-12)
    assert rec.pose_valid.all()
    assert np.allclose(rec.K, [[16, 0, 15.5], [0, 16, 15.5], [0, 0, 1]])
    assert rec.upright_turn_cw_deg == 0
    # Frames: JPEG (quality 90) of the PNG's pixels.
    png = np.asarray(Image.open(s / "rgb_data/undistorted_aa/3_undistorted_32_16.png"))
    diff = np.abs(rec.image(3).astype(int) - png)
    assert diff.mean() < 2.5 and diff.max() <= 12, (diff.mean(), diff.max())  # 1.70, 8
    # Depth: the metric depth as 16-bit millimetres, 0.5 mm at most from the release's.
    depth_file = rec.column("depth_file")
    assert depth_file[3] == "depth/000003.png"
    want = np.load(s / "rgb_data/undistorted_aa/3_undistorted_32_16_depth_metric.npy")
    got = decode_depth_png((rec.path / depth_file[3]).read_bytes())
    assert np.abs(got - want).max() <= 0.0005 + 1e-6
    assert np.allclose(rec.points, np.load(s / "xyz_world.npy").astype(np.float32))
    # Provenance: every source file's sha256, and each frame's.
    inputs = rec.manifest["inputs"]
    assert {"intrinsics", "extrinsic", "rgb_info", "trajectory", "points"} <= set(inputs)
    assert len(rec.column("source_sha256")[0]) == 64
    # Blurred upstream: one record per frame that matches the stored file.
    records = read_blur_records(rec.path)
    assert len(records) == N and {r.backend for r in records.values()} == {
        "upstream:lookout-release"
    }
    assert all(r.matches(rec.path) for r in records.values())
    assert records[0].raw["upstream"] == "blurred upstream: lookout-release"
    # A rerun skips it.
    r = _import(tmp_path / "release", "--out", tmp_path / "work")
    assert r.exit_code == 0 and "skipped   Plaza_jan10" in r.output


def test_location_is_the_session_name_without_its_date():
    assert location_of("Mainquad_jan10") == "Mainquad"
    assert location_of("SanmateoDT2_Jan12") == "SanmateoDT2"
    assert location_of("Gates_Oct3_2") == "Gates"
    assert location_of("walk1") == "walk1"


def test_4x4_intrinsics_and_extra_pkl_fields_are_read(tmp_path):
    make_session(tmp_path / "release", K4=True, extra_fields=2)
    r = _import(tmp_path / "release", "--out", tmp_path / "work", "--location", "campus")
    assert r.exit_code == 0, r.output + r.stderr
    assert "rgb_info.pkl entries carry 2 field(s) beyond (index, time)" in r.output
    rec = read_ingested(tmp_path / "work" / "Plaza_jan10")
    assert np.allclose(rec.K, [[16, 0, 15.5], [0, 16, 15.5], [0, 0, 1]])
    assert rec.manifest["location"] == "campus"


def test_a_missing_png_is_refused_and_nothing_is_left(tmp_path):
    make_session(tmp_path / "release", drop_png=3)
    r = _import(tmp_path / "release", "--out", tmp_path / "work")
    assert r.exit_code == 1
    assert "1 frame(s) listed in rgb_info.pkl have no PNG (first: 3_undistorted_32_16.png)" in (
        r.stderr
    )
    assert len(r.stderr.strip().splitlines()) == 1
    assert _nothing_left(tmp_path / "work")


def _depth_npy(s: Path, i: int) -> Path:
    return s / "rgb_data" / "undistorted_aa" / f"{i}_undistorted_{SIZE}_{FOCAL:g}_depth_metric.npy"


def test_depth_in_millimetres_as_integers_is_refused_and_nothing_is_left(tmp_path):
    s = make_session(tmp_path / "release")
    np.save(_depth_npy(s, 5), np.full((SIZE, SIZE), 3500, np.uint16))  # 3.5 m as mm
    r = _import(tmp_path / "release", "--out", tmp_path / "work")
    assert r.exit_code == 1
    assert r.stderr.strip() == (
        f"error: {_depth_npy(s, 5)}: depth is uint16, metres as float expected"
    )
    assert _nothing_left(tmp_path / "work")


def test_depth_with_no_value_or_beyond_the_png_is_noted_and_not_counted(tmp_path):
    s = make_session(tmp_path / "release")
    np.save(_depth_npy(s, 5), np.full((SIZE, SIZE), np.nan, np.float32))
    far = np.full((SIZE, SIZE), 5.0, np.float32)
    far[:8] = 1e6  # a quarter of one frame's pixels, in a session of 11 frames with depth
    np.save(_depth_npy(s, 6), far)
    r = _import(tmp_path / "release", "--out", tmp_path / "work")
    assert r.exit_code == 0, r.output + r.stderr
    assert "12 frames, 12 posed, 11 with depth" in r.output
    notes = [
        "note: Plaza_jan10: 1 of 12 metric depth maps hold no finite positive depth: those "
        "frames are stored without depth",
        f"note: Plaza_jan10: {100 * 8 / (11 * SIZE):.3g}% of the depth pixels (in 1 frame) "
        "are 65.535 m or more, stored as 65.535 m (the most a depth PNG holds)",
    ]
    assert all(n in r.output.splitlines() for n in notes), r.output
    rec = read_ingested(tmp_path / "work" / "Plaza_jan10")
    depth_file = rec.column("depth_file")
    assert depth_file[5] is None and depth_file[6] == "depth/000006.png"
    assert rec.manifest["counts"]["depth"] == 11
    assert [n.removeprefix("note: Plaza_jan10: ") for n in notes] == rec.manifest["notes"][-2:]
    # The rerun skips it (the same 12 depth files), saying the same.
    r = _import(tmp_path / "release", "--out", tmp_path / "work")
    assert r.exit_code == 0 and "skipped   Plaza_jan10" in r.output, r.output + r.stderr
    assert all(n in r.output.splitlines() for n in notes), r.output


def test_timestamps_outside_the_trajectory_are_refused(tmp_path):
    make_session(tmp_path / "release", frame_shift_ns=10_000_000_000)
    r = _import(tmp_path / "release", "--out", tmp_path / "work")
    assert r.exit_code == 1
    assert "rgb_info.pkl: no frame time of rgb_info.pkl (12.000-13.100 s) lies inside" in r.stderr
    assert _nothing_left(tmp_path / "work")


def test_some_frames_outside_the_trajectory_are_stored_unposed(tmp_path):
    make_session(tmp_path / "release", frame_shift_ns=500_000_000)
    r = _import(tmp_path / "release", "--out", tmp_path / "work")
    assert r.exit_code == 0, r.stderr
    # The trajectory ends at 1.29 s, the frames run from 0.5 to 1.6 s.
    assert "4 of 12 frames lie outside the trajectory (stored with pose_valid false)" in r.output
    rec = read_ingested(tmp_path / "work" / "Plaza_jan10")
    assert rec.pose_valid.tolist() == [True] * 8 + [False] * 4


def test_a_turned_session_is_refused_unless_turn_is_given(tmp_path):
    make_session(tmp_path / "release", frames_turned_cw=90)
    r = _import(tmp_path / "release", "--out", tmp_path / "work")
    assert r.exit_code == 1
    assert "the frames look turned: their image-down axis is 90 degrees from gravity" in r.stderr
    assert "turned 90 degrees counterclockwise it is 0; pass --turn 270" in r.stderr
    assert _nothing_left(tmp_path / "work")
    r = _import(tmp_path / "release", "--out", tmp_path / "work", "--turn", "270")
    assert r.exit_code == 0, r.stderr
    rec = read_ingested(tmp_path / "work" / "Plaza_jan10")
    assert rec.upright_turn_cw_deg == 270
    assert np.allclose(rec.world_T_camera[:, :3, :3], R_WORLD_UPRIGHT, atol=1e-12)
    src = np.asarray(
        Image.open(tmp_path / "release/Plaza_jan10/rgb_data/undistorted_aa/0_undistorted_32_16.png")
    )
    errors = [np.abs(rec.image(0).astype(int) - np.rot90(src, k=k)).mean() for k in range(4)]
    assert errors[1] < 3 and min(errors[0], errors[2], errors[3]) > 20, errors


def test_a_pickle_that_runs_code_is_refused_unrun(tmp_path):
    s = make_session(tmp_path / "release")
    marker = tmp_path / "marker"

    class Payload:
        def __reduce__(self):
            return (os.system, (f"touch {marker}",))

    with open(s / "rgb_data" / "rgb_info.pkl", "wb") as fh:
        pickle.dump([(0, T0_NS, Payload())], fh)
    r = _import(tmp_path / "release", "--out", tmp_path / "work")
    assert r.exit_code == 1
    assert "rgb_info.pkl: holds a posix.system, which a data file has no reason to hold" in (
        r.stderr
    )
    assert not marker.exists()
    assert _nothing_left(tmp_path / "work")


def test_an_object_array_npy_is_refused(tmp_path):
    s = make_session(tmp_path / "release")
    np.save(s / "xyz_world.npy", np.array([{"a": 1}], dtype=object), allow_pickle=True)
    r = _import(tmp_path / "release", "--out", tmp_path / "work")
    assert r.exit_code == 1
    assert "xyz_world.npy: not a plain NumPy array file" in r.stderr


def test_a_frame_symlinked_out_of_the_session_is_refused(tmp_path):
    s = make_session(tmp_path / "release")
    outside = tmp_path / "secret.png"
    frame = s / "rgb_data/undistorted_aa/2_undistorted_32_16.png"
    outside.write_bytes(frame.read_bytes())
    frame.unlink()
    frame.symlink_to(outside)
    r = _import(tmp_path / "release", "--out", tmp_path / "work")
    assert r.exit_code == 1
    assert "path 'rgb_data/undistorted_aa/2_undistorted_32_16.png' leads outside" in r.stderr


def test_manifest_sets_location_and_split(tmp_path):
    make_session(tmp_path / "release", name="Gates_feb2")
    make_session(tmp_path / "release", name="Oval_feb3")
    manifest = tmp_path / "sessions.csv"
    manifest.write_text("session,location,split\nGates_feb2,gates,val\n")
    r = _import(tmp_path / "release", "--out", tmp_path / "work", "--manifest", manifest)
    assert r.exit_code == 0, r.stderr
    rec = read_ingested(tmp_path / "work" / "Gates_feb2")
    assert (rec.manifest["location"], rec.manifest["split"]) == ("gates", "val")
    assert not (tmp_path / "work" / "Oval_feb3").exists()  # not listed: not imported


def test_frames_table_has_ingest_columns(tmp_path):
    make_session(tmp_path / "release")
    _import(tmp_path / "release", "--out", tmp_path / "work")
    names = pq.read_schema(tmp_path / "work/Plaza_jan10/frames.parquet").names
    ingest_columns = ["frame_index", "t_ns", "file", "jpeg_bytes", "pose_valid", "pose_dt_ns"]
    ingest_columns += ["pose_quality", "world_T_camera", "gravity_world", "gaze_valid"]
    assert set(ingest_columns) | {"depth_file"} <= set(names)
    camera = json.loads((tmp_path / "work/Plaza_jan10/camera.json").read_text())
    assert camera["device_T_cpf_source"].startswith("Aria Gen1 nominal")


@pytest.mark.parametrize("rel", ["/etc/passwd", "../outside.parquet", "shards/x.frames.parquet"])
def test_shards_json_paths_stay_inside_the_dataset(synthetic_dataset, tmp_path, rel):
    import shutil

    ds = tmp_path / "ds"
    shutil.copytree(synthetic_dataset, ds)
    path = ds / "meta" / "shards.json"
    entries = json.loads(path.read_text())
    entries[0]["file"] = rel
    path.write_text(json.dumps(entries))
    r = CliRunner().invoke(main, ["validate", str(ds)])
    assert r.exit_code == 1
    assert len(r.stderr.strip().splitlines()) == 1 and "shards.json" in r.stderr
    assert "Traceback" not in r.output + r.stderr and "passwd: " not in r.stderr
    want = {
        "/etc/passwd": "path '/etc/passwd' is not relative to the dataset folder",
        "../outside.parquet": "path '../outside.parquet' leaves the dataset folder",
        "shards/x.frames.parquet": "shard entry 'shards/x.frames.parquet' is not named",
    }[rel]
    assert want in r.stderr
    from and_dataset.core.errors import InputError
    from and_dataset.loader import ClipDataset

    with pytest.raises(InputError, match="shards.json"):
        ClipDataset(ds, allow_unblurred=True)


def test_shards_json_symlink_out_is_refused(synthetic_dataset, tmp_path):
    import shutil

    ds = tmp_path / "ds"
    shutil.copytree(synthetic_dataset, ds)
    entries = json.loads((ds / "meta" / "shards.json").read_text())
    target = ds / entries[0]["file"]
    outside = tmp_path / "elsewhere.parquet"
    shutil.move(target, outside)
    target.symlink_to(outside)
    r = CliRunner().invoke(main, ["validate", str(ds)])
    assert r.exit_code == 1 and "leads outside" in r.stderr


def test_checkpoints_load_weights_only(tmp_path):
    import random

    import torch

    from and_dataset.core.errors import InputError
    from and_dataset.lookout.train.runs import load_checkpoint

    good = tmp_path / "good.pt"
    state = {
        "model": {"w": torch.arange(3.0)},
        "rng": {
            "torch": torch.get_rng_state(),
            "numpy": np.random.get_state(),
            "python": random.getstate(),
        },  # fmt: skip
        "config": {"train": {"lr": 1e-3, "grid": (1, 2)}},
    }
    torch.save(state, good)
    back = load_checkpoint(good)
    assert torch.equal(back["model"]["w"], state["model"]["w"])
    assert np.array_equal(back["rng"]["numpy"][1], state["rng"]["numpy"][1])
    marker = tmp_path / "marker"

    class Payload:
        def __reduce__(self):
            return (os.system, (f"touch {marker}",))

    evil = tmp_path / "evil.pt"
    torch.save({"model": {}, "x": Payload()}, evil)
    with pytest.raises(InputError, match="GLOBAL posix.system"):
        load_checkpoint(evil)
    assert not marker.exists()


def test_blur_runs_our_detector_over_the_released_frames(tmp_path, fixtures_dir):
    s = make_session(tmp_path / "release", size=256)
    face = Image.open(fixtures_dir / "faces" / "one_face.jpg").convert("RGB").resize((256, 256))
    face.save(s / "rgb_data/undistorted_aa/0_undistorted_256_16.png")
    r = _import(tmp_path / "release", "--out", tmp_path / "work", "--blur")
    assert r.exit_code == 0, r.output + r.stderr
    records = read_blur_records(tmp_path / "work" / "Plaza_jan10")
    assert {r.backend for r in records.values()} == {"centerface"}
    assert records[0].n_boxes >= 1 and records[0].sha256_after != records[0].sha256_before
    assert all(r.raw["upstream"] == "blurred upstream: lookout-release" for r in records.values())
    assert all(r.matches(tmp_path / "work" / "Plaza_jan10") for r in records.values())


def _write_gaze(s: Path) -> None:
    """MPS eye gaze at 20 Hz over the frames' 1.1 s, yaw 0.1 rad more per sample."""
    (s / "eye_gaze").mkdir()
    header = "tracking_timestamp_us,yaw_rads_cpf,pitch_rads_cpf,yaw_low_rads_cpf,"
    header += "pitch_low_rads_cpf,yaw_high_rads_cpf,pitch_high_rads_cpf,depth_m,session_uid"
    rows = [header]
    for k in range(25):
        t_us = (T0_NS + k * 50_000_000) // 1000
        rows.append(f"{t_us},{0.1 * k:.6f},-0.05,0,0,0,0,2.0,abc")
    (s / "eye_gaze" / "general_eye_gaze.csv").write_text("\n".join(rows) + "\n")


def test_eye_gaze_is_read_when_the_session_has_it(tmp_path):
    s = make_session(tmp_path / "release")
    _write_gaze(s)
    r = _import(tmp_path / "release", "--out", tmp_path / "work")
    assert r.exit_code == 0, r.stderr
    assert "eye gaze" not in r.output  # not named as absent
    rec = read_ingested(tmp_path / "work" / "Plaza_jan10")
    assert rec.column("gaze_valid").all()
    assert np.allclose(rec.column("gaze_yaw"), 0.2 * np.arange(N), atol=1e-6)
    assert np.allclose(rec.column("gaze_pitch"), -0.05) and np.allclose(
        rec.column("gaze_depth_m"), 2.0
    )
    assert rec.manifest["counts"]["gaze_valid"] == N


def test_relative_path_rules():
    from and_dataset.core.untrusted import relative_path_problem

    for ok in ("shards/00000.frames.parquet", "points/rec01.parquet", "a/b.c"):
        assert relative_path_problem(ok) is None
    for bad in ("/etc/passwd", "//evil.example/x", "s3://bucket/x", "https://h/x", "a/../../b",
                "..", "C:/x", "a\\b", "~/x", "", None, 3):  # fmt: skip
        assert relative_path_problem(bad) is not None, bad


def test_orientation_check_on_a_real_walk(tmp_path, mps_sample):
    """The real Gen1 MPS sample: its trajectory and gravity, with the camera-rgb extrinsic
    of its own online calibration. Frames stored as the sensor records them (sideways) are
    refused with the turn ingest derives from the calibration (90 degrees clockwise, by the
    central pupil frame, not gravity); the upright camera is accepted."""
    import shutil

    from and_dataset.geometry.camera import turn_R
    from and_dataset.sources.mps import read_online_rgb_calibrations, read_trajectory

    traj_csv = mps_sample / "trajectory" / "closed_loop_trajectory.csv"
    traj = read_trajectory(traj_csv)
    _, calib = read_online_rgb_calibrations(mps_sample / "trajectory" / "online_calibration.jsonl")[
        0
    ]
    device_T_sensor = calib.get_transform_device_camera().to_matrix()
    s = make_session(tmp_path / "release")
    shutil.copy(traj_csv, s / "slam" / "closed_loop_trajectory.csv")
    times = np.linspace(traj.t_ns[0], traj.t_ns[-1], N + 2)[1:-1].astype(np.int64)
    with open(s / "rgb_data" / "rgb_info.pkl", "wb") as fh:
        pickle.dump([(i, int(t)) for i, t in enumerate(times)], fh)
    np.save(s / "rgb_data" / "device_T_rgbcam.npy", device_T_sensor)
    r = _import(tmp_path / "release", "--out", tmp_path / "work")
    assert r.exit_code == 1 and "the frames look turned" in r.stderr
    assert "turned 90 degrees clockwise it is" in r.stderr and "pass --turn 90 " in r.stderr
    upright = device_T_sensor.copy()
    upright[:3, :3] = device_T_sensor[:3, :3] @ turn_R(90)
    np.save(s / "rgb_data" / "device_T_rgbcam.npy", upright)
    r = _import(tmp_path / "release", "--out", tmp_path / "work")
    assert r.exit_code == 0, r.stderr
    rec = read_ingested(tmp_path / "work" / "Plaza_jan10")
    down = rec.world_T_camera[:, :3, 1] @ np.array([0.0, 0.0, -1.0])  # MPS world: Z up
    # measured: 5.4 to 28.7 degrees over the 12 frames (the wearer looks down and around)
    assert down.min() > np.cos(np.radians(35)), np.degrees(np.arccos(down))


@pytest.mark.parametrize("rel", ["https://other.example/x.parquet", "//other.example/x", "../x"])
def test_remote_roots_read_no_other_host(synthetic_dataset, rel):
    import fsspec

    from and_dataset.core.errors import InputError
    from and_dataset.shards.reader import AndDataset

    fs = fsspec.filesystem("memory")
    name = f"hostile_{abs(hash(rel))}"
    for path in synthetic_dataset.rglob("*"):
        if path.is_file():
            fs.pipe_file(
                f"/{name}/{path.relative_to(synthetic_dataset).as_posix()}", path.read_bytes()
            )
    entries = json.loads((synthetic_dataset / "meta" / "shards.json").read_text())
    entries[0]["file"] = rel
    fs.pipe_file(f"/{name}/meta/shards.json", json.dumps(entries).encode())
    with pytest.raises(InputError, match="paths in it must stay inside the dataset"):
        AndDataset(f"memory://{name}")


def test_one_bad_session_does_not_stop_the_others(tmp_path):
    make_session(tmp_path / "release", name="Gates_feb2", drop_png=0)
    make_session(tmp_path / "release", name="Oval_feb3")
    r = _import(tmp_path / "release", "--out", tmp_path / "work")
    assert r.exit_code == 1
    assert "have no PNG (first: 0_undistorted_32_16.png)" in r.stderr
    assert "summary: 1 of 2 sessions imported or complete; failed: Gates_feb2" in r.output
    assert read_ingested(tmp_path / "work" / "Oval_feb3").manifest["location"] == "Oval"
    assert not (tmp_path / "work" / "Gates_feb2").exists()
    assert not list((tmp_path / "work").glob(".*.partial"))


def test_release_to_dataset_and_back(tmp_path):
    """release -> import -> segment -> export -> import: the same frames, poses, gaze,
    camera and points (the export's device is the stored camera)."""
    s = make_session(tmp_path / "release")
    _write_gaze(s)
    assert _import(tmp_path / "release", "--out", tmp_path / "work").exit_code == 0
    clip = ["--past", "2", "--future", "2", "--step", "0.1", "--stride", "0.1", "--quiet"]
    r = CliRunner().invoke(
        main, ["segment", str(tmp_path / "work"), "--out", str(tmp_path / "ds"), *clip]
    )
    assert r.exit_code == 0, r.output + r.stderr
    r = CliRunner().invoke(
        main,
        [
            "export",
            str(tmp_path / "ds"),
            "--format",
            "lookout-release",
            "--out",
            str(tmp_path / "rel2"),
        ],
    )
    assert r.exit_code == 0, r.output + r.stderr
    r = _import(
        tmp_path / "rel2", "--out", tmp_path / "work2", "--manifest", tmp_path / "rel2/sessions.csv"
    )
    assert r.exit_code == 0, r.output + r.stderr
    a, b = (
        read_ingested(tmp_path / "work/Plaza_jan10"),
        read_ingested(tmp_path / "work2/Plaza_jan10"),
    )
    assert np.array_equal(a.frame_index, b.frame_index) and np.array_equal(a.t_ns, b.t_ns)
    assert np.abs(a.world_T_camera - b.world_T_camera).max() < 1e-12
    assert np.abs(a.camera_T_cpf - b.camera_T_cpf).max() < 1e-12
    assert np.allclose(a.K, b.K)
    for col in ("gaze_yaw", "gaze_pitch", "gaze_depth_m"):
        assert np.abs(a.column(col) - b.column(col)).max() < 1e-12, col
    assert b.column("gaze_valid").all()
    assert np.allclose(a.points, b.points)
    assert b.manifest["location"] == "Plaza"


def test_threads_write_the_same_bytes(tmp_path):
    make_session(tmp_path / "release")
    for n in (1, 3):
        r = _import(tmp_path / "release", "--out", tmp_path / f"work{n}", "--threads", n)
        assert r.exit_code == 0, r.stderr
    a, b = tmp_path / "work1/Plaza_jan10", tmp_path / "work3/Plaza_jan10"
    files = sorted(p.relative_to(a) for p in a.rglob("*") if p.suffix in (".jpg", ".png"))
    assert len(files) == 2 * N
    assert all((a / f).read_bytes() == (b / f).read_bytes() for f in files)
    assert pq.read_table(a / "frames.parquet").equals(pq.read_table(b / "frames.parquet"))


def test_rgb_info_as_an_integer_array_is_read(tmp_path):
    s = make_session(tmp_path / "release")
    info = np.array([(i, T0_NS + i * FRAME_DT_NS, 7) for i in range(N)], np.int64)
    with open(s / "rgb_data" / "rgb_info.pkl", "wb") as fh:
        pickle.dump(info, fh)
    r = _import(tmp_path / "release", "--out", tmp_path / "work")
    assert r.exit_code == 0, r.stderr
    assert np.array_equal(read_ingested(tmp_path / "work/Plaza_jan10").t_ns, info[:, 1])


def test_rgb_info_with_float_times_is_refused(tmp_path):
    s = make_session(tmp_path / "release")
    with open(s / "rgb_data" / "rgb_info.pkl", "wb") as fh:
        pickle.dump([(i, T0_NS / 1e9 + i * 0.1) for i in range(N)], fh)
    r = _import(tmp_path / "release", "--out", tmp_path / "work")
    assert r.exit_code == 1
    assert "entry 0: frame_index and capture_timestamp_ns must be integers, got int and float" in (
        r.stderr
    )


def test_intrinsics_against_the_frames(tmp_path):
    from and_dataset.core.errors import InputError
    from and_dataset.interop.release import check_intrinsics, read_intrinsics

    K = np.array([[243.0, 0, 255.5], [0, 243.0, 255.5], [0, 0, 1]])
    assert check_intrinsics(K, 512, 512, 243.0, "K") == []  # the release's camera: silent
    notes = check_intrinsics(
        K * [[1], [1], [1]] + [[0, 0, 40], [0, 0, 0], [0, 0, 0]], 512, 512, 150.0, "K"
    )
    assert "focal length 243 px differs from the 150 in the file names" in notes
    assert "principal point (295.5, 255.5) is off the 512x512 centre" in notes
    with pytest.raises(
        InputError, match=r"principal point \(255.5, 255.5\) lies outside the 128x128"
    ):
        check_intrinsics(K, 128, 128, 243.0, "K")
    skewed = K.copy()
    skewed[0, 1] = 0.5
    np.save(tmp_path / "K.npy", skewed)
    with pytest.raises(InputError, match=r"not pinhole intrinsics"):
        read_intrinsics(tmp_path / "K.npy")
    np.save(tmp_path / "K.npy", np.eye(5))
    with pytest.raises(InputError, match=r"has shape \(5, 5\), expected 3x3 or 4x4"):
        read_intrinsics(tmp_path / "K.npy")


def test_a_file_given_for_root_or_a_folder_for_manifest_is_named(tmp_path):
    """Before: "release folder not found" / "session manifest not found" for paths that
    exist."""
    root = tmp_path / "release"
    make_session(root, "Plaza_jan10")
    afile = tmp_path / "mk.py"
    afile.write_text("x")
    r = _import(afile, "--out", tmp_path / "W")
    assert (
        r.exit_code == 1 and r.output.strip() == f"error: {afile}: is a file, not a release folder"
    )
    r = _import(root, "--out", tmp_path / "W", "--manifest", tmp_path)
    assert r.exit_code == 1, r.output
    assert r.output.strip() == f"error: {tmp_path}: is a folder, not a session manifest"
