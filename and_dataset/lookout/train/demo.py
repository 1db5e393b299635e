"""``and-train demo``: the training loop end to end, small: two synthetic streets (one held
out) -> short LookOut and EgoCast runs -> ``and-train eval`` table -> ``and-train viz``
pictures of the LookOut run.

    OUT/data/        recordings, ingested folders, dataset (street_1: train, street_2: test)
    OUT/features/    the rgb backbone's cached frame features (and-train cache-features)
    OUT/runs/        lookout/, egocast/ (and-train fit run folders)
    OUT/eval/        results.{md,json,csv}, predictions/
    OUT/pictures/    and-train viz output
    OUT/train_demo.json   the commands, their times and the table (written last)
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

from and_dataset.core.atomic import (
    DATASET,
    FEATURE_CACHE,
    INGESTED,
    SYNTHETIC,
    WORK_MARKER,
    OutputKind,
    in_place,
    json_field,
)
from and_dataset.core.errors import AndError
from and_dataset.core.kinds import EVAL_OUTPUT, VIZ
from and_dataset.lookout.train import runs
from and_dataset.lookout.train.pipeline import (
    Location,
    SynthDatasetConfig,
    build_synthetic_dataset,
    eval_argv,
    fit_argv,
    run_cli,
)

STAGES = (
    "train_demo.json",
    *(f"data/recordings/*/{p}" for p in SYNTHETIC.files),
    f"data/work/{WORK_MARKER}",
    *(f"data/work/*/{p}" for p in INGESTED.files),
    *(f"data/dataset/{p}" for p in DATASET.files),
    *(f"features/*/{p}" for p in FEATURE_CACHE.files),
    *(f"runs/*/{p}" for p in runs.FILES),
)
# the evaluation's and the pictures' own files, as their markers list them (core.kinds)
LISTED = {"eval": EVAL_OUTPUT, "pictures": VIZ}


def _demo_files(folder: Path) -> tuple[str, ...] | None:
    out = list(STAGES)
    for sub, kind in LISTED.items():
        if (Path(folder) / sub).exists():
            listed = kind.files(Path(folder) / sub)
            if listed is None:
                return None
            out += [f"{sub}/{p}" for p in listed]
    return tuple(out)


TRAIN_DEMO = OutputKind(
    "an and-train demo output",
    json_field("train_demo.json", "format", "and-train-demo"),
    _demo_files,  # its marker and the stages' own outputs inside it
)
# The rgb backbone (frozen, parameter-free) with its features cached once: steps take tens
# of milliseconds on a CPU, so a few hundred fit in a minute.
FEATURES = ["model.backbone=rgb", "model.image_size=64", "model.feature_size=16"]
MODEL = [
    *FEATURES,
    "model.freeze_backbone=true",
    "model.grid_zyx=[32, 8, 32]",
    "model.voxel_m=[0.25, 0.3, 0.25]",  # Y from the ground (-1.95) to 45 cm above the eye
    "model.grid_min_m=[-2.4, -1.95, -4.0]",
    "model.bev_dim=16",
    "model.head_dim=128",
    "model.egocast_dim=64",
]
BATCH = 8  # clips per step: the training street must hold this many
TRAIN = [
    f"train.batch_size={BATCH}",
    "train.lr=1e-3",
    "train.grad_clip=1.0",
    "train.val_split=''",
    "train.allow_unblurred=true",
    "train.workers=0",
    "train.log_every=10",
]


@dataclass(frozen=True)
class DemoSize:
    duration_s: float = 40.0  # per street
    steps: int = 400  # per run
    threads: int = 1
    preset: str | None = "sight"  # the street (and_dataset.synthetic.presets)


@dataclass
class TrainDemoResult:
    out: Path
    table: str
    seconds: dict[str, float] = field(default_factory=dict)
    commands: list[str] = field(default_factory=list)
    pictures: Path | None = None


def min_duration_s(stride_s: float = SynthDatasetConfig.clip_stride_s) -> float:
    """The shortest street (s) whose clips fill one training batch: one clip's span
    (``run.demo.min_duration_s``) and a clip stride for each further clip."""
    from and_dataset.clips.segment import ClipConfig
    from and_dataset.synthetic.options import SynthOptions

    fps = SynthOptions().fps
    frames = ClipConfig(stride_s=stride_s).frames(fps)
    return (frames.span + (BATCH - 1) * frames.stride) / fps


def size_problem(duration_s: float, steps: int) -> str | None:
    """Why the demo cannot finish at this size (None: it can); checked before any work."""
    from and_dataset.lookout.train.config import MAXIMA
    from and_dataset.synthetic.options import MAX_DURATION_S

    if duration_s > MAX_DURATION_S:
        return f"--duration {duration_s:g} s is longer than a synthetic walk ({MAX_DURATION_S:g} s)"
    if not duration_s >= (shortest := min_duration_s()):
        return (
            f"--duration {duration_s:g} s is too short for one training batch ({BATCH} clips "
            f"{SynthDatasetConfig.clip_stride_s:g} s apart): give at least {shortest:g} s"
        )
    if not 1 <= steps <= MAXIMA["steps"]:
        return f"--steps must be in 1..{MAXIMA['steps']}, got {steps}"
    return None


def run_train_demo(
    out: Path, size: DemoSize = DemoSize(), overwrite: bool = False, say=print
) -> TrainDemoResult:
    """Every stage into ``out`` (an earlier demo there is replaced only with ``overwrite``)."""
    if problem := size_problem(size.duration_s, size.steps):
        raise AndError(problem)
    with in_place(Path(out), TRAIN_DEMO, overwrite) as folder:
        result = _stages(folder, size, say)
        marker = {
            "format": "and-train-demo",
            "seconds": result.seconds,
            "commands": result.commands,
            "table": result.table,
        }
        (folder / "train_demo.json").write_text(json.dumps(marker, indent=1) + "\n")
    return result


def _stages(out: Path, size: DemoSize, say) -> TrainDemoResult:
    seconds, commands = {}, []
    data_cfg = SynthDatasetConfig(
        locations=(Location(1, 1.78), Location(2, 1.78)),
        duration_s=size.duration_s,
        render_px=96,
        preset=size.preset,
    )
    say(f"data: two synthetic streets of {size.duration_s:g} s, {data_cfg.test_location} held out")
    t = time.perf_counter()
    data = build_synthetic_dataset(data_cfg, out / "data", workers=size.threads, say=say)
    seconds["data"] = time.perf_counter() - t
    argv = ["and-train", "cache-features", str(data), "--out", str(out / "features")]
    argv += [a for s in FEATURES for a in ("--set", s)] + ["--allow-unblurred", "--quiet"]
    step = run_cli(argv, say=say)
    seconds["cache_features"] = step.seconds
    commands.append(step.line)
    common = MODEL + TRAIN + [f"train.steps={size.steps}", f"train.threads={size.threads}"]
    common += [f"train.features={out / 'features'}"]
    runs = {"lookout": None, "egocast": "egocast"}
    for name, kind in runs.items():
        step = run_cli(fit_argv(data, out / "runs" / name, common, kind), say=say)
        seconds[f"fit_{name}"] = step.seconds
        commands.append(step.line)
    methods = ["const_vel", "lin_ext", "gt", "astar_lin_ext"]
    methods += [f"run:{out / 'runs' / n}" for n in runs]
    people = out / "data" / "recordings"  # the exact people: Col_dyn is filled
    step = run_cli(eval_argv(data, out / "eval", methods, people), say=say)
    seconds["eval"] = step.seconds
    commands.append(step.line)
    table = (out / "eval" / "results.md").read_text().split("\n## ")[0].rstrip()
    say(table)
    pictures = _pictures(out, data, say, seconds, commands)
    return TrainDemoResult(out, table, seconds, commands, pictures)


def _pictures(out: Path, data: Path, say, seconds: dict, commands: list) -> Path:
    """``and-train viz`` of the LookOut run's test predictions: ``out/pictures``."""
    argv = ["and-train", "viz", "--data", str(data), "--split", "test", "--allow-unblurred"]
    argv += ["--predictions", str(out / "eval" / "predictions" / "lookout.parquet")]
    argv += ["--out", str(out / "pictures"), "--clips", "4", "--video", "none"]
    step = run_cli(argv, say=say)
    seconds["viz"] = step.seconds
    commands.append(step.line)
    return out / "pictures"
