"""A LookOut model as an evaluation method: reads each clip's past frames through the
loader and turns the model's 9-D outputs into (T2, 4, 4) poses. ``run:RUN_DIR`` loads a
trained model and wraps it in ``ModelPredictor``."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from and_dataset.core.errors import AndError
from and_dataset.geometry.rotations import rotation_6d_to_matrix
from and_dataset.geometry.se3 import make_T
from and_dataset.loader import ClipDataset
from and_dataset.lookout.evaluate.evaluation import EvalClip, EvalSet
from and_dataset.lookout.train.data import check_stored_depth, sample_config


class ModelPredictor:
    """Future poses of a ``LookOut`` model for an EvalSet's clips (batched, no gradients)."""

    def __init__(
        self,
        model: torch.nn.Module,
        evalset: EvalSet,
        name: str = "lookout",
        batch_size: int = 8,
        device: str = "cpu",
        allow_unblurred: bool = False,
        points: int = 4096,
    ):
        self.model, self.evalset, self.name = model, evalset, name
        self.batch_size, self.device = int(batch_size), torch.device(device)
        cfg = model.cfg
        self.uses_goal = bool(cfg.goal)
        T2 = evalset.poses.shape[1] - evalset.T1
        if (cfg.T1, cfg.T2) != (evalset.T1, T2):
            raise AndError(
                f"model {name!r} takes T1={cfg.T1}, T2={cfg.T2}; the dataset's clips have "
                f"T1={evalset.T1}, T2={T2}"
            )
        check_stored_depth(evalset.root, cfg, f"model {name!r}")
        sample = sample_config(cfg, points=points)
        self.dataset = ClipDataset(evalset.root, evalset.split, sample, allow_unblurred)
        if self.dataset.index.clip_id != evalset.clip_id:
            raise AndError(f"{evalset.root}: the loader's clips differ from the evaluator's")

    @torch.no_grad()
    def predict(self, clips: Sequence[EvalClip]) -> np.ndarray:
        self.model.eval().to(self.device)
        keys = ["images", "K", "past_poses", "goal", "points", "points_mask", "depth"]
        out = []
        for start in range(0, len(clips), self.batch_size):
            samples = [self.dataset[c.position] for c in clips[start : start + self.batch_size]]
            batch = {
                k: torch.stack([s[k] for s in samples]).to(self.device)
                for k in keys
                if k in samples[0]
            }
            out.append(self.model(batch).double().cpu().numpy())  # B, T2, 9
        nine = np.concatenate(out)
        return make_T(rotation_6d_to_matrix(nine[..., 3:]), nine[..., :3])
