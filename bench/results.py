"""docs/results.md: the paper's Table 1 and Table 2 on held-out synthetic streets of another
street family, the learned rows as mean ± std over seeds.

Twenty synthetic streets of the ``human`` preset (``and_dataset.synthetic.presets``: a
walker calibrated against people's training-free rows on other streets,
docs/experiments.md), 90 s each. For training: twelve straight (seeds 31-34 and 37-44) and
six of the corners family (45-50: side streets the walker turns into at yellow fences, in
the straight family's look). The test split: two (35 and 36) of the junction family (side
streets, corners, other façades, red hoardings and obstacles), which no tuning has seen. Every
learned row is trained once per seed (``train.seed``) on this CPU, one thread per fit, and
evaluated with the training-free baselines on the test streets with the exact synthetic
people (``--people synthetic:``). LookOut and EgoCast read the same
backbone features; ``EgoCast (rgb)`` (Table 2) is EgoCast on the raw-RGB ones. Where
``and-train eval`` has an ``oracle`` method (the walker's future re-simulated), Table 1 has
its row and every learned row its share of the gap from Const_Vel to it.

    python bench/results.py [--out out/results] [--size full|tiny] [--runs a,b] [--jobs N]
        [--results DIR] [--docs PATH] [--report] [--render] [--fits-from EARLIER_OUT]

Resumable run by run: a finished fit (``OUT/done/<run>.json``) or evaluation
(``OUT/eval/<run>/results.json``) is skipped; a fit cut off mid-way continues from its
last checkpoint (``and-train fit --resume``). ``OUT/results.json`` holds every number, the
commands and the commits. The committed copy, ``--results`` (``bench/results/`` for a
full bench of every row), holds it and each fit's ``config.toml``, ``metrics.csv``, marker
and evaluation, no data, features or checkpoints; ``--docs docs/results.md`` renders from
that copy alone (``--render``: nothing run, only that). ``--fits-from EARLIER_OUT``
evaluates the fits an earlier bench finished instead of fitting again, when only the test
streets changed: its training split must be row for row the one built here
(``training_digest``: every train and val row of the shards, and their point clouds), else
it stops with the reason; each reused fit's marker keeps the commit it was fitted at.
Variants the model of this build
lacks are listed and reported as "not available in this build", never trained under
another name.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import json
import os
import shlex
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import results_report as report  # noqa: E402

from and_dataset.core.errors import AndError, OutputError  # noqa: E402
from and_dataset.core.locks import hold  # noqa: E402
from and_dataset.lookout.model.config import BACKBONES, ModelConfig  # noqa: E402
from and_dataset.lookout.train.pipeline import (  # noqa: E402
    Location,
    SynthDatasetConfig,
    build_synthetic_dataset,
    eval_argv,
    fit_argv,
    run_cli,
)

ROOT = Path(__file__).resolve().parents[1]
BASELINES = {"const_vel": "Const_Vel", "lin_ext": "Lin_Ext", "gt": "GT"}
GOAL_BASELINES = {"astar_lin_ext": "A*+Lin_Ext"}
ORACLE, ORACLE_LABEL = "oracle", "Oracle (re-simulated)"
# the straight line to the goal: what A* gives where nothing is in the way, and what the
# +goal model's line prior starts from (its own evaluation, beside the paper's baselines)
LINE_GOAL, LINE_GOAL_LABEL = "line_goal", "Line to goal+Lin_Ext"
VOXEL_XZ_M = 0.25  # the model's X / Z voxel: A* plans on the same grid

COMMON = [
    "model.image_size=64",
    "model.feature_size=16",
    "model.head_dim=256",
    "model.egocast_dim=128",
    "model.grid_zyx=[32, 8, 32]",
    # Y from the ground (-1.95) to 45 cm above the eye
    f"model.voxel_m=[{VOXEL_XZ_M}, 0.3, {VOXEL_XZ_M}]",
    "model.grid_min_m=[-2.4, -1.95, -4.0]",
    "model.bev_dim=32",
    "train.batch_size=8",
    "train.lr=1e-3",
    "train.val_split=''",
    "train.allow_unblurred=true",
    "train.workers=0",
    "train.threads=1",
    "train.log_every=50",
    "train.checkpoint_every=200",  # a cut-off fit resumes from here
    "train.grad_clip=1.0",
]
# The frozen raw-RGB backbone (the paper's "w/o DINO"), features cached once. The paper's
# LookOut has frozen semantic features (DINOv2); where this build has a semantic backbone
# that can exist on a CPU, LookOut uses it and the `rgb` row is the ablation.
RGB = ["model.backbone=rgb", "model.freeze_backbone=true", "train.features=FEATURES_rgb"]
SEMANTIC_BACKBONE = "synthetic-pretrained"  # and-train cache-features needs its weights file


@dataclass(frozen=True)
class Run:
    """One learned row: ``and-train fit`` settings, which table, and what it needs."""

    label: str
    table: int  # 1 or 2
    sets: tuple[str, ...]
    kind: str | None = None  # --model (None: lookout)
    goal: bool = False
    needs: tuple[str, ...] = ()  # ModelConfig fields the variant needs
    backbone: str = "rgb"


def lookout_backbone() -> str:
    """LookOut's features: the semantic backbone where this build has one, else raw RGB."""
    return SEMANTIC_BACKBONE if SEMANTIC_BACKBONE in BACKBONES else "rgb"


