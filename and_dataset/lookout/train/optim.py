"""The paper's optimisation: AdamW (weight decay except biases and norms), OneCycle with
linear annealing, optional gradient-norm clipping."""

from __future__ import annotations

import math

import torch
from torch import nn

from and_dataset.lookout.train.config import TrainConfig

_NORMS = (
    nn.LayerNorm,
    nn.GroupNorm,
    nn.LocalResponseNorm,
    nn.modules.batchnorm._BatchNorm,
    nn.modules.instancenorm._InstanceNorm,
    nn.RMSNorm,
)


def _is_norm(module: nn.Module) -> bool:
    # Project-local norm layers (e.g. a channels-first LayerNorm) are named ...Norm...
    return isinstance(module, _NORMS) or "norm" in type(module).__name__.lower()


def split_decay(model: nn.Module) -> tuple[list[str], list[str]]:
    """Names of the trainable parameters with and without weight decay.

    No decay: biases (any 1-D parameter, e.g. layer-scale vectors too) and every parameter
    of a normalisation layer. Frozen parameters are in neither list.
    """
    norm_params = {
        id(p) for m in model.modules() if _is_norm(m) for p in m.parameters(recurse=False)
    }
    decay, no_decay = [], []
    for name, p in model.named_parameters():
        if not p.requires_grad:
            continue
        if p.ndim <= 1 or name.endswith(".bias") or id(p) in norm_params:
            no_decay.append(name)
        else:
            decay.append(name)
    return decay, no_decay


def build_optimizer(model: nn.Module, cfg: TrainConfig) -> torch.optim.AdamW:
    """AdamW over the trainable parameters, two groups: decayed and not."""
    decay, no_decay = split_decay(model)
    params = dict(model.named_parameters())
    groups = [
        {"params": [params[n] for n in decay], "weight_decay": cfg.weight_decay},
        {"params": [params[n] for n in no_decay], "weight_decay": 0.0},
    ]
    return torch.optim.AdamW(groups, lr=cfg.lr, betas=cfg.betas)


def build_scheduler(opt: torch.optim.Optimizer, cfg: TrainConfig):
    """OneCycle over ``cfg.steps`` steps, linear annealing, warm-up ``cfg.pct_start``."""
    return torch.optim.lr_scheduler.OneCycleLR(
        opt,
        max_lr=cfg.lr,
        total_steps=cfg.steps,
        pct_start=_warmup_share(cfg.pct_start, cfg.steps),
        anneal_strategy="linear",
        div_factor=cfg.div_factor,
        final_div_factor=cfg.final_div_factor,
    )


def _warmup_share(pct_start: float, steps: int) -> float:
    """``pct_start``, unless the warm-up comes out at exactly one step: OneCycleLR then
    divides by a zero-length phase (e.g. 20 steps at 0.05), so take half a step more."""
    if math.isclose(pct_start * steps, 1.0):
        return 1.5 / steps
    return pct_start


def clip_gradients(model: nn.Module, max_norm: float) -> float:
    """The global gradient norm before clipping; clipped to ``max_norm`` when it is > 0."""
    params = [p for p in model.parameters() if p.grad is not None]
    if not params:
        return 0.0
    if max_norm > 0:
        return float(torch.nn.utils.clip_grad_norm_(params, max_norm))
    return float(torch.linalg.vector_norm(torch.stack([p.grad.norm() for p in params])))
