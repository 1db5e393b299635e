"""docs/results.md: LookOut and the baselines on a held-out synthetic location.

Six synthetic streets (scene seeds 31-36, tight: 6 m walkways, planters, awnings at head
height, a crowd), 90 s each; street_36 is the test split. Trains LookOut (rgb backbone on
cached features, a 32 x 8 x 32 grid of 25 cm voxels) and the EgoCast-style baseline (cnn
frame encoder) on this CPU for a bounded number of steps each, then evaluates them and the
training-free baselines on the test location.

    python bench/results.py [--out out/results] [--stage all|data|fit|eval] [--steps N]

Stages reuse what an earlier call completed (recordings, ingested folders); ``fit``
replaces its runs. Writes OUT/eval/results.{md,json,csv} and OUT/timings.json.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from and_dataset.lookout.pipeline import (
    Location,
    SynthDatasetConfig,
    build_synthetic_dataset,
    eval_argv,
    fit_argv,
    run_cli,
)

DATA = SynthDatasetConfig(
    locations=tuple(
        Location(seed, eye)
        for seed, eye in zip(range(31, 37), (1.74, 1.78, 1.82, 1.76, 1.80, 1.78), strict=True)
    ),
)
COMMON = [
    "model.image_size=64",
    "model.feature_size=16",
    "model.cnn_dim=32",
    "model.freeze_backbone=false",
    "model.head_dim=256",
    "train.batch_size=8",
    "train.lr=1e-3",
    "train.val_split=''",
    "train.allow_unblurred=true",
    "train.workers=0",
    "train.threads=1",
    "train.log_every=25",
    "train.checkpoint_every=100000",
    "train.grad_clip=1.0",
]
LOOKOUT = [
    "model.backbone=cnn",
    "model.grid_zyx=[32, 8, 32]",
    "model.voxel_m=[0.25, 0.25, 0.25]",
    "model.grid_min_m=[-2.4, -1.85, -4.0]",
    "model.bev_dim=32",
]
# The rgb backbone (the paper's "w/o DINO"), frozen, its features cached once: no backbone
# work per step, so about 7x the steps of the cnn runs in the same time.
RGB = [s.replace("backbone=cnn", "backbone=rgb") for s in LOOKOUT]
RGB += ["model.freeze_backbone=true", "train.features=FEATURES"]
RUNS = {  # run name -> (--model, extra sets, steps: each under 15 min on the shared 2 cores)
    "lookout": (None, RGB, 2400),
    "lookout_goal": (None, [*RGB, "model.goal=true"], 2400),
    # EgoCast on LookOut's cached rgb features and budget (the paper: the same training split;
    # here also the same frame features and steps)
    "egocast": ("egocast", RGB, 2400),
    "lookout_cnn": (None, LOOKOUT, 320),  # ~2 s a step here
}
DEFAULT_RUNS = ("lookout", "lookout_goal", "egocast")  # lookout_cnn with --runs


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=Path("out/results"))
    ap.add_argument("--stage", choices=["all", "data", "fit", "eval"], default="all")
    ap.add_argument("--steps", type=int, default=0, help="optimiser steps per run (0: RUNS')")
    ap.add_argument("--runs", default=",".join(DEFAULT_RUNS), help="runs to train / evaluate")
    ap.add_argument("--workers", type=int, default=1, help="render / ingest processes")
    args = ap.parse_args()
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    timing_file = out / "timings.json"
    timings = json.loads(timing_file.read_text()) if timing_file.exists() else {}
    data = out / "data" / "dataset"
    names = [n for n in args.runs.split(",") if n]
    if args.stage in ("all", "data"):
        t = time.perf_counter()
        build_synthetic_dataset(DATA, out / "data", workers=args.workers)
        timings["data_s"] = time.perf_counter() - t
    if args.stage in ("all", "fit"):
        for name in names:  # one file per run: several fit stages may run at once
            kind, sets, steps = RUNS[name]
            steps = args.steps or steps
            sets = COMMON + sets + [f"train.steps={steps}"]
            if "train.features=FEATURES" in sets:
                sets = [x.replace("FEATURES", str(out / "features")) for x in sets]
                argv = ["and-train", "cache-features", str(data), "--backbone", "rgb"]
                argv += ["--set", "model.image_size=64", "--set", "model.feature_size=16"]
                argv += ["--out", str(out / "features"), "--allow-unblurred", "--quiet"]
                if not (out / "features").is_dir():
                    run_cli(argv)
            step = run_cli(fit_argv(data, out / "runs" / name, sets, kind))
            timed = {"seconds": step.seconds, "steps": steps, "command": step.line}
            (out / f"timing_fit_{name}.json").write_text(json.dumps(timed, indent=1) + "\n")
            print(f"  {name}: {step.seconds:.0f} s")
    if args.stage in ("all", "eval"):
        methods = ["const_vel", "lin_ext", "gt", "astar_lin_ext"]
        methods += [f"run:{out / 'runs' / n}" for n in names]
        step = run_cli(
            eval_argv(data, out / "eval", methods, out / "data" / "recordings"), echo=True
        )
        timings["eval"] = {"seconds": step.seconds, "command": step.line}
        for name in names:
            timings[f"fit_{name}"] = json.loads((out / f"timing_fit_{name}.json").read_text())
    timing_file.write_text(json.dumps(timings, indent=1) + "\n")


if __name__ == "__main__":
    main()
