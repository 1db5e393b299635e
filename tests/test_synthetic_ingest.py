"""Synthetic recordings through the real ingest path: pixels, intrinsics and poses agree.

One synthetic recording (a walk to a marked road, stopping at the kerb to look) is read by
``and_dataset.sources.folder`` and ingested by ``ingest_recording`` like any recording;
its exact scene geometry is then found again in the ingested (upright, pinhole) frames.
"""

from __future__ import annotations

import cv2
import numpy as np
import pyarrow.parquet as pq
import pytest
from scipy.ndimage import map_coordinates
from scipy.spatial import cKDTree

from and_dataset import synthetic as S
from and_dataset.geometry.camera import R_CAM_CW90, Pinhole
from and_dataset.geometry.se3 import inverse, transform_points
from and_dataset.ingest.ingested import read_ingested
from and_dataset.ingest.pointcloud import PointFilterConfig, confidence_mask
from and_dataset.ingest.recording import IngestConfig, ingest_recording
from and_dataset.sources.folder import open_synthetic_recording
from and_dataset.synthetic import SceneOptions
from and_dataset.synthetic.primitives import GROUND_ID, people_state, primitives_at
from and_dataset.synthetic.raycast import cast, cast_culled
from and_dataset.synthetic.render import fisheye_from_dict

# A 12 s walk in a short street: a road at x = 12..18 m, reached after about 9 s.
OPTS = S.SynthOptions(
    seed=21,
    duration_s=12.0,
    image_size=512,
    frame_stride=10,
    antialias=2,
    scene=SceneOptions(length_m=30.0, block_m=12.0, road_width_m=6.0),
)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("synth_ingest")
    synth = S.synthesize(tmp / "synth", OPTS, progress=False)
    rec = open_synthetic_recording(synth.path)
    # f = 150 (not the default 243): the wider view holds the paving corners and zebra
    # edges these checks measure, and the fisheye's black border.
    cfg = IngestConfig(focal=150.0)
    result = ingest_recording(rec, tmp / "work", cfg, progress=False)
    return S.build_world(OPTS), rec, read_ingested(result.path), synth.path


def _prims(world, t_ns):
    state = people_state(world.scene.people, float(world.walk_time(t_ns)))
    return primitives_at(world.scene, state)


def _ground_visible(world, prims, origin, xyz):
    """Whether each ground point is the first thing seen along its ray from ``origin``."""
    d = xyz - origin
    dist = np.linalg.norm(d, axis=1)
    t, pid = cast(prims, origin, np.ascontiguousarray((d / dist[:, None]).T, np.float32))
    return (pid == GROUND_ID) & (np.abs(t - dist) < 0.01)


def _pixels_see_ground(prims, world_T_cam, pinhole: Pinhole, uv):
    """Whether the ray through each pinhole pixel ``uv`` (N, 2) first meets the ground."""
    rays = np.stack(
        [
            (uv[:, 0] - pinhole.cx) / pinhole.fx,
            (uv[:, 1] - pinhole.cy) / pinhole.fy,
            np.ones(len(uv)),
        ],
        1,
    )
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    d = rays @ world_T_cam[:3, :3].T
    _, pid = cast_culled(prims, world_T_cam[:3, 3], np.ascontiguousarray(d.T, np.float32))
    return pid == GROUND_ID


def _window_sees_ground(prims, world_T_cam, pinhole, centres, half: int):
    """Whether every pixel of the (2 half + 1)^2 window around each centre sees the ground."""
    offs = np.stack(np.meshgrid(np.arange(-half, half + 1), np.arange(-half, half + 1)), -1)
    offs = offs.reshape(-1, 2)
    uv = (np.round(centres)[:, None, :] + offs[None]).reshape(-1, 2)
    return _pixels_see_ground(prims, world_T_cam, pinhole, uv).reshape(len(centres), -1).all(1)


def _rot4(R3):
    T = np.eye(4)
    T[:3, :3] = R3
    return T


def test_ingested_poses_and_frames_are_the_ground_truth(run):
    world, rec, ing, root = run
    gt = pq.read_table(root / "ground_truth/frames.parquet")
    assert np.array_equal(ing.frame_index, gt["index"].to_numpy())
    assert np.array_equal(ing.t_ns, gt["t_ns"].to_numpy())
    assert ing.pose_valid.all()
    gt_T = np.array(gt["world_T_camera"].to_pylist()).reshape(-1, 4, 4)
    # Ingested frames are upright: their camera is the RGB camera turned 90 degrees.
    np.testing.assert_allclose(ing.world_T_camera, gt_T @ _rot4(R_CAM_CW90), rtol=0, atol=1e-12)
    np.testing.assert_allclose(ing.gravity_world, [[0.0, 0.0, -9.81]] * len(ing))
    # The CPF (the walker's head, ground truth) seen from every stored camera.
    gt_cpf = np.array(gt["world_T_cpf"].to_pylist()).reshape(-1, 4, 4)
    camera_T_cpf = inverse(ing.world_T_camera) @ gt_cpf
    np.testing.assert_allclose(camera_T_cpf, [ing.camera_T_cpf] * len(ing), rtol=0, atol=1e-9)
    np.testing.assert_allclose(ing.device_T_cpf, world.device_T_cpf, rtol=0, atol=0)


