"""Which pretraining of the synthetic-pretrained backbone the results bench uses, chosen on
training streets only.

The results bench (bench/results.py) tests on the junction family and trains on twelve
straight streets and six corners streets. Here two of those training streets, the last of
each family (straight 44, corners 50), are held out as a validation split; LookOut (the
paper's model, the bench's settings and steps) is fitted on the other sixteen with the
features of each candidate pretraining (``and-train pretrain-backbone`` options) and
evaluated on the two. The candidate with the lowest mean L1_trans over the seeds is the
bench's. No junction street is built, fitted or evaluated here.

    python bench/backbone_choice.py [--out out/backbone_choice] [--seeds 0,1,2] [--jobs 2]
        [--json FILE]

Prints a table (each candidate's pretraining held-out scores, and LookOut's validation
L1_trans / L1_rot as mean +- std over the seeds) and writes it as JSON. Each step reuses
what an earlier call finished (weights, feature caches, fits, evaluations).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

import results  # noqa: E402  (the results bench: its data, settings and runner)

from and_dataset.core.errors import AndError, OutputError  # noqa: E402
from and_dataset.core.locks import hold  # noqa: E402
from and_dataset.lookout.train.pipeline import (  # noqa: E402
    Location,
    build_synthetic_dataset,
    eval_argv,
    fit_argv,
    run_cli,
)

LAYOUTS = ("--layouts", "straight,junctions")
# (name, pretrain-backbone options); the first is the command's defaults
CANDIDATES = (
    ("512 frames, 1500 steps", LAYOUTS),
    ("2048 frames, 6000 steps", (*LAYOUTS, "--frames", "2048", "--steps", "6000")),
    ("4096 frames, 12000 steps", (*LAYOUTS, "--frames", "4096", "--steps", "12000")),
)
VALIDATION = (Location(44), Location(50, layout="corners"))


def validation_data():
    """The results bench's training streets, 44 and 50 last, as this dataset's test split."""
    full = results.FULL.data
    train = [
        loc
        for loc in full.locations[: -full.n_test]
        if (loc.seed, loc.layout) not in {(v.seed, v.layout) for v in VALIDATION}
    ]
    if len(train) + len(VALIDATION) != len(full.locations) - full.n_test:
        raise SystemExit(
            "the validation streets are not among the results bench's training streets"
        )
    return replace(full, locations=(*train, *VALIDATION), n_test=len(VALIDATION), test_layout=None)


def lookout_sets(features: Path, weights: Path, steps: int, seed: int) -> list[str]:
    run = results.runs()["lookout"]
    sets = [
        s.replace("FEATURES_", str(features) + "_").replace("WEIGHTS", str(weights))
        for s in results.COMMON + list(run.sets)
    ]
    return [*sets, f"train.steps={steps}", f"train.seed={seed}"]


def seed_list(text: str) -> list[int]:
    try:
        seeds = [int(s) for s in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a comma-separated list of seeds: {text!r}") from None
    if len(seeds) < 2:
        raise argparse.ArgumentTypeError("give at least two seeds (the table has a std)")
    return seeds


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=Path("out/backbone_choice"))
    ap.add_argument("--seeds", type=seed_list, default="0,1,2")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)
    if args.out.exists() and not args.out.is_dir():
        raise OutputError("is a file; --out must name a folder", args.out)
    with hold(args.out):
        return choose(args.out, args.seeds, args.jobs, args.json)


def choose(out: Path, seeds: list[int], jobs: int, json_path: Path | None) -> int:
    """Every candidate pretrained, cached, fitted and evaluated in ``out``; the table."""
    data = build_synthetic_dataset(validation_data(), out / "data", say=lambda s: None)
    steps = results.FULL.steps

    rows = []
    for i, (name, options) in enumerate(CANDIDATES):
        weights = out / f"backbone_{i}.pt"
        if not weights.is_file():
            run_cli(
                [
                    "and-train",
                    "pretrain-backbone",
                    "--out",
                    str(weights),
                    "--seed",
                    "0",
                    *options,
                    "--quiet",
                ]
            )
        features = out / f"features_{i}"
        argv = ["and-train", "cache-features", str(data), "--backbone", "synthetic-pretrained"]
        argv += ["--set", "model.image_size=64", "--set", "model.feature_size=16"]
        argv += ["--set", f"model.backbone_path={weights}"]
        run_cli(
            [*argv, "--out", f"{features}_synthetic-pretrained", "--allow-unblurred", "--quiet"]
        )

        def fit_eval(seed: int, i=i, weights=weights, features=features) -> dict:
            key = f"lookout_b{i}_s{seed}"
            res = out / "eval" / key / "results.json"
            if not res.is_file():
                folder = out / "runs" / key
                run_cli(fit_argv(data, folder, lookout_sets(features, weights, steps, seed)))
                run_cli(eval_argv(data, out / "eval" / key, [f"run:{folder}"]))
            return next(iter(json.loads(res.read_text())["methods"].values()))

        with ThreadPoolExecutor(jobs) as pool:
            metrics = list(pool.map(fit_eval, seeds))
        held = torch.load(weights, weights_only=True)["pretraining"]["held_out"]
        row = {"candidate": name, "pretrain_options": list(options), "seeds": seeds}
        row |= {
            "held_out_depth_rel": held["depth_rel"],
            "held_out_class_accuracy": held["class_accuracy"],
        }
        for col in ("L1_trans", "L1_rot"):
            vals = [m[col] for m in metrics]
            row[col] = {
                "mean": statistics.mean(vals),
                "std": statistics.stdev(vals),
                "per_seed": vals,
            }
        rows.append(row)

    best = min(rows, key=lambda r: r["L1_trans"]["mean"])
    names = [f"{loc.layout or 'straight'} {loc.seed}" for loc in VALIDATION]
    print(f"validation streets: {', '.join(names)}; LookOut, {steps} steps, seeds {seeds}")
    print(
        "| pretraining | held-out depth rel. error | held-out class accuracy | L1_trans | L1_rot |"
    )
    print("|---|---|---|---|---|")
    for r in rows:
        mark = " (chosen)" if r is best else ""
        t, q = r["L1_trans"], r["L1_rot"]
        print(
            f"| {r['candidate']}{mark} | {r['held_out_depth_rel']:.3f} | "
            f"{100 * r['held_out_class_accuracy']:.1f} % | {t['mean']:.3f} ± {t['std']:.3f} | "
            f"{q['mean']:.3f} ± {q['std']:.3f} |"
        )
    record = {"validation": names, "steps": steps, "rows": rows, "chosen": best["candidate"]}
    if json_path:
        json_path.parent.mkdir(parents=True, exist_ok=True)
        results.write_docs(json_path, json.dumps(record, indent=1) + "\n", "--json")
    return 0


if __name__ == "__main__":
    try:
        raise SystemExit(main())
    except AndError as exc:
        sys.exit(f"bench/backbone_choice.py: {exc}")
