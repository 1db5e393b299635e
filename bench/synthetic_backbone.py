"""LookOut on the synthetic-pretrained backbone (a CPU stand-in for DINOv2) against the
``rgb`` backbone (the paper's w/o DINO), both frozen and cached, on a held-out street.

Four synthetic streets (scene seeds 51-54, 40 s each; street_54 is the test split), the
train demo's small model (32 x 8 x 32 grid of 25 cm voxels, 64 px frames, a 16 x 16 feature
grid), the same steps and seeds for both backbones; prints L1_trans / L1_rot / Col_stt_avg
as mean +- std over the seeds and writes OUT/summary.json.

    python bench/synthetic_backbone.py [--out out/synthetic_backbone] [--weights PATH]
        [--seeds 0,1,2] [--steps 400]

Without ``--weights`` it builds OUT/backbone.pt with ``and-train pretrain-backbone``
(defaults). Each stage reuses what an earlier call completed (dataset, weights, caches,
finished runs), so a cut-off call can be rerun. Run one call per OUT at a time: a run
without its final checkpoint is retrained from scratch (``--backbones`` and ``--seeds``
split the fits between calls that run side by side; the table needs both backbones).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from and_dataset.lookout.train.demo import MODEL, TRAIN
from and_dataset.lookout.train.pipeline import (
    Location,
    SynthDatasetConfig,
    build_synthetic_dataset,
    eval_argv,
    fit_argv,
    run_cli,
)

DATA = SynthDatasetConfig(
    locations=tuple(
        Location(s, e) for s, e in zip(range(51, 55), (1.74, 1.8, 1.7, 1.78), strict=True)
    ),
    duration_s=40.0,
    render_px=96,
)
COLUMNS = ("L1_trans", "L1_rot", "Col_stt_avg")


def backbone_sets(name: str, weights: Path) -> list[str]:
    if name == "rgb":
        return ["model.backbone=rgb"]
    return [
        "model.backbone=synthetic-pretrained",
        f"model.backbone_path={json.dumps(str(weights))}",
    ]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=Path("out/synthetic_backbone"))
    ap.add_argument("--weights", type=Path, help="a pretrain-backbone file [default: build one]")
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument(
        "--backbones", default="rgb,synthetic-pretrained", help="train these; eval needs both"
    )
    args = ap.parse_args()
    out = args.out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    seeds = [int(s) for s in args.seeds.split(",")]
    data = out / "data" / "dataset"
    if not (data / "meta" / "info.json").is_file():
        build_synthetic_dataset(DATA, out / "data", workers=args.threads)
    names = args.backbones.split(",")
    weights = args.weights.resolve() if args.weights else out / "backbone.pt"
    if "synthetic-pretrained" in names and not weights.is_file():
        step = run_cli(["and-train", "pretrain-backbone", "--out", str(weights), "--quiet"])
        print(f"pretrain-backbone: {step.seconds:.0f} s")
    model = [s for s in MODEL if not s.startswith("model.backbone=")]
    runs: dict[str, list[Path]] = {}
    seconds: dict[str, float] = {}
    for name in names:
        sets = backbone_sets(name, weights) + model
        argv = ["and-train", "cache-features", str(data), "--out", str(out / "features")]
        argv += [a for s in sets for a in ("--set", s)] + ["--allow-unblurred", "--quiet"]
        run_cli(argv)
        for seed in seeds:
            run = out / "runs" / f"lookout_{name}_s{seed}"
            runs.setdefault(name, []).append(run)
            if (run / "checkpoints" / "last.pt").is_file():
                continue
            common = [*sets, *TRAIN, f"train.steps={args.steps}", f"train.seed={seed}"]
            common += [f"train.threads={args.threads}", f"train.features={out / 'features'}"]
            step = run_cli(fit_argv(data, run, common))
            seconds[run.name] = step.seconds
            print(f"  {run.name}: {step.seconds:.0f} s")
    if len(names) < 2:
        return
    methods = ["const_vel", "lin_ext"] + [f"run:{r}" for rs in runs.values() for r in rs]
    step = run_cli(eval_argv(data, out / "eval", methods))
    res = json.loads((out / "eval" / "results.json").read_text())["methods"]
    rows = {"Const_Vel": res["const_vel"], "Lin_Ext": res["lin_ext"]}
    summary = {"seeds": seeds, "steps": args.steps, "weights": str(weights), "eval": step.line}
    print(f"\n| backbone | {' | '.join(COLUMNS)} | seeds |\n|---|---|---|---|---|")
    for name, rows_ in rows.items():
        print(f"| {name} | " + " | ".join(f"{rows_[c]:.3f}" for c in COLUMNS) + " | – |")
    for name, rs in runs.items():
        vals = {c: np.array([res[r.name][c] for r in rs]) for c in COLUMNS}
        summary[name] = {c: [float(v.mean()), float(v.std(ddof=1))] for c, v in vals.items()}
        summary[name]["per_seed"] = {c: v.tolist() for c, v in vals.items()}
        cells = [f"{v.mean():.3f} ± {v.std(ddof=1):.3f}" for v in vals.values()]
        label = f"LookOut, {name}" + (" (CPU stand-in for DINOv2)" if name != "rgb" else "")
        print(f"| {label} | " + " | ".join(cells) + f" | {len(rs)} |")
    summary["fit_seconds"] = seconds
    (out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")


if __name__ == "__main__":
    main()
