"""One writer per output: a second segment / ingest / run / blur / export / fit on an
output another process is writing refuses at once with one line naming the holder; a
lock left by a dead process is taken over."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

from and_cli.build import main as build_main
from and_cli.train import main as train_main
from and_dataset.core.locks import lock_path
from and_dataset.shards.validate import validate_dataset
from conftest import TINY

HOLDER = """
import sys, time, contextlib
from and_dataset.core.locks import hold
with contextlib.ExitStack() as stack:
    for path in sys.argv[1:]:
        stack.enter_context(hold(path))
    print("held", flush=True)
    sys.stdin.read()  # until the test closes it
"""


@pytest.fixture(scope="module")
def holder(tmp_path_factory):
    """Another process holding the locks of out/{ds,work,run,export,blur}."""
    base = tmp_path_factory.mktemp("locks") / "out"
    paths = {name: base / name for name in ("ds", "work", "run", "export", "blurwork")}
    proc = subprocess.Popen(
        [sys.executable, "-c", HOLDER, *map(str, paths.values())],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    assert proc.stdout.readline().strip() == "held"
    yield proc.pid, paths
    proc.stdin.close()
    assert proc.wait(timeout=30) == 0
    assert not any(lock_path(p).exists() for p in paths.values())  # released on exit


CASES = [
    ("segment {input} --out {ds}", "ds", "--out"),
    ("export {dataset} --embed-frames --out {export}", "export", "--out"),
    ("ingest --folder {recording} --out {work}", "work", "--out"),
    ("run --manifest {manifest} --work {work} --out {new}", "work", "--work"),
    ("blur {blurwork}", "blurwork", "WORK"),
    ("fit --data {dataset} --out {run}", "run", "--out"),
]


@pytest.mark.parametrize(("line", "held", "option"), CASES, ids=[c[0][:30] for c in CASES])
def test_a_second_writer_refuses_naming_the_holder(
    holder, train_dataset, tmp_path, line, held, option
):
    pid, paths = holder
    manifest = tmp_path / "m.toml"
    manifest.write_text('[[recording]]\nfolder = "rec"\nlocation = "x"\n')
    text = {k: str(v) for k, v in paths.items()} | {
        "input": str(train_dataset.parent / "work1"),
        "dataset": str(train_dataset),
        "recording": str(train_dataset.parent / "rec1"),
        "manifest": str(manifest),
        "new": str(tmp_path / "new"),
    }
    args = line.format(**text).split()
    main = train_main if args[0] == "fit" else build_main
    if args[0] == "fit":
        args += [a for s in TINY for a in ("--set", s)]
    r = CliRunner().invoke(main, [*args, "--quiet"])
    assert r.exit_code == 1, r.output
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith(f"error: {paths[held]}: "), r.output
    assert f" (pid {pid} on {socket.gethostname()}, since " in lines[0]
    assert lines[0].endswith(
        f") is writing this {option} now; wait for it to finish or stop it (its lock: "
        f"{lock_path(paths[held])})"
    )
    assert not paths[held].exists() and not (tmp_path / "new").exists()


def test_a_lock_of_a_dead_process_is_taken_over(train_dataset, tmp_path):
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True)  # fmt: skip
    info = {"command": "and-build segment", "pid": int(dead.stdout), "host": "h", "started": 0}
    out = tmp_path / "ds"
    lock_path(out).write_text(json.dumps(info))  # a killed segment's lock: no flock held
    r = CliRunner().invoke(
        build_main,
        [
            "segment",
            str(train_dataset.parent / "work1"),
            "--out",
            str(out),
            "--quiet",
            "--allow-unblurred",
        ],
    )
    assert r.exit_code == 0, r.output
    assert validate_dataset(out).ok and not lock_path(out).exists()


def test_two_segments_started_together(train_dataset, tmp_path):
    """The issue's race: two `segment work --out ds` at once. One builds the dataset, the
    other refuses at once, naming it; the dataset is complete."""
    out = tmp_path / "ds"
    argv = [sys.executable, "-m", "and_cli.build", "segment"]
    argv += [str(train_dataset.parent / "work1"), "--out", str(out), "--quiet", "--allow-unblurred"]
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    go = "import sys, runpy; sys.argv = ['and-build', *sys.argv[1:]]; "
    go += "from and_cli.build import main; main()"
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", go, *argv[3:]],
            env=env,
            text=True,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
        )  # fmt: skip
        for _ in range(2)
    ]
    results = [(p.wait(timeout=300), p.stderr.read()) for p in procs]
    codes = sorted(code for code, _ in results)
    refused = [err for code, err in results if code == 1]
    assert codes == [0, 1], results
    if "is already here" in refused[0]:  # the first had finished before the second began
        pytest.skip("the two processes did not overlap on this machine")
    assert "and-build segment (pid " in refused[0] and "is writing this --out now" in refused[0]
    assert len(refused[0].strip().splitlines()) == 1
    assert validate_dataset(out).ok


def test_a_refusal_names_a_holder_caught_before_its_line(tmp_path, monkeypatch):
    """A holder that has the lock but has not yet written who it is (the window between its
    flock and its write): the second command waits for the line and names the holder."""
    from and_dataset.core import locks
    from and_dataset.core.errors import OutputError
    from and_dataset.core.locks import hold

    # the holder's 0.2 s before its line, not the product's 0.5 s wait, is what is tested:
    # a loaded machine may stall the holder past 0.5 s
    monkeypatch.setattr(locks, "HOLDER_WAIT_S", 10.0)

    out = tmp_path / "ds"
    lock = lock_path(out)
    script = (
        "import fcntl, json, os, sys, time\n"
        f"fd = os.open({str(lock)!r}, os.O_RDWR | os.O_CREAT, 0o644)\n"
        "fcntl.flock(fd, fcntl.LOCK_EX)\n"
        "print('locked', flush=True)\n"
        "time.sleep(0.2)\n"
        "line = {'command': 'and-build slow', 'pid': os.getpid(), 'host': 'h', 'started': 0}\n"
        "os.write(fd, (json.dumps(line) + '\\n').encode())\n"
        "time.sleep(3)\n"
    )
    p = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        assert p.stdout.readline().strip() == "locked"
        with pytest.raises(OutputError, match=r"and-build slow \(pid \d+ on h"):
            with hold(out):
                pass
    finally:
        p.kill()
        p.wait()


@pytest.mark.parametrize("how", ["hard link", "a file of its own"])
def test_a_users_file_at_the_lock_name_is_never_written(tmp_path, how):
    """A regular file at ``.<name>.lock`` that is not a lock this toolkit left (a hard link
    to a user's file, or a user's own file there) is refused, its bytes unchanged."""
    from and_dataset.core.errors import OutputError
    from and_dataset.core.locks import hold

    out = tmp_path / "ds"
    user = tmp_path / "user.txt"
    user.write_text("my notes\n")
    if how == "hard link":
        os.link(user, lock_path(out))
    else:
        lock_path(out).write_text("my notes\n")
    with pytest.raises(OutputError, match="a file of yours where the lock of this --out belongs"):
        with hold(out):
            pass
    assert user.read_text() == "my notes\n" and lock_path(out).read_text() == "my notes\n"
    # an empty file (a holder killed before it wrote its line) is a lock left behind
    lock_path(out).unlink()
    lock_path(out).write_text("")
    with hold(out):
        assert json.loads(lock_path(out).read_text())["pid"] == os.getpid()


def test_a_dangling_link_at_the_work_marker_is_not_followed(tmp_path):
    from and_dataset.core.atomic import INGESTED, WORK_MARKER, mark_container
    from and_dataset.core.errors import OutputError

    work = tmp_path / "work"
    work.mkdir()
    target = tmp_path / "planted.json"
    (work / WORK_MARKER).symlink_to(target)
    with pytest.raises(OutputError, match="is a symlink or not a regular file"):
        mark_container(work, INGESTED)
    assert not target.exists()


def test_two_ingest_workers_starting_one_work_folder_accept_each_other(tmp_path, monkeypatch):
    """Two processes ingesting into one new work folder (``ingest --manifest --workers 2``):
    each may find the other's lock, build folder and marker temporary there, or lose the
    marker's temporary name to it. Before, one of them refused the folder ("is not empty and
    holds no ingested recording") or failed ("output folder is not writable")."""
    from and_dataset.core import atomic
    from and_dataset.core.atomic import INGESTED, WORK_MARKER, check_container, mark_container

    work = tmp_path / "work"
    work.mkdir()
    (work / ".walk_b.lock").write_text("{}")  # the other worker's lock and build folder
    (work / ".walk_b.partial").mkdir()
    (work / f".{WORK_MARKER}.tmp").write_bytes(b"")  # its marker, being written
    check_container(work, INGESTED)
    (work / "notes.txt").write_text("mine")  # a user's file is still no work folder's
    with pytest.raises(atomic.OutputError, match="is not empty and holds no ingested"):
        check_container(work, INGESTED)
    (work / "notes.txt").unlink()

    def theirs_first(marker, data):  # the other worker renames first, ours is gone
        Path(marker).write_bytes(data)
        raise FileNotFoundError(2, "No such file or directory")

    monkeypatch.setattr(atomic, "write_atomic", theirs_first)
    mark_container(work, INGESTED)
    assert json.loads((work / WORK_MARKER).read_text())["format"] == "and-work"
