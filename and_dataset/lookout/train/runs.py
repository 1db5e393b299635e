"""A training run's folder: resolved config, metrics CSV, atomic checkpoints.

    run.json              marks the folder as made by ``and-train fit`` (dataset, world size)
    config.toml           the resolved ``[train]`` and ``[model]`` configuration
    metrics.csv           one row per log interval (train) and per validation (val)
    curves.png            each loss term against the step, train and val, redrawn per row
    tensorboard/          the same scalars, where ``tensorboard`` is installed
    checkpoints/          step_NNNNNNNN.pt (the newest ``keep`` of them) and last.pt

Nothing in the folder that ``and-train`` did not write is ever removed.
"""

from __future__ import annotations

import errno
import json
import os
import pickle
import random
import re
from pathlib import Path

import numpy as np
import torch

from and_dataset.core.atomic import OutputKind, foreign_file
from and_dataset.core.errors import InputError, OutputError
from and_dataset.core.own_files import is_own
from and_dataset.core.safe_files import link_atomic, new_file, refuse_link, write_atomic
from and_dataset.core.untrusted import check_regular, read_regular
from and_dataset.lookout.train.curves import RunFileError
from and_dataset.lookout.train.curves import tb_write as tb_write  # the run folder's API
from and_dataset.lookout.train.curves import tensorboard as tensorboard
from and_dataset.lookout.train.metrics_csv import (
    HEADER,
    METRICS,
    Metrics,
    check_metrics,
    read_metrics,
)

__all__ = ["METRICS", "Metrics", "read_metrics"]  # the run folder's API, kept in metrics_csv

MARKER = "run.json"
OURS = (MARKER, "config.toml", "metrics.csv", "curves.png", "tensorboard", "checkpoints")
# every file a run folder holds (core.atomic.OutputKind.files patterns)
FILES = (
    MARKER,
    "config.toml",
    "metrics.csv",
    "curves.png",
    "tensorboard/events.out.tfevents.*",
    "checkpoints/step_<n>.pt",
    "checkpoints/last.pt",
)
# the folders of a run whose every file is fit's own (those FILES names in them): a
# replaced run's files there go
REPLACED = {
    folder: tuple(f.split("/", 1)[1] for f in FILES if f.startswith(folder + "/"))
    for folder in ("tensorboard", "checkpoints")
}


class RunFolder:
    """The files of one run; only rank 0 creates one."""

    def __init__(self, path: Path | str):
        self.path = Path(path)
        self.checkpoints = self.path / "checkpoints"
        self.metrics = self.path / "metrics.csv"
        self.config = self.path / "config.toml"

    @property
    def last(self) -> Path:
        return self.checkpoints / "last.pt"

    def is_run(self) -> bool:
        return (self.path / MARKER).is_file()

    def info(self) -> dict:
        try:
            info = json.loads(read_regular(self.path / MARKER, 2**20))
        except (ValueError, RecursionError, InputError) as exc:
            raise InputError(f"not a readable run folder ({str(exc)[:160]})", self.path) from exc
        if not isinstance(info, dict):
            raise InputError(f"not a readable run folder ({MARKER} is not an object)", self.path)
        return info


def check_folder(path: Path | str, resume: bool, overwrite: bool) -> RunFolder:
    """Refuse a folder that may not be used; touches nothing (every rank may call it)."""
    run = RunFolder(path)
    if resume and overwrite:
        raise OutputError("--resume and --overwrite exclude each other", run.path)
    if run.path.is_symlink():  # its lock would be another's than the real folder's
        raise OutputError("is a symlink; not followed: choose another --out", run.path)
    if run.path.exists() and not run.path.is_dir():
        raise OutputError("exists and is not a folder; choose another --out", run.path)
    non_empty = run.path.is_dir() and any(run.path.iterdir())
    if run.last.exists() and not run.last.is_file():  # a FIFO or a folder at last.pt
        raise InputError(
            "is not a regular file where the run's last checkpoint belongs; remove it", run.last
        )
    if resume:
        if not run.path.exists():
            raise InputError("no such run folder to resume; start it without --resume", run.path)
        if not run.is_run():
            raise InputError(
                "nothing to resume: not a run folder of and-train fit (no run.json)", run.path
            )
        if not run.last.is_file():
            raise InputError(
                "nothing to resume: the run stopped before its first checkpoint (no "
                "checkpoints/last.pt); start it again without --resume (its files are replaced)",
                run.path,
            )
        if run.metrics.exists() or run.metrics.is_symlink():
            check_metrics(run.metrics)  # a missing one is made anew
    elif non_empty and not run.is_run():
        raise OutputError(
            "exists and is not a run folder of and-train fit (no run.json); nothing was "
            "changed: choose another --out or empty it",
            run.path,
        )
    elif non_empty and run.last.is_file() and not overwrite:
        raise OutputError(
            "holds a run with checkpoints; pass --resume to continue it or --overwrite to "
            "replace it",
            run.path,
        )
    elif non_empty:  # replaced: with --overwrite, or a run stopped before its checkpoint
        refuse_foreign(run)
    return run