def runs() -> dict[str, Run]:
    """Every learned row of both tables, by run name."""
    b = lookout_backbone()
    look = tuple(s.replace("=rgb", f"={b}").replace("_rgb", f"_{b}") for s in RGB)
    if b == SEMANTIC_BACKBONE:
        look += ("model.backbone_path=WEIGHTS",)  # the bench's own pretrain-backbone file
    return {
        "egocast": Run("EgoCast", 1, look, kind="egocast", backbone=b),  # LookOut's features
        "lookout": Run("LookOut", 1, look, backbone=b),
        # not the paper's model: its head also reads the past positions (model.past_positions)
        "lookout_positions": Run(
            "LookOut + past positions", 1, (*look, "model.past_positions=true"), backbone=b
        ),
        "lookout_goal": Run("LookOut+goal", 1, (*look, "model.goal=true"), goal=True, backbone=b),
        "lookout_goal_line": Run(  # the head's translations offset from the line to the goal
            "LookOut+goal (line prior)",
            1,
            (*look, "model.goal=true", "model.goal_prior=line"),
            goal=True,
            backbone=b,
        ),
        "pcd_only": Run("PCD only", 2, ("model.backbone=none", "model.occupancy=true")),
        "rgb_pcd": Run("RGB+PCD", 2, (*look, "model.occupancy=true"), backbone=b),
        "depth_only": Run(
            "Depth only", 2, ("model.backbone=none", "model.depth=true"), needs=("depth",)
        ),
        "rgb_depth": Run("RGB+Depth", 2, (*look, "model.depth=true"), needs=("depth",), backbone=b),
        "rgb": Run("w/o semantic features (rgb)", 2, tuple(RGB)),
        "egocast_rgb": Run("EgoCast (rgb)", 2, tuple(RGB), kind="egocast"),
        "2d_only": Run("2D only", 2, (*look, "model.variant=2d-only"), backbone=b),
        "3d_conv": Run("3D conv", 2, (*look, "model.variant=3d-conv"), backbone=b),
    }


# the order fits are run in within a table and seed (rows the targets compare first)
PRIORITY = ("lookout", "egocast", "lookout_goal", "lookout_goal_line", "rgb", "egocast_rgb")
PRIORITY += ("2d_only", "rgb_depth")
PRIORITY += ("rgb_pcd", "pcd_only", "depth_only", "3d_conv")


@dataclass(frozen=True)
class BenchSize:
    """How much: the data, the steps of every fit and the seeds of each table."""

    data: SynthDatasetConfig
    steps: int
    seeds: dict[int, tuple[int, ...]] = field(default_factory=dict)  # table -> seeds
    sets: tuple[str, ...] = ()  # after COMMON and the run's own
    pretrain: tuple[str, ...] = ()  # and-train pretrain-backbone options (its defaults: ())


