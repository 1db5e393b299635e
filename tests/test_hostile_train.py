"""Hostile and damaged inputs of ``and-train fit``: a feature cache that does not match its
``info.json``, a hand-edited checkpoint on ``--resume``, links and FIFOs in a run folder,
a run folder in or around its dataset.

Each case asserts the exit code, the one ``error:`` line, and that nothing was written
where it must not be (no hang: FIFO cases run in a child process under a timeout).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest
import torch
from click.testing import CliRunner
from test_hostile_outputs import one_error, tree

from and_cli.train import main
from conftest import TINY

FROZEN = [s for s in TINY if not s.startswith("model.freeze_backbone")]
QUICK = ["train.val_split=''", "train.log_every=1"]


def train(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def sets(extra=(), base=TINY):
    return [a for s in [*base, *QUICK, *extra] for a in ("--set", s)]


def train_in_child(*args, timeout: float = 120) -> subprocess.CompletedProcess:
    """``and-train ARGS`` in a child process: a hang fails the test instead of stalling it."""
    code = "import sys; from and_cli.train import main; sys.exit(main())"
    return subprocess.run(
        [sys.executable, "-c", code, *map(str, args)],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=os.path.dirname(__file__),
    )


def child_error(r: subprocess.CompletedProcess, *parts: str) -> str:
    assert r.returncode == 1, (r.returncode, r.stdout, r.stderr)
    errors = [ln for ln in r.stderr.splitlines() if ln.startswith("error: ")]
    assert len(errors) == 1 and "Traceback" not in r.stderr, r.stderr
    for part in parts:
        assert part in errors[0], errors[0]
    return errors[0]


# -- a run folder in or around its dataset (report #2) ------------------------------------


@pytest.mark.parametrize(
    ("where", "said"),
    [("ds/shards/run", "is inside"), ("ds/meta/run", "is inside"), ("ds", "is")],
)
def test_fit_refuses_a_run_folder_in_its_dataset(train_dataset, tmp_path, where, said):
    ds = tmp_path / "ds"
    shutil.copytree(train_dataset, ds)
    before = tree(tmp_path)
    r = train("fit", ds, "--out", tmp_path / where, "--quiet", *sets(["train.steps=1"]))
    one_error(r, f"--out {said} the input", "choose another --out")
    assert tree(tmp_path) == before  # not even a lock beside --out
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]


def test_fit_refuses_a_run_folder_holding_its_dataset(train_dataset, tmp_path):
    box = tmp_path / "box"
    shutil.copytree(train_dataset, box / "ds")
    before = tree(tmp_path)
    r = train("fit", box / "ds", "--out", box, "--quiet", *sets(["train.steps=1"]))
    one_error(r, "--out holds the input", "choose another --out")
    assert tree(tmp_path) == before and sorted(p.name for p in tmp_path.iterdir()) == ["box"]


# -- a feature cache that does not match its info.json (report #3) ------------------------


@pytest.fixture(scope="module")
def cache_src(train_dataset, tmp_path_factory):
    """A copy of the dataset with the tiny frozen cnn's features cached."""
    ds = tmp_path_factory.mktemp("hostile_cache") / "dataset"
    shutil.copytree(train_dataset, ds)
    args = ["cache-features", ds, "--backbone", "cnn", "--quiet"]
    r = train(*args, *[a for s in FROZEN for a in ("--set", s)])
    assert r.exit_code == 0, r.output
    (folder,) = (ds / "features").iterdir()
    return ds, folder


@pytest.fixture()
def cache(cache_src, tmp_path):
    """(dataset, a fresh copy of its cache, fit arguments reading that copy)."""
    ds, src = cache_src
    folder = tmp_path / "fc" / src.name
    shutil.copytree(src, folder)
    args = ["fit", ds, "--out", tmp_path / "run", "--quiet"]
    args += sets(["train.steps=2", f"train.features={folder}"], base=FROZEN)
    return ds, folder, args


def _resave(path, change):
    np.save(path, change(np.load(path)))


def test_the_untouched_cache_trains(cache):
    _, folder, args = cache
    r = train(*args)
    assert r.exit_code == 0, r.output
    assert f"features: read from the cache {folder}" in r.output


