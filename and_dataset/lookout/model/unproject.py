"""Parameter-free unprojection (paper section 3, after SimpleBEV): voxel centres sample 2D features.

Conventions. The voxel grid lies in the clip's canonical frame (Y up, Z forward, X left) with
tensor layout (Z, Y, X). Intrinsics ``K`` are those of the S x S input image, pixel centres at
integer coordinates (the image spans [-0.5, S - 0.5]). A feature map of h x w cells covers the
image with S / w pixels per cell, so pixel u sits at feature coordinate
``u_f = (u + 0.5) w / S - 0.5`` (cell centres at integers): ``K`` scaled with the half-pixel term.
``grid_sample`` then gets ``(2 u_f + 1) / w - 1`` (align_corners=False) or ``2 u_f / (w - 1) - 1``
(align_corners=True); both address the same point of the map. Mixing them (SimpleBEV) is half a
cell off. Samples at depth <= ``min_depth`` or outside the image are masked; the temporal mean
is a running sum and count, one frame at a time (memory independent of T).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor


def voxel_centres(
    grid_zyx: tuple[int, int, int],
    voxel_m: tuple[float, float, float],
    grid_min_m: tuple[float, float, float],
    device: torch.device | None = None,
) -> Tensor:
    """Canonical-frame centres (Z, Y, X, 3) as (x, y, z) coordinates, metres."""
    axes = [
        lo + (torch.arange(n, device=device, dtype=torch.float32) + 0.5) * v
        for n, v, lo in zip(grid_zyx, voxel_m, grid_min_m, strict=True)
    ]
    z, y, x = torch.meshgrid(*axes, indexing="ij")  # Z, Y, X each
    return torch.stack([x, y, z], dim=-1)


def feature_intrinsics(K: Tensor, image_size: int, feature_hw: tuple[int, int]) -> Tensor:
    """Intrinsics (..., 3, 3) of the feature map: scale by cells / pixels, half-pixel term kept."""
    h, w = feature_hw
    sx, sy = w / image_size, h / image_size
    Kf = K.clone()
    Kf[..., 0, :] = K[..., 0, :] * sx
    Kf[..., 1, :] = K[..., 1, :] * sy
    Kf[..., 0, 2] = (K[..., 0, 2] + 0.5) * sx - 0.5
    Kf[..., 1, 2] = (K[..., 1, 2] + 0.5) * sy - 0.5
    return Kf


def normalize_coords(uv_f: Tensor, feature_hw: tuple[int, int], align_corners: bool) -> Tensor:
    """Feature-cell coordinates (..., 2) (cell centres at integers) -> grid_sample's [-1, 1]."""
    h, w = feature_hw
    size = torch.tensor([w, h], dtype=uv_f.dtype, device=uv_f.device)
    if align_corners:
        return 2.0 * uv_f / (size - 1).clamp(min=1) - 1.0
    return (2.0 * uv_f + 1.0) / size - 1.0


def project_voxels(
    xyz_canon: Tensor,
    canon_T_camera: Tensor,
    K_feat: Tensor,
    feature_hw: tuple[int, int],
    min_depth: float,
) -> tuple[Tensor, Tensor]:
    """Feature-cell coordinates (B, N, 2) and validity (B, N) of points (N, 3) in one frame each.

    ``canon_T_camera`` (B, 4, 4) is the frame's pose, ``K_feat`` (B, 3, 3) its feature-map
    intrinsics. Valid: in front of the camera (depth > min_depth) and inside the map's area.
    """
    R = canon_T_camera[:, :3, :3]  # B, 3, 3
    t = canon_T_camera[:, :3, 3]  # B, 3
    # camera_T_canon = inverse(canon_T_camera): x_cam = R^T (x_canon - t)
    xyz_cam = torch.einsum("bji,bnj->bni", R, xyz_canon[None] - t[:, None])  # B, N, 3
    depth = xyz_cam[..., 2]
    in_front = depth > min_depth
    uvw = torch.einsum("bij,bnj->bni", K_feat, xyz_cam)  # B, N, 3
    uv_f = uvw[..., :2] / depth.clamp(min=min_depth)[..., None]
    h, w = feature_hw
    inside = (uv_f[..., 0] >= -0.5) & (uv_f[..., 0] <= w - 0.5)
    inside &= (uv_f[..., 1] >= -0.5) & (uv_f[..., 1] <= h - 0.5)
    return uv_f, in_front & inside


