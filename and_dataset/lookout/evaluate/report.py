"""Write an evaluation: results.json, results.md (the paper's Table 1 layout), results.csv
and predictions/<method>.parquet, into a folder that appears whole or not at all."""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from and_dataset.core.atomic import building, check_output
from and_dataset.core.errors import OutputError
from and_dataset.core.kinds import EVAL_KIND, EVAL_OUTPUT, method_file
from and_dataset.core.version import __version__
from and_dataset.geometry.rotations import poses_to_9d
from and_dataset.lookout.evaluate.evaluation import EvalResult
from and_dataset.lookout.evaluate.same_data import recording_hashes

KIND = EVAL_KIND
DISPLAY = {
    "const_vel": "Const_Vel",
    "lin_ext": "Lin_Ext",
    "astar_lin_ext": "A*+Lin_Ext",
    "line_goal": "Line to goal+Lin_Ext",
    "egocast": "EgoCast",
    "lookout": "LookOut",
    "oracle": "Oracle (re-simulated)",
    "gt": "GT",
}
COLUMNS = [
    "L1_trans",
    "L1_rot",
    "Col_stt_15",
    "Col_dyn_15",
    "Col_stt_25",
    "Col_dyn_25",
    "Col_stt_35",
    "Col_dyn_35",
    "Col_stt_avg",
    "Col_dyn_avg",
]


def display_name(name: str) -> str:
    return DISPLAY.get(name, name)


def _fmt(column: str, value) -> str:
    if value is None or (isinstance(value, float) and np.isnan(value)):
        return "–"
    return f"{value:.2f}" if column.startswith("L1") else f"{value:.1f}"


def table_md(result: EvalResult, methods: dict[str, dict]) -> str:
    """A Markdown table: no-goal methods (GT last), then the goal-conditioned ones."""
    head = ["Method"] + [c + (" ↓" if c.startswith("L1") else " ↑") for c in COLUMNS]
    lines = ["| " + " | ".join(head + ["clips"]) + " |", "|" + "---|" * (len(head) + 1)]
    goal_started = False
    for name in result.order:
        if name not in methods:
            continue
        if result.uses_goal[name] and not goal_started:
            goal_started = True
            lines.append("| *with goal* |" + " |" * (len(head)))
        m = methods[name]
        cells = [display_name(name)] + [_fmt(c, m[c]) for c in COLUMNS] + [str(m["clips"])]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def results_md(result: EvalResult) -> str:
    n = len(result.evalset)
    o = result.options
    parts = [
        f"# Evaluation: split {result.split!r} of {result.dataset}\n",
        f"{n} clips. L1 errors per future step, averaged over steps and clips; non-collision "
        f"scores in % of predicted positions (Col_dyn: people from {o['people'] or 'none'}, "
        f"variant {o['dyn_variant']}; rotation error form {o['rot_form']}). "
        "Definitions: docs/metrics.md.\n",
        table_md(result, result.methods),
    ]
    for name, info in result.info.items():
        if info.get("backbone_note"):
            parts.append(f"{display_name(name)}: {info['backbone_note']}.\n")
        if info.get("unreachable"):
            parts.append(
                f"{display_name(name)}: goal unreachable on the occupancy grid in "
                f"{info['unreachable']} clips (straight line used there).\n"
            )
        if info.get("shrunk"):
            parts.append(
                f"{display_name(name)}: the body's clearance was shrunk to reach the goal in "
                f"{info['shrunk']} clips.\n"
            )
    for loc, methods in result.per_location.items():
        parts += [f"## Location {loc}\n", table_md(result, methods)]
    return "\n".join(parts)


def results_csv(result: EvalResult) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["location", "method", *COLUMNS, "clips"])
    blocks = [("all", result.methods), *result.per_location.items()]
    for loc, methods in blocks:
        for name in result.order:
            m = methods[name]
            w.writerow(
                [loc, name, *("" if m[c] is None else repr(m[c]) for c in COLUMNS), m["clips"]]
            )
    return buf.getvalue()


