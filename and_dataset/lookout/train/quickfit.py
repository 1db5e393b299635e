"""Small equal-budget fits held in memory, for comparing model variants on a few hundred
clips (``bench/lookout_variants.py`` and the reduced tests): the trainer's model, loss,
optimiser and schedule, without its data loader, run folder or checkpoints.

A frozen backbone's features are computed once per split; each step draws a batch from a
per-seed permutation of the clips (epoch after epoch), so a fit is a function of the
configuration, the clips and the seed.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch

from and_dataset.lookout.model.losses import pose_loss
from and_dataset.lookout.train.data import open_split
from and_dataset.lookout.train.optim import build_optimizer, build_scheduler, clip_gradients

KEYS = ("K", "past_poses", "future_9d", "goal", "points", "points_mask", "depth")


@dataclass
class Clips:
    """One split's clips as stacked tensors: ``feats`` (N, T1, C, h, w) and the model keys."""

    tensors: dict[str, torch.Tensor]

    def __len__(self) -> int:
        return int(self.tensors["past_poses"].shape[0])

    def batch(self, idx: torch.Tensor) -> dict[str, torch.Tensor]:
        return {k: v[idx] for k, v in self.tensors.items()}


@torch.no_grad()
def load_clips(root: Path | str, split: str, model, train_cfg, chunk: int = 32) -> Clips:
    """Every clip of ``split`` with the frozen backbone's features of its past frames."""
    if not model.cfg.freeze_backbone:
        raise ValueError("load_clips precomputes features: model.freeze_backbone must be true")
    ds = open_split(root, split, model.cfg, train_cfg)
    if ds is None:
        raise ValueError(f"{root}: no clips in the {split!r} split")
    model.eval()
    parts: dict[str, list[torch.Tensor]] = {}
    for start in range(0, len(ds), chunk):
        samples = [ds[i] for i in range(start, min(start + chunk, len(ds)))]
        images = torch.stack([s["images"] for s in samples])
        parts.setdefault("feats", []).append(model.encode_frames(images).float())
        for k in KEYS:
            if k in samples[0]:
                parts.setdefault(k, []).append(torch.stack([s[k] for s in samples]))
    return Clips({k: torch.cat(v) for k, v in parts.items()})


def fit_in_memory(model, clips: Clips, train_cfg, log=None) -> list[float]:
    """``train_cfg.steps`` optimiser steps of ``train_cfg.batch_size`` clips (the seed set
    by the caller before building ``model``); returns the per-step losses."""
    from and_dataset.lookout.train.fit import set_train_mode

    if train_cfg.threads:  # as the trainer does
        torch.set_num_threads(train_cfg.threads)
    opt = build_optimizer(model, train_cfg)
    sched = build_scheduler(opt, train_cfg)
    g = torch.Generator().manual_seed(train_cfg.seed)
    order = torch.empty(0, dtype=torch.long)
    losses = []
    set_train_mode(model)
    for step in range(train_cfg.steps):
        if len(order) < train_cfg.batch_size:
            order = torch.cat([order, torch.randperm(len(clips), generator=g)])
        idx, order = order[: train_cfg.batch_size], order[train_cfg.batch_size :]
        batch = clips.batch(idx)
        loss, _ = pose_loss(
            model(batch), batch["future_9d"], train_cfg.lambda_t, train_cfg.lambda_r
        )
        opt.zero_grad(set_to_none=True)
        loss.backward()
        clip_gradients(model, train_cfg.grad_clip)
        opt.step()
        sched.step()
        losses.append(float(loss.detach()))
        if log is not None and (step + 1) % 100 == 0:
            log(f"  step {step + 1}: loss {sum(losses[-100:]) / 100:.4f}")
    return losses


@torch.no_grad()
def l1_errors(model, clips: Clips, chunk: int = 64) -> tuple[float, float]:
    """``(L1_trans, L1_rot)`` over the clips: the means docs/metrics.md defines."""
    model.eval()
    trans = rot = 0.0
    for start in range(0, len(clips), chunk):
        batch = clips.batch(torch.arange(start, min(start + chunk, len(clips))))
        _, parts = pose_loss(model(batch).float(), batch["future_9d"])
        n = batch["future_9d"].shape[0]
        trans += float(parts["trans"]) * n
        rot += float(parts["rot"]) * n
    return trans / len(clips), rot / len(clips)
