"""Ctrl-C (SIGINT to the process group, as a terminal sends it) in fit, cache-features,
eval, ingest and run: exit 130, one line saying what is kept and the command that goes on,
no half-written output, and for fit a checkpoint that --resume continues from.

Each command runs in a subprocess whose progress-bar updates are slowed (0.2 s each) and
announced on stderr, so that the signal arrives mid-work at a known point."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from click.testing import CliRunner

from and_cli.train import main as train_main
from conftest import TINY

SLOW = """
import sys, time, tqdm
update, iterate = tqdm.tqdm.update, tqdm.tqdm.__iter__
def tick():
    sys.stderr.write("tick\\n"); sys.stderr.flush(); time.sleep(0.2)
def slow_update(self, n=1):
    tick(); return update(self, n)
def slow_iter(self):
    for item in iterate(self):
        tick(); yield item
tqdm.tqdm.update, tqdm.tqdm.__iter__ = slow_update, slow_iter
sys.argv = sys.argv[1:]
from and_cli.{program} import main
main()
"""


def interrupt(program: str, args: list[str], ticks: int = 1) -> tuple[int, list[str]]:
    """Run ``and-<program> ARGS``, send SIGINT to its process group after ``ticks`` bar
    updates; its exit code and stderr lines (without the ticks)."""
    module = {"build": "build", "train": "train"}[program]
    proc = subprocess.Popen(
        [sys.executable, "-c", SLOW.replace("{program}", module), f"and-{program}", *args],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,  # its own process group, as a terminal's foreground job
    )
    lines, seen, deadline = [], 0, time.monotonic() + 240
    while seen < ticks and time.monotonic() < deadline:
        line = proc.stderr.readline()
        if not line:
            break
        if line.strip() == "tick":
            seen += 1
        else:
            lines.append(line.rstrip("\n"))
    assert seen == ticks, f"the command ended before it was interrupted: {lines}"
    os.killpg(proc.pid, signal.SIGINT)
    _, rest = proc.communicate(timeout=120)
    lines += [ln for ln in rest.splitlines() if ln.strip() and ln.strip() != "tick"]
    return proc.returncode, lines


@pytest.fixture(scope="module")
def recordings(tmp_path_factory):
    """Two synthetic frame-folder recordings and a manifest of them."""
    from and_dataset.synthetic import SynthOptions, synthesize

    tmp = tmp_path_factory.mktemp("interrupts")
    for seed in (1, 2):
        opts = SynthOptions(seed=seed, duration_s=6.0, image_size=64, frame_stride=3)
        synthesize(tmp / "recs", opts, name=f"walk{seed}", progress=False)
    (tmp / "m.toml").write_text(
        "".join(f'[[recording]]\nfolder = "recs/walk{s}"\nlocation = "l{s}"\n' for s in (1, 2))
    )
    return tmp


def test_fit_keeps_a_checkpoint_and_resumes_from_it(train_dataset, tmp_path):
    run = tmp_path / "run"
    sets = [a for s in TINY + ["train.steps=100000", "train.val_split=''"] for a in ("--set", s)]
    base = ["fit", "--data", str(train_dataset), "--out", str(run)]
    code, lines = interrupt("train", [*base, *sets, "--quiet"], ticks=3)
    assert code == 130, lines
    step = torch.load(run / "checkpoints" / "last.pt", weights_only=False)["step"]
    assert 3 <= step <= 4  # the step that was running when the signal came is finished
    resume = f"and-train fit --data {train_dataset} --out {run} --resume"
    assert lines[-1] == (
        f"interrupted: the checkpoint of step {step} is kept ({run / 'checkpoints' / 'last.pt'})"
        f"; continue with: {resume}"
    ), lines
    assert not any("Traceback" in ln for ln in lines), lines
    r = CliRunner().invoke(train_main, [*base, "--resume", "--stop-after", str(step + 1)])
    assert r.exit_code == 0, r.output
    assert f"resuming from step {step}" in r.output
    assert f"fit: {step + 1} steps" in r.output


def test_cache_features_leaves_no_partial_cache(train_dataset, tmp_path):
    out = tmp_path / "features"
    args = [str(train_dataset), "--backbone", "rgb", "--set", "model.image_size=32"]
    args += ["--set", "model.feature_size=8", "--allow-unblurred", "--out", str(out)]
    code, lines = interrupt("train", ["cache-features", *args, "--quiet", "--batch", "4"])
    assert code == 130, lines
    assert lines == [
        "interrupted: no feature cache was written (its partial folder is removed); build it "
        f"with: and-train cache-features {' '.join(args)} --quiet --batch 4"
    ]
    assert not out.exists() or not any(out.iterdir())


def test_eval_writes_nothing(train_dataset, tmp_path):
    out = tmp_path / "eval"
    args = ["eval", "--data", str(train_dataset), "--split", "val", "--out", str(out), "--quiet"]
    code, lines = interrupt("train", args)
    assert code == 130, lines
    assert lines == [
        f"interrupted: nothing was written to {out} (an evaluation already there stays); "
        f"evaluate again with: and-train {' '.join(args)}"
    ]
    assert not out.exists() and not (tmp_path / ".eval.partial").exists()


def test_ingest_keeps_complete_recordings_and_goes_on(recordings, tmp_path):
    work = tmp_path / "work"
    args = ["ingest", "--manifest", str(recordings / "m.toml"), "--out", str(work)]
    args += ["--every", "0", "--frame-workers", "1", "--quiet"]
    # walk1 has 40 frames (6 s at 20 fps / 3): the 50th bar update is in walk2
    code, lines = interrupt("build", args, ticks=50)
    assert code == 130, lines
    assert lines[-1] == (
        f"interrupted: 1 complete recording(s) in {work} are kept, an unfinished one is "
        f"removed; go on with the same command (it skips complete ones): and-build "
        f"{' '.join(args)}"
    ), lines
    assert sorted(p.name for p in work.iterdir()) == [".and-work.json", "walk1"]
    from and_cli.build import main as build_main

    r = CliRunner().invoke(build_main, args)
    assert r.exit_code == 0, r.output
    assert "skipped   walk1" in r.output and "ingested  walk2" in r.output


def test_run_keeps_its_work_folder(recordings, tmp_path):
    work, out = tmp_path / "work", tmp_path / "ds"
    args = ["run", "--manifest", str(recordings / "m.toml"), "--work", str(work)]
    args += ["--out", str(out), "--frame-workers", "1", "--quiet"]
    code, lines = interrupt("build", args)
    assert code == 130, lines
    assert lines[-1] == (
        f"interrupted: 0 complete recording(s) in {work} are kept (ingested, blurred where "
        f"that finished), {out} is not written; go on with the same command (it skips what "
        f"is complete): and-build {' '.join(args)}"
    ), lines
    assert not out.exists()
    assert not [p for p in work.iterdir() if p.name.endswith(".partial")]


def test_a_worker_pool_stops_without_a_traceback(recordings, tmp_path):
    """Ctrl-C reaches the frame workers too: they leave the stopping to the main process."""
    work = tmp_path / "work"
    args = ["ingest", "--folder", str(recordings / "recs" / "walk1"), "--out", str(work)]
    args += ["--every", "0", "--frame-workers", "2", "--quiet"]
    code, lines = interrupt("build", args)
    assert code == 130, lines
    assert len(lines) == 1 and lines[0].startswith("interrupted: 0 complete recording(s)"), lines
    assert Path(work).exists() and [p.name for p in work.iterdir()] == [".and-work.json"]


AT_IMPORT = """
import importlib.abc, sys
class Announce(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name == "open3d":
            sys.stderr.write("tick\\n"); sys.stderr.flush()
        return None  # the usual finders import it
sys.meta_path.insert(0, Announce())
sys.argv = sys.argv[1:]
from and_cli.build import main
main()
"""


def test_ctrl_c_while_open3d_loads_is_an_interrupt(recordings, tmp_path):
    """A C extension's initialisation turns Ctrl-C into ``ImportError: initialization
    failed`` (its cause the KeyboardInterrupt): still exit 130 and the interrupt's line.
    Several delays after the import starts: one of them lands inside open3d's own
    initialisation (0.1-0.6 s here), the others before it or after."""
    for i, delay in enumerate((0.0, 0.1, 0.2, 0.3, 0.4, 0.5)):
        work = tmp_path / f"work{i}"
        args = ["ingest", "--folder", str(recordings / "recs" / "walk1"), "--out", str(work)]
        args += ["--frame-workers", "1", "--quiet"]
        proc = subprocess.Popen(
            [sys.executable, "-c", AT_IMPORT, "and-build", *args],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
            start_new_session=True,
        )
        assert proc.stderr.readline().strip() == "tick"
        time.sleep(delay)
        os.killpg(proc.pid, signal.SIGINT)
        _, rest = proc.communicate(timeout=120)
        lines = [ln for ln in rest.splitlines() if ln.strip()]
        assert proc.returncode == 130, (delay, lines)
        assert len(lines) == 1 and lines[0].startswith("interrupted: 0 complete"), (delay, lines)
        assert not work.exists() or not [p for p in work.iterdir() if p.name != ".and-work.json"]


POOL = """
import os, sys, time
from pathlib import Path
if __name__ == "__mp_main__" and os.environ["PHASE"] == "import":
    Path(os.environ["MARKS"], str(os.getpid())).touch()  # a spawned worker imports the
    time.sleep(2)  # main script (and-build: the whole CLI) before its initializer runs

def double(x):
    if os.environ["PHASE"] == "task":
        Path(os.environ["MARKS"], str(os.getpid())).touch()
        time.sleep(1)
    return 2 * x

if __name__ == "__main__":
    from and_dataset.core.executors import ProcessExecutor
    try:
        with ProcessExecutor(2) as pool:
            print(pool.map(double, [1, 2, 3, 4]))
    except KeyboardInterrupt:
        sys.exit("interrupted")
"""


@pytest.mark.parametrize("phase", ["import", "task"])
def test_ctrl_c_while_a_process_pool_starts_or_works(tmp_path, phase):
    """Ctrl-C to the process group while the spawned workers import the main script
    (before their initializer ignores it), or later while they work: the main process
    alone stops, with its own line; the workers stop with it, without a traceback."""
    (tmp_path / "pool.py").write_text(POOL)
    marks = tmp_path / "marks"
    marks.mkdir()
    proc = subprocess.Popen(
        [sys.executable, str(tmp_path / "pool.py")],
        env={**os.environ, "PHASE": phase, "MARKS": str(marks)},
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    deadline = time.monotonic() + 60
    while len(list(marks.iterdir())) < 2 and time.monotonic() < deadline:
        time.sleep(0.02)
    os.killpg(proc.pid, signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert len(list(marks.iterdir())) == 2, (out, err)
    assert (proc.returncode, out, err) == (1, "", "interrupted\n")
    for pid in (int(p.name) for p in marks.iterdir()):
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)


STARTING = """
import os, signal, sys
if sys.argv[2] == "ignored":
    signal.signal(signal.SIGINT, signal.SIG_IGN)
class CtrlC:  # Ctrl-C as the first command module starts importing
    def find_spec(self, name, path, target=None):
        if name in ("and_cli.ingest_cmd", "and_cli.train_fit") and sys.argv[2] != "none":
            os.kill(os.getpid(), signal.SIGINT)
sys.meta_path.insert(0, CtrlC())
import importlib
importlib.import_module("and_cli." + sys.argv[1])
print(signal.getsignal(signal.SIGINT) is {"none": signal.default_int_handler,
      "ignored": signal.SIG_IGN}[sys.argv[2]])
"""


@pytest.mark.parametrize("program", ["build", "train"])
def test_ctrl_c_while_the_commands_import(program):
    """Before, a traceback of whichever module was importing, exit 1."""
    from and_cli.starting import LINE

    def start(how):
        cmd = [sys.executable, "-c", STARTING, program, how]
        return subprocess.run(cmd, capture_output=True, text=True, timeout=120)

    res = start("default")
    assert (res.returncode, res.stdout, res.stderr) == (130, "", LINE + "\n")
    for how in ("ignored", "none"):  # a background job's ignored SIGINT stays ignored;
        res = start(how)  # and once imported, Ctrl-C is the commands' own again
        assert (res.returncode, res.stdout, res.stderr) == (0, "True\n", ""), how
