"""AND toolkit: Project Aria recordings to the Aria Navigation Dataset (LookOut)."""

from __future__ import annotations

from and_dataset.core.version import __version__

__all__ = ["__version__", "read_ingested"]


def read_ingested(path):
    """Open an ingested recording folder (see ``and_dataset.ingest.ingested``)."""
    from and_dataset.ingest.ingested import read_ingested as _read

    return _read(path)
