"""``oracle``: the benchmark's predictability floor on synthetic recordings.

For each clip the walker's future is walked again ``samples`` times from its state at the
clip's last past frame, in the same world with the same past and the same people, with
fresh behaviour draws (``and_dataset.synthetic.resimulate``); the prediction is the
per-step median of those futures (translation: per axis; rotation: the sample closest to
the others in L1_rot). What stays between it and the ground truth is chance that no model
could remove from what it sees; ``docs/metrics.md`` says how to read the row.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from and_dataset.core.errors import AndError, InputError
from and_dataset.geometry.se3 import inverse
from and_dataset.lookout.evaluate.metrics import rot_errors
from and_dataset.lookout.evaluate.same_data import synthetic_check

DEFAULT_SAMPLES = 16
MAX_SAMPLES = 1024  # re-walks per clip (64 x the default: hours on a synthetic benchmark)


def median_future(futures: np.ndarray) -> np.ndarray:
    """(K, T2, 4, 4) -> (T2, 4, 4): per-axis median translation, medoid rotation per step."""
    K, T2 = futures.shape[:2]
    out = np.tile(np.eye(4), (T2, 1, 1))
    out[:, :3, 3] = np.median(futures[:, :, :3, 3], axis=0)
    for t in range(T2):
        R = futures[:, t]
        cost = rot_errors(R[:, None], R[None, :]).sum(axis=1)  # K: to every other sample
        out[t, :3, :3] = R[int(np.argmin(cost)), :3, :3]
    return out


@dataclass
class OraclePredictor:
    """The re-simulated median future of every clip of synthetic recordings under ``root``."""

    root: Path
    samples: int = DEFAULT_SAMPLES
    seed: int = 0
    name: str = "oracle"
    uses_goal: bool = False
    info: dict = field(default_factory=dict)
    dataset: object = None  # the AndDataset whose recordings these are (None: unchecked)

    def __post_init__(self):
        if not 1 <= self.samples <= MAX_SAMPLES:
            raise AndError(f"the oracle takes 1..{MAX_SAMPLES} samples, got {self.samples}")
        self._walks: dict[str, object] = {}
        self._same = None if self.dataset is None else synthetic_check(self.dataset)

    def _walk(self, recording_id: str):
        from and_dataset.synthetic.resimulate import Resimulator, read_options

        if recording_id not in self._walks:
            folder = next(
                (f for f in (self.root / recording_id, self.root) if f.name == recording_id),
                None,
            )
            if folder is None or not (folder / "ground_truth" / "scene.json").is_file():
                raise InputError(
                    f"no synthetic recording {recording_id!r} here (the oracle re-walks "
                    f"synthetic recordings only: {recording_id}/ground_truth/scene.json)",
                    self.root,
                )
            if self._same is not None:  # never another walk of the same name
                self._same.check(folder, recording_id)
            self._walks[recording_id] = Resimulator.from_options(read_options(folder))
        return self._walks[recording_id]

    def predict(self, clips: Sequence) -> np.ndarray:
        out, spread = [], []
        for c in clips:
            walk = self._walk(c.recording_id)
            t_past = walk.walk_time(c.t_past_ns)
            t_future = walk.walk_time(c.t_future_ns)
            # the camera on the device, from the last past pose (an input, not the future)
            world_T_device_now = walk.world_T_device(t_past[-1:])[0]
            device_T_camera = inverse(world_T_device_now) @ c.world_T_canon @ c.past[-1]
            rng = np.random.default_rng([self.seed, c.position])
            futures = walk.futures(float(t_past[-1]), t_future, self.samples, rng)
            canon = inverse(c.world_T_canon)[None, None] @ futures @ device_T_camera
            med = median_future(canon)
            spread.append(np.abs(canon[..., :3, 3] - med[None, :, :3, 3]).sum(-1).mean())
            out.append(med)
        self.info = {
            "samples": self.samples,
            "seed": self.seed,
            "mean_L1_trans_to_median": float(np.mean(spread)) if spread else None,
        }
        return np.stack(out)


def make_oracle(evalset, arg: str | None, options: dict) -> OraclePredictor:
    """``oracle`` (the recordings of ``--people synthetic:DIR``) or ``oracle:DIR``."""
    root = arg or options.get("synthetic_root")
    if not root:
        raise AndError(
            "method 'oracle' re-walks synthetic recordings: give oracle:RECORDINGS_DIR or "
            "--people synthetic:RECORDINGS_DIR"
        )
    samples = int(options.get("oracle_samples", DEFAULT_SAMPLES))
    seed = int(options.get("oracle_seed", 0))
    return OraclePredictor(Path(root), samples=samples, seed=seed, dataset=evalset.ds)
