"""BEV squeeze, BEV net and output MLP (paper section 3).

The paper: "our BEV Net consists of 11 sequential BEV_modules, where each module applies a 2D
convolution, a LayerNorm, and an MLP with a GELU activation. The hidden dimension starts at 384
and doubles twice in the middle, reaching the final feature dimension of 1540 while reducing
the spatial dimension to 3 x 3." The concrete design here: module = 3 x 3 convolution (stride
1 or 2) -> LayerNorm over channels -> residual MLP (Linear, GELU, Linear, hidden
``mlp_ratio`` x channels). Widths and strides of the 11 modules, for ``dim`` = 384:

    module   1    2    3    4    5    6    7     8     9     10    11
    width    384  384  384  768  768  768  1536  1536  1536  1536  1536
    stride   1    2    1    2    1    2    1     2     1     2     1

Five stride-2 modules take 96 x 96 to 3 x 3; 4 x 384 = 1536 is the paper's "1540". The
``3d-conv`` variant uses the same schedule with 3 x 3 x 3 convolutions on the volume.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

# (width multiple of dim, stride) of the 11 BEV modules
SCHEDULE = ((1, 1), (1, 2), (1, 1), (2, 2), (2, 1), (2, 2), (4, 1), (4, 2), (4, 1), (4, 2), (4, 1))


class BEVModule(nn.Module):
    """Convolution, LayerNorm over channels, residual GELU MLP; ``dims`` 2 (BEV) or 3 (volume)."""

    def __init__(self, c_in: int, c_out: int, stride: int, mlp_ratio: int, dims: int = 2):
        super().__init__()
        conv = nn.Conv2d if dims == 2 else nn.Conv3d
        self.conv = conv(c_in, c_out, 3, stride=stride, padding=1)
        self.norm = nn.LayerNorm(c_out)
        self.mlp = nn.Sequential(
            nn.Linear(c_out, mlp_ratio * c_out), nn.GELU(), nn.Linear(mlp_ratio * c_out, c_out)
        )

    def forward(self, x: Tensor) -> Tensor:
        x = self.conv(x).movedim(1, -1)  # B, (D,) H, W, C
        x = x + self.mlp(self.norm(x))
        return x.movedim(-1, 1)


class BEVNet(nn.Module):
    """The 11 modules of ``SCHEDULE``; output width ``4 * dim``."""

    def __init__(self, c_in: int, dim: int, mlp_ratio: int, dims: int = 2):
        super().__init__()
        layers, c = [], c_in
        for mult, stride in SCHEDULE:
            layers.append(BEVModule(c, mult * dim, stride, mlp_ratio, dims))
            c = mult * dim
        self.layers = nn.Sequential(*layers)
        self.out_channels = c

    def forward(self, x: Tensor) -> Tensor:
        return self.layers(x)


class Squeeze(nn.Module):
    """Per-cell MLP from the flattened up-axis (C * Y) to ``dim`` channels: (B, C Y, Z, X) in."""

    def __init__(self, c_in: int, dim: int):
        super().__init__()
        self.mlp = nn.Sequential(nn.Conv2d(c_in, dim, 1), nn.GELU(), nn.Conv2d(dim, dim, 1))

    def forward(self, x: Tensor) -> Tensor:
        return self.mlp(x)


# 6D [R[:, 0] | R[:, 1]] of canon_R_camera for a level camera looking forward: the camera
# is X right, Y down, Z forward, the canonical frame X left, Y up, Z forward, so
# canon_R_camera = diag(-1, -1, 1). The identity's 6D is half a turn from every camera
# (a Gram-Schmidt saddle: the first column cannot be pulled through zero).
LEVEL_CAMERA_6D = (-1.0, 0.0, 0.0, 0.0, -1.0, 0.0)
IDENTITY_6D = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0)


class PoseHead(nn.Module):
    """3-layer MLP with LayerNorm and GELU -> (B, T2, 9): translations and 6D rotations.
    The last layer's bias starts at zero translation and ``rot_6d`` (the level camera for
    canonical rotations, the identity for rotations relative to the last camera)."""

    def __init__(
        self, c_in: int, hidden: int, T2: int, rot_6d: tuple[float, ...] = LEVEL_CAMERA_6D
    ):
        super().__init__()
        self.T2 = T2
        self.mlp = nn.Sequential(
            nn.Linear(c_in, hidden),
            nn.LayerNorm(hidden),
            nn.GELU(),
            nn.Linear(hidden, hidden),
            nn.LayerNorm(hidden),
            nn.GELU(),
            nn.Linear(hidden, T2 * 9),
        )
        with torch.no_grad():  # bias: zero translation, then the 6D rotation
            start = torch.tensor([0.0, 0.0, 0.0, *rot_6d])
            self.mlp[-1].bias.copy_(start.repeat(T2))

    def forward(self, x: Tensor) -> Tensor:
        return self.mlp(x).view(x.shape[0], self.T2, 9)


def with_goal_line(out: Tensor, goal: Tensor) -> Tensor:
    """``out`` (B, T2, 9) with its translations taken as offsets from the straight line to
    ``goal`` (B, 3) at a steady pace: future step k of T2 at k / T2 of the way (the clip's
    steps are evenly spaced in time; the goal is the last step's position)."""
    T2 = out.shape[1]
    frac = torch.arange(1, T2 + 1, device=out.device, dtype=torch.float32) / T2
    line = goal.float()[:, None, :] * frac[None, :, None]
    return torch.cat([out[..., :3].float() + line, out[..., 3:]], dim=-1)
