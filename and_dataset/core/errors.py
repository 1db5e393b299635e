"""The project's exception types. The CLI turns each into one line and a non-zero exit."""

from __future__ import annotations

from pathlib import Path


def printable(text: str) -> str:
    """``text`` safe to print as one line: control characters (newlines, escapes, NUL),
    bidirectional overrides and other invisible format characters, line separators and
    undecodable bytes of a file name are written as ``\\xNN`` / ``\\uNNNN`` escapes, so a
    file name cannot start a line of its own or make one read differently."""
    out = []
    for ch in text:
        if ch.isprintable() or ch == " ":
            out.append(ch)
        elif 0xDC80 <= ord(ch) <= 0xDCFF:  # a byte that is not UTF-8 (surrogateescape)
            out.append(f"\\x{ord(ch) - 0xDC00:02x}")
        else:
            out.append(
                ch.encode("unicode_escape").decode("ascii") if ord(ch) < 0x10000 else repr(ch)[1:-1]
            )
    return "".join(out)


# How torch re-raises an exception of a DataLoader worker (or of its pin-memory thread):
# ``type(exc)(f"Caught {name} {where}.\nOriginal {formatted traceback}")``.
_TORCH_CAUGHT = "Caught "
_TORCH_TRACEBACK = "\nOriginal Traceback (most recent call last):\n"


def _worker_message(cls: type, message: str) -> str | None:
    """The original one-line message of an error that torch re-raises from a DataLoader
    worker as ``cls(<the worker's traceback>)``; None for any other message. The traceback's
    last ``module.Class: message`` line of ``cls`` is the error as the worker raised it."""
    if not (message.startswith(_TORCH_CAUGHT) and _TORCH_TRACEBACK in message):
        return None
    name = cls.__qualname__
    if cls.__module__ not in ("__main__", "builtins"):  # as the traceback module writes it
        name = f"{cls.__module__}.{name}"
    head = f"\n{name}: "
    at = message.rfind(head)
    if at < 0:
        return None
    return message[at + len(head) :].split("\n", 1)[0]


class AndError(Exception):
    """A problem a user can act on: the message names the file and what is wrong.

    Raised in a DataLoader worker, it reaches the training process as the same class and
    the same one-line message; the worker's traceback is kept as the exception's note.
    """

    def __init__(self, message: str, path: Path | str | None = None):
        self.path = None if path is None else Path(path)
        original = _worker_message(type(self), message) if path is None else None
        if original is not None:
            super().__init__(printable(original))
            self.add_note("\n".join(map(printable, message.splitlines())))
            return
        # A URL (remote dataset root) is printed as given: Path() would fold its "//".
        where = path if isinstance(path, str) and "://" in path else self.path
        super().__init__(printable(f"{where}: {message}" if path is not None else message))


class InputError(AndError):
    """An input file is missing, unreadable, or holds data that cannot be used."""


class OutputError(AndError):
    """An output location cannot be written."""
