"""AND toolkit: Project Aria recordings to the Aria Navigation Dataset (LookOut)."""

from __future__ import annotations

__version__ = "0.1.0"


def read_ingested(path):
    """Open an ingested recording folder (see ``and_dataset.ingested``)."""
    from and_dataset.ingested import read_ingested as _read

    return _read(path)
