"""The LookOut pose loss (paper eq. 1) and the torch 6D rotation conversion.

``L = mean over T2 of lambda_t ||t - t_hat||_1 + lambda_r ||R^T R_hat - I||_1`` where the l1
norm sums absolute values over the 3 / 9 entries and R comes from the 6D representation by
Gram-Schmidt (the convention of ``and_dataset.geometry.rotations``). The paper prints
``R R_hat - I``, which is not zero at the ground truth (R R = I only for 180-degree or identity
rotations); ``rot_form="paper-literal"`` gives that printed form.
"""

from __future__ import annotations

import torch
from torch import Tensor

ROT_FORMS = ("transpose", "paper-literal")


def rotation_6d_to_matrix(r: Tensor, eps: float = 1e-8) -> Tensor:
    """(..., 6) -> (..., 3, 3): columns b1, b2 by Gram-Schmidt from r[:3], r[3:], b3 = b1 x b2."""
    a1, a2 = r[..., 0:3], r[..., 3:6]
    b1 = a1 / a1.norm(dim=-1, keepdim=True).clamp(min=eps)
    a2 = a2 - (b1 * a2).sum(dim=-1, keepdim=True) * b1
    b2 = a2 / a2.norm(dim=-1, keepdim=True).clamp(min=eps)
    b3 = torch.linalg.cross(b1, b2, dim=-1)
    return torch.stack([b1, b2, b3], dim=-1)


def matrix_to_rotation_6d(R: Tensor) -> Tensor:
    """(..., 3, 3) -> (..., 6): the first two columns."""
    return torch.cat([R[..., :, 0], R[..., :, 1]], dim=-1)


def pose_loss(
    pred_9d: Tensor,
    gt_9d: Tensor,
    lambda_t: float = 1.0,
    lambda_r: float = 1.0,
    rot_form: str = "transpose",
) -> tuple[Tensor, dict[str, Tensor]]:
    """Scalar loss over (B, T2, 9) predictions and targets, and its ``trans`` / ``rot`` parts.

    Both parts are averaged over batch and time; ``loss = lambda_t trans + lambda_r rot``.
    """
    if rot_form not in ROT_FORMS:
        raise ValueError(f"rot_form must be one of {ROT_FORMS}, got {rot_form!r}")
    if pred_9d.shape != gt_9d.shape or pred_9d.shape[-1] != 9:
        raise ValueError(f"expected matching (..., 9) poses, got {pred_9d.shape}, {gt_9d.shape}")
    trans = (pred_9d[..., :3] - gt_9d[..., :3]).abs().sum(dim=-1)  # B, T2
    R_hat = rotation_6d_to_matrix(pred_9d[..., 3:])
    R = rotation_6d_to_matrix(gt_9d[..., 3:])
    left = R.transpose(-1, -2) if rot_form == "transpose" else R
    eye = torch.eye(3, dtype=R.dtype, device=R.device)
    rot = (left @ R_hat - eye).abs().sum(dim=(-1, -2))  # B, T2
    parts = {"trans": trans.mean(), "rot": rot.mean()}
    return lambda_t * parts["trans"] + lambda_r * parts["rot"], parts
