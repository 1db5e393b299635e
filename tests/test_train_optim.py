"""The paper's optimisation: decay groups, OneCycle (linear, pct_start 0.05), clipping."""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from and_dataset.lookout.train.config import TrainConfig
from and_dataset.lookout.train.optim import (
    build_optimizer,
    build_scheduler,
    clip_gradients,
    split_decay,
)


class ChannelsNorm(nn.Module):
    """A project-style norm layer that is not a torch.nn norm class."""

    def __init__(self, c: int):
        super().__init__()
        self.weight = nn.Parameter(torch.ones(c))
        self.shift = nn.Parameter(torch.zeros(1, c, 1, 1))  # 4-D, but a norm parameter


class Tiny(nn.Module):
    def __init__(self):
        super().__init__()
        self.conv = nn.Conv2d(3, 4, 3)
        self.norm = nn.LayerNorm(4)
        self.cnorm = ChannelsNorm(4)
        self.fc = nn.Linear(4, 2)
        self.frozen = nn.Linear(2, 2)
        self.frozen.requires_grad_(False)
        self.token = nn.Parameter(torch.zeros(1, 1, 4))


def test_weight_decay_skips_biases_and_norms():
    decay, no_decay = split_decay(Tiny())
    assert sorted(decay) == ["conv.weight", "fc.weight", "token"]
    assert sorted(no_decay) == [
        "cnorm.shift",
        "cnorm.weight",
        "conv.bias",
        "fc.bias",
        "norm.bias",
        "norm.weight",
    ]
    opt = build_optimizer(Tiny(), TrainConfig())
    assert [g["weight_decay"] for g in opt.param_groups] == [0.05, 0.0]
    assert sum(len(g["params"]) for g in opt.param_groups) == 9  # frozen ones left out


def test_decay_is_applied_only_to_the_decay_group():
    """One AdamW step with zero gradients: only decayed weights shrink, by lr * wd."""
    model = Tiny()
    cfg = TrainConfig(lr=0.1, steps=10)
    opt = build_optimizer(model, cfg)
    before = {n: p.detach().clone() for n, p in model.named_parameters()}
    for p in model.parameters():
        p.grad = torch.zeros_like(p)
    opt.step()
    lr = opt.param_groups[0]["lr"]
    for n, p in model.named_parameters():
        if n in ("conv.weight", "fc.weight"):
            torch.testing.assert_close(p, before[n] * (1 - lr * 0.05))
        else:
            torch.testing.assert_close(p, before[n], rtol=0, atol=0)


def test_one_cycle_is_linear_with_five_percent_warm_up():
    cfg = TrainConfig(lr=1e-3, steps=1000)
    opt = build_optimizer(nn.Linear(2, 2), cfg)
    sched = build_scheduler(opt, cfg)
    lrs = []
    for _ in range(cfg.steps):
        lrs.append(opt.param_groups[0]["lr"])
        opt.step()
        sched.step()
    lrs = np.array(lrs)
    peak = int(np.argmax(lrs))
    assert abs(peak - 0.05 * cfg.steps) <= 1 and np.isclose(lrs[peak], 1e-3)
    assert np.isclose(lrs[0], 1e-3 / 25)
    assert np.isclose(lrs[-1], 1e-3 / 25 / 1e4, rtol=0.05, atol=1e-9)
    # Linear on both sides of the peak: constant first differences.
    for part in (lrs[: peak + 1], lrs[peak:]):
        d = np.diff(part)
        assert np.allclose(d, d[0], rtol=1e-6, atol=1e-12)


def test_every_short_run_has_a_schedule():
    """1 to 80 steps, among them 20 (a warm-up of exactly one step, where OneCycleLR alone
    divides by zero): every learning rate finite, positive and at most the peak."""
    for steps in range(1, 81):
        cfg = TrainConfig(lr=1e-3, steps=steps)
        opt = build_optimizer(nn.Linear(2, 2), cfg)
        sched = build_scheduler(opt, cfg)
        for _ in range(steps):
            lr = opt.param_groups[0]["lr"]
            assert np.isfinite(lr) and 0 < lr <= 1e-3 * (1 + 1e-9), (steps, lr)
            opt.step()
            sched.step()


def test_gradient_clipping_caps_the_global_norm():
    model = nn.Linear(3, 3)
    for p in model.parameters():
        p.grad = torch.full_like(p, 10.0)
    expected = float(np.sqrt(12) * 10.0)  # 12 entries of 10
    assert np.isclose(clip_gradients(model, 0.0), expected)  # 0: measure only
    assert np.isclose(clip_gradients(model, 1.0), expected)
    norm = torch.linalg.vector_norm(torch.cat([p.grad.flatten() for p in model.parameters()]))
    assert np.isclose(float(norm), 1.0, rtol=1e-5)
