"""and-train on a full disk and with an --out that belongs to another output: one line that
names the file and the reason, what was kept and how to go on; nothing half written.

A full disk is modelled where the writers meet the file system (a write that fails with
ENOSPC once the free bytes are used up), so these tests need neither root nor a small
file system of their own."""

from __future__ import annotations

import ast
import errno
import importlib
import json
import os
import shutil
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from and_cli.train import main
from and_dataset.core.atomic import DATASET, OutputKind, building
from and_dataset.lookout.model.network import build_model
from and_dataset.lookout.train import curves, runs
from and_dataset.lookout.train.cache import OUTPUTS
from and_dataset.lookout.train.config import load
from conftest import TINY, tree_digest

FROZEN = [s for s in TINY if not s.startswith("model.freeze_backbone")]
SETS = [x for s in FROZEN for x in ("--set", s)]
ENOSPC = OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


def one_error(r) -> str:
    """The run failed (exit 1) with exactly one line on stderr, an ``error:`` line."""
    assert r.exit_code == 1, (r.exit_code, r.output, r.exception)
    assert not isinstance(r.exception, Exception) or isinstance(r.exception, SystemExit)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), r.stderr
    return lines[0]


def feature_id() -> str:
    train, model_cfg = load(None, FROZEN)
    torch.manual_seed(train.seed)
    return build_model(model_cfg).backbone.feature_id()


def cache(dataset, out, *more):
    args = ["cache-features", str(dataset), "--backbone", "cnn", "--quiet", *SETS]
    args += ["--out", str(out)] if out is not None else []
    return CliRunner().invoke(main, args + list(more))


# -- cache-features on a full disk --------------------------------------------------------


class _Disk:
    """A file system with ``free`` bytes left under ``root``: a write past them fails with
    ENOSPC, as write(2) does on a full disk. (Pages of a file mapped for writing never
    pass here, as they never pass write(2): a full disk kills such a writer with SIGBUS.)"""

    def __init__(self, root: Path, free: int, real_open):
        self.root, self.free, self.real_open = root, free, real_open

    def open(self, file, mode="r", *args, **kwargs):
        fh = self.real_open(file, mode, *args, **kwargs)
        writes = any(c in mode for c in "wax+")
        inside = isinstance(file, str | os.PathLike) and self.root in Path(file).parents
        return _Budget(fh, self) if writes and inside else fh


class _Budget:
    def __init__(self, fh, disk: _Disk):
        self._fh, self._disk = fh, disk

    def write(self, data) -> int:
        n = memoryview(data).nbytes
        if n > self._disk.free:
            raise ENOSPC
        self._disk.free -= n
        return self._fh.write(data)

    def __getattr__(self, name):
        return getattr(self._fh, name)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self._fh.close()


def test_cache_features_on_a_full_disk_is_one_line_and_leaves_nothing(
    train_dataset, tmp_path, monkeypatch
):
    out = tmp_path / "feat"
    final = out / feature_id()
    shards = json.loads((train_dataset / "meta" / "shards.json").read_text())
    rows = sum(e["rows"] for e in shards if e["table"] == "frames")
    feats = rows * 8 * 8 * 8 * 2  # (rows, 8, 8, 8) float16 of the tiny cnn
    free = feats // 2  # room for the intrinsics and info.json, not for the features
    assert rows * 9 * 4 + 4096 < free
    import builtins

    monkeypatch.setattr(builtins, "open", _Disk(out, free, builtins.open).open)
    r = cache(train_dataset, out)
    assert one_error(r) == f"error: {final}: cannot write the output (No space left on device)"
    assert list(out.iterdir()) == []  # no cache, no .partial, no lock
    monkeypatch.undo()  # space freed: the same command builds the cache
    r = cache(train_dataset, out)
    assert r.exit_code == 0, r.output
    assert np.load(final / "00000.feats.npy").shape == (rows, 8, 8, 8)


# -- fit: the run's bookkeeping and checkpoints on a full disk ------------------------------


def _fit(data, run, *more):
    sets = TINY + ["train.val_split=''", "train.log_every=1", "train.checkpoint_every=2"]
    args = ["fit", "--data", str(data), "--out", str(run), "--quiet"]
    return CliRunner().invoke(main, args + [x for s in sets for x in ("--set", s)] + list(more))


