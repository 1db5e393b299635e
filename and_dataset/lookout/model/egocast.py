"""An EgoCast-style forecaster: the paper's learned baseline (section 5.1).

The paper repurposes EgoCast's forecasting module "to take past head poses (instead of
full-body poses) and the egocentric video". Shapes (defaults): past poses (B, T1, 4, 4) ->
9-D rows ``[t | R[:, 0] | R[:, 1]]`` (B, T1, 9) -> Linear 256; every past frame -> backbone
(B, T1, C, h, w) -> mean over cells, LayerNorm, Linear 256; per step the two embeddings and
a learned step embedding summed -> 3-layer, 8-head transformer encoder -> mean over steps
(B, 256) [+ the goal, with ``model.goal``] -> 3-layer MLP -> (B, T2, 6) -> (B, T2, 9).

The MLP's output is a change from the last past pose: per future step a translation added
to the last position and a rotation vector (axis times angle, radians) that turns the last
past rotation, ``R = R_last exp([w]x)``. An untrained model predicts "stand still, keep
looking the same way" instead of a fixed pose (the canonical camera is a half turn from the
identity, a saddle of the rotation loss), and a small output is a small turn: a 6-D residual
added to the last pose's columns could flip a column through zero, a half turn where the
rotation loss has no gradient back (fits stuck at L1_rot 4.4 did that).
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from and_dataset.lookout.model.backbone_base import Backbone, OnBackbone
from and_dataset.lookout.model.backbones import build_backbone
from and_dataset.lookout.model.bev import with_goal_line
from and_dataset.lookout.model.config import ModelConfig
from and_dataset.lookout.model.losses import matrix_to_rotation_6d, rotation_6d_to_matrix


def poses_9d(T: Tensor) -> Tensor:
    """(..., 4, 4) -> (..., 9): translation, then the rotation's first two columns."""
    return torch.cat([T[..., :3, 3], matrix_to_rotation_6d(T[..., :3, :3])], dim=-1)


class EgoCast(OnBackbone):
    """``forward(batch) -> (B, T2, 9)`` from ``past_poses`` and every past frame."""

    def __init__(self, cfg: ModelConfig, backbone: Backbone):
        super().__init__(cfg, backbone)
        D, C = cfg.egocast_dim, backbone.out_channels
        self.embed = nn.Linear(9, D)
        self.frame_embed: nn.Module | None = None
        if C > 0:  # backbone none: poses only
            self.frame_embed = nn.Sequential(nn.LayerNorm(C), nn.Linear(C, D))
        self.step = nn.Parameter(torch.zeros(cfg.T1, D))
        nn.init.normal_(self.step, std=0.02)
        layer = nn.TransformerEncoderLayer(
            D, cfg.egocast_heads, 4 * D, dropout=0.0, activation="gelu", batch_first=True,
            norm_first=True,
        )  # fmt: skip
        self.encoder = nn.TransformerEncoder(layer, cfg.egocast_layers, enable_nested_tensor=False)
        self.norm = nn.LayerNorm(D)
        c_in = D + 3 * int(cfg.goal)
        H = cfg.head_dim
        self.head = nn.Sequential(
            nn.Linear(c_in, H), nn.LayerNorm(H), nn.GELU(),
            nn.Linear(H, H), nn.LayerNorm(H), nn.GELU(),
            nn.Linear(H, cfg.T2 * 6),
        )  # fmt: skip
        with torch.no_grad():  # starts at the last past pose
            self.head[-1].weight.mul_(0.01)
            self.head[-1].bias.zero_()

    def forward(self, batch: dict) -> Tensor:
        """Uses ``batch["feats"]`` (B, T1, C, h, w) when present, else runs the backbone on
        every frame of ``images``."""
        past = poses_9d(batch["past_poses"].float())  # B, T1, 9
        B, T1 = past.shape[:2]
        if T1 != self.cfg.T1:
            raise ValueError(f"past_poses has {T1} steps, the model takes {self.cfg.T1}")
        tokens = self.embed(past) + self.step  # B, T1, D
        if self.frame_embed is not None:
            feats = batch.get("feats")
            if feats is None:
                feats = self.encode_frames(batch["images"])
            if feats.shape[1] != T1:
                raise ValueError(f"feats has {feats.shape[1]} frames, past_poses {T1}")
            tokens = tokens + self.frame_embed(feats.float().flatten(3).mean(dim=-1))
        x = self.norm(self.encoder(tokens).mean(dim=1))  # B, D
        if self.cfg.goal:
            x = torch.cat([x, batch["goal"].float()], dim=-1)
        delta = self.head(x).view(B, self.cfg.T2, 6)
        R_last = rotation_6d_to_matrix(past[:, -1:, 3:])  # B, 1, 3, 3
        R = R_last @ torch.linalg.matrix_exp(skew(delta[..., 3:]))
        out = torch.cat([delta[..., :3] + past[:, -1:, :3], matrix_to_rotation_6d(R)], dim=-1)
        if self.cfg.goal_prior == "line":  # the last past pose is the canonical origin
            out = with_goal_line(out, batch["goal"])
        return out


def skew(w: Tensor) -> Tensor:
    """(..., 3) rotation vectors -> (..., 3, 3) skew-symmetric matrices [w]x."""
    z = torch.zeros_like(w[..., 0])
    rows = [z, -w[..., 2], w[..., 1], w[..., 2], z, -w[..., 0], -w[..., 1], w[..., 0], z]
    return torch.stack(rows, dim=-1).view(*w.shape[:-1], 3, 3)


def build_egocast(cfg: ModelConfig) -> EgoCast:
    """The EgoCast-style model of a configuration (its backbone as LookOut's)."""
    return EgoCast(cfg, build_backbone(cfg))
