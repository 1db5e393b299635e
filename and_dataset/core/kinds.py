"""The kinds of output written by the layers above ``core`` whose marker another layer must
know: ``and-train eval``'s evaluations, ``and-train viz``'s pictures and ``and-train
people``'s annotations, which ``and-train demo`` holds and ``cache-features --out`` refuses
to write into. Defined here once, so no layer imports up the flow or keeps a copy of
another's marker.

Each lists its own files from its marker (the methods an evaluation scored, the pictures
viz drew, the recordings people annotated), so that ``--overwrite`` never takes a file of
the user's that merely looks like one of them."""

from __future__ import annotations

import re
from collections.abc import Callable
from pathlib import Path

from and_dataset.core.atomic import OutputKind, json_field
from and_dataset.core.own_files import literal, read_marker


def method_file(name: str) -> str:
    """A method name as a file name (``run:runs/a`` -> ``run_runs_a``)."""
    return re.sub(r"[^A-Za-z0-9_.-]", "_", name)


def _exact(rel: str) -> str:
    """The pattern naming exactly the relative path ``rel``."""
    return "/".join(literal(part) for part in rel.split("/"))


def _listed(marker: str, patterns: Callable[[dict], list | None]) -> Callable:
    """The files of an output: its marker and ``patterns(marker's JSON)``; None when the
    marker does not say (unreadable, or not of the shape its command writes)."""

    def own(folder: Path) -> tuple[str, ...] | None:
        data = read_marker(folder, marker)
        try:
            listed = patterns(data) if data is not None else None
        except (KeyError, TypeError, AttributeError):
            return None
        if listed is None or not all(isinstance(p, str) and p for p in listed):
            return None
        return (marker, *listed)

    return own


def _eval_files(data: dict) -> list[str] | None:
    methods = data["order"]
    if not all(isinstance(m, str) for m in methods):
        return None
    return [
        "results.md",
        "results.csv",
        *(f"predictions/{_exact(method_file(m))}.parquet" for m in methods),
    ]


def _viz_files(data: dict) -> list[str]:
    names = [data["grid"], *(f for c in data["clips"] for f in (c["bev"], c["frame"]))]
    names += [data["video"]["file"]] if "video" in data else []
    return [_exact(n) for n in names]


def people_wrote_depth(data: dict) -> bool:
    """Whether ``and-train people`` wrote ``.depth.npy`` files (not the dataset's depth)."""
    return data.get("depth_files", ".depth.npy (metres)" in str(data.get("layout")))


def _people_files(data: dict) -> list[str] | None:
    kinds = ("mask.png", "depth.npy") if people_wrote_depth(data) is True else ("mask.png",)
    recordings = data["recordings"]
    if not isinstance(recordings, dict):
        return None
    return [f"{_exact(r)}/<n>.{k}" for r in recordings for k in kinds]


EVAL_KIND = "and-train eval"  # results.json's "kind", the predictions' "and.kind"
EVAL_OUTPUT = OutputKind(
    "an evaluation output",
    json_field("results.json", "kind", EVAL_KIND),
    _listed("results.json", _eval_files),
)
VIZ = OutputKind(
    "an and-train viz output",
    json_field("viz.json", "format", "and-viz"),
    _listed("viz.json", _viz_files),
)
PEOPLE_FORMAT = "and-people"  # people.json's "format"
PEOPLE = OutputKind(
    "a people annotation",
    json_field("people.json", "format", PEOPLE_FORMAT),
    _listed("people.json", _people_files),  # <recording_id>/<frame_index:06d>.mask.png (.depth.npy)
)
