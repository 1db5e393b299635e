"""Unprojection memory is linear in T1, never B x T1 x C x Z x Y x X (checked op by op)."""

from __future__ import annotations

import torch
from torch.utils._python_dispatch import TorchDispatchMode

from and_dataset.lookout.model.unproject import unproject_mean, voxel_centres

B, C, ZYX, S = 1, 64, (16, 8, 16), 32
N = ZYX[0] * ZYX[1] * ZYX[2]


class LargestTensor(TorchDispatchMode):
    """Records the element count of every tensor any operator produces."""

    def __init__(self):
        super().__init__()
        self.largest = 0

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        out = func(*args, **(kwargs or {}))
        for t in out if isinstance(out, (tuple, list)) else [out]:
            if isinstance(t, torch.Tensor):
                self.largest = max(self.largest, t.numel())
        return out


def inputs(T: int):
    g = torch.Generator().manual_seed(T)
    feats = torch.randn(B, T, C, 4, 4, generator=g, requires_grad=True)
    K = torch.tensor([[20.0, 0, 15.5], [0, 20.0, 15.5], [0, 0, 1]]).expand(B, T, 3, 3)
    poses = torch.eye(4).expand(B, T, 4, 4).clone()
    poses[..., 2, 3] = -torch.linspace(0, 1, T)  # walking forward
    xyz = voxel_centres(ZYX, (0.2, 0.2, 0.2), (-0.5, -0.8, -1.6)).reshape(-1, 3)
    return feats, K, poses, xyz


def largest_and_saved(T: int) -> tuple[int, int]:
    """Largest tensor made in forward + backward, and elements saved for backward."""
    feats, K, poses, xyz = inputs(T)
    saved = []

    def pack(t):
        saved.append(t.numel() if t.data_ptr() != feats.data_ptr() else 0)  # feats are the input
        return t

    with LargestTensor() as mode, torch.autograd.graph.saved_tensors_hooks(pack, lambda t: t):
        mean, _ = unproject_mean(feats, K, poses, xyz, S)
        mean.square().sum().backward()
    assert feats.grad is not None and feats.grad.abs().sum() > 0
    return mode.largest, sum(saved)


def test_no_tensor_spans_time_and_saved_memory_is_linear_in_T1():
    frame_volume = B * C * N  # one frame's sampled features
    results = {T: largest_and_saved(T) for T in (2, 4, 8)}
    for T, (largest, _) in results.items():
        assert largest <= frame_volume, (T, largest)  # never T x C x N
    saved = {T: s for T, (_, s) in results.items()}
    per_frame = (saved[8] - saved[4]) / 4
    assert abs((saved[4] - saved[2]) / 2 - per_frame) <= 0.05 * per_frame  # linear in T
    # per frame only the sampling grid and masks (a few numbers per voxel), not C per voxel
    assert per_frame < 0.25 * frame_volume, (per_frame, frame_volume)


def test_backward_is_the_adjoint_of_the_linear_unprojection():
    """mean(feats) is linear: <d/dfeats sum(G * mean), delta> = sum(G * mean(delta))."""
    feats, K, poses, xyz = inputs(3)
    g = torch.Generator().manual_seed(9)
    G = torch.randn(B, C, N, generator=g)
    delta = torch.randn(feats.shape, generator=g)
    mean, count = unproject_mean(feats, K, poses, xyz, S)
    assert 0 < int((count > 0).sum()) < N  # some voxels seen, some not
    (mean * G).sum().backward()
    with torch.no_grad():
        lhs = (feats.grad * delta).sum()
        rhs = (G * unproject_mean(delta, K, poses, xyz, S)[0]).sum()
    torch.testing.assert_close(lhs, rhs, rtol=1e-4, atol=1e-3)
