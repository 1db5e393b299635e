"""``and-train viz``: known positions land on the pixels the documented maps give (top view:
u = (p.e1 - lo0) scale, v = (H - 1) - (p.e2 - lo1) scale; frame: the pinhole K), the
height map colours the right cell, and the roll-out video holds one frame per clip."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner

from and_cli.train import main
from and_dataset.viz import trajectories as tr
from and_dataset.viz.predictions import VIZ
from conftest import assert_overwrite_keeps_users_files

CANON_CAMERA = np.diag([-1.0, -1.0, 1.0])  # camera X right = -X, Y down = -Y, Z ahead


def _poses(xyz) -> np.ndarray:
    T = np.tile(np.eye(4), (len(xyz), 1, 1))
    T[:, :3, :3] = CANON_CAMERA
    T[:, :3, 3] = xyz
    return T


def _colour(level: int, cmap: int) -> np.ndarray:
    return cv2.applyColorMap(np.array([[level]], np.uint8), cmap)[0, 0]


def _centroid(img: np.ndarray, bgr: np.ndarray) -> tuple[np.ndarray, int]:
    v, u = np.nonzero(np.all(img == bgr, axis=2))
    return np.array([u.mean(), v.mean()]) if len(u) else np.array([np.nan, np.nan]), len(u)


def test_birdseye_puts_each_step_and_height_where_the_map_says():
    past = _poses([[0.0, 0, -1.0], [0.0, 0, -0.5], [0.0, 0, 0.0]])
    pred = _poses([[0.8, 0, 1.0], [-1.2, 0, 2.5], [0.3, 0, 4.0]])  # x left, z ahead (m)
    view = tr.canonical_view(np.concatenate([past, pred]))
    m = view.as_json()
    lo, s, H = m["lo"], m["scale_px_per_m"], m["height"]
    cell, ppc = view.cell_m, view.px_per_cell
    # Ground points 1.6 m under the head, one column 1.2 m high at the centre of cell (7, 9).
    gx, gy = 7, 9
    col = [-(lo[0] + (gx + 0.5) * cell), -0.4, lo[1] + (gy + 0.5) * cell]
    ground = np.stack(np.meshgrid(np.arange(-2, 2, 0.5), [-1.6], np.arange(5, 7, 0.5)), -1)
    pts = np.concatenate([ground.reshape(-1, 3), [col]])
    person = np.array([[2.0, -0.5, 1.0]])  # 2 m to the left, 1 m ahead
    img = tr.clip_birdseye(pts, past, None, pred, people_canon=person, view=view)
    got, n = _centroid(img, np.array(tr.PEOPLE))
    assert (
        n >= 5
        and np.abs(got - np.round([(-2.0 - lo[0]) * s, (H - 1) - (1.0 - lo[1]) * s])).max() <= 0.5
    )
    for k, p in enumerate(pred[:, :3, 3]):
        want = np.array([(-p[0] - lo[0]) * s, (H - 1) - (p[2] - lo[1]) * s])  # e1 = -X, e2 = Z
        got, n = _centroid(img, _colour(round(255 * k / 2), cv2.COLORMAP_AUTUMN))
        assert n >= 9, f"step {k}: {n} pixels of its colour"
        assert np.abs(got - np.round(want)).max() <= 0.5, (k, got, want)
    rows = slice(H - (gy + 1) * ppc, H - gy * ppc)
    block = img[rows, gx * ppc : (gx + 1) * ppc].reshape(-1, 3)
    level = round(1.2 / 3.0 * 255)  # 1.2 m above the ground (5th percentile), 0..3 m scale
    assert np.all(block == _colour(level, cv2.COLORMAP_VIRIDIS))


@pytest.mark.parametrize("enlarge", [False, True])
def test_frame_overlay_projects_the_future_onto_the_ground(enlarge):
    """A 200 x 160 frame, f = 100 px: a step at (x, z) lands at u = 99.5 - 100 x / z,
    v = 79.5 + 100 * 1.5 / z (ground 1.5 m below the head); enlarged 3x: s f, s (c + .5) - .5."""
    K = np.array([[100.0, 0, 99.5], [0, 100.0, 79.5], [0, 0, 1]])
    rgb = np.zeros((160, 200, 3), np.uint8)
    past = _poses([[0.0, 0, -0.5], [0.0, 0, 0.0]])
    pred = _poses([[0.0, 0.0, 2.0], [0.5, 0.0, 3.0]])
    size = 480 if enlarge else 0
    img = tr.frame_overlay(rgb, K, past, None, pred, -1.5, min_size=size, key=False)
    f = 3.0 if enlarge else 1.0
    assert img.shape[:2] == (round(160 * f), round(200 * f))
    for k, (x, _, z) in enumerate(pred[:, :3, 3]):
        u, v = 100 * -x / z + 99.5, 100 * 1.5 / z + 79.5
        want = np.array([f * (u + 0.5) - 0.5, f * (v + 0.5) - 0.5])
        got, n = _centroid(img, _colour(255 * k, cv2.COLORMAP_AUTUMN))
        assert n >= 9 and np.abs(got - np.round(want)).max() <= 0.5, (k, got, want)


def _eval_parquet(data, tmp_path):
    from and_dataset.lookout.evaluate.evaluation import EvalSet, evaluate, make_predictor
    from and_dataset.lookout.evaluate.report import predictions_table

    es = EvalSet(data, "train")
    result = evaluate(es, [make_predictor("lin_ext", es)], progress=False)
    path = tmp_path / "lin_ext.parquet"
    pq.write_table(predictions_table(result, "lin_ext"), path)
    return path, es


def test_viz_cli_pictures_grid_and_video(train_dataset, tmp_path):
    path, es = _eval_parquet(train_dataset, tmp_path)
    out = tmp_path / "viz"
    args = ["viz", "--data", str(train_dataset), "--split", "train", "--out", str(out)]
    args += ["--predictions", str(path), "--clips", "3", "--allow-unblurred"]
    r = CliRunner().invoke(main, args)
    assert r.exit_code == 0, r.output
    info = json.loads((out / "viz.json").read_text())
    assert info["format"] == "and-viz" and len(info["clips"]) == 3
    for c in info["clips"]:
        assert cv2.imread(str(out / c["bev"])) is not None
        assert cv2.imread(str(out / c["frame"])).shape[0] >= 480
    grid = cv2.imread(str(out / "grid.png"))
    assert grid.shape[0] > 2 * 360  # two rows of examples
    rid = info["video"]["recording_id"]
    cap = cv2.VideoCapture(str(out / info["video"]["file"]))
    frames = []
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        frames.append(frame)
    assert len(frames) == es.recording_id.count(rid) == info["video"]["frames"]
    assert frames[0].shape[0] == 480 and np.abs(frames[0].astype(int) - frames[-1]).mean() > 1
    again = CliRunner().invoke(main, args)
    assert again.exit_code == 1 and "already here; use --overwrite" in again.output
    r = CliRunner().invoke(main, args + ["--overwrite", "--method", "const_vel"])
    assert r.exit_code == 1 and "give the eval folder, or one alone" in r.output
    folder = tmp_path / "eval"
    (folder / "predictions").mkdir(parents=True)
    path.rename(folder / "predictions" / path.name)
    by_name = [a if a != str(path) else str(folder) for a in args] + ["--overwrite"]
    r = CliRunner().invoke(main, by_name + ["--method", "const_vel", "--video", "none"])
    assert (
        r.exit_code == 1 and "no predictions of method 'const_vel' here (has: lin_ext)" in r.output
    )
    r = CliRunner().invoke(main, by_name + ["--method", "lin_ext", "--video", "none"])
    assert r.exit_code == 0, r.output
    assert json.loads((out / "viz.json").read_text())["method"] == "lin_ext"
    rerun = by_name + ["--method", "lin_ext", "--clips", "1", "--video", "none"]
    assert_overwrite_keeps_users_files(lambda: CliRunner().invoke(main, rerun), out, VIZ)
    for mine in ("bev/mine.png", "frame/mine.png", "mine.mp4"):  # the names viz gives, not its own
        (out / mine).write_text("the user's")
        r = CliRunner().invoke(main, rerun)
        assert r.exit_code == 1 and f"holds {mine}, which this toolkit did not" in r.output
        assert (out / mine).read_text() == "the user's"
        (out / mine).unlink()


def test_viz_cli_computes_a_method_without_video(train_dataset, tmp_path):
    out = tmp_path / "viz"
    args = ["viz", "--data", str(train_dataset), "--split", "train", "--out", str(out)]
    args += ["--method", "const_vel", "--clips", "2", "--video", "none", "--allow-unblurred"]
    r = CliRunner().invoke(main, args)
    assert r.exit_code == 0, r.output
    info = json.loads((out / "viz.json").read_text())
    assert "video" not in info and not list(out.glob("*.mp4"))
    assert [c["clip_id"] for c in info["clips"]] == ["synth_seed1/000000", "synth_seed1/000096"]


def test_frame_overlay_draws_the_next_steps_frustum():
    """Next camera 0.3 m ahead, same heading, corners at 0.3 m: seen from 0.6 m the frame's
    outline halves about the centre (u 49.5..149.5, v 39.5..119.5); row 80 crosses its two
    sides and, at the centre, the lines from the camera centre to the corners."""
    K = np.array([[100.0, 0, 99.5], [0, 100.0, 79.5], [0, 0, 1]])
    rgb = np.zeros((160, 200, 3), np.uint8)
    past = _poses([[0.0, 0, -0.5], [0.0, 0, 0.0]])
    pred = _poses([[0.0, 0.0, 0.3], [0.0, 0.0, 0.6]])
    img = tr.frame_overlay(rgb, K, past, None, pred, -1.5, frustum_m=0.3, min_size=0)
    red = img[80, :, 2].astype(int)
    lit = np.flatnonzero(red > 40)
    groups = np.split(lit, np.flatnonzero(np.diff(lit) > 3) + 1)
    centres = [float(np.average(g, weights=red[g])) for g in groups]
    np.testing.assert_allclose(centres, [49.5, 99.5, 149.5], atol=1.0)
    cols = img[:, 149, 2].astype(int) + img[:, 150, 2]
    assert np.flatnonzero(cols > 40).min() == pytest.approx(39.5, abs=1.5)
    assert np.flatnonzero(cols > 40).max() == pytest.approx(119.5, abs=1.5)
