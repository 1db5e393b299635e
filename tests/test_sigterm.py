"""SIGTERM to a command's process (``kill PID``, ``docker stop``, a scheduler's pre-emption)
stops it as Ctrl-C does: everything half-written is removed, one ``interrupted:`` line says
what is kept, exit status 143 (128 + SIGTERM), and ``fit`` checkpoints the step it was on.

As in test_interrupts.py, each command runs in a subprocess whose progress-bar updates are
slowed and announced on stderr; the signal goes to that process alone, not its group."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import torch
from click.testing import CliRunner
from test_interrupts import SLOW

from and_cli.train import main as train_main
from conftest import TINY


def terminate(program: str, args: list[str], ticks: int, seen=None) -> tuple[int, list[str]]:
    """Run ``and-<program> ARGS``, call ``seen()`` and send SIGTERM to its process after
    ``ticks`` bar updates; its exit code and stderr lines (without the ticks)."""
    proc = subprocess.Popen(
        [sys.executable, "-c", SLOW.replace("{program}", program), f"and-{program}", *args],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    lines, count, deadline = [], 0, time.monotonic() + 240
    while count < ticks and time.monotonic() < deadline:
        line = proc.stderr.readline()
        if not line:
            break
        if line.strip() == "tick":
            count += 1
        else:
            lines.append(line.rstrip("\n"))
    assert count == ticks, f"the command ended before it was stopped: {lines}"
    if seen is not None:
        seen()
    os.kill(proc.pid, signal.SIGTERM)
    _, rest = proc.communicate(timeout=120)
    lines += [ln for ln in rest.splitlines() if ln.strip() and ln.strip() != "tick"]
    return proc.returncode, lines


def test_segment_removes_its_lock_and_partial_dataset(train_dataset, tmp_path):
    new = tmp_path / "new"  # made by the command: removed with the rest
    out = new / "ds"
    args = ["segment", str(train_dataset.parent / "work1"), "--out", str(out)]
    args += ["--allow-unblurred", "--quiet"]

    def building():  # the second bar update is the first shard: all of it is on disk
        assert (new / ".ds.partial").is_dir() and (new / ".ds.lock").is_file()

    code, lines = terminate("build", args, ticks=2, seen=building)
    assert code == 143, lines
    assert lines == ["interrupted: stopped (SIGTERM)"]
    assert not new.exists()


def test_fit_keeps_a_checkpoint_and_resumes_from_it(train_dataset, tmp_path):
    run = tmp_path / "run"
    sets = [a for s in TINY + ["train.steps=100000", "train.val_split=''"] for a in ("--set", s)]
    base = ["fit", "--data", str(train_dataset), "--out", str(run)]
    code, lines = terminate("train", [*base, *sets, "--quiet"], ticks=3)
    assert code == 143, lines
    step = torch.load(run / "checkpoints" / "last.pt", weights_only=False)["step"]
    assert 3 <= step <= 4  # the step that was running when the signal came is finished
    resume = f"and-train fit --data {train_dataset} --out {run} --resume"
    assert lines == [
        f"interrupted: the checkpoint of step {step} is kept ({run / 'checkpoints' / 'last.pt'})"
        f"; continue with: {resume}"
    ], lines
    r = CliRunner().invoke(train_main, [*base, "--resume", "--stop-after", str(step + 1)])
    assert r.exit_code == 0, r.output
    assert f"resuming from step {step}" in r.output
    assert f"fit: {step + 1} steps" in r.output


FORKED_WORKER = """
import os, signal, sys, time
from and_dataset.core.interrupts import SigintFlag, sigterm_as_ctrl_c
with sigterm_as_ctrl_c():
    flag = SigintFlag.install() if sys.argv[1] == "flag" else None
    pid = os.fork()  # a forked pool worker inherits the command's handlers
    if pid == 0:
        try:
            time.sleep(30)
        except BaseException as exc:
            print(type(exc).__name__, flush=True)
        os._exit(0)
    time.sleep(0.5)
    os.kill(pid, signal.SIGTERM)  # as a pool's terminate() ends it
    status = os.waitpid(pid, 0)[1]
    print(os.WIFSIGNALED(status) and os.WTERMSIG(status) == signal.SIGTERM, flush=True)
"""


def test_a_forked_worker_still_ends_at_once_on_sigterm():
    """Only the command's own process turns SIGTERM into a clean stop: a worker forked
    from it (DataLoader, a render pool) dies of it at once, as its pool expects."""
    for mode in ("command", "flag"):
        r = subprocess.run(
            [sys.executable, "-c", FORKED_WORKER, mode], capture_output=True, text=True
        )
        assert r.returncode == 0 and r.stdout.split() == ["True"], (mode, r.stdout, r.stderr)