FULL = BenchSize(
    data=SynthDatasetConfig(
        # 12 training streets: a walker keeps one preferred pace per recording, and with 4
        # (1.25-1.37 m/s) no fit learnt to read the pace (docs/experiments.md)
        # and six with side streets and fences in the training family's look (corners:
        # turns a model can learn to read, without the test family's streets)
        locations=(
            *(Location(s) for s in (31, 32, 33, 34, *range(37, 45))),
            *(Location(s, layout="corners") for s in range(45, 51)),
            Location(35),
            Location(36),
        ),
        duration_s=90.0,
        # the walker calibrated against people on other streets (seeds 101-106), trained
        # on straight streets and tested on the junction family, which no tuning has seen
        preset="human",
        test_layout="junctions",
        n_test=2,
    ),
    # LookOut on the synthetic-pretrained features: 2.2 steps/s with two fits side by side
    # on the 2-core machine, so 1200 steps (about 9 min) keep every fit within 10 minutes
    steps=1200,
    # five seeds a row of Table 1: with three, one seed's spread decided several targets
    # (EgoCast's L1_trans std 0.033 over seeds 0-2); three for Table 2's ablations, so that
    # the 49 fits take about 80 minutes on the 2-core machine
    seeds={1: (0, 1, 2, 3, 4), 2: (0, 1, 2)},
    # the backbone's pretraining frames show both street families' looks (its own streets,
    # seeds above 10^6), as DINOv2's pretraining covers the kinds of places the paper
    # tests on; the trajectory models never see a junction street. Pretrained on straight
    # streets alone, LookOut's L1_trans on the junctions was 0.565 ± 0.064 against 0.469 ±
    # 0.010 for EgoCast (docs/experiments.md). 2048 frames and 6000 steps: the pretraining
    # bench/backbone_choice.py chose on two training streets held out (LookOut's validation
    # L1_trans 0.421 ± 0.006 against 0.432 ± 0.006 at the command's defaults and 0.430 ±
    # 0.020 at 4096 frames, 12000 steps)
    pretrain=("--layouts", "straight,junctions", "--frames", "2048", "--steps", "6000"),
)
TINY = BenchSize(  # the bench's test: seconds
    data=SynthDatasetConfig(
        locations=(Location(1, 1.7), Location(2, 1.7)),
        duration_s=8.0,
        render_px=32,
        frame_px=32,
        focal_px=9.375,
        length_m=20.0,
        preset="sight",
        clip_stride_s=0.6,
    ),
    steps=3,
    seeds={1: (0, 1), 2: (0, 1)},
    sets=("train.batch_size=2",),
    pretrain=("--frames", "8", "--val-frames", "4", "--steps", "3", "--batch", "2"),
)
SIZES = {"full": FULL, "tiny": TINY}


def unavailable(run: Run) -> str | None:
    """Why ``run`` cannot be trained with this build's model (None: it can)."""
    fields = ModelConfig.__dataclass_fields__
    missing = [f"model.{n}" for n in run.needs if n not in fields]
    if run.backbone not in BACKBONES:
        missing.append(f"model.backbone={run.backbone}")
    return f"not available in this build (no {', '.join(missing)})" if missing else None


def git_commit() -> dict:
    """The commit the code runs at, and whether its tree had changes (the bench's own
    outputs, ``bench/results/`` and ``docs/results.md``, aside)."""

    def git(*args: str) -> str:
        out = subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True)
        return out.stdout.strip() if out.returncode == 0 else ""

    mine = [":!bench/results", ":!docs/results.md"]
    return {
        "commit": git("rev-parse", "HEAD") or "unknown",
        "dirty": bool(git("status", "--porcelain", "--", ".", *mine)),
    }


def oracle_registered() -> bool:
    """Whether ``and-train eval`` has the ``oracle`` method: registered with
    ``register_predictor`` once its command's imports are done, or a plugin whose module this
    build has (a module that is there but fails to import is an error, not a missing row)."""
    from and_dataset.lookout.evaluate import evaluation, people, report  # noqa: F401

    if ORACLE in evaluation.PREDICTORS:
        return True
    module, _, fn = evaluation.PLUGINS.get(ORACLE, "").partition(":")
    if not module or importlib.util.find_spec(module) is None:
        return False
    return callable(getattr(importlib.import_module(module), fn))


