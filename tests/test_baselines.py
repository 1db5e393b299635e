"""Training-free baselines: exact on the motions they model; A* around walls."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import expm
from scipy.spatial.transform import Rotation

from and_dataset.core.errors import AndError
from and_dataset.geometry.se3 import make_T
from and_dataset.lookout.evaluate import astar, baselines

DT_NS = 300_000_000  # the clip step, 0.3 s
T_NS = np.arange(-7, 9) * DT_NS + 5_000_000_000  # 8 past (last at index 7) + 8 future
# The canonical camera at the anchor is a half turn about Z (X right, Y down vs X left, Y up).
R_ANCHOR = np.diag([-1.0, -1.0, 1.0]) @ Rotation.from_rotvec([0.1, 0.05, 0.0]).as_matrix()


def constant_velocity_track(v=(0.3, 0.02, 1.3), w=(0.02, 0.4, -0.05)) -> np.ndarray:
    """Poses (16, 4, 4): translation linear in time, rotation at a constant rate (rad/s)."""
    s = (T_NS - T_NS[7]) * 1e-9
    R = R_ANCHOR[None] @ Rotation.from_rotvec(s[:, None] * np.asarray(w)).as_matrix()
    return make_T(R, s[:, None] * np.asarray(v))


def split(track):
    return track[:8], T_NS[:8], T_NS[8:], track[8:]


def test_const_vel_is_exact_on_constant_linear_and_angular_velocity():
    past, tp, tf, future = split(constant_velocity_track())
    pred = baselines.const_vel(past, tp, tf)
    assert pred.shape == (8, 4, 4)
    assert np.abs(pred - future).max() < 1e-9


def test_const_vel_twist_is_exact_on_a_circle():
    # Constant body twist: forward 1.2 m/s while turning 0.5 rad/s about the up axis
    # (camera -Y): a circle, which the separate linear extrapolation cannot follow.
    xi = np.zeros((4, 4))
    xi[:3, :3] = np.array([[0, 0, -0.5], [0, 0, 0], [0.5, 0, 0]]) * -1  # about camera Y
    xi[2, 3] = 1.2
    s = (T_NS - T_NS[7]) * 1e-9
    track = np.stack([make_T(R_ANCHOR, np.zeros(3)) @ expm(k * xi) for k in s])
    past, tp, tf, future = split(track)
    assert np.abs(baselines.const_vel(past, tp, tf, twist=True) - future).max() < 1e-9
    assert np.abs(baselines.const_vel(past, tp, tf)[:, :3, 3] - future[:, :3, 3]).max() > 0.1


def test_const_vel_error_under_constant_acceleration():
    # x = a tau^2 / 2: the last step's velocity is -a dt / 2, so the error at future step k
    # (tau = k dt) is a dt^2 (k^2 + k) / 2.
    a, dt = 0.8, 0.3
    tau = (T_NS - T_NS[7]) * 1e-9
    track = make_T(np.repeat(R_ANCHOR[None], 16, 0), np.stack([0.5 * a * tau**2, 0 * tau, tau], 1))
    past, tp, tf, future = split(track)
    err = baselines.const_vel(past, tp, tf)[:, 0, 3] - future[:, 0, 3]
    k = np.arange(1, 9)
    assert err == pytest.approx(-a * dt**2 * (k**2 + k) / 2)


def test_lin_ext_is_exact_on_a_linear_track_and_fits_least_squares():
    past, tp, tf, future = split(constant_velocity_track())
    assert np.abs(baselines.lin_ext(past, tp, tf) - future).max() < 1e-9
    # A noisy past: the translation is numpy's degree-1 polyfit, extrapolated.
    rng = np.random.default_rng(0)
    noisy = past.copy()
    noisy[:, :3, 3] += rng.normal(0, 0.05, (8, 3))
    pred = baselines.lin_ext(noisy, tp, tf)
    x, xf = (tp - tp[-1]) * 1e-9, (tf - tp[-1]) * 1e-9
    for d in range(3):
        assert pred[:, d, 3] == pytest.approx(np.polyval(np.polyfit(x, noisy[:, d, 3], 1), xf))


def test_gt_is_the_future_and_bad_input_is_refused():
    past, tp, tf, future = split(constant_velocity_track())
    assert np.array_equal(baselines.gt_future(future), future)
    with pytest.raises(AndError, match="at least 2"):
        baselines.const_vel(past[-1:], tp[-1:], tf)
    with pytest.raises(AndError, match="increase"):
        baselines.lin_ext(past, tp[::-1], tf)


def test_line_to_goal_walks_at_a_steady_pace_in_time():
    """Future times 0.3, 0.6, 1.5 and 2.4 s after the last past one: the head is 1/8, 2/8,
    5/8 and all of the way to the goal; the rotations are Lin_Ext's; a goal row."""
    from and_dataset.lookout.evaluate.evaluation import make_predictor

    past, tp, _, _ = split(constant_velocity_track())
    start = past[-1, :3, 3]
    tf = tp[-1] + np.array([300, 600, 1500, 2400]) * 1_000_000
    goal = start + np.array([0.8, -0.16, 3.2])
    pred = baselines.line_to_goal(past, tp, tf, goal)
    want = start + np.array(
        [[0.1, -0.02, 0.4], [0.2, -0.04, 0.8], [0.5, -0.1, 2.0], [0.8, -0.16, 3.2]]
    )
    np.testing.assert_allclose(pred[:, :3, 3], want, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(pred[:, :3, :3], baselines.lin_ext(past, tp, tf)[:, :3, :3])
    assert make_predictor("line_goal", None).uses_goal
    with pytest.raises(AndError, match="after the last past time"):
        baselines.line_to_goal(past, tp, tp[-1:], goal)


def wall(x0=-1.5, x1=1.5, z=2.0, y=(-1.0, 0.2)) -> np.ndarray:
    """Points of a wall across the walk: X in [x0, x1] at depth z, Y (up) in y."""
    xs, ys = np.meshgrid(np.arange(x0, x1 + 1e-9, 0.05), np.arange(y[0], y[1] + 1e-9, 0.1))
    return np.stack([xs.ravel(), ys.ravel(), np.full(xs.size, z)], 1)


def test_astar_goes_around_a_wall():
    cfg = astar.AStarConfig()
    res = astar.plan(wall(), [0.0, 0.0], [0.0, 4.0], cfg)
    assert res.reachable
    assert np.allclose(res.xz[0], [0, 0]) and np.allclose(res.xz[-1], [0, 4])
    # It passes the body's radius (0.25 m) beyond an end of the wall, and every step is free.
    at_wall = res.xz[np.abs(res.xz[:, 1] - 2.0) < 0.1]
    assert len(at_wall) and np.all(np.abs(at_wall[:, 0]) >= 1.75 - 1e-9)
    obs = astar.obstacles(wall(), np.zeros((1, 2)), np.array([[0.0, 4.0]]), cfg)
    grid = astar.occupancy_grid(obs.xz, np.zeros(2), np.array([0.0, 4.0]), cfg)
    assert not any(grid.occupied[grid.cell_of(p)] for p in res.xz)
    # Near the shortest way round: two straight legs past the wall's end (2 x 2.66 m).
    assert 2 * np.hypot(1.75, 2.0) <= res.length_m <= 2 * np.hypot(1.75, 2.0) * 1.08
    # Ground points (below the band) do not block: a straight 4 m path.
    ground = wall(x0=-3, x1=3, z=2.0, y=(-1.6, -1.6))
    straight = astar.plan(ground, [0.0, 0.0], [0.0, 4.0], cfg)
    assert straight.length_m == pytest.approx(4.0)


def test_astar_reports_an_enclosed_goal():
    a = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    ring = np.stack([np.cos(a), np.zeros_like(a), 4.0 + np.sin(a)], 1)  # around the goal
    res = astar.plan(ring, [0.0, 0.0], [0.0, 4.0], astar.AStarConfig())
    assert not res.reachable and "enclosed" in res.reason and len(res.xz) == 0
    past, tp, tf, future = split(constant_velocity_track(v=(0, 0, 0.5)))
    poses, res = baselines.astar_lin_ext(past, tp, tf, np.array([0.0, 0.0, 4.0]), ring)
    assert not res.reachable
    # The straight line to the goal instead, evenly in time: 4 m in 2.4 s < 2 m/s.
    assert np.allclose(poses[:, :3, 3], np.outer(np.arange(1, 9) / 8, [0, 0, 4.0]))


def test_astar_speed_limit_and_clearance():
    past, tp, tf, future = split(constant_velocity_track(v=(0, 0, 1.0)))
    goal = np.array([0.0, -0.1, 10.0])
    cfg = astar.AStarConfig(max_speed_mps=2.0)
    poses, res = baselines.astar_lin_ext(past, tp, tf, goal, np.zeros((0, 3)), cfg)
    assert res.reachable
    # 2 m/s for 0.3 k s: 0.6 k m along the straight path; height follows the path fraction.
    k = np.arange(1, 9)
    assert poses[:, 2, 3] == pytest.approx(0.6 * k)
    assert poses[:, 1, 3] == pytest.approx(-0.1 * 0.6 * k / 10.0)
    # Rotations are lin_ext's.
    assert np.allclose(poses[:, :3, :3], baselines.lin_ext(past, tp, tf)[:, :3, :3])
    # A 0.6 m gap in a wall is open to the 0.25 m body and closed to a 0.35 m one.
    gap = np.concatenate([wall(-5.0, -0.3), wall(0.3, 5.0)])
    assert astar.plan(gap, [0, 0], [0, 4], astar.AStarConfig()).length_m == pytest.approx(4.0)
    wide = astar.AStarConfig(clearance_m=0.35, margin_m=7, shrink=())
    around = astar.plan(gap, [0, 0], [0, 4], wide)
    assert around.reachable and around.length_m > 10.0