def _corner_errors(world, ing, pinhole: Pinhole):
    """Reprojection error of visible checkerboard-paving corners: the projection of each
    exact 3D corner against the corner found in the ingested image (cornerSubPix)."""
    tile = world.scene.options.tile_m
    roads = world.scene.roads
    errors = []
    for i in range(len(ing)):
        gray = cv2.cvtColor(ing.image(i), cv2.COLOR_RGB2GRAY)
        world_T_cam = ing.world_T_camera[i]
        o = world_T_cam[:3, 3]
        gx, gy = np.meshgrid(
            np.arange(np.floor((o[0] - 3) / tile), np.ceil((o[0] + 7) / tile)) * tile,
            np.arange(-3.0, 3.01, tile),
        )
        P = np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], 1)
        on_road = ((P[:, :1] > roads[:, 0] - tile) & (P[:, :1] < roads[:, 1] + tile)).any(1)
        P = P[~on_road & (np.linalg.norm(P - o, axis=1) < 6.0)]
        cam = transform_points(inverse(world_T_cam), P)
        P, cam = P[cam[:, 2] > 0.3], cam[cam[:, 2] > 0.3]
        uv = pinhole.project(cam)
        # Tiles at least 10 px on a side, so that the 9x9 search window sees one corner, and
        # grid lines at least 35 degrees apart (a flat X is ill-defined along its arms).
        inv = inverse(world_T_cam)
        a = pinhole.project(transform_points(inv, P + [tile, 0, 0])) - uv
        b = pinhole.project(transform_points(inv, P + [0, tile, 0])) - uv
        side = np.minimum(np.linalg.norm(a, axis=1), np.linalg.norm(b, axis=1))
        cos = np.abs(np.sum(a * b, axis=1)) / np.maximum(
            np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1), 1e-9
        )
        angle_ok = cos < np.cos(np.radians(35))
        W, H = pinhole.width, pinhole.height
        ok = (side >= 10) & angle_ok & (uv[:, 0] > 11) & (uv[:, 0] < W - 12)
        ok &= (uv[:, 1] > 11) & (uv[:, 1] < H - 12)
        prims = _prims(world, ing.t_ns[i])
        # The corner and the four tiles around it are unoccluded.
        for dx in (-tile / 2, tile / 2):
            for dy in (-tile / 2, tile / 2):
                ok &= _ground_visible(world, prims, o, P + [dx, dy, 0.0])
        ok &= _ground_visible(world, prims, o, P)
        # Nothing but paving in the search window (people, kerbs, bases of pillars).
        ok[ok] = _window_sees_ground(prims, world_T_cam, ing.pinhole, uv[ok], 6)
        for k in np.flatnonzero(ok):
            u, v = np.round(uv[k]).astype(int)
            if gray[v - 10 : v + 11, u - 10 : u + 11].min() < 3:  # outside the fisheye's view
                continue
            start = uv[k].astype(np.float32).reshape(1, 1, 2)
            found = cv2.cornerSubPix(
                gray,
                start.copy(),
                (4, 4),
                (-1, -1),
                (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 50, 0.001),
            )
            errors.append(float(np.linalg.norm(found.reshape(2) - uv[k])))
    return np.array(errors)


def test_scene_corners_reproject_onto_the_rendered_corners(run, record_property):
    world, _, ing, _ = run
    errors = _corner_errors(world, ing, ing.pinhole)
    record_property(
        "corner_reprojection_px",
        {"n": len(errors), "median": float(np.median(errors)), "max": float(errors.max())},
    )
    print(
        f"corners: n={len(errors)} median={np.median(errors):.3f} px "
        f"p95={np.percentile(errors, 95):.3f} px max={errors.max():.3f} px"
    )
    assert len(errors) >= 100
    assert errors.max() < 1.0
    assert np.median(errors) < 0.4
    # The check has power: intrinsics off by 2 px are seen as such.
    p = ing.pinhole
    shifted = Pinhole(p.width, p.height, p.fx, p.fy, p.cx + 2.0, p.cy)
    assert np.median(_corner_errors(world, ing, shifted)) > 1.5