class Bench:
    """The runs of one size in ``out``, each skipped when an earlier call finished it."""

    def __init__(
        self,
        out: Path,
        size: BenchSize,
        names: list[str] | None,
        say=print,
        jobs: int = 1,
        report: bool = False,
        fits_from: Path | None = None,
    ):
        self.out, self.size, self.say, self.jobs = out, size, say, jobs
        self.fits_from = fits_from  # an earlier bench whose fits are evaluated, not redone
        self.report = report  # no fit or evaluation: the tables from what is finished
        self.names = names
        self.runs = {n: r for n, r in runs().items() if names is None or n in names}
        self.data = out / "data" / "dataset"
        self.people = out / "data" / "recordings"
        self.cached: set[str] = set()
        self.commit = git_commit()  # the code this call's fits run (recorded in their markers)

    def seeds(self, run: Run) -> tuple[int, ...]:
        return self.size.seeds[run.table]

    def ensure_data(self) -> None:
        build_synthetic_dataset(self.size.data, self.out / "data", say=self.say)

    @property
    def weights(self) -> Path:
        return self.out / "synthetic_backbone.pt"

    def pretrain_argv(self) -> list[str]:
        argv = ["and-train", "pretrain-backbone", "--out", str(self.weights), "--seed", "0"]
        return [*argv, *self.size.pretrain]

    def ensure_weights(self) -> None:
        """The synthetic-pretrained backbone's weights, built once (seed 0) and kept."""
        if self.weights.is_file():
            return
        run_cli([*self.pretrain_argv(), "--quiet"], say=self.say)

    def ensure_features(self, backbone: str) -> None:
        """The backbone's feature cache, once per call (cache-features keeps a complete cache
        and redoes one an interrupted call left partial)."""
        if backbone in self.cached:
            return
        argv = ["and-train", "cache-features", str(self.data), "--backbone", backbone]
        argv += ["--set", "model.image_size=64", "--set", "model.feature_size=16"]
        if backbone == SEMANTIC_BACKBONE:
            self.ensure_weights()
            argv += ["--set", f"model.backbone_path={self.weights}"]
        folder = self.out / f"features_{backbone}"
        run_cli([*argv, "--out", str(folder), "--allow-unblurred", "--quiet"], say=self.say)
        self.cached.add(backbone)

    def mark(self, path: Path, record: dict) -> dict:
        """Write a finished step's marker (last: its presence means the step is done)."""
        record = {**record, "commit": self.commit["commit"], "dirty": self.commit["dirty"]}
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(record, indent=1) + "\n")
        return record

    def fit(self, name: str, run: Run, seed: int) -> dict:
        """The run's fit for ``seed``: done earlier (its marker), resumed, or new."""
        key = f"{name}_s{seed}"
        marker = self.out / "done" / f"{key}.json"
        if marker.is_file():
            return json.loads(marker.read_text())
        if self.reusable(key):
            return self.reuse(key)
        if "train.features=FEATURES_" + run.backbone in run.sets:
            self.ensure_features(run.backbone)
        sets = [
            s.replace("FEATURES_", str(self.out / "features_")).replace(
                "WEIGHTS", str(self.weights)
            )
            for s in COMMON + list(run.sets)
        ]
        sets += [*self.size.sets, f"train.steps={self.size.steps}", f"train.seed={seed}"]
        folder = self.out / "runs" / key
        if any((folder / "checkpoints").glob("*.pt")):  # cut off earlier: continue it
            argv = ["and-train", "fit", "--data", str(self.data), "--out", str(folder)]
            step = run_cli([*argv, "--resume", "--quiet"], say=self.say)
        else:
            step = run_cli(fit_argv(self.data, folder, sets, run.kind), say=self.say)
        done = {"seconds": step.seconds, "steps": self.size.steps, "command": step.line}
        return self.mark(marker, done)

    def reusable(self, key: str) -> bool:
        """Whether ``--fits-from``'s bench finished fit ``key``."""
        return self.fits_from is not None and (self.fits_from / "done" / f"{key}.json").is_file()

    def to_fit(self, name: str, seed: int) -> bool:
        """Whether fit ``name`` of ``seed`` still has to be trained (not done, not reused)."""
        key = f"{name}_s{seed}"
        return not (self.out / "done" / f"{key}.json").is_file() and not self.reusable(key)

    def reuse(self, key: str) -> dict:
        """The earlier bench's fit ``key``: its run folder linked here, its marker copied
        with where it came from (its commit stays the fit's own)."""
        src = (self.fits_from / "runs" / key).resolve()
        if not (src / "config.toml").is_file():
            raise AndError(f"--fits-from: {key} is marked done there but has no run folder", src)
        dst = self.out / "runs" / key
        if dst.exists() or dst.is_symlink():
            raise OutputError(f"--fits-from: a run folder {key} is already here", dst)
        dst.parent.mkdir(parents=True, exist_ok=True)
        dst.symlink_to(src, target_is_directory=True)
        record = json.loads((self.fits_from / "done" / f"{key}.json").read_text())
        marker = self.out / "done" / f"{key}.json"
        marker.parent.mkdir(parents=True, exist_ok=True)
        record["reused_from"] = str(src)
        marker.write_text(json.dumps(record, indent=1) + "\n")
        return record

    def check_fits_from(self) -> None:
        """Stop unless the earlier bench's training split is the one built here."""
        theirs, ours = self.fits_from / "data" / "dataset", self.data
        if not (theirs / "meta" / "recordings.json").is_file():
            raise AndError("--fits-from: no dataset of an earlier bench there", theirs)
        if training_digest(theirs) != training_digest(ours):
            raise AndError(
                "--fits-from: its training split is not row for row the one built here "
                "(other streets, options or code): its fits cannot be reused",
                theirs,
            )

    def finished(self, name: str, seed: int) -> tuple[dict, dict] | None:
        """The fit record and metrics of a fit and evaluation an earlier call finished."""
        key = f"{name}_s{seed}"
        marker, res = self.out / "done" / f"{key}.json", self.out / "eval" / key / "results.json"
        if not (marker.is_file() and res.is_file()):
            return None
        metrics = next(iter(json.loads(res.read_text())["methods"].values()))
        return json.loads(marker.read_text()), metrics

    def fit_and_evaluate(self, name: str, seed: int, run: Run) -> tuple[dict, dict]:
        """The fit of ``name`` for ``seed`` and its evaluation's metrics."""
        fit = self.fit(name, run, seed)
        key = f"{name}_s{seed}"
        res = self.evaluate(key, [f"run:{self.out / 'runs' / key}"])
        return fit, next(iter(res["methods"].values()))

    def eval_argv(self, key: str, methods: list[str]) -> list[str]:
        """``and-train eval`` of ``methods`` on the test streets, A* on the model's grid."""
        argv = eval_argv(self.data, self.out / "eval" / key, methods, self.people)
        return argv + (
            ["--astar-cell", str(VOXEL_XZ_M)] if GOAL_BASELINES.keys() & set(methods) else []
        )

    def evaluate(self, key: str, methods: list[str]) -> dict:
        """``and-train eval`` of ``methods`` on the test streets, once."""
        folder = self.out / "eval" / key
        marker = self.out / "done" / "eval" / f"{key}.json"
        if not (folder / "results.json").is_file():
            step = run_cli(self.eval_argv(key, methods), say=self.say)
            self.mark(marker, {"seconds": step.seconds, "command": step.line})
        return json.loads((folder / "results.json").read_text())

    def eval_record(self, key: str) -> dict | None:
        """The marker of an evaluation (None: made by a bench that wrote none)."""
        marker = self.out / "done" / "eval" / f"{key}.json"
        return json.loads(marker.read_text()) if marker.is_file() else None

    def training_free(self) -> dict[str, dict]:
        """The baselines' rows and, where ``and-train eval`` has it, the oracle's."""
        base = self.evaluate("baselines", [*BASELINES, *GOAL_BASELINES])
        rows: dict[str, dict] = {}
        for m, label in {**BASELINES, **GOAL_BASELINES}.items():
            goal = m in GOAL_BASELINES
            rows[m] = report.row(label, [base["methods"][m]], goal=goal, learned=False)
            rows[m] |= {"eval": "baselines", "method": m}
        self.clips = base["methods"]["gt"]["clips"]
        [(method, metrics)] = self.evaluate(LINE_GOAL, [LINE_GOAL])["methods"].items()
        rows[LINE_GOAL] = report.row(LINE_GOAL_LABEL, [metrics], goal=True, learned=False)
        rows[LINE_GOAL] |= {"eval": LINE_GOAL, "method": method}
        missing = None
        if not oracle_registered():
            missing = "not available in this build (and-train eval has no `oracle` method)"
        elif self.report and not (self.out / "eval" / ORACLE / "results.json").is_file():
            missing = "not run yet"
        if missing:
            rows[ORACLE] = {"label": ORACLE_LABEL, "goal": False, "missing": missing}
            return rows
        [(method, metrics)] = self.evaluate(ORACLE, [ORACLE])["methods"].items()
        rows[ORACLE] = report.row(ORACLE_LABEL, [metrics], goal=False, learned=False)
        rows[ORACLE] |= {"eval": ORACLE, "method": method}
        return rows

    def run(self) -> dict:
        """Everything not done yet, then ``OUT/results.json``."""
        with hold(self.out):
            return self._run()

    def _run(self) -> dict:
        t = time.perf_counter()
        if not self.report:
            self.ensure_data()
        data_s = time.perf_counter() - t
        if self.fits_from is not None and not self.report:
            self.check_fits_from()
        rows = self.training_free()
        todo = {n: r for n, r in self.runs.items() if not unavailable(r)}
        # the feature caches the fits still to train read, before any fit starts
        training = [r for n, r in todo.items() if any(self.to_fit(n, s) for s in self.seeds(r))]
        for backbone in sorted({r.backbone for r in training}):
            if self.report:
                break
            if any(f"train.features=FEATURES_{backbone}" in r.sets for r in training):
                self.ensure_features(backbone)
        # `jobs` fits side by side, one thread each
        tasks = [(n, s) for n, r in todo.items() for s in self.seeds(r)]
        # Table 1 to all its seeds first, then Table 2 seed by seed, the rows its targets
        # compare first (a bench cut off mid-way has the most complete rows that matter)
        tasks.sort(
            key=lambda t: (
                todo[t[0]].table,
                self.seeds(todo[t[0]]).index(t[1]),
                PRIORITY.index(t[0]) if t[0] in PRIORITY else len(PRIORITY),
            )
        )
        if self.report:  # what earlier calls finished, nothing new
            done = {t: self.finished(*t) for t in tasks}
            done = {t: v for t, v in done.items() if v is not None}
        else:
            with ThreadPoolExecutor(max_workers=self.jobs) as pool:
                results = list(pool.map(lambda t: self.fit_and_evaluate(*t, todo[t[0]]), tasks))
            done = dict(zip(tasks, results, strict=True))
        for name, run in runs().items():
            seeds = [s for s in self.seeds(run) if (name, s) in done]
            why = unavailable(run) or (None if seeds else "not run yet")
            if name not in self.runs:
                why = "not run (not in this call's --runs)"
            if why:
                rows[name] = {"label": run.label, "goal": run.goal, "table": run.table}
                rows[name]["missing"] = why
                continue
            fits = [done[(name, s)][0] for s in seeds]
            evals = [done[(name, s)][1] for s in seeds]
            rows[name] = report.row(run.label, evals, goal=run.goal, learned=True)
            rows[name]["table"] = run.table
            rows[name]["seeds"] = seeds
            rows[name]["seeds_planned"] = list(self.seeds(run))
            rows[name]["fit_seconds"] = [f["seconds"] for f in fits]
            rows[name]["commands"] = [f["command"] for f in fits]
        report.gap_shares(rows)
        fit_keys = [f"{n}_s{s}" for n, s in done]
        evals = ["baselines", LINE_GOAL] + ([ORACLE] if "missing" not in rows[ORACLE] else [])
        records = [done[t][0] for t in done] + [self.eval_record(k) for k in evals + fit_keys]
        # the commits the fits and evaluations ran at (markers of older benches have none)
        marks = {(r["commit"], r["dirty"]) for r in records if r and "commit" in r}
        result = {
            "kind": report.KIND,
            **self.commit,
            "made": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
            "data": {
                "preset": self.size.data.preset,
                "locations": [self.size.data.location_name(x) for x in self.size.data.locations],
                "test": list(self.size.data.test_locations),
                "duration_s": self.size.data.duration_s,
                "clips": self.clips,
                "seconds": data_s,
            },
            "run_commits": [{"commit": c, "dirty": d} for c, d in sorted(marks)],
            "unrecorded_commits": sum(1 for r in records if not (r and "commit" in r)),
            "steps": self.size.steps,
            "seeds": {str(k): list(v) for k, v in self.size.seeds.items()},
            "lookout_backbone": lookout_backbone(),
            "pretrain_command": shlex.join(self.pretrain_argv()),
            "eval_commands": [
                shlex.join(self.eval_argv("baselines", [*BASELINES, *GOAL_BASELINES])),
                shlex.join(self.eval_argv(LINE_GOAL, [LINE_GOAL])),
                shlex.join(self.eval_argv("KEY", ["run:RUN"])),
            ]
            + ([shlex.join(self.eval_argv(ORACLE, [ORACLE]))] if ORACLE in evals else []),
            "evals": evals,
            "fits": sorted(fit_keys),
            "rows": rows,
            "complete": self.names is None
            and all(
                r.get("seeds") == r.get("seeds_planned", r.get("seeds"))
                for r in rows.values()
                if "missing" not in r
            )
            and not any(r.get("missing") == "not run yet" for r in rows.values()),
        }
        result["targets"] = targets(rows)
        (self.out / "results.json").write_text(json.dumps(result, indent=1) + "\n")
        return result


