"""The goal input works: at an equal budget LookOut+goal beats LookOut on held-out clips
whose future is decided by the goal (each clip walks straight to its own goal)."""

from __future__ import annotations

import torch

from and_dataset.lookout.model.config import ModelConfig
from and_dataset.lookout.model.losses import matrix_to_rotation_6d
from and_dataset.lookout.model.network import build_model
from and_dataset.lookout.train.config import TrainConfig
from and_dataset.lookout.train.quickfit import Clips, fit_in_memory, l1_errors

T1 = T2 = 4
S = 32


def goal_clips(n: int, seed: int) -> Clips:
    """A level camera walking ahead at 1.2 m/s, then straight to a goal drawn uniformly in
    X [-2, 2] x Z [0.5, 3] m at 0.25 s steps; the frames' features are noise, so only the
    goal tells one clip's future from another's."""
    g = torch.Generator().manual_seed(seed)
    R = torch.diag(torch.tensor([-1.0, -1.0, 1.0]))
    past = torch.eye(4).repeat(n, T1, 1, 1)
    past[..., :3, :3] = R
    past[..., 2, 3] = 0.3 * torch.arange(-(T1 - 1), 1, dtype=torch.float32)
    goal = torch.stack(
        [
            4 * torch.rand(n, generator=g) - 2,
            torch.zeros(n),
            0.5 + 2.5 * torch.rand(n, generator=g),
        ],
        dim=-1,
    )
    frac = torch.arange(1, T2 + 1, dtype=torch.float32) / T2
    t = frac[None, :, None] * goal[:, None]  # n, T2, 3
    rot = matrix_to_rotation_6d(R).expand(n, T2, 6)
    K = torch.tensor([[S / 2, 0, (S - 1) / 2], [0, S / 2, (S - 1) / 2], [0, 0, 1.0]])
    return Clips(
        {
            "feats": torch.randn(n, T1, 3, 8, 8, generator=g),
            "K": K.expand(n, T1, 3, 3).clone(),
            "past_poses": past,
            "future_9d": torch.cat([t, rot], dim=-1),
            "goal": goal,
        }
    )


CFG = dict(
    backbone="rgb", image_size=S, feature_size=8, T1=T1, T2=T2, grid_zyx=(16, 4, 16),
    voxel_m=(0.6, 0.5, 0.6), bev_dim=8, head_dim=32,
)  # fmt: skip


def test_goal_variant_beats_no_goal_at_equal_budget():
    """150 steps of batch 8, seed 0 for both. Measured over seeds 0-2 (L1_trans, m):
    no goal 0.946 (0.9462, 0.9464, 0.9466), goal 0.311 +- 0.13 (0.169, 0.424, 0.341):
    ratios 0.18 - 0.45; asserted below 0.7."""
    train_set, test_set = goal_clips(96, 0), goal_clips(48, 1)
    train = TrainConfig(steps=150, batch_size=8, lr=2e-3, grad_clip=1.0, seed=0, threads=1)
    errors = {}
    for goal in (False, True):
        torch.manual_seed(0)
        model = build_model(ModelConfig(**CFG, goal=goal))
        fit_in_memory(model, train_set, train)
        errors[goal] = l1_errors(model, test_set)[0]
    print("L1_trans without / with the goal:", errors)
    assert errors[True] < 0.7 * errors[False]


def test_the_line_prior_starts_on_the_straight_line_to_the_goal():
    """``goal_prior=line``: with the head's last layer at zero, LookOut and EgoCast predict
    the steady walk to the goal (step k of T2 at k / T2 of the way) and the rotations they
    predict without the prior; the prior needs the goal."""
    import numpy as np
    import pytest

    from and_dataset.lookout.model.config import ConfigError

    clips = goal_clips(6, 3)
    batch = {k: v for k, v in clips.tensors.items() if k != "future_9d"}
    line = np.asarray(batch["goal"], np.float64)[:, None] * (np.arange(1, T2 + 1) / T2)[:, None]
    for kind in ("lookout", "egocast"):
        outs = {}
        for prior in ("none", "line"):
            torch.manual_seed(0)
            model = build_model(ModelConfig(**CFG, kind=kind, goal=True, goal_prior=prior))
            last = model.pose_head.mlp[-1] if kind == "lookout" else model.head[-1]
            with torch.no_grad():
                last.weight.zero_()
                outs[prior] = model(batch).detach()
        # float32: goals up to 3.6 m, a few roundings
        np.testing.assert_allclose(outs["line"][..., :3].numpy(), line, rtol=0, atol=2e-6)
        assert float(outs["none"][..., :3].abs().max()) == 0.0
        torch.testing.assert_close(outs["line"][..., 3:], outs["none"][..., 3:])
    # Untrained, the line prior's LookOut walks the line (its last layer's translation rows
    # start at 1 %), where the paper's head starts far off it (seed 0: 0.009 m and 0.91 m).
    torch.manual_seed(0)
    fresh = build_model(ModelConfig(**CFG, goal=True, goal_prior="line"))(batch).detach()
    off = np.abs(fresh[..., :3].numpy() - line).max()
    torch.manual_seed(0)
    paper = build_model(ModelConfig(**CFG, goal=True))(batch).detach()
    assert off < 0.02 < 0.1 < np.abs(paper[..., :3].numpy()).max()
    with pytest.raises(ConfigError, match="model.goal_prior line needs model.goal"):
        ModelConfig(**CFG, goal_prior="line")