def is_unstarted(run: RunFolder) -> bool:
    """A run folder whose run stopped before its first checkpoint: nothing in it to resume,
    so a new start replaces its files without --overwrite."""
    return run.is_run() and not run.last.is_file()


def refuse_foreign(run: RunFolder) -> None:
    """Refuse to replace a run whose ``tensorboard/`` or ``checkpoints/`` holds a file fit
    never writes there, or with a folder at one of fit's file names (touches nothing)."""
    for name in OURS:
        p = run.path / name
        if p.is_symlink() or not p.is_dir():
            continue  # a link is unlinked, never followed
        own = REPLACED.get(name)
        foreign = "" if own is None else foreign_file(p, OutputKind(name, bool, own))
        if foreign is not None:
            where = f"{name}/{foreign}" if foreign else f"a folder {name}"
            raise OutputError(
                f"holds {where}, which this toolkit did not write; nothing was replaced: move "
                "it out of the folder or choose another --out",
                run.path,
            )


def create(run: RunFolder, info: dict, config_toml: str, overwrite: bool) -> None:
    """Make the folder (replacing only and-train's own files when ``overwrite``)."""
    try:
        if overwrite or is_unstarted(run):
            refuse_foreign(run)  # again: nothing of yours appeared meanwhile
            for name in OURS:
                p = run.path / name
                if name in REPLACED and p.is_dir() and not p.is_symlink():
                    _remove_own(p, REPLACED[name])  # only fit's files are in there
                elif p.is_symlink() or p.is_file():
                    p.unlink()
        run.checkpoints.mkdir(parents=True, exist_ok=True)
        _atomic_write(run.config, config_toml.encode())
        _atomic_write(run.path / MARKER, (json.dumps(info, indent=2) + "\n").encode())
        _atomic_write(run.metrics, HEADER.encode())
    except OSError as exc:
        raise OutputError(f"cannot write the run folder ({exc.strerror})", run.path) from exc


def _remove_own(folder: Path, patterns: tuple[str, ...]) -> None:
    """The regular files of ``folder`` named by ``patterns`` (and their temporaries)."""
    for p in folder.iterdir():
        name = p.name[1:-4] if p.name.startswith(".") and p.name.endswith(".tmp") else p.name
        if any(is_own(name, g) for g in patterns) and p.is_file() and not p.is_symlink():
            p.unlink()


def _atomic_write(path: Path, data: bytes) -> None:
    write_atomic(path, data)  # a temporary file of our own, never through a link


CHECKPOINT = re.compile(r"step_\d{8,}\.pt")  # the names save_checkpoint gives; nothing else pruned


def by_step(p: Path) -> int:
    """A checkpoint's step, to order them (``step_100000000.pt`` comes after 8 digits)."""
    return int(p.name[5:-3])


def save_checkpoint(run: RunFolder, state: dict, step: int, keep: int) -> Path:
    """``step_NNNNNNNN.pt`` and ``last.pt``, each complete or absent; prune to ``keep``."""
    final = run.checkpoints / f"step_{step:08d}.pt"
    if run.checkpoints.is_symlink() or not run.checkpoints.is_dir():
        raise refuse_link(run.checkpoints, "checkpoints")
    try:
        with new_file(final, "a checkpoint's temporary file") as fh:
            _save(state, fh, run.checkpoints)
        link_atomic(final, run.last)
    except (OSError, RuntimeError) as exc:
        why = getattr(exc, "strerror", None) or str(exc).splitlines()[0][:160]
        raise RunFileError(f"cannot write a checkpoint ({why})", run.checkpoints) from exc
    old = sorted(
        (p for p in run.checkpoints.iterdir() if CHECKPOINT.fullmatch(p.name)), key=by_step
    )
    for p in old[: max(0, len(old) - keep)]:
        if p.is_file() and not p.is_symlink():
            p.unlink()
    return final


def _save(state: dict, fh, folder: Path) -> None:
    """``torch.save``, whose failed write (a full disk) is its own RuntimeError ("unexpected
    pos ..."): raised as the OSError behind it where one is known."""
    try:
        torch.save(state, fh)
    except RuntimeError as exc:
        cause = _os_error(exc, folder)
        if cause is None:
            raise
        raise OSError(cause.errno, cause.strerror) from exc


def _os_error(exc: BaseException, folder: Path) -> OSError | None:
    """The OSError in ``exc``'s chain, else ENOSPC when ``folder``'s file system has no
    free block left (asked while the failed file still holds its blocks), else None."""
    seen: set[int] = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, OSError) and exc.strerror:
            return exc
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__
    try:
        full = os.statvfs(folder).f_bavail == 0
    except OSError:
        full = False
    return OSError(errno.ENOSPC, os.strerror(errno.ENOSPC)) if full else None