DAMAGE = {
    "feats rows cut": (
        lambda f: _resave(f / "00000.feats.npy", lambda a: a[:10]),
        ["00000.feats.npy", "holds float16 (10,", "info.json says float16"],
    ),
    "feats float64": (
        lambda f: _resave(f / "00000.feats.npy", lambda a: a.astype(np.float64)),
        ["holds float64", "info.json says float16"],
    ),
    "feats other channels": (
        lambda f: _resave(f / "00000.feats.npy", lambda a: a[:, :4]),
        ["00000.feats.npy", "info.json says float16"],
    ),
    "K rows cut": (
        lambda f: _resave(f / "00000.K.npy", lambda a: a[:5]),
        ["00000.K.npy", "has shape (5, 3, 3)"],
    ),
    "K NaN": (
        lambda f: _resave(f / "00000.K.npy", lambda a: np.full_like(a, np.nan)),
        ["00000.K.npy", "holds NaN or infinite intrinsics"],
    ),
    "K float64": (
        lambda f: _resave(f / "00000.K.npy", lambda a: a.astype(np.float64)),
        ["00000.K.npy", "holds float64 intrinsics, float32 expected"],
    ),
    "info a list": (
        lambda f: (f / "info.json").write_text("[1]"),
        ["info.json", "not a JSON object"],
    ),
    "info nested deep": (
        lambda f: (f / "info.json").write_text("[" * 100000 + "]" * 100000),
        ["info.json", "unreadable feature cache info"],
    ),
    "info shard rows": (
        lambda f: _edit_info(f, lambda i: i["shards"].update({"00000": 3})),
        ["info.json", "says shard 00000 has 3 frames"],
    ),
    "info no shard": (
        lambda f: _edit_info(f, lambda i: i["shards"].clear()),
        ["info.json", "says shard 00000 has None frames"],
    ),
    "info channels": (
        lambda f: _edit_info(f, lambda i: i.update(channels=5)),
        ["00000.feats.npy", "info.json says float16", ", 5, "],
    ),
    "info feature_hw": (
        lambda f: _edit_info(f, lambda i: i.update(feature_hw="x")),
        ["info.json", "field feature_hw is 'x', expected [h, w]"],
    ),
    "feats symlinked out": (
        lambda f: _link_out(f / "00000.feats.npy"),
        ["leads outside", "refused"],
    ),
}


def _edit_info(folder, change):
    info = json.loads((folder / "info.json").read_text())
    change(info)
    (folder / "info.json").write_text(json.dumps(info))


def _link_out(path):
    outside = path.parent.parent / "outside.npy"
    shutil.move(path, outside)
    path.symlink_to(outside)


@pytest.mark.parametrize("case", sorted(DAMAGE))
def test_a_cache_unlike_its_info_is_refused_on_opening(cache, tmp_path, case):
    _, folder, args = cache
    damage, parts = DAMAGE[case]
    damage(folder)
    r = train(*args)
    one_error(r, *parts)
    assert not (tmp_path / "run").exists()  # refused before the run folder is made


def test_nan_features_stop_the_run_before_it_trains_on_them(cache, tmp_path):
    _, folder, args = cache
    _resave(folder / "00000.feats.npy", lambda a: np.full_like(a, np.nan))
    r = train(*args)
    one_error(r, str(folder), "holds NaN or infinite features", "cache-features")
    assert "train loss" not in r.output
    assert not (tmp_path / "run").exists()  # the first batch is checked before anything


def test_a_fifo_in_the_cache_is_refused_not_waited_on(cache, tmp_path):
    _, folder, args = cache
    (folder / "00000.feats.npy").unlink()
    os.mkfifo(folder / "00000.feats.npy")
    child_error(train_in_child(*args), "00000.feats.npy", "is not a regular file (a FIFO)")
    assert not (tmp_path / "run").exists()


# -- a hand-edited checkpoint on --resume (report #5, #11) --------------------------------


@pytest.fixture(scope="module")
def stopped_run(train_dataset, tmp_path_factory):
    """A run of 4 steps stopped after 2 (checkpointed)."""
    run = tmp_path_factory.mktemp("hostile_run") / "run"
    extra = ["train.steps=4", "train.checkpoint_every=2"]
    r = train("fit", train_dataset, "--out", run, "--quiet", *sets(extra), "--stop-after", "2")
    assert r.exit_code == 0, r.output
    return run


