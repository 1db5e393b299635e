"""LookOut: backbone, unprojection, BEV squeeze, BEV net, pose MLP (paper section 3).

Shapes (paper sizes): images (B, T1, 3, 224, 224) -> feats (B, T1, 384, 16, 16) -> volume
(B, 384, Y, Z, X) = (B, 384, 32, 96, 96) (up axis first, so the squeeze input (B, 384 Y, Z, X)
is a free reshape) -> BEV (B, 384, 96, 96) -> BEV net (B, 1536, 3, 3) -> pool (B, 1536)
-> MLP -> (B, T2, 9) rows ``[t | R[:, 0] | R[:, 1]]`` in the canonical frame (rotation
columns orthonormalised by Gram-Schmidt).
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from and_dataset.lookout.model.backbone_base import Backbone, OnBackbone
from and_dataset.lookout.model.backbones import build_backbone
from and_dataset.lookout.model.bev import (
    IDENTITY_6D,
    LEVEL_CAMERA_6D,
    BEVNet,
    PoseHead,
    Squeeze,
    with_goal_line,
)
from and_dataset.lookout.model.config import ModelConfig
from and_dataset.lookout.model.losses import matrix_to_rotation_6d, rotation_6d_to_matrix
from and_dataset.lookout.model.unproject import (
    depth_points,
    unproject_mean,
    voxel_centres,
    voxelize_points,
)


class LookOut(OnBackbone):
    """The reference model; ``forward(batch) -> (B, T2, 9)``."""

    def __init__(self, cfg: ModelConfig, backbone: Backbone):
        super().__init__(cfg, backbone)
        C = backbone.out_channels
        Z, Y, X = cfg.grid_zyx
        centres = voxel_centres(cfg.grid_zyx, cfg.voxel_m, cfg.grid_min_m)  # Z, Y, X, 3
        self.register_buffer("xyz_canon", centres.permute(1, 0, 2, 3).reshape(-1, 3), False)
        c_vol = C + int(cfg.occupancy) + int(cfg.depth)
        self.squeeze: nn.Module | None
        if cfg.variant == "bev":
            self.squeeze = Squeeze(c_vol * Y, cfg.bev_dim)
            self.net = BEVNet(cfg.bev_dim, cfg.bev_dim, cfg.bev_mlp_ratio, dims=2)
        elif cfg.variant == "2d-only":
            self.squeeze = Squeeze(C, cfg.bev_dim)
            self.net = BEVNet(cfg.bev_dim, cfg.bev_dim, cfg.bev_mlp_ratio, dims=2)
        else:  # 3d-conv: 3D modules directly on the volume
            self.squeeze = None
            self.net = BEVNet(c_vol, cfg.bev_dim, cfg.bev_mlp_ratio, dims=3)
        c_pool = self.net.out_channels
        self.positions_embed: PositionsEmbed | None = None
        if cfg.past_positions:
            self.positions_embed = PositionsEmbed(cfg, c_pool)
            c_pool += cfg.goal_dim
        self.goal_embed: GoalEmbed | None = GoalEmbed(cfg, c_pool) if cfg.goal else None
        c_head = c_pool + (self.goal_embed.out_channels if cfg.goal else 0)
        rot_6d = IDENTITY_6D if cfg.rot_relative else LEVEL_CAMERA_6D
        self.pose_head = PoseHead(c_head, cfg.head_dim, cfg.T2, rot_6d)
        init_after_backbone(self)
        if cfg.goal_prior == "line":  # the untrained model walks the line (EgoCast's start)
            with torch.no_grad():
                last = self.pose_head.mlp[-1].weight.view(cfg.T2, 9, -1)
                last[:, :3].mul_(0.01)

    def volume(
        self,
        feats: Tensor,
        K: Tensor,
        past_poses: Tensor,
        points: Tensor | None = None,
        points_mask: Tensor | None = None,
        depth: Tensor | None = None,
    ) -> Tensor:
        """The time-averaged feature volume (B, C [+1 point occupancy] [+1 depth
        occupancy], Y, Z, X)."""
        cfg = self.cfg
        Z, Y, X = cfg.grid_zyx
        B = feats.shape[0]
        if feats.shape[2] == 0:  # backbone none: the occupancy alone
            vol = feats.new_zeros(B, 0, Y, Z, X, dtype=torch.float32)
        else:
            mean, _ = unproject_mean(
                feats,
                K,
                past_poses,
                self.xyz_canon,
                cfg.image_size,
                align_corners=cfg.align_corners,
                mode=cfg.sample_mode,
                min_depth=cfg.min_depth_m,
            )
            vol = mean.view(B, -1, Y, Z, X)
        if cfg.occupancy:
            if points is None:
                raise ValueError("model.occupancy is set: the batch needs 'points' (B, P, 3)")
            occ = voxelize_points(
                points.float(), points_mask, cfg.grid_zyx, cfg.voxel_m, cfg.grid_min_m
            )
            vol = torch.cat([vol, occ.permute(0, 1, 3, 2, 4).to(vol.dtype)], dim=1)
        if cfg.depth:
            if depth is None:
                raise ValueError("model.depth is set: the batch needs 'depth' (B, T1, S, S)")
            S = cfg.image_size
            if depth.shape[:2] != K.shape[:2] or tuple(depth.shape[2:]) != (S, S):
                raise ValueError(
                    f"depth {tuple(depth.shape)} must be (B, T1, {S}, {S}) like the images"
                )
            with torch.autocast(feats.device.type, enabled=False):  # geometry in float32
                pts, valid = depth_points(depth, K, past_poses)
                occ = voxelize_points(pts, valid, cfg.grid_zyx, cfg.voxel_m, cfg.grid_min_m)
            vol = torch.cat([vol, occ.permute(0, 1, 3, 2, 4).to(vol.dtype)], dim=1)
        return vol

    def head(
        self,
        feats: Tensor,
        K: Tensor,
        past_poses: Tensor,
        goal: Tensor | None = None,
        points: Tensor | None = None,
        points_mask: Tensor | None = None,
        depth: Tensor | None = None,
    ) -> Tensor:
        """Everything after the backbone: feats (B, T1, C, h, w) -> poses (B, T2, 9)."""
        cfg = self.cfg
        B, T, C = feats.shape[:3]
        if C != self.backbone.out_channels or T != K.shape[1] or T != past_poses.shape[1]:
            raise ValueError(
                f"feats {tuple(feats.shape)}, K {tuple(K.shape)}, past_poses "
                f"{tuple(past_poses.shape)} disagree (backbone has {self.backbone.out_channels})"
            )
        if cfg.variant == "2d-only":
            x = self.net(self.squeeze(feats.float().mean(dim=1)))  # no geometry: time pooling
        else:
            vol = self.volume(feats, K, past_poses, points, points_mask, depth)  # B, C', Y, Z, X
            if cfg.variant == "bev":
                Z, Y, X = cfg.grid_zyx
                x = self.net(self.squeeze(vol.reshape(B, -1, Z, X)))
            else:
                x = self.net(vol)
        pooled = x.flatten(2).mean(dim=-1)  # B, C_out
        if self.positions_embed is not None:
            pooled = self.positions_embed(pooled, past_poses)
        if self.goal_embed is not None:
            if goal is None:
                raise ValueError("model.goal is set: the batch needs 'goal' (B, 3)")
            pooled = self.goal_embed(pooled, goal.to(pooled.dtype))
        out = self.pose_head(pooled)  # B, T2, 9
        if cfg.goal_prior == "line":
            out = with_goal_line(out, goal)
        if not cfg.rot_relative:  # canonical rotations; the bias starts at the level camera
            R = rotation_6d_to_matrix(out[..., 3:].float())
        else:  # composed onto the last past camera's rotation (canon_R_camera at T1)
            canon_R_anchor = past_poses[:, -1, :3, :3].float()  # B, 3, 3
            R = canon_R_anchor[:, None] @ rotation_6d_to_matrix(out[..., 3:].float())
        return torch.cat([out[..., :3].float(), matrix_to_rotation_6d(R)], dim=-1)

    def forward(self, batch: dict) -> Tensor:
        """Uses ``batch["feats"]`` when present, else runs the backbone on ``batch["images"]``."""
        feats = batch.get("feats")
        if feats is None:
            feats = self.encode_frames(batch["images"])
        return self.head(
            feats,
            batch["K"],
            batch["past_poses"],
            goal=batch.get("goal") if self.cfg.goal else None,
            points=batch.get("points") if self.cfg.occupancy else None,
            points_mask=batch.get("points_mask") if self.cfg.occupancy else None,
            depth=batch.get("depth") if self.cfg.depth else None,
        )


def embedding_mlp(n_in: int, dim: int) -> nn.Sequential:
    """``n_in`` numbers to ``dim`` channels at unit scale: Linear-GELU-Linear-LayerNorm (the
    goal's and the past positions' way into the final MLP)."""
    return nn.Sequential(nn.Linear(n_in, dim), nn.GELU(), nn.Linear(dim, dim), nn.LayerNorm(dim))


class PositionsEmbed(nn.Module):
    """``model.past_positions``: the past camera positions (B, T1, 3, canonical metres, the
    translations of ``past_poses``), all steps through Linear-GELU-Linear-LayerNorm to
    ``goal_dim`` channels, joined to the pooled features layer-normed (both halves at unit
    scale, as GoalEmbed's). Positions only: with the rotations too, one fit's L1_rot got
    worse on the results bench (docs/experiments.md, "The past positions as numbers")."""

    def __init__(self, cfg: ModelConfig, c_pool: int):
        super().__init__()
        D = cfg.goal_dim
        self.norm = nn.LayerNorm(c_pool)
        self.mlp = embedding_mlp(3 * cfg.T1, D)

    def forward(self, pooled: Tensor, past_poses: Tensor) -> Tensor:
        rows = past_poses[..., :3, 3].float().flatten(1)
        return torch.cat([self.norm(pooled), self.mlp(rows.to(pooled.dtype))], dim=-1)


class GoalEmbed(nn.Module):
    """The goal (B, 3) joined to the pooled features (B, C) for the final MLP (paper +goal).

    ``mlp``: the pooled features layer-normed and the goal through Linear-GELU-Linear-
    LayerNorm to ``goal_dim`` channels, so both halves enter the head at unit scale (raw,
    three numbers in metres next to C lively channels barely moved the head). ``raw``: the
    goal as three numbers, concatenated unchanged (the literal reading of the paper).
    """

    def __init__(self, cfg: ModelConfig, c_pool: int):
        super().__init__()
        self.kind = cfg.goal_embed
        if self.kind == "raw":
            self.out_channels = 3
            return
        D = cfg.goal_dim
        self.norm = nn.LayerNorm(c_pool)
        self.mlp = embedding_mlp(3, D)
        self.out_channels = D

    def forward(self, pooled: Tensor, goal: Tensor) -> Tensor:
        if self.kind == "raw":
            return torch.cat([pooled, goal], dim=-1)
        return torch.cat([self.norm(pooled), self.mlp(goal)], dim=-1)


def init_after_backbone(model: LookOut) -> None:
    """He-normal weights for everything after the backbone but the head's last layer
    (biases keep PyTorch's default). With PyTorch's default weights each layer shrinks its
    signal by about sqrt(3): over the squeeze, 11 BEV modules and the MLP the clip-to-clip
    differences fell to ~1 % of the bias-driven common part and a tiny model could not fit
    four clips apart. Biases are not zeroed: unseen voxels are exact zeros, and LayerNorm
    over an all-zero vector divides by sqrt(eps) (initial gradient norms of 1e10)."""
    last = model.pose_head.mlp[-1]
    for part in (model.squeeze, model.net, model.pose_head, model.positions_embed):
        for m in part.modules() if part is not None else ():
            if isinstance(m, nn.Conv2d | nn.Conv3d | nn.Linear) and m is not last:
                nn.init.kaiming_normal_(m.weight, nonlinearity="relu")


def build_model(cfg: ModelConfig) -> nn.Module:
    """The model a configuration describes (dinov2 weights loaded from ``cfg.backbone_path``):
    LookOut, or with ``model.kind = egocast`` the EgoCast-style baseline."""
    if cfg.kind == "egocast":
        from and_dataset.lookout.model.egocast import build_egocast

        return build_egocast(cfg)
    return LookOut(cfg, build_backbone(cfg))
