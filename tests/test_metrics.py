"""The paper's metrics on hand-computed cases."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from and_dataset.core.errors import AndError
from and_dataset.geometry.camera import Pinhole
from and_dataset.geometry.se3 import make_T
from and_dataset.lookout.evaluate import metrics


def pose(rotvec=(0.0, 0.0, 0.0), t=(0.0, 0.0, 0.0)) -> np.ndarray:
    return make_T(Rotation.from_rotvec(rotvec).as_matrix(), np.asarray(t, float))


def test_translation_error_is_the_l1_norm_averaged_over_steps_and_clips():
    gt = np.stack([np.stack([pose(), pose(t=(1, 1, 1))])] * 2)  # 2 clips, 2 steps
    pred = gt.copy()
    pred[0, 0, :3, 3] = (1.0, -2.0, 0.5)  # |1| + |-2| + |0.5| = 3.5
    pred[1, 1, :3, 3] = (1.0, 1.0, 1.5)  # 0.5
    err = metrics.trans_errors(pred, gt)
    assert err.tolist() == [[3.5, 0.0], [0.0, 0.5]]
    s = metrics.summarize(err, np.zeros((2, 2)), np.ones((2, 2)), None)
    assert s["L1_trans"] == pytest.approx(1.0)  # (3.5 + 0.5) / 4
    assert s["clips"] == 2


def test_rotation_error_sums_the_nine_entries():
    # R^T R_hat for a 90 deg turn about Z: [[0,-1,0],[1,0,0],[0,0,1]] - I: 1+1+1+1 = 4.
    gt, pred = pose(), pose((0, 0, np.pi / 2))
    assert metrics.rot_errors(pred, gt) == pytest.approx(4.0)
    # theta about X: 2 (1 - cos theta) + 2 |sin theta|.
    th = 0.3
    assert metrics.rot_errors(pose((th, 0, 0)), gt) == pytest.approx(
        2 * (1 - np.cos(th)) + 2 * np.sin(th)
    )
    # The truth scores zero in the toolkit's form, not in the paper's printed R R_hat - I
    # (two 90 deg turns make a half turn: diag(-1, -1, 1) - I sums to 4).
    R90 = pose((0, 0, np.pi / 2))
    assert metrics.rot_errors(R90, R90) == pytest.approx(0.0, abs=1e-12)
    assert metrics.rot_errors(R90, R90, "paper-literal") == pytest.approx(4.0)
    with pytest.raises(AndError, match="unknown rotation error form"):
        metrics.rot_errors(R90, R90, "other")


def test_non_collision_percentages_and_average():
    d = np.array([[0.10, 0.15], [0.30, 0.40]])  # metres
    s = metrics.collision_scores(d, "Col_stt")
    # >= 15 cm: 3 of 4 (0.15 counts); >= 25: 2; >= 35: 1.
    assert s == pytest.approx(
        {"Col_stt_15": 75.0, "Col_stt_25": 50.0, "Col_stt_35": 25.0, "Col_stt_avg": 50.0}
    )
    assert metrics.non_collision(np.array([np.inf, 0.0]), 15) == 50.0  # no obstacle: clear


def test_static_distance_in_the_world_frame():
    # Canonical frame: rotated 90 deg about world Z and moved to (10, 0, 0).
    world_T_canon = pose((0, 0, np.pi / 2), (10, 0, 0))[None]
    xyz_canon = np.array([[[1.0, 0.0, 0.0], [0.0, 0.0, 2.0]]])  # 1 clip, 2 steps
    xyz = metrics.canon_to_world(world_T_canon, xyz_canon)
    assert np.allclose(xyz, [[[10.0, 1.0, 0.0], [10.0, 0.0, 2.0]]])
    tree = cKDTree(np.array([[10.0, 1.0, 0.2], [11.0, 0.0, 2.2]]))
    d = metrics.nearest_distances(tree, xyz[0])
    assert d == pytest.approx([0.2, np.sqrt(1.0 + 0.04)])
    assert np.isinf(metrics.nearest_distances(None, xyz[0])).all()


def test_min_depth_seen_from_a_camera():
    cam = pose((0, 0, 0), (1, 0, 0))  # at x = 1, looking along +Z
    pts = np.array([[1.0, 0.0, 2.0], [2.0, 0.5, 1.5], [1.0, 0.0, -1.0]])
    assert metrics.min_depths(pts, cam) == pytest.approx(1.5)  # the point behind is ignored
    assert metrics.min_depths(pts[2:], cam) == np.inf
    assert metrics.min_depths(np.zeros((0, 3)), cam) == np.inf
    # In a 100 x 100 image with f = 50 (90 deg field of view): the point at 1.5 m depth lies
    # 1 m to the side, at u = 50 + 50 * 1 / 1.5 = 83.3, inside; at 0.5 m depth it would not be.
    pin = Pinhole(100, 100, 50.0, 50.0, 49.5, 49.5)
    assert metrics.min_depths(pts, cam, pin) == pytest.approx(1.5)
    side = np.array([[2.0, 0.0, 0.5], [1.0, 0.0, 2.0]])  # u = 49.5 + 50 * 1 / 0.5 = 149.5: out
    assert metrics.min_depths(side, cam, pin) == pytest.approx(2.0)
    assert metrics.min_depths(side, cam) == pytest.approx(0.5)


def test_summary_leaves_dynamic_scores_empty_without_people():
    z = np.zeros((3, 8))
    s = metrics.summarize(z, z, np.full((3, 8), 0.2), None)
    assert s["Col_stt_15"] == 100.0 and s["Col_stt_25"] == 0.0
    assert s["Col_dyn_15"] is None and s["Col_dyn_avg"] is None
    s = metrics.summarize(z, z, z, np.full((3, 8), 0.3))
    assert s["Col_dyn_25"] == 100.0 and s["Col_dyn_35"] == 0.0
