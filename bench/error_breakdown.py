"""Where each method's error comes from: L1_trans and L1_rot by what the walker does in the
clip's future, from the predictions the results bench's evaluations wrote.

    python bench/error_breakdown.py --eval out/results/eval [--json FILE]

Every test clip falls in one class, read from its ground-truth future against the constant
velocity extrapolation of its past (Const_Vel's own prediction, in the clip's canonical
frame; distances on the ground plane, at the last future step):

    start      Const_Vel moves less than 0.5 m (the walker was nearly still) and the ground
               truth more
    slow/stop  the ground truth covers less than 0.6x Const_Vel's distance
    turn       the direction of travel over the second half of the future differs from
               Const_Vel's by more than 20 degrees
    steady     the rest: walking on at about the same speed and heading

A learned row is the mean ± std over the seeds found (``KEY_sSEED`` folders). The table says
which share of the error any scene cue could address: a class where the oracle is far below
every other row is one the walker's hidden state decides.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from results import (  # noqa: E402
    BASELINES,
    GOAL_BASELINES,
    LINE_GOAL,
    LINE_GOAL_LABEL,
    ORACLE,
    ORACLE_LABEL,
    runs,
    write_docs,
)

from and_dataset.core.errors import AndError, InputError  # noqa: E402
from and_dataset.lookout.evaluate.metrics import rot_errors, trans_errors  # noqa: E402

CLASSES = ("steady", "turn", "slow/stop", "start")
START_M, SLOW_SHARE, TURN_DEG = 0.5, 0.6, 20.0


def read_poses(path: Path) -> tuple[list[str], np.ndarray]:
    """Clip ids and the predicted future ``canon_T_camera`` (N, T2, 4, 4) of one method."""
    t = pq.read_table(path, columns=["clip_id", "poses"])
    poses = np.asarray(t["poses"].to_pylist(), np.float64)
    return t["clip_id"].to_pylist(), poses.reshape(len(poses), -1, 4, 4)


def classify(gt: np.ndarray, const_vel: np.ndarray) -> np.ndarray:
    """Each clip's class (N,) from the ground-truth future and Const_Vel's (N, T2, 4, 4)."""
    g, c = gt[:, :, [0, 2], 3], const_vel[:, :, [0, 2], 3]  # ground plane (canonical X, Z)
    half = g.shape[1] // 2 - 1
    g_len, c_len = np.linalg.norm(g[:, -1], axis=1), np.linalg.norm(c[:, -1], axis=1)
    a, b = g[:, -1] - g[:, half], c[:, -1] - c[:, half]
    cos = (a * b).sum(1) / np.maximum(np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1), 1e-9)
    turn = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    out = np.full(len(g), "steady", dtype=object)
    out[turn > TURN_DEG] = "turn"
    out[g_len < SLOW_SHARE * c_len] = "slow/stop"
    out[(c_len < START_M) & (g_len > START_M)] = "start"
    return out


def methods(eval_dir: Path) -> dict[str, tuple[str, list[Path]]]:
    """Row key -> (label, prediction files: one per seed) of what ``eval_dir`` holds."""
    labels = {k: r.label for k, r in runs().items()}
    found: dict[str, tuple[str, list[Path]]] = {}
    for key, label in {**BASELINES, **GOAL_BASELINES}.items():
        path = eval_dir / "baselines" / "predictions" / f"{key}.parquet"
        if path.is_file():
            found[key] = (label, [path])
    for key, label in ((LINE_GOAL, LINE_GOAL_LABEL), (ORACLE, ORACLE_LABEL)):  # their own
        path = eval_dir / key / "predictions" / f"{key}.parquet"
        if path.is_file():
            found[key] = (label, [path])
    for folder in sorted(eval_dir.iterdir()):
        m = re.fullmatch(r"(.+)_s(\d+)", folder.name)
        if m and m[1] in labels:
            files = sorted((folder / "predictions").glob("*.parquet"))
            if len(files) == 1:
                found.setdefault(m[1], (labels[m[1]], []))[1].append(files[0])
    return found


def breakdown(eval_dir: Path) -> dict:
    """Per row and class: the clips and L1_trans / L1_rot (mean, std over seeds)."""
    for need in ("gt", "const_vel"):
        if not (eval_dir / "baselines" / "predictions" / f"{need}.parquet").is_file():
            raise InputError(f"no baselines/predictions/{need}.parquet", eval_dir)
    ids, gt = read_poses(eval_dir / "baselines" / "predictions" / "gt.parquet")
    _, cv = read_poses(eval_dir / "baselines" / "predictions" / "const_vel.parquet")
    cls = classify(gt, cv)
    res = {"clips": {c: int((cls == c).sum()) for c in CLASSES}, "rows": {}}
    for key, (label, files) in methods(eval_dir).items():
        per_seed = []
        for f in files:
            got, pred = read_poses(f)
            if got != ids:
                raise InputError("its clips are not the ground truth's, in its order", f)
            tr, rot = trans_errors(pred, gt).mean(1), rot_errors(pred, gt).mean(1)
            vals = {"all": (tr.mean(), rot.mean())}
            vals |= {
                c: (tr[cls == c].mean(), rot[cls == c].mean()) for c in CLASSES if (cls == c).any()
            }
            per_seed.append(vals | {"pace": pace(pred[cls == "steady"], gt[cls == "steady"])})
        row = {"label": label, "seeds": len(files)}
        for c in ("all", *CLASSES):
            if res["clips"].get(c, 1) == 0:
                continue
            arr = np.array([s[c] for s in per_seed])  # seeds, 2
            std = arr.std(0, ddof=1) if len(arr) > 1 else np.zeros(2)
            row[c] = {"L1_trans": [arr[:, 0].mean(), std[0]], "L1_rot": [arr[:, 1].mean(), std[1]]}
        paces = np.array([s["pace"] for s in per_seed])  # seeds, 3
        std = paces.std(0, ddof=1) if len(paces) > 1 else np.zeros(3)
        row["pace"] = {k: [paces[:, i].mean(), std[i]] for i, k in enumerate(PACE)}
        res["rows"][key] = row
    return res


PACE = ("distance_error_m", "slope", "r")


def pace(pred: np.ndarray, gt: np.ndarray) -> tuple[float, float, float]:
    """How well a method knows the walker's own pace on clips that walk on: the mean
    absolute error of the distance covered at the last future step (ground plane), and the
    least-squares slope and correlation of its distance against the ground truth's (1 and 1:
    it reads the pace exactly; 0: it predicts one pace for every clip)."""
    d = np.linalg.norm(pred[:, -1, [0, 2], 3], axis=1)
    g = np.linalg.norm(gt[:, -1, [0, 2], 3], axis=1)
    if len(g) < 2 or g.std() == 0 or d.std() == 0:
        return float(np.abs(d - g).mean()) if len(g) else float("nan"), float("nan"), float("nan")
    return (
        float(np.abs(d - g).mean()),
        float(np.polyfit(g, d, 1)[0]),
        float(np.corrcoef(g, d)[0, 1]),
    )


def _cell(mean_std: list, seeds: int) -> str:
    m, s = mean_std
    return f"{m:.3f} ± {s:.3f}" if seeds > 1 else f"{m:.3f}"


def table(res: dict, metric: str) -> str:
    """A markdown table of ``metric`` by class."""
    cols = ["all", *[c for c in CLASSES if res["clips"][c]]]
    head = ["Method", *(f"{c} ({res['clips'][c]})" if c != "all" else "all" for c in cols)]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row in res["rows"].values():
        cells = [row["label"], *(_cell(row[c][metric], row["seeds"]) for c in cols)]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def pace_table(res: dict) -> str:
    """A markdown table of every row's pace on the clips that walk on."""
    lines = ["| Method | distance error at the last step, m | slope | r |", "|---|---|---|---|"]
    for row in res["rows"].values():
        if row["label"] == "GT":
            continue
        cells = [row["label"], *(_cell(row["pace"][k], row["seeds"]) for k in PACE)]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--eval", type=Path, required=True, help="the results bench's eval folder")
    ap.add_argument("--json", type=Path, default=None, help="write the numbers here too")
    args = ap.parse_args(argv)
    if not args.eval.is_dir():
        raise InputError("not a folder", args.eval)
    res = breakdown(args.eval)
    for metric in ("L1_trans", "L1_rot"):
        print(f"\n{metric} by the clip's future (clips per class in brackets)\n")
        print(table(res, metric))
    print(f"\nThe walker's pace on the {res['clips']['steady']} clips that walk on\n")
    print(pace_table(res))
    if args.json:
        write_docs(args.json, json.dumps(res, indent=1, default=float) + "\n", "--json")
    return res


if __name__ == "__main__":
    try:
        main()
    except AndError as exc:
        sys.exit(f"bench/error_breakdown.py: {exc}")