def _edge_points(gray, project, P, visible):
    """Sub-pixel positions of the intensity step across the projected line, at each sample
    of the 3D segment ``P`` where ``visible`` (profile +-2.5 px along the normal)."""
    uv = project(P)
    H, W = gray.shape
    out = []
    for k in range(1, len(P) - 1):
        if not visible[k] or not (8 < uv[k, 0] < W - 9 and 8 < uv[k, 1] < H - 9):
            continue
        tangent = uv[k + 1] - uv[k - 1]
        normal = np.array([-tangent[1], tangent[0]]) / np.linalg.norm(tangent)
        steps = np.arange(-2.5, 2.51, 0.25)
        at = uv[k][None] + steps[:, None] * normal[None]
        profile = map_coordinates(gray.astype(np.float64), [at[:, 1], at[:, 0]], order=1)
        if profile.min() < 3:  # outside the fisheye's view
            continue
        # The step's position: where the profile crosses halfway between its two sides.
        low, high = profile[:3].mean(), profile[-3:].mean()
        if abs(high - low) < 20:
            continue
        level = (low + high) / 2
        above = (profile > level) if high > low else (profile < level)
        m = int(np.argmax(above))
        if m == 0 or not above[m:].all():
            continue  # not one clean step
        frac = (level - profile[m - 1]) / (profile[m] - profile[m - 1])
        out.append(uv[k] + (steps[m - 1] + 0.25 * frac) * normal)
    return np.array(out).reshape(-1, 2)


def _projector(camera, world_T_cam):
    """World points (N, 3) to the pixels of ``camera`` (pinhole or fisheye) at that pose."""
    cam_T_world = inverse(world_T_cam)
    return lambda xyz: camera.project(transform_points(cam_T_world, xyz))


def _line_residuals(points):
    centred = points - points.mean(axis=0)
    normal = np.linalg.svd(centred)[2][1]
    return centred @ normal


def test_straight_scene_edges_stay_straight_after_undistortion(run, record_property):
    """Zebra-stripe edges (straight 4 m lines on the road) are straight in the ingested
    frames, while the same edges in the raw fisheye frames are visibly curved."""
    world, rec, ing, _ = run
    camera = fisheye_from_dict(world.calibration)
    x0 = world.scene.roads[0, 0]
    worst, raw_worst, n_edges = 0.0, 0.0, 0
    rms = []
    for i in range(len(ing)):
        world_T_cam = ing.world_T_camera[i]
        o = world_T_cam[:3, 3]
        if not 0.0 < x0 - o[0] < 3.0:  # standing at the kerb
            continue
        gray = cv2.cvtColor(ing.image(i), cv2.COLOR_RGB2GRAY)
        raw = cv2.cvtColor(rec.frames.decode(int(ing.frame_index[i])), cv2.COLOR_RGB2GRAY)
        raw_T_cam = world_T_cam @ _rot4(R_CAM_CW90.T)  # the sensor-oriented camera
        prims = _prims(world, ing.t_ns[i])
        for xe in x0 + 0.5 + 0.5 * np.arange(5):  # stripe edges, 0.5 m apart
            ys = np.linspace(-1.8, 1.8, 80)  # the stripes end at +-2 m
            P = np.stack([np.full_like(ys, xe), ys, np.zeros_like(ys)], 1)
            visible = _ground_visible(world, prims, o, P)
            # ... with nothing but road in the 7x7 pixels around (no person's foot).
            uv_pin = ing.pinhole.project(transform_points(inverse(world_T_cam), P))
            inside = (uv_pin > 8).all(1) & (
                uv_pin < np.array([ing.pinhole.width, ing.pinhole.height]) - 9
            ).all(1)
            visible &= inside
            visible[visible] = _window_sees_ground(
                prims, world_T_cam, ing.pinhole, uv_pin[visible], 3
            )
            pin = _edge_points(gray, _projector(ing.pinhole, world_T_cam), P, visible)
            fish = _edge_points(raw, _projector(camera, raw_T_cam), P, visible)
            if len(pin) < 20 or np.linalg.norm(pin[-1] - pin[0]) < 100:
                continue  # short in the image: too little to bend
            r = _line_residuals(pin)
            worst = max(worst, float(np.abs(r).max()))
            rms.append(float(r.std()))
            raw_worst = max(raw_worst, float(np.abs(_line_residuals(fish)).max()))
            n_edges += 1
    record_property("edge_straightness_px", {"edges": n_edges, "max": worst, "raw_max": raw_worst})
    print(
        f"edges: n={n_edges} rms max={max(rms):.3f} px, max={worst:.3f} px; "
        f"raw fisheye max={raw_worst:.2f} px"
    )
    assert n_edges >= 8
    assert max(rms) < 0.25 and worst < 1.0
    assert raw_worst > 4.0


