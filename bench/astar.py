"""The A*+Lin_Ext baseline's settings side by side on one dataset split, from the earlier
planner (10 cm cells, zero clearance, a fixed band) to the body-sized one.

    python bench/astar.py --data DATASET [--recordings RECORDINGS] [--split test]
        [--cell 0.25] [--comfort-weights 0,1,2,4]

``DATASET`` is an ``and-build segment`` output (``and-train demo --out OUT`` makes one in
``OUT/data/dataset``; its recordings, with their ground truth, are ``OUT/data/recordings``).
Each row evaluates ``astar_lin_ext`` with one ``AStarConfig`` (the same code as
``and-train eval``): goals unreachable, clips whose path needed a shrunk clearance,
Col_stt_15/25/35 and L1_trans / L1_rot, with GT and Const_Vel for reference. With
``--recordings`` (synthetic recordings: the written points' ground truth), the positions
nearer than 35 cm to a point are split by what that nearest point is: an outlier of the
synthetic reconstruction, a point above the head (overhangs), or another surface.
With ``--comfort-weights``, the rows are the default planner at each ``comfort_weight``
instead (choose it on a training split: ``--split train``). A markdown table on stdout.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from and_dataset.lookout.evaluate import astar, evaluation, metrics

BEFORE = astar.AStarConfig(  # the planner before the body model: band Y in [-1.3, 0.3]
    cell_m=0.10,
    clearance_m=0.0,
    eye_height_m=1.5,
    step_m=0.2,
    head_m=0.3,
    shrink=(),
    carve=False,
    see_through=False,
    smooth=False,
)


def rows(cell: float) -> dict[str, astar.AStarConfig]:
    body = astar.AStarConfig(cell_m=cell)
    return {
        "before: 0.10 m cells, no clearance, band [-1.3, 0.3] m": BEFORE,
        f"before, on {cell:g} m cells": replace(BEFORE, cell_m=cell),
        f"{cell:g} m, body (r 0.25 m, feet to 0.25 m above the eyes), no noise handling": replace(
            body, shrink=(), carve=False, see_through=False, smooth=False
        ),
        "+ carving where the body stood (past, goal)": replace(
            body, shrink=(), see_through=False, smooth=False
        ),
        "+ points the past frames saw through are noise": replace(body, shrink=(), smooth=False),
        "+ shrinking clearance, reach in the horizon": replace(body, smooth=False),
        "+ straightened path (the default)": body,
        "default, noise costing nothing extra (noise_weight 0)": replace(body, noise_weight=0.0),
    }


def nearest_kinds(evalset, pred: np.ndarray, recordings: Path, k_m: float = 0.35) -> dict:
    """Positions nearer than ``k_m`` to a point, by what the nearest point is."""
    import pyarrow.parquet as pq
    from scipy.spatial import cKDTree

    xyz = metrics.canon_to_world(evalset.world_T_canon, pred[..., :3, 3])
    counts = {"outlier": 0, "above the head": 0, "surface": 0}
    rids = np.array(evalset.recording_id)
    for rid in np.unique(rids):
        truth = pq.read_table(recordings / rid / "ground_truth" / "points.parquet").to_pandas()
        world = evalset.points_world(rid)
        _, j = cKDTree(truth[["x", "y", "z"]].to_numpy()).query(world)
        outlier = truth["outlier"].to_numpy()[j]
        q = xyz[rids == rid].reshape(-1, 3)
        d, n = evalset.tree(rid).query(q)
        hit = d < k_m
        above = world[n[hit], 2] - q[hit, 2] > 0.2  # world Z is up
        counts["outlier"] += int(outlier[n[hit]].sum())
        counts["above the head"] += int((~outlier[n[hit]] & above).sum())
        counts["surface"] += int((~outlier[n[hit]] & ~above).sum())
    return counts


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, required=True)
    ap.add_argument("--recordings", type=Path, default=None)
    ap.add_argument("--split", default="test")
    ap.add_argument("--cell", type=float, default=0.25, help="the model's XZ voxel, m")
    ap.add_argument("--comfort-weights", default="", help="rows: the default at these weights")
    args = ap.parse_args()
    es = evaluation.EvalSet(args.data, args.split)
    configs = rows(args.cell)
    if args.comfort_weights:
        body = astar.AStarConfig(cell_m=args.cell)
        configs = {
            f"default, comfort_weight {w:g} (within {body.comfort_m:g} m)": replace(
                body, comfort_weight=w
            )
            for w in (float(v) for v in args.comfort_weights.split(","))
        }
    preds = [evaluation.make_predictor(m, es) for m in ("gt", "const_vel")]
    for i, cfg in enumerate(configs.values()):
        preds.append(evaluation.AStarLinExt(es, cfg, name=f"a{i}"))
    t = time.perf_counter()
    res = evaluation.evaluate(es, preds, progress=False)
    seconds = time.perf_counter() - t
    head = "| Setting | unreachable | shrunk | Col_stt_15 | Col_stt_25 | Col_stt_35 | L1_trans "
    head += "| L1_rot |" + (" < 35 cm: outlier / above / surface |" if args.recordings else "")
    print(f"{len(es)} clips of split {args.split!r} of {args.data} ({seconds:.0f} s)\n")
    print(head)
    print("|---" * (head.count("|") - 1) + "|")
    labels = {"gt": "GT", "const_vel": "Const_Vel"} | {f"a{i}": k for i, k in enumerate(configs)}
    for name, label in labels.items():
        m, info = res.methods[name], res.info[name]
        unreach = info.get("unreachable", "")
        shrunk = info.get("shrunk", "")
        cells = [label, unreach, shrunk] + [f"{m[f'Col_stt_{k}']:.1f}" for k in metrics.K_CM]
        cells += [f"{m['L1_trans']:.3f}", f"{m['L1_rot']:.3f}"]
        if args.recordings:
            kinds = nearest_kinds(es, res.predictions[name], args.recordings)
            cells.append(" / ".join(str(v) for v in kinds.values()))
        print("| " + " | ".join(str(c) for c in cells) + " |")
    total = len(es) * es.poses.shape[1] - len(es) * es.T1
    print(f"\n{total} predicted positions per row.")


if __name__ == "__main__":
    main()
