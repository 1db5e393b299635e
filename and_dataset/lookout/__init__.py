"""The reference LookOut (paper section 3) in four packages, in the order a user meets them:
``model`` (the network and its losses), ``train`` (the trainer, run folders, the feature
cache), ``evaluate`` (the paper's metrics, baselines and people) and ``deploy`` (a trained
model on frames as they arrive).

The names users reach for are importable from here too; each loads its package (and torch)
only when first used.
"""

from __future__ import annotations

import importlib

_PUBLIC = {
    "Frame": "and_dataset.lookout.deploy.predictor",
    "LookOutPredictor": "and_dataset.lookout.deploy.predictor",
    "ModelConfig": "and_dataset.lookout.model.config",
    "build_model": "and_dataset.lookout.model.network",
    "pose_loss": "and_dataset.lookout.model.losses",
    "register_predictor": "and_dataset.lookout.evaluate.evaluation",
}
__all__ = sorted(_PUBLIC)


def __getattr__(name: str):
    if name not in _PUBLIC:
        raise AttributeError(f"module 'and_dataset.lookout' has no attribute {name!r}")
    return getattr(importlib.import_module(_PUBLIC[name]), name)