def _numpy_rng_globals() -> list:
    """What the NumPy RNG state of a checkpoint pickles (an ndarray of uint32), allowed
    through torch's weights-only unpickler beside tensors and plain data."""
    reconstruct = np.ndarray.__reduce__(np.zeros(1, np.uint32))[0]  # numpy(._core).multiarray
    return [np.dtype, np.ndarray, reconstruct, type(np.dtype(np.uint32))]


def load_checkpoint(path: Path, map_location="cpu") -> dict:
    """A checkpoint read with ``weights_only=True``: tensors, plain data and the NumPy RNG
    array only, so a checkpoint from someone else's folder cannot run code when loaded."""
    check_regular(path)  # a FIFO would block torch.load for ever
    try:
        with torch.serialization.safe_globals(_numpy_rng_globals()):
            return torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as exc:
        lines = [ln.strip() for ln in str(exc).splitlines() if "global" in ln.lower()]
        first = lines[0].removeprefix("WeightsUnpickler error: ") if lines else type(exc).__name__
        raise InputError(
            f"checkpoint holds more than weights and plain data, refused unloaded ({first})",
            path,
        ) from exc
    except (OSError, RuntimeError, EOFError) as exc:
        why = str(exc).splitlines()[0][:160] if str(exc) else ""
        why = why or ("empty or cut short" if isinstance(exc, EOFError) else type(exc).__name__)
        raise InputError(f"unreadable checkpoint ({why})", path) from exc


def rng_state(device: torch.device) -> dict:
    """The torch (and CUDA), NumPy and Python RNG states."""
    state = {
        "torch": torch.get_rng_state(),
        "numpy": np.random.get_state(),
        "python": random.getstate(),
    }
    if device.type == "cuda":
        state["cuda"] = torch.cuda.get_rng_state(device)
    return state


def set_rng_state(state: dict, device: torch.device) -> None:
    torch.set_rng_state(state["torch"])
    np.random.set_state(state["numpy"])
    random.setstate(state["python"])
    if "cuda" in state and device.type == "cuda":
        torch.cuda.set_rng_state(state["cuda"], device)


def checkpoint_state(
    model, opt, sched, step: int, stream: dict, device, configs: dict, world: int
) -> dict:
    """What a checkpoint holds: weights, optimiser, scheduler, RNG, stream position."""
    return {
        "step": step,
        **stream,  # "position" and "acc": where the data stream and the log interval are
        "model": model.state_dict(),
        "optimizer": opt.state_dict(),
        "scheduler": sched.state_dict(),
        "rng": rng_state(device),
        "world": world,
        "config": configs,
    }


def _count(v, low: int = 0, high: float = float("inf")) -> bool:
    return isinstance(v, int) and not isinstance(v, bool) and low <= v <= high


def _number(v) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and np.isfinite(v)


def _damage(state, steps: int, world: int) -> str | None:
    """What in a checkpoint's bookkeeping is not what ``checkpoint_state`` writes."""
    if not isinstance(state, dict):
        return f"holds a {type(state).__name__}, not a checkpoint's dict"
    if not _count(state.get("step"), 0, steps):
        return f"step {state.get('step')!r:.40} is not a step in 0..{steps} (train.steps)"
    if state.get("world") != world:
        return f"world {state.get('world')!r:.40} is not the run's {world} process(es)"
    pos, acc = state.get("position"), state.get("acc")
    if not (isinstance(pos, dict) and set(pos) == {"epoch", "batch"}) or not all(
        _count(v) for v in pos.values()
    ):
        return f"position {pos!r:.60} is not {{epoch, batch}} counts"
    keys = {"loss", "trans", "rot", "grad_norm", "steps"}
    if not (isinstance(acc, dict) and set(acc) == keys and _count(acc["steps"])) or not all(
        _number(acc[k]) for k in keys - {"steps"}
    ):
        return f"acc {acc!r:.60} is not the sums {sorted(keys)}"
    return None


def restore(run: RunFolder, model, opt, sched, device, world: int, data, steps: int) -> dict:
    """Load ``last.pt`` into model, optimiser, scheduler and the RNGs; returns the state,
    its step (at most ``steps``), stream position and log sums checked."""
    info = run.info()
    if info.get("world") != world:
        raise InputError(
            f"the run used {info.get('world')} process(es); resume it with as many "
            f"(this is {world}) so that each rank sees the same batches",
            run.path,
        )
    if not isinstance(info.get("dataset"), str):
        raise InputError(f"not a readable run folder (no dataset in {MARKER})", run.path)
    if Path(info["dataset"]) != Path(data).resolve():
        raise InputError(
            f"the run trained on {info['dataset']}, not {Path(data).resolve()}", run.path
        )
    # On the CPU: RNG states must stay CPU tensors; load_state_dict moves the rest.
    state = load_checkpoint(run.last, map_location="cpu")
    if (problem := _damage(state, steps, world)) is not None:
        raise InputError(
            f"is damaged: {problem}; resume with the checkpoint the run wrote, or start a new run",
            run.last,
        )
    model.load_state_dict(state["model"])
    opt.load_state_dict(state["optimizer"])
    sched.load_state_dict(state["scheduler"])
    set_rng_state(state["rng"], device)
    return state
