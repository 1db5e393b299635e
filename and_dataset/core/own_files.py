"""The patterns that name an output's own files (``OutputKind.files``, an export's
``file_patterns``), which ``--overwrite`` may replace: anything else in an earlier output
is a user's file, and the output is not replaced.

A pattern is ``/``-separated and matched one path component at a time, so that it never
covers a file in a folder of the user's own (``shards/<n>.frames.parquet`` does not cover
``shards/old/x.parquet``). In a component, ``<n>`` is one or more digits (a shard, frame
or step number), ``*`` any characters, ``?`` one character and ``[...]`` one of a set
(``[!...]``: one not in it), as in ``fnmatch``.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterable
from functools import lru_cache
from pathlib import Path

NUMBER = "<n>"
SPECIAL = "*?[<"


def literal(name: str) -> str:
    """A pattern component naming exactly ``name`` (a recording's folder, say)."""
    return "".join(f"[{c}]" if c in SPECIAL else c for c in name)


@lru_cache(maxsize=4096)
def _component(part: str) -> re.Pattern:
    out, i = [], 0
    while i < len(part):
        if part.startswith(NUMBER, i):
            out.append("[0-9]+")
            i += len(NUMBER)
            continue
        c = part[i]
        close = part.find("]", i + 2) if c == "[" else -1  # "[]...]": "]" first is a member
        if c == "*":
            out.append(".*")
        elif c == "?":
            out.append(".")
        elif close > 0:
            body = part[i + 1 : close]
            negate = body.startswith("!")
            members = body[1:] if negate else body
            members = "".join(ch if ch == "-" else re.escape(ch) for ch in members)  # ranges
            out.append("[" + ("^" if negate else "") + members + "]")
            i = close
        else:
            out.append(re.escape(c))
        i += 1
    try:
        return re.compile("".join(out), re.DOTALL)
    except re.error:  # a set no name can match ("[z-a]"), in a marker a user edited
        return re.compile(r"(?!)")


def is_own(rel: str, pattern: str) -> bool:
    """Whether the relative, ``/``-separated path ``rel`` is named by ``pattern``."""
    parts, pattern_parts = rel.split("/"), pattern.split("/")
    return len(parts) == len(pattern_parts) and all(
        _component(p).fullmatch(name) is not None
        for name, p in zip(parts, pattern_parts, strict=True)
    )


class OwnFiles:
    """Patterns indexed by their first component, so that an export listing a folder per
    recording (thousands of patterns) is checked in time proportional to one recording's."""

    def __init__(self, patterns: Iterable[str]):
        self.by_first: dict[str | None, list[str]] = {}
        for pattern in patterns:
            first = pattern.split("/", 1)[0]
            plain = not any(c in first for c in SPECIAL)
            self.by_first.setdefault(first if plain else None, []).append(pattern)

    def covers(self, rel: str) -> bool:
        first = rel.split("/", 1)[0]
        candidates = self.by_first.get(first, []) + self.by_first.get(None, [])
        return any(is_own(rel, p) for p in candidates)


def read_marker(folder: Path | str, name: str) -> dict | None:
    """The JSON object of the marker file ``folder/name`` a command wrote (None when it is
    missing, unreadable or not an object): what says whose an output is, and its files."""
    try:
        data = json.loads((Path(folder) / name).read_text())
    except (OSError, ValueError, RecursionError):
        return None
    return data if isinstance(data, dict) else None
