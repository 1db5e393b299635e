"""The project's exception types. The CLI turns each into one line and a non-zero exit."""

from __future__ import annotations

from pathlib import Path


class AndError(Exception):
    """A problem a user can act on: the message names the file and what is wrong."""

    def __init__(self, message: str, path: Path | str | None = None):
        self.path = None if path is None else Path(path)
        # A URL (remote dataset root) is printed as given: Path() would fold its "//".
        where = path if isinstance(path, str) and "://" in path else self.path
        super().__init__(f"{where}: {message}" if path is not None else message)


class InputError(AndError):
    """An input file is missing, unreadable, or holds data that cannot be used."""


class OutputError(AndError):
    """An output location cannot be written."""
