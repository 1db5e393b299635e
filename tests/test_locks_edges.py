"""The lock beside an output at its edges: something else at the lock's name, a file where a
folder above the output must be, missing folders above the output, and a lock file whose
holder line cannot be written. Each is one line naming the right path, and a command that
fails leaves nothing it made."""

from __future__ import annotations

import resource
import signal
import subprocess
import sys

from click.testing import CliRunner

from and_cli.build import main as build_main
from and_dataset.core.locks import lock_path


def segment(work, out) -> tuple[int, list[str]]:
    r = CliRunner().invoke(
        build_main, ["segment", str(work), "--out", str(out), "--allow-unblurred", "--quiet"]
    )
    return r.exit_code, [ln for ln in r.output.splitlines() if ln.strip()]


def test_a_folder_at_the_lock_name_is_named(train_dataset, tmp_path):
    out = tmp_path / "ds"
    lock_path(out).mkdir()
    (lock_path(out) / "notes.txt").write_text("mine\n")
    code, lines = segment(train_dataset.parent / "work1", out)
    assert code == 1
    assert lines == [
        f"error: {lock_path(out)}: is not a regular file where the lock of this --out "
        "belongs; not opened: remove it"
    ]
    assert (lock_path(out) / "notes.txt").read_text() == "mine\n" and not out.exists()


def test_a_file_where_a_folder_above_the_output_must_be(train_dataset, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "L").mkdir()
    (tmp_path / "L" / "afile").write_text("mine\n")
    for out in ("L/afile/ds", "L/afile/x/ds"):
        code, lines = segment(train_dataset.parent / "work1", out)
        assert code == 1
        assert lines == [
            f"error: L/afile: is a file, not a folder; --out {out} cannot be made in it"
        ]
    assert sorted(p.name for p in (tmp_path / "L").iterdir()) == ["afile"]


def test_a_failing_command_removes_every_folder_it_made(train_dataset, tmp_path):
    empty = tmp_path / "empty_work"
    empty.mkdir()
    (tmp_path / "L").mkdir()
    code, lines = segment(empty, tmp_path / "L" / "n1" / "n2" / "ds")
    assert code == 1 and lines == [
        f"error: {empty}: holds no ingested recording (run `and-build ingest` first)"
    ]
    assert list((tmp_path / "L").iterdir()) == []
    # a command that writes its output keeps the folders that now hold it
    code, lines = segment(train_dataset.parent / "work1", tmp_path / "L" / "n1" / "n2" / "ds")
    assert code == 0, lines
    assert [p.name for p in (tmp_path / "L" / "n1" / "n2").iterdir()] == ["ds"]


HOLD = """
import sys
from and_dataset.core.errors import AndError
from and_dataset.core.locks import hold
try:
    with hold(sys.argv[1]):
        print("held")
except AndError as exc:
    print(exc)
"""


def _no_file_growth():
    """A file system that takes no byte: a file can be created, not written (as a full disk)."""
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # the write fails (EFBIG) instead
    resource.setrlimit(resource.RLIMIT_FSIZE, (0, 0))


def test_a_lock_whose_line_cannot_be_written_is_not_left(tmp_path):
    out = tmp_path / "a" / "b" / "ds"
    r = subprocess.run(
        [sys.executable, "-c", HOLD, str(out)],
        capture_output=True,
        text=True,
        preexec_fn=_no_file_growth,
    )
    assert r.stdout.splitlines() == [f"{out}: output folder is not writable (File too large)"], r
    assert list(tmp_path.iterdir()) == []  # neither the empty lock nor the folders above it
