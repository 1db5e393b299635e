"""The pose loss and the torch 6D conversion, against scipy rotations and hand-computed cases."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from and_dataset.geometry import rotations as np_rot
from and_dataset.lookout.model.losses import matrix_to_rotation_6d, pose_loss, rotation_6d_to_matrix


def nine_d(t, R) -> torch.Tensor:
    """(T, 9) rows [t | R[:, 0] | R[:, 1]] from translations (T, 3) and rotations (T, 3, 3)."""
    R = np.asarray(R)
    return torch.tensor(np.concatenate([t, R[..., :, 0], R[..., :, 1]], -1), dtype=torch.float64)


def test_6d_round_trip_matches_scipy_and_the_numpy_convention():
    R = Rotation.random(50, random_state=0).as_matrix()
    r6 = matrix_to_rotation_6d(torch.tensor(R))
    np.testing.assert_allclose(r6.numpy(), np_rot.matrix_to_6d(R), atol=1e-12)
    np.testing.assert_allclose(rotation_6d_to_matrix(r6).numpy(), R, atol=1e-12)
    raw = np.random.default_rng(0).normal(size=(50, 6))  # not orthonormal: Gram-Schmidt
    np.testing.assert_allclose(
        rotation_6d_to_matrix(torch.tensor(raw)).numpy(),
        np_rot.rotation_6d_to_matrix(raw),
        atol=1e-12,
    )
    out = rotation_6d_to_matrix(torch.tensor(raw)).numpy()
    np.testing.assert_allclose(np.linalg.det(out), 1.0, atol=1e-12)


def test_loss_is_zero_at_the_ground_truth():
    R = Rotation.random(8, random_state=1).as_matrix()
    gt = nine_d(np.random.default_rng(1).normal(size=(8, 3)), R)[None]
    loss, parts = pose_loss(gt, gt)
    assert float(loss) == pytest.approx(0.0, abs=1e-12)
    assert float(parts["trans"]) == 0.0 and float(parts["rot"]) == pytest.approx(0, abs=1e-12)
    # the printed form R R_hat - I is not zero at the ground truth
    literal, _ = pose_loss(gt, gt, rot_form="paper-literal")
    assert float(literal) > 1.0


def test_hand_computed_case():
    """Step 1: t off by (1, -2, 0.5) -> 3.5; R_hat = Rz(90) vs I -> |[[-1,-1,0],[1,-1,0],0]| = 4."""
    Rz90 = Rotation.from_euler("z", 90, degrees=True).as_matrix()
    gt = nine_d(np.zeros((2, 3)), np.stack([np.eye(3), Rz90]))[None]
    pred = nine_d(np.array([[1.0, -2.0, 0.5], [0, 0, 0]]), np.stack([Rz90, Rz90]))[None]
    loss, parts = pose_loss(pred, gt)
    assert float(parts["trans"]) == pytest.approx(3.5 / 2)
    assert float(parts["rot"]) == pytest.approx(4.0 / 2)
    assert float(loss) == pytest.approx(3.75)
    weighted, _ = pose_loss(pred, gt, lambda_t=2.0, lambda_r=0.5)
    assert float(weighted) == pytest.approx(2 * 1.75 + 0.5 * 2.0)
    # paper-literal: step 1 I Rz90 - I -> 4; step 2 Rz90 Rz90 - I = Rz180 - I = diag(-2, -2, 0) -> 4
    _, lit = pose_loss(pred, gt, rot_form="paper-literal")
    assert float(lit["rot"]) == pytest.approx(4.0)


def test_rotation_term_ignores_the_6d_scale_and_batches_average():
    R = Rotation.random(4, random_state=2).as_matrix()
    gt = nine_d(np.zeros((4, 3)), R)
    pred = gt.clone()
    pred[:, 3:6] *= 3.0  # same rotation after Gram-Schmidt
    pred[:, 6:9] += 0.7 * gt[:, 3:6]
    _, parts = pose_loss(pred[None], gt[None])
    assert float(parts["rot"]) == pytest.approx(0.0, abs=1e-12)
    batch = torch.stack([gt, gt + torch.tensor([1.0, 0, 0, 0, 0, 0, 0, 0, 0], dtype=gt.dtype)])
    _, parts = pose_loss(batch, torch.stack([gt, gt]))
    assert float(parts["trans"]) == pytest.approx(0.5)


def test_gradient_flows_and_bad_shapes_are_refused():
    pred = torch.randn(2, 8, 9, requires_grad=True)
    loss, _ = pose_loss(pred, torch.randn(2, 8, 9))
    loss.backward()
    assert torch.isfinite(pred.grad).all() and pred.grad.abs().sum() > 0
    with pytest.raises(ValueError, match="rot_form"):
        pose_loss(pred, pred, rot_form="RRhat")
    with pytest.raises(ValueError, match="matching"):
        pose_loss(pred, pred[:, :4])
