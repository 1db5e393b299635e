"""LookOut variants at an equal budget on a small synthetic set, seeds side by side.

    python bench/lookout_variants.py [--out out/variants] [--variants nogoal,goal_mlp,...]
        [--seeds 0,1,2] [--steps 400]

Builds (once) three 40 s synthetic streets (street_1, street_3: train; street_2: test),
fits each variant for ``--steps`` steps of batch 8 per seed in memory
(``and_dataset.lookout.train.quickfit``: the trainer's model, loss, AdamW and OneCycle, the
frozen ``rgb`` features computed once) and prints L1_trans / L1_rot on the test street
as mean +- std over the seeds, with Const_Vel, Lin_Ext and A*+Lin_Ext from ``and-train
eval`` on the same clips. A markdown table; rows also in ``OUT/rows.jsonl``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import torch

from and_dataset.lookout.model.network import build_model
from and_dataset.lookout.train.config import load
from and_dataset.lookout.train.pipeline import (
    Location,
    SynthDatasetConfig,
    build_synthetic_dataset,
    eval_argv,
    run_cli,
)
from and_dataset.lookout.train.quickfit import fit_in_memory, l1_errors, load_clips

DATA = SynthDatasetConfig(
    locations=(Location(1, 1.78), Location(3, 1.74), Location(2, 1.78)),
    duration_s=40.0,
    render_px=96,
)
MODEL = [
    "model.backbone=rgb",
    "model.image_size=64",
    "model.feature_size=16",
    "model.freeze_backbone=true",
    "model.grid_zyx=[32, 8, 32]",
    "model.voxel_m=[0.25, 0.25, 0.25]",
    "model.grid_min_m=[-2.4, -1.85, -4.0]",
    "model.bev_dim=16",
    "model.head_dim=128",
    "model.egocast_dim=64",
]
TRAIN = [
    "train.batch_size=8",
    "train.lr=1e-3",
    "train.grad_clip=1.0",
    "train.allow_unblurred=true",
    "train.workers=0",
]
VARIANTS = {
    "nogoal": [],
    "goal_raw": ["model.goal=true", "model.goal_embed=raw"],
    "goal_mlp": ["model.goal=true", "model.goal_embed=mlp"],
    "rot_relative": ["model.rot_relative=true"],
    "egocast": ["model.kind=egocast"],
}


def _mean_std(values: list[float]) -> str:
    if len(values) == 1:
        return f"{values[0]:.3f}"
    return f"{statistics.mean(values):.3f} ± {statistics.stdev(values):.3f}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=Path("out/variants"))
    ap.add_argument("--variants", default="nogoal,goal_mlp,goal_raw")
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    names = args.variants.split(",")
    seeds = [int(s) for s in args.seeds.split(",")]
    data = args.out / "data" / "dataset"
    if not (data / "meta").is_dir():
        build_synthetic_dataset(DATA, args.out / "data")
    rows = []
    clips = {}
    for name in names:
        for seed in seeds:
            sets = MODEL + TRAIN + VARIANTS[name] + [f"train.steps={args.steps}"]
            train, cfg = load(None, sets + [f"train.seed={seed}"])
            torch.manual_seed(seed)
            model = build_model(cfg)
            key = (cfg.kind == "egocast", cfg.goal)
            if key not in clips:
                clips[key] = tuple(load_clips(data, s, model, train) for s in ("train", "test"))
            t = time.perf_counter()
            fit_in_memory(model, clips[key][0], train)
            trans, rot = l1_errors(model, clips[key][1])
            row = {"variant": name, "seed": seed, "steps": args.steps, "L1_trans": trans}
            row |= {"L1_rot": rot, "fit_s": round(time.perf_counter() - t, 1)}
            print(json.dumps(row), flush=True)
            rows.append(row)
    with (args.out / "rows.jsonl").open("a") as fh:
        fh.writelines(json.dumps(r) + "\n" for r in rows)
    ev = args.out / f"eval_baselines_{'_'.join(names)}"
    run_cli(eval_argv(data, ev, ["const_vel", "lin_ext", "astar_lin_ext"]), say=lambda *_: None)
    base = json.loads((ev / "results.json").read_text())["methods"]
    print(f"\n{args.steps} steps x batch 8, seeds {args.seeds}, test street_2")
    print("\n| method | L1_trans ↓ | L1_rot ↓ |\n|---|---|---|")
    for name, m in base.items():
        print(f"| {name} | {m['L1_trans']:.3f} | {m['L1_rot']:.3f} |")
    for name in names:
        mine = [r for r in rows if r["variant"] == name]
        t = _mean_std([r["L1_trans"] for r in mine])
        print(f"| {name} | {t} | {_mean_std([r['L1_rot'] for r in mine])} |")


if __name__ == "__main__":
    main()
