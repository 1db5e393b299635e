"""Whether a complete recording still holds the files its ``frames.parquet`` lists: a
rerun that would skip it checks first (a frame deleted or emptied since would otherwise
be dropped by ``segment`` with only a warning)."""

from __future__ import annotations

from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from and_dataset.core.depth_png import DEPTH_FILE_COLUMN
from and_dataset.core.errors import printable
from and_dataset.sources.folder import file_problem

FRAMES_TABLE = "frames.parquet"


def stored_damage(final: Path | str) -> str | None:
    """What is missing from the recording ``final`` (``frames/NNNNNN.jpg is missing``,
    ``depth/NNNNNN.png is empty``, an unreadable ``frames.parquet``), or None: one stat a
    listed frame and depth file, none decoded."""
    final = Path(final)
    try:
        names = pq.read_schema(final / FRAMES_TABLE).names
        columns = ["file"] + ([DEPTH_FILE_COLUMN] if DEPTH_FILE_COLUMN in names else [])
        table = pq.read_table(final / FRAMES_TABLE, columns=columns).to_pydict()
    except (OSError, KeyError, ValueError, pa.ArrowException) as exc:
        return f"{FRAMES_TABLE} cannot be read ({str(exc).splitlines()[0][:120]})"
    for column in columns:
        for rel in table[column]:
            if rel is None:
                continue
            if not isinstance(rel, str) or not rel:
                return f"{FRAMES_TABLE} lists a {column} that is not a file name"
            if (problem := file_problem(final / rel)) is not None:
                return f"{printable(rel)} {problem}"
    return None