def training_digest(dataset: Path) -> str:
    """SHA-256 over every train and val row of a dataset's shards (frames and clips, every
    column) and those recordings' point clouds: equal digests, equal training data."""
    import hashlib

    import pyarrow.parquet as pq

    recordings = json.loads((dataset / "meta" / "recordings.json").read_text())
    keep = {name for name, r in recordings.items() if r["split"] in ("train", "val")}
    rows = []
    for path in sorted((dataset / "shards").glob("*.parquet")):
        table = pq.read_table(path)
        mine = [r for r in table.to_pylist() if r["recording_id"] in keep]
        rows += [f"{path.name.split('.')[1]} {r!r}" for r in mine]
    h = hashlib.sha256()
    for row in sorted(rows):
        h.update(row.encode())
    for name in sorted(keep):
        h.update(name.encode() + (dataset / "points" / f"{name}.parquet").read_bytes())
    return h.hexdigest()


def targets(rows: dict) -> list[dict]:
    """The benchmark's targets on ``rows`` for this build's LookOut features."""
    return report.targets(rows, lookout_backbone())


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument(
        "--out", type=Path, default=Path("out/results"), help="output folder (out/results)"
    )
    ap.add_argument(
        "--size",
        choices=sorted(SIZES),
        default="full",
        help="full (default) or tiny",
    )
    ap.add_argument(
        "--runs", default="", help="learned rows to run, comma-separated (default: all)"
    )
    ap.add_argument(
        "--docs", type=Path, default=None, help="render this markdown file (default: none)"
    )
    ap.add_argument(
        "--jobs", type=int, default=1, help="fits side by side, one thread each (default 1)"
    )
    ap.add_argument(
        "--report",
        action="store_true",
        help="no fit or evaluation: the tables from what earlier calls finished (each row "
        "names its seeds when it has fewer than planned)",
    )
    ap.add_argument(
        "--results",
        type=Path,
        default=None,
        help="the committed copy: results.json and every fit's config, metrics and evaluation "
        "(default: bench/results for a full bench of every row, none otherwise)",
    )
    ap.add_argument(
        "--render",
        action="store_true",
        help="nothing run: --docs rendered again from the --results copy alone",
    )
    ap.add_argument(
        "--fits-from",
        type=Path,
        default=None,
        help="an earlier bench folder whose finished fits are evaluated here, not fitted "
        "again (its training split must be row for row the one built here)",
    )
    args = ap.parse_args(argv)
    names = [n for n in args.runs.split(",") if n] or None
    dest = args.results
    if dest is None and args.size == "full" and names is None:
        dest = ROOT / "bench" / "results"
    if (args.docs or args.render) and dest is None:
        raise AndError("--docs and --render read the committed copy: give --results DIR")
    if args.render and not args.docs:
        raise AndError("--render writes --docs: give --docs PATH")
    if args.render:
        res = report.load_published(dest)
    else:
        args.out.mkdir(parents=True, exist_ok=True)
        bench = Bench(
            args.out,
            SIZES[args.size],
            names,
            jobs=max(1, args.jobs),
            report=args.report,
            fits_from=args.fits_from,
        )
        res = bench.run()
        if dest is not None:
            report.publish(args.out, dest, res)
    if args.docs:
        write_docs(args.docs, report.render_markdown(report.load_published(dest)))
    for t in res["targets"]:
        print(f"{t['status']:>8}  {t['target']}: {t['detail']}")
    return res


def write_docs(path: Path, text: str, option: str = "--docs") -> None:
    """``path`` replaced whole by ``text`` (written beside it, then renamed), never through a
    symlink (``option``: the command line's name for it, in the error)."""
    if path.is_symlink():
        raise OutputError(f"is a symlink; {option} must name a file of its own", path)
    tmp = path.with_name(f".{path.name}.partial")
    tmp.write_text(text)
    os.replace(tmp, path)


if __name__ == "__main__":
    try:
        main()
    except AndError as exc:
        sys.exit(f"bench/results.py: {exc}")
