"""``run:RUN_DIR`` as an evaluation method: a trained run folder (its resolved
``config.toml`` and a checkpoint) loaded into a ``ModelPredictor``.

``RUN_DIR`` is a folder made by ``and-train fit`` (its ``checkpoints/last.pt`` is used) or a
checkpoint file inside one (``RUN_DIR/checkpoints/step_NNNNNNNN.pt``). The method's name in
the tables is the run folder's name.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch

from and_dataset.core.errors import AndError, InputError
from and_dataset.core.provenance import sha256_bytes
from and_dataset.core.untrusted import read_regular
from and_dataset.lookout.train import runs


@dataclass
class LoadedRun:
    """A trained model with the configuration it was trained with."""

    model: torch.nn.Module
    train: object  # TrainConfig
    model_cfg: object  # ModelConfig
    step: int
    folder: Path
    checkpoint: Path


def locate_run(path: Path) -> tuple[runs.RunFolder, Path]:
    """(run folder, checkpoint file) of ``RUN_DIR`` or ``RUN_DIR/checkpoints/X.pt``."""
    if path.is_file():
        run = runs.RunFolder(path.parent.parent)
        if not run.is_run():
            raise InputError("checkpoint is not inside a run folder made by and-train fit", path)
        return run, path
    run = runs.RunFolder(path)
    if not path.is_dir():
        raise InputError("no such run folder", path)
    if not run.is_run():
        raise InputError("not a run folder made by and-train fit (no run.json)", path)
    if not run.last.is_file():
        raise InputError("the run has no checkpoint yet (no checkpoints/last.pt)", path)
    return run, run.last


def run_config(path: Path | str):
    """``(TrainConfig, ModelConfig)`` of a run folder (or a checkpoint inside one); a value
    its ``config.toml`` cannot hold is named with that file."""
    return _config_of(locate_run(Path(path))[0])


def _config_of(run: runs.RunFolder):
    from and_dataset.lookout.train.config import load

    expected = run.info().get("config_sha256")  # runs started before it was kept: none
    if expected is not None and sha256_bytes(read_regular(run.config, 2**20)) != expected:
        raise InputError(
            "was changed since the run started; its weights were trained with the "
            "configuration it had (restore it, or train a new run)",
            run.config,
        )
    try:
        return load(run.config)
    except AndError as exc:
        if exc.path is not None:
            raise
        raise InputError(str(exc), run.config) from exc


def load_run(path: Path | str, device: str = "cpu") -> LoadedRun:
    """The model of a run folder (or checkpoint) with its weights, in eval mode."""
    from and_dataset.lookout.deploy.inputs import check_device
    from and_dataset.lookout.model.network import build_model

    run, ckpt = locate_run(Path(path))
    train, model_cfg = _config_of(run)
    check_device(device)  # before the checkpoint: a bad device is not the file's fault
    state = runs.load_checkpoint(ckpt, map_location=device)
    if "model" not in state:
        raise InputError("not an and-train checkpoint (no model weights)", ckpt)
    model = build_model(model_cfg)
    try:
        model.load_state_dict(state["model"])
    except RuntimeError as exc:
        first = str(exc).strip().splitlines()[0]
        raise InputError(f"checkpoint does not fit the run's config.toml ({first})", ckpt) from exc
    model.eval().to(device)
    return LoadedRun(model, train, model_cfg, int(state.get("step", 0)), run.path, ckpt)


def make_run_predictor(evalset, arg: str | None, options: dict):
    """The ``run:RUN_DIR`` factory ``and_dataset.lookout.evaluate.evaluation`` calls."""
    from and_dataset.lookout.deploy.model_predictor import ModelPredictor

    if not arg:
        raise AndError("method 'run' needs a run folder: run:RUN_DIR")
    loaded = load_run(arg, options.get("device", "cpu"))
    predictor = ModelPredictor(
        loaded.model,
        evalset,
        name=loaded.folder.name,
        batch_size=options.get("batch_size", 8),
        device=options.get("device", "cpu"),
        allow_unblurred=loaded.train.allow_unblurred,
        points=loaded.train.points,
    )
    predictor.info = {
        "run": str(loaded.folder),
        "checkpoint": str(loaded.checkpoint),
        "step": loaded.step,
        "kind": getattr(loaded.model_cfg, "kind", "lookout"),
        "backbone": loaded.model_cfg.backbone,
        **({"backbone_note": n} if (n := getattr(loaded.model.backbone, "note", None)) else {}),
        "goal": bool(loaded.model_cfg.goal),
    }
    return predictor