def test_point_filter_removes_outliers_and_keeps_the_surface(run, record_property):
    """The ingest point filter (MPS confidence thresholds, then open3d statistical outlier
    removal) against the generator's labels of each point."""
    _, rec, ing, root = run
    gt = pq.read_table(root / "ground_truth/points.parquet")
    outlier = gt["outlier"].to_numpy()
    error = gt["error_m"].to_numpy()
    assert len(outlier) == len(rec.points.xyz_world)
    tree = cKDTree(rec.points.xyz_world)
    dist, idx = tree.query(ing.points.astype(np.float64))
    assert dist.max() < 1e-5  # every kept point is an input point
    kept = np.zeros(len(outlier), bool)
    kept[idx] = True
    confident = confidence_mask(rec.points, PointFilterConfig())
    surface = ~outlier
    rates = {
        "outliers_removed": 1 - kept[outlier].mean(),
        "surface_kept": kept[surface].mean(),
        "confident_surface_kept": kept[surface & confident].mean(),
        "confident_outliers_removed": 1 - kept[outlier & confident].mean(),
        "outlier_share_in": outlier.mean(),
        "outlier_share_out": outlier[kept].mean(),
    }
    record_property("point_filter", rates)
    print("points: " + ", ".join(f"{k}={v:.3f}" for k, v in rates.items()))
    assert outlier.sum() > 200 and surface.sum() > 5000
    assert rates["outliers_removed"] > 0.85
    # The outlier removal keeps the surface that passed the confidence thresholds ...
    assert rates["confident_surface_kept"] > 0.9
    # ... and the cloud that comes out is cleaner than what went in.
    assert rates["outlier_share_out"] < rates["outlier_share_in"]
    assert np.percentile(error[kept & surface], 95) < 0.1


def test_clips_of_a_synthetic_walk_carry_its_exact_motion(tmp_path):
    """Long enough for the paper's clips (16 frames, dilation 6: 91 stream frames): only the
    frames clips use are rendered, ingested and cut; each clip's canonical poses are the
    ground-truth head motion (Y up against gravity, Z the heading, metric)."""
    from and_dataset.clips.segment import BlurState, ClipConfig, cut_clips, recording_frames

    opts = S.SynthOptions(seed=8, duration_s=6.0, image_size=128, frame_stride=6)
    synth = S.synthesize(tmp_path / "synth", opts, progress=False)
    rec = open_synthetic_recording(synth.path)
    assert np.array_equal(rec.frames.indices, np.arange(0, 120, 6))  # 6 s at 20 fps
    cfg = IngestConfig(width=128, height=128, focal=37.5, every_s=0.3)
    ing = read_ingested(ingest_recording(rec, tmp_path / "work", cfg, progress=False).path)
    none_blurred = BlurState(np.zeros(len(ing), bool), {}, {}, {}, {})
    frames = recording_frames(ing, ClipConfig())
    clips, drops = cut_clips(ing, ClipConfig(), frames, none_blurred, allow_unblurred=True)
    assert len(clips) == 5 and sum(drops.values()) == 0  # starts 0, 6, ..., 24
    gt = pq.read_table(synth.path / "ground_truth/frames.parquet")
    gt_index = gt["index"].to_numpy()
    gt_T = np.array(gt["world_T_camera"].to_pylist()).reshape(-1, 4, 4) @ _rot4(R_CAM_CW90)
    speed = gt["speed_mps"].to_numpy()
    walking = 0
    for clip in clips:
        assert len(clip.frame_indices) == 16 and np.all(np.diff(clip.frame_indices) == 6)
        rows = np.searchsorted(gt_index, clip.frame_indices)
        world_T_cam = gt_T[rows]
        anchor = world_T_cam[7]
        # Origin at the head of the last past frame, Z its heading: its view has no X part.
        np.testing.assert_allclose(clip.canon_T_camera[7, :3, 3], 0.0, atol=1e-12)
        assert abs(clip.canon_T_camera[7, 0, 2]) < 1e-12 and clip.canon_T_camera[7, 2, 2] > 0.9
        # Y is up: canonical heights are world height differences.
        dz = world_T_cam[:, 2, 3] - anchor[2, 3]
        np.testing.assert_allclose(clip.canon_T_camera[:, 1, 3], dz, atol=1e-9)
        # Distances are metric: canonical displacements equal the world ones.
        np.testing.assert_allclose(
            np.linalg.norm(clip.canon_T_camera[:, :3, 3], axis=1),
            np.linalg.norm(world_T_cam[:, :3, 3] - anchor[:3, 3], axis=1),
            atol=1e-9,
        )
        # The goal lies ahead of the walker, about as far as its speed carried it.
        goal = clip.goal
        expected = speed[rows[8:]].mean() * 8 * 6 / 20
        if expected > 0.5:
            assert goal[2] > 0 and abs(np.hypot(goal[0], goal[2]) - expected) < 0.35 * expected
            walking += 1
    assert walking >= 3