def results_json(result: EvalResult) -> dict:
    info = {k: v for k, v in result.info.items() if v}
    methods = {
        name: dict(result.methods[name], **({"info": info[name]} if name in info else {}))
        for name in result.order
    }
    return {
        "kind": KIND,
        "toolkit_version": __version__,
        "dataset": result.dataset,
        "recordings": made_from(result),  # each recording's ingest_sha256: which data it was
        "split": result.split,
        "order": result.order,
        "uses_goal": result.uses_goal,
        "options": result.options,
        "methods": methods,
        "per_location": result.per_location,
    }


def made_from(result: EvalResult) -> dict[str, str]:
    """The ``ingest_sha256`` of each recording the evaluation's clips come from."""
    return recording_hashes(result.evalset.ds, sorted(set(result.evalset.recording_id)))


def predictions_table(result: EvalResult, name: str) -> pa.Table:
    """clip_id, ids, predicted poses (T2 x 4 x 4 and T2 x 9, canonical) and distances."""
    es, pred = result.evalset, result.predictions[name]
    n, T2 = pred.shape[:2]
    dyn = result.dynamic_m[name]
    dyn = np.full((n, T2), np.nan) if dyn is None else dyn

    def fixed(a: np.ndarray, width: int):
        return pa.FixedSizeListArray.from_arrays(pa.array(a.reshape(-1), pa.float64()), width)

    return pa.table(
        {
            "clip_id": es.clip_id,
            "recording_id": es.recording_id,
            "location": es.location,
            "poses": fixed(pred, T2 * 16),
            "poses_9d": fixed(poses_to_9d(pred), T2 * 9),
            "static_m": fixed(result.static_m[name], T2),
            "dynamic_m": fixed(dyn, T2),
        },
        metadata={
            "and.kind": KIND,
            "and.T2": str(T2),
            "and.frame": "canonical",
            "and.dataset": str(result.dataset),
            "and.recordings": json.dumps(made_from(result)),  # their ingest_sha256
        },
    )


def _clean(value):
    """NaN to None, recursively, so results.json is strict JSON."""
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_clean(v) for v in value]
    if isinstance(value, float) and not np.isfinite(value):
        return None
    return value


file_name = method_file  # a method name as a file name (``run:runs/a`` -> ``run_runs_a``)


is_eval_output = EVAL_OUTPUT.owns


def check_out(out: Path, overwrite: bool) -> None:
    """Refuse a non-empty folder that is not an eval output, and an eval output unless
    ``overwrite`` (and then one holding a file of the user's: ``atomic.check_output``),
    before the evaluation runs."""
    if out.is_symlink():
        raise OutputError("is a symlink; not followed: choose another --out", out)
    if out.exists() and not out.is_dir():
        raise OutputError("exists and is not a folder", out)
    if not out.exists() or not any(out.iterdir()):
        return
    if not is_eval_output(out):
        raise OutputError("exists, is not empty and is not an evaluation output", out)
    if not overwrite:
        raise OutputError("holds an earlier evaluation; pass --overwrite to replace it", out)
    check_output(out, EVAL_OUTPUT, overwrite)


def write_results(result: EvalResult, out: Path | str, overwrite: bool = False) -> Path:
    """Write every output file into ``out`` (built beside it, then renamed)."""
    out = Path(out)
    check_out(out, overwrite)
    with building(out, EVAL_OUTPUT, overwrite) as tmp:
        (tmp / "predictions").mkdir()
        for name in result.order:
            pq.write_table(
                predictions_table(result, name), tmp / "predictions" / f"{file_name(name)}.parquet"
            )
        (tmp / "results.md").write_text(results_md(result))
        (tmp / "results.csv").write_text(results_csv(result))
        # Written last: its presence marks a complete evaluation output.
        (tmp / "results.json").write_text(
            json.dumps(_clean(results_json(result)), indent=1, allow_nan=False)
        )
    return out