@pytest.fixture()
def run_copy(stopped_run, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(stopped_run, run, symlinks=True)
    return run


def _edit_checkpoint(run, change):
    state = torch.load(run / "checkpoints" / "last.pt", weights_only=False)
    change(state)
    (run / "checkpoints" / "last.pt").unlink()  # a second name of step_00000002.pt
    torch.save(state, run / "checkpoints" / "last.pt")


CHECKPOINT_EDITS = {
    "negative step": (lambda c: c.update(step=-5), "step -5 is not a step in 0..4"),
    "string step": (lambda c: c.update(step="x"), "step 'x' is not a step in 0..4"),
    "step past the run": (lambda c: c.update(step=10**6), "step 1000000 is not a step in 0..4"),
    "bool step": (lambda c: c.update(step=True), "step True is not a step"),
    "other world": (lambda c: c.update(world=2), "world 2 is not the run's 1 process(es)"),
    "position keys": (lambda c: c.update(position={"x": 1}), "position {'x': 1} is not"),
    "position negative": (
        lambda c: c.update(position={"epoch": 0, "batch": -1}),
        "is not {epoch, batch} counts",
    ),
    "acc keys": (lambda c: c.update(acc={"loss": 1.0}), "acc {'loss': 1.0} is not the sums"),
    "acc nan": (lambda c: c["acc"].update(loss=float("nan")), "is not the sums"),
    "not a dict": (lambda c: None, "holds a list, not a checkpoint's dict"),
}


@pytest.mark.parametrize("case", sorted(CHECKPOINT_EDITS))
def test_a_hand_edited_checkpoint_is_refused_on_resume(train_dataset, run_copy, case):
    change, said = CHECKPOINT_EDITS[case]
    if case == "not a dict":
        (run_copy / "checkpoints" / "last.pt").unlink()
        torch.save([1, 2], run_copy / "checkpoints" / "last.pt")
    else:
        _edit_checkpoint(run_copy, change)
    before = tree(run_copy)
    r = train("fit", train_dataset, "--out", run_copy, "--resume", "--quiet")
    one_error(r, "last.pt: is damaged", said, "start a new run")
    assert tree(run_copy) == before  # no checkpoint written, no metrics row cut


def test_an_empty_checkpoint_names_why(train_dataset, run_copy):
    last = run_copy / "checkpoints" / "last.pt"
    last.unlink()
    last.write_bytes(b"")
    r = train("fit", train_dataset, "--out", run_copy, "--resume", "--quiet")
    line = one_error(r, "last.pt: unreadable checkpoint (")
    assert "()" not in line


@pytest.mark.parametrize("kind", ["fifo", "folder"])
def test_last_pt_that_is_not_a_file_is_named(train_dataset, run_copy, kind):
    last = run_copy / "checkpoints" / "last.pt"
    last.unlink()
    os.mkfifo(last) if kind == "fifo" else last.mkdir()
    said = "is not a regular file where the run's last checkpoint belongs"
    for extra in (["--resume"], ["--overwrite", *sets(["train.steps=4"])]):
        r = train_in_child("fit", train_dataset, "--out", run_copy, "--quiet", *extra)
        child_error(r, "last.pt", said)
    assert last.is_fifo() if kind == "fifo" else last.is_dir()


def test_a_run_json_that_is_not_an_object_is_named(train_dataset, run_copy):
    (run_copy / "run.json").write_text("[1]")
    r = train("fit", train_dataset, "--out", run_copy, "--resume", "--quiet")
    one_error(r, "not a readable run folder (run.json is not an object)")


# -- tensorboard/ in a run folder (report #9) ---------------------------------------------


def test_a_tensorboard_symlink_is_not_written_through(train_dataset, run_copy, tmp_path):
    victim = tmp_path / "mine"
    victim.mkdir()
    (victim / "mine.txt").write_text("mine")
    shutil.rmtree(run_copy / "tensorboard")
    (run_copy / "tensorboard").symlink_to(victim)
    r = train("fit", train_dataset, "--out", run_copy, "--resume", "--quiet")
    one_error(r, "tensorboard: is a symlink or not a folder", "not followed")
    assert sorted(p.name for p in victim.iterdir()) == ["mine.txt"]


def test_a_file_at_tensorboard_is_named(train_dataset, run_copy):
    shutil.rmtree(run_copy / "tensorboard")
    (run_copy / "tensorboard").write_text("x")
    r = train("fit", train_dataset, "--out", run_copy, "--resume", "--quiet")
    one_error(r, "tensorboard: is a symlink or not a folder")
    assert (run_copy / "tensorboard").read_text() == "x"


# -- a FIFO as --config (report #11) ------------------------------------------------------


def test_a_fifo_config_is_refused_not_waited_on(train_dataset, tmp_path):
    fifo = tmp_path / "c.toml"
    os.mkfifo(fifo)
    r = train_in_child("fit", train_dataset, "--out", tmp_path / "run", "--config", fifo)
    child_error(r, "c.toml", "is not a regular file (a FIFO)")
    assert not (tmp_path / "run").exists()


# -- a diverging loss (review D #2) -------------------------------------------------------


def test_a_diverging_loss_stops_the_run_and_keeps_the_last_finite_checkpoint(
    train_dataset, tmp_path
):
    """lr=10: the loss turns NaN within a few steps. The run stops there with exit 1 and
    one line; no checkpoint of NaN weights is written and pruning keeps the finite ones."""
    import signal

    run = tmp_path / "run"
    handlers = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    extra = [
        "train.lr=10",
        "train.steps=40",
        "train.checkpoint_every=2",
        "train.keep_checkpoints=2",
    ]
    r = train("fit", "--data", train_dataset, "--out", run, "--quiet", *sets(extra))
    line = one_error(r, str(run), "training diverged at step", "train.lr", "train.grad_clip")
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == handlers
    step = int(line.split("diverged at step ")[1].split(" ")[0])
    assert step < 40 and "train loss" not in r.output
    saved = sorted((run / "checkpoints").glob("step_*.pt"))
    assert saved, "lr=10 should keep a finite checkpoint before diverging: raise train.steps"
    assert f"kept ({saved[-1]})" in line
    for path in [*saved, run / "checkpoints" / "last.pt"]:
        state = torch.load(path, weights_only=False)
        assert state["step"] < step
        assert all(torch.isfinite(v).all() for v in state["model"].values()), path
    rows = (run / "metrics.csv").read_text().splitlines()[1:]
    assert rows and all("nan" not in row for row in rows)  # no row of the diverged steps