def unproject_mean(
    feats: Tensor,
    K: Tensor,
    canon_T_cameras: Tensor,
    xyz_canon: Tensor,
    image_size: int,
    align_corners: bool = False,
    mode: str = "bilinear",
    min_depth: float = 1e-3,
) -> tuple[Tensor, Tensor]:
    """Masked temporal mean of the features sampled at each point.

    feats (B, T, C, h, w), K (B, T, 3, 3) of the S x S images, canon_T_cameras (B, T, 4, 4),
    xyz_canon (N, 3) -> mean (B, C, N) (zero where no frame sees the point), count (B, 1, N).
    """
    with torch.autocast(feats.device.type, enabled=False):  # geometry in float32
        return _unproject_mean_fp32(
            feats, K, canon_T_cameras, xyz_canon, image_size, align_corners, mode, min_depth
        )


def _unproject_mean_fp32(
    feats, K, canon_T_cameras, xyz_canon, image_size, align_corners, mode, min_depth
):
    B, T, C, h, w = feats.shape
    f32 = torch.float32
    K_feat = feature_intrinsics(K.to(f32), image_size, (h, w))
    poses = canon_T_cameras.to(f32)
    xyz = xyz_canon.to(f32)
    total = feats.new_zeros(B, C, xyz.shape[0], dtype=f32)  # B, C, N
    count = feats.new_zeros(B, 1, xyz.shape[0], dtype=f32)  # B, 1, N
    for i in range(T):  # one frame at a time: never a B x T x C x N tensor
        uv_f, valid = project_voxels(xyz, poses[:, i], K_feat[:, i], (h, w), min_depth)
        grid = normalize_coords(uv_f, (h, w), align_corners)[:, None]  # B, 1, N, 2
        grid = torch.where(valid[:, None, :, None], grid, torch.zeros_like(grid))
        sampled = F.grid_sample(
            feats[:, i].to(f32),
            grid,
            mode=mode,
            padding_mode="border",
            align_corners=align_corners,
        )[:, :, 0]  # B, C, N
        weight = valid[:, None].to(f32)  # B, 1, N
        total.addcmul_(sampled, weight)  # in place: no new B x C x N tensor per frame
        count.add_(weight)
    return total / count.clamp(min=1.0), count


def voxelize_points(
    points: Tensor,
    points_mask: Tensor | None,
    grid_zyx: tuple[int, int, int],
    voxel_m: tuple[float, float, float],
    grid_min_m: tuple[float, float, float],
) -> Tensor:
    """Occupancy (B, 1, Z, Y, X) in {0, 1} of canonical points (B, P, 3) (x, y, z), mask (B, P)."""
    B, P, _ = points.shape
    Z, Y, X = grid_zyx
    lo = torch.tensor(grid_min_m[::-1], dtype=points.dtype, device=points.device)  # x, y, z
    size = torch.tensor(voxel_m[::-1], dtype=points.dtype, device=points.device)
    idx = torch.floor((points - lo) / size).long()  # B, P, 3 as (ix, iy, iz)
    dims = torch.tensor([X, Y, Z], device=points.device)
    keep = ((idx >= 0) & (idx < dims)).all(dim=-1)  # B, P
    if points_mask is not None:
        keep &= points_mask.bool()
    flat = (idx[..., 2] * Y + idx[..., 1]) * X + idx[..., 0]  # B, P
    flat = flat + torch.arange(B, device=points.device)[:, None] * (Z * Y * X)
    occ = torch.zeros(B * Z * Y * X, dtype=points.dtype, device=points.device)
    occ[flat[keep]] = 1.0
    return occ.view(B, 1, Z, Y, X)


def depth_points(depth: Tensor, K: Tensor, canon_T_cameras: Tensor) -> tuple[Tensor, Tensor]:
    """Canonical points (B, T H W, 3) and validity (B, T H W) of depth maps (B, T, H, W).

    ``depth`` is metres along each camera's Z axis (0 = no depth) at the S x S model input
    (H = W = S), ``K`` (B, T, 3, 3) that image's intrinsics (pixel centres at integers),
    ``canon_T_cameras`` (B, T, 4, 4): pixel (u, v) of depth d is the camera point
    ``d K^-1 (u, v, 1)``, mapped to the canonical frame by its frame's pose.
    """
    B, T, H, W = depth.shape
    f32 = torch.float32
    v, u = torch.meshgrid(
        torch.arange(H, device=depth.device, dtype=f32),
        torch.arange(W, device=depth.device, dtype=f32),
        indexing="ij",
    )
    pix = torch.stack([u, v, torch.ones_like(u)], dim=-1).reshape(-1, 3)  # H W, 3
    rays = torch.einsum("btij,nj->btni", torch.linalg.inv(K.to(f32)), pix)  # B, T, HW, 3
    d = depth.to(f32).reshape(B, T, -1)
    cam = rays * d[..., None]
    poses = canon_T_cameras.to(f32)
    canon = torch.einsum("btij,btnj->btni", poses[:, :, :3, :3], cam) + poses[:, :, None, :3, 3]
    valid = torch.isfinite(d) & (d > 0)
    return canon.reshape(B, -1, 3), valid.reshape(B, -1)
