"""Single-file outputs (a VRS, a blur log, a predictions CSV, a blurred photo) that a
command recognises as its own before ``--overwrite`` replaces them.

Beside each such file ``OUT`` the command that wrote it leaves ``.OUT.and-output.json``:
the file's name, size and sha256. ``--overwrite`` replaces ``OUT`` only when that record
is there and still describes the file: a user's own file at that name (or one edited
since) is refused, unchanged. The file is written under ``OUT``'s lock (``core.locks``)
to a temporary file of its own (``core.safe_files``) and renamed into place.
"""

from __future__ import annotations

import contextlib
import json
import os
import stat
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path

from and_dataset.core.errors import OutputError
from and_dataset.core.locks import hold
from and_dataset.core.provenance import sha256_file
from and_dataset.core.safe_files import temp_path, write_atomic

FORMAT = "and-output"


def record_path(out: Path) -> Path:
    """Where the record of ``out``'s writer lives: ``.<name>.and-output.json`` beside it."""
    out = Path(out)
    return out.with_name(f".{out.name}.{FORMAT}.json")


def _describe(path: Path) -> dict:
    return {
        "format": FORMAT,
        "file": path.name,
        "bytes": os.lstat(path).st_size,
        "sha256": sha256_file(path),
    }


def owns_file(out: Path) -> bool:
    """True when ``out`` is a regular file that its record beside it describes (name,
    size and sha256): a file this toolkit wrote and nobody changed since."""
    out, rec = Path(out), record_path(out)
    try:
        if not stat.S_ISREG(os.lstat(out).st_mode) or not stat.S_ISREG(os.lstat(rec).st_mode):
            return False
        data = json.loads(rec.read_text())
        if not isinstance(data, dict) or data.get("format") != FORMAT:
            return False
        if data.get("file") != out.name or data.get("bytes") != os.lstat(out).st_size:
            return False
        return data.get("sha256") == sha256_file(out)
    except (OSError, ValueError):
        return False


def _same(a: Path, b: Path) -> bool:
    return os.path.realpath(a) == os.path.realpath(b)


def check_file_output(
    out: Path,
    overwrite: bool = False,
    inputs: Iterable[Path] = (),
    option: str = "--out",
    outputs: Mapping[str, Path] | None = None,
) -> None:
    """Raise ``OutputError`` unless ``out`` may receive a new file: not an input, not
    another output of the command (``outputs``: {its option: path}), not a folder or
    link, and an existing file only with ``overwrite`` and only one this toolkit wrote
    (``owns_file``)."""
    out = Path(out)
    for given in inputs:
        if _same(out, given):
            raise OutputError(f"{option} is the input {given}; choose a new file", out)
    for other, given in (outputs or {}).items():
        if _same(out, given):
            raise OutputError(
                f"{option} is the same file as {other} {given}; choose a new file", out
            )
    if out.is_symlink():
        raise OutputError(f"is a symlink; not followed: choose another {option}", out)
    if out.is_dir():
        raise OutputError(f"is a folder; {option} must name a file", out)
    if not out.exists():
        return
    if not out.is_file():
        raise OutputError(f"is not a regular file; choose another {option}", out)
    if not overwrite:
        raise OutputError("exists; use --overwrite to replace it", out)
    if not owns_file(out):
        raise OutputError(
            f"exists and was not written by this command (or was changed since); not "
            f"replaced: choose another {option} or delete it",
            out,
        )


@contextlib.contextmanager
def writing_file(
    out: Path,
    overwrite: bool = False,
    inputs: Iterable[Path] = (),
    option: str = "--out",
    outputs: Mapping[str, Path] | None = None,
) -> Iterator[Path]:
    """Hold ``out``'s lock (its folder made if missing), check it (``check_file_output``)
    and yield a temporary path beside it to write; when the block ends the file takes
    ``out``'s place and its record is written beside it. Nothing changes at ``out`` if the
    block raises."""
    out = Path(out)
    with hold(out, option):
        check_file_output(out, overwrite, inputs, option, outputs)
        try:
            with temp_path(out, f"the temporary file of {option}") as tmp:
                yield tmp
                check_file_output(out, overwrite, inputs, option, outputs)  # nothing new appeared
                record = _describe(tmp) | {"file": out.name}
            write_atomic(record_path(out), (json.dumps(record) + "\n").encode())
        except OSError as exc:
            raise OutputError(f"cannot write the output ({exc.strerror or exc})", out) from exc
