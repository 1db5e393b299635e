"""The kinds of output written by the layers above ``core`` whose marker another layer must
know: ``and-train eval``'s evaluations and ``and-train viz``'s pictures, which
``and-train demo`` holds and ``cache-features --out`` refuses to write into. Defined here
once, so no layer imports up the flow or keeps a copy of another's marker."""

from __future__ import annotations

from and_dataset.core.atomic import OutputKind, json_field

EVAL_KIND = "and-train eval"  # results.json's "kind", the predictions' "and.kind"
EVAL_OUTPUT = OutputKind(
    "an evaluation output",
    json_field("results.json", "kind", EVAL_KIND),
    files=("results.json", "results.md", "results.csv", "predictions/*.parquet"),
)
VIZ = OutputKind(
    "an and-train viz output",
    json_field("viz.json", "format", "and-viz"),
    files=("viz.json", "grid.png", "bev/*.png", "frame/*.png", "*.mp4"),
)