def test_fit_on_a_full_disk_after_a_checkpoint_says_what_is_kept(
    train_dataset, tmp_path, monkeypatch
):
    run = tmp_path / "run"
    last = run / "checkpoints" / "last.pt"
    real = curves.write_atomic

    def full_after_a_checkpoint(path, data):  # the disk fills once step 2 is checkpointed
        if last.is_file():
            raise ENOSPC
        real(path, data)

    monkeypatch.setattr(curves, "write_atomic", full_after_a_checkpoint)
    r = _fit(train_dataset, run, "--set", "train.steps=6")
    resume = f"and-train fit --data {train_dataset} --out {run} --resume"
    assert one_error(r) == (
        f"error: {run / 'curves.png'}: cannot write the run's curves (No space left on "
        f"device); the last checkpoint is kept ({last}); continue with: {resume}"
    )
    assert torch.load(last, weights_only=False)["step"] == 2
    monkeypatch.undo()  # space freed: the resume the line gives goes on from step 2
    r = CliRunner().invoke(main, resume.split()[1:] + ["--quiet"])
    assert r.exit_code == 0, r.output
    steps = [r["step"] for r in runs.read_metrics(run / "metrics.csv")]
    assert steps == [1, 2, 3, 4, 5, 6]


def test_a_metrics_row_cut_short_by_a_full_disk_is_taken_back(tmp_path, monkeypatch):
    metrics = tmp_path / "metrics.csv"
    metrics.write_text(",".join(runs.METRICS) + "\n1,train,0.5,0.25,0.25,0.001,1,2,8\n")
    before = metrics.read_bytes()
    real = os.write
    calls = []

    def half_then_full(fd, data):  # the row's first bytes fit, then the disk is full
        calls.append(fd)
        if len(calls) > 1:
            raise ENOSPC
        return real(fd, bytes(data)[: len(data) // 2])

    monkeypatch.setattr(os, "write", half_then_full)
    with pytest.raises(runs.RunFileError) as err:
        runs.Metrics(metrics).write({"step": 2, "split": "train", "loss": 0.4})
    monkeypatch.undo()
    assert str(err.value) == f"{metrics}: cannot write the run's metrics (No space left on device)"
    assert metrics.read_bytes() == before  # no half row for a resumed run to append after


def test_a_full_disk_during_a_checkpoint_says_no_space(tmp_path, monkeypatch):
    run = runs.RunFolder(tmp_path / "run")
    run.checkpoints.mkdir(parents=True)
    real = runs.new_file
    state = {"step": 1, "w": torch.zeros(64, 64)}

    class Full:  # a checkpoint's file on a disk with 1000 bytes left
        def __init__(self, fh):
            self.fh, self.free = fh, 1000

        def write(self, data):
            n = memoryview(data).nbytes
            if n > self.free:
                raise ENOSPC
            self.free -= n
            return self.fh.write(data)

        def flush(self):
            self.fh.flush()

    import contextlib

    @contextlib.contextmanager
    def on_a_full_disk(final, what):
        with real(final, what) as fh:
            yield Full(fh)

    monkeypatch.setattr(runs, "new_file", on_a_full_disk)
    with pytest.raises(runs.RunFileError) as err:
        runs.save_checkpoint(run, state, 1, keep=2)
    assert str(err.value) == (
        f"{run.checkpoints}: cannot write a checkpoint (No space left on device)"
    )
    assert list(run.checkpoints.iterdir()) == []  # no temporary file, no last.pt


def test_the_tensorboard_writer_thread_fails_in_one_line(tmp_path, monkeypatch):
    pytest.importorskip("torch.utils.tensorboard")
    seen = []
    monkeypatch.setattr(threading, "excepthook", seen.append)  # what would be printed
    run = runs.RunFolder(tmp_path / "run")
    run.path.mkdir()
    tb = runs.tensorboard(run, print)
    tb.add_scalar("train/loss", 1.0, 1)
    tb.writer.flush()
    (events,) = (run.path / "tensorboard").iterdir()
    events.unlink()
    events.mkdir()  # its next write fails in the writer's thread (Is a directory)
    with pytest.raises(runs.RunFileError) as err:
        for step in range(2, 200):
            tb.add_scalar("train/loss", 1.0, step)
        tb.close()
    assert str(err.value) == (
        f"{run.path / 'tensorboard'}: cannot write the run's tensorboard logs (Is a directory)"
    )
    assert seen == []  # no traceback of the thread on stderr


# -- cache-features --out: never inside another output -------------------------------------


@pytest.fixture()
def two_datasets(train_dataset, synthetic_dataset, tmp_path):
    ds, other = tmp_path / "ds", tmp_path / "other"
    shutil.copytree(train_dataset, ds)
    shutil.copytree(synthetic_dataset, other)
    return ds, other


@pytest.mark.parametrize(
    "where, says",
    [
        ("run", "is a run folder of and-train fit; the cache would be written into it"),
        (
            "run/checkpoints",
            "is inside a run folder of and-train fit ({tmp}/run); the cache would be written "
            "into it",
        ),
        ("other", "is an AND dataset; the cache would be written into it"),
        ("ds", "is an AND dataset; the cache would be written into it"),
        ("ds/meta", "is inside an AND dataset ({tmp}/ds); the cache would be written into it"),
        (
            "other/features",
            "is the features folder of another dataset ({tmp}/other), whose fit would find "
            "this cache and refuse it",
        ),
    ],
)
def test_cache_features_refuses_an_out_inside_another_output(two_datasets, tmp_path, where, says):
    ds, other = two_datasets
    runs.create(runs.RunFolder(tmp_path / "run"), {"made_by": "and-train fit"}, "", False)
    before = tree_digest(tmp_path)
    r = cache(ds, tmp_path / where)
    tail = ": choose another --out (by default the cache goes in the dataset's own features folder)"
    assert one_error(r) == f"error: {tmp_path / where}: {says.format(tmp=tmp_path)}{tail}"
    assert tree_digest(tmp_path) == before and not (ds / "features").exists()


def test_cache_features_refuses_an_out_in_a_build_folder(two_datasets, tmp_path):
    ds, _ = two_datasets
    with building(tmp_path / "built", DATASET) as tmp:  # another command's build
        r = cache(ds, tmp / "features")
        assert not (tmp / "features").exists()
    assert one_error(r) == (
        f"error: {tmp / 'features'}: is inside {tmp}, a folder that a command of this toolkit "
        "is building; choose another --out"
    )


def test_cache_features_goes_into_a_folder_of_yours_and_its_own_features(two_datasets, tmp_path):
    ds, _ = two_datasets
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("mine")
    fid = feature_id()
    assert cache(ds, mine).exit_code == 0
    assert sorted(p.name for p in mine.iterdir()) == [fid, "notes.txt"]
    assert (mine / "notes.txt").read_text() == "mine"
    assert not list(tmp_path.glob(".*.lock"))  # the lock of --out went with the command
    assert cache(ds, ds / "features").exit_code == 0  # the default place, spelt out
    assert (ds / "features" / fid / "info.json").is_file()


def test_cache_features_refuses_an_out_another_command_is_writing(two_datasets, tmp_path):
    ds, _ = two_datasets
    out = tmp_path / "new"
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import sys; from and_dataset.core.locks import hold\n"
            "with hold(sys.argv[1]):\n    print('held', flush=True); sys.stdin.read()",
            str(out),
        ],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout.readline() == "held\n"
        line = one_error(cache(ds, out))
    finally:
        holder.communicate("")
    assert line.startswith(f"error: {out}: python (pid {holder.pid} on ")
    assert line.endswith(f"is writing this --out now; wait for it to finish or stop it (its "
                         f"lock: {tmp_path / '.new.lock'})")  # fmt: skip
    assert not out.exists()


def test_every_output_kind_of_the_toolkit_is_known_to_cache_features():
    """A --out inside any of them is refused: the list names every kind there is."""
    root = Path(__file__).resolve().parents[1] / "and_dataset"
    kinds = []
    for path in sorted(root.rglob("*.py")):
        for node in ast.parse(path.read_text()).body:
            call = node.value if isinstance(node, ast.Assign) else None
            if isinstance(call, ast.Call) and ast.unparse(call.func) == "OutputKind":
                module = ".".join(path.relative_to(root.parent).with_suffix("").parts)
                kind = getattr(importlib.import_module(module), node.targets[0].id)
                assert isinstance(kind, OutputKind)
                kinds.append(kind.name)
    assert len(kinds) >= 12 and set(kinds) <= {k.name for k in OUTPUTS}
