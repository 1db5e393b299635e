"""docs/results.md: the paper's Table 1 and Table 2 on held-out streets of the `sight` preset,
the learned rows as mean ± std over seeds.

Six synthetic streets of the ``sight`` preset (``and_dataset.synthetic.presets``: people on,
across and beside the walker's path, planters, awnings), 90 s each; the last two are the
test split. Every learned row is trained once per seed (``train.seed``) on this CPU, one
thread per fit, and evaluated with the training-free baselines on the test streets with
the exact synthetic people (``--people synthetic:``).

    python bench/results.py [--out out/results] [--size full|tiny] [--runs a,b] [--jobs N]
        [--docs PATH]

Resumable run by run: a finished fit (``OUT/done/<run>.json``) or evaluation
(``OUT/eval/<run>/results.json``) is skipped; a fit cut off mid-way continues from its
last checkpoint (``and-train fit --resume``). ``OUT/results.json`` holds every number, the
commands and the git commit; ``--docs docs/results.md`` renders that file from it (no
other input). Variants the model of this build lacks are listed and reported as "not
available in this build", never trained under another name.
"""

from __future__ import annotations

import argparse
import json
import shlex
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from and_dataset.lookout.model.config import BACKBONES, ModelConfig  # noqa: E402
from and_dataset.lookout.train.pipeline import (  # noqa: E402
    Location,
    SynthDatasetConfig,
    build_synthetic_dataset,
    eval_argv,
    fit_argv,
    run_cli,
)

METRICS = ("L1_trans", "L1_rot", "Col_stt_15", "Col_dyn_15", "Col_stt_25", "Col_dyn_25")
METRICS += ("Col_stt_35", "Col_dyn_35", "Col_stt_avg", "Col_dyn_avg")
BASELINES = {"const_vel": "Const_Vel", "lin_ext": "Lin_Ext", "gt": "GT"}
GOAL_BASELINES = {"astar_lin_ext": "A*+Lin_Ext"}

COMMON = [
    "model.image_size=64",
    "model.feature_size=16",
    "model.head_dim=256",
    "model.egocast_dim=128",
    "model.grid_zyx=[32, 8, 32]",
    "model.voxel_m=[0.25, 0.3, 0.25]",  # Y from the ground (-1.95) to 45 cm above the eye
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
        "egocast": Run("EgoCast", 1, tuple(RGB), kind="egocast"),
        "lookout": Run("LookOut", 1, look, backbone=b),
        "lookout_goal": Run("LookOut+goal", 1, (*look, "model.goal=true"), goal=True, backbone=b),
        "pcd_only": Run("PCD only", 2, ("model.backbone=none", "model.occupancy=true")),
        "rgb_pcd": Run("RGB+PCD", 2, (*look, "model.occupancy=true"), backbone=b),
        "depth_only": Run(
            "Depth only", 2, ("model.backbone=none", "model.depth=true"), needs=("depth",)
        ),
        "rgb_depth": Run("RGB+Depth", 2, (*look, "model.depth=true"), needs=("depth",), backbone=b),
        "rgb": Run("w/o semantic features (rgb)", 2, tuple(RGB)),
        "2d_only": Run("2D only", 2, (*look, "model.variant=2d-only"), backbone=b),
        "3d_conv": Run("3D conv", 2, (*look, "model.variant=3d-conv"), backbone=b),
    }


# the order fits are run in within a table and seed (rows the targets compare first)
PRIORITY = ("lookout", "egocast", "lookout_goal", "rgb", "2d_only", "rgb_depth", "rgb_pcd")
PRIORITY += ("pcd_only", "depth_only", "3d_conv")
TABLE2_ORDER = ("pcd_only", "rgb_pcd", "depth_only", "rgb_depth", "rgb", "2d_only", "3d_conv")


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
        locations=tuple(Location(seed) for seed in range(31, 37)),
        duration_s=90.0,
        preset="sight",
        n_test=2,
    ),
    # LookOut on the synthetic-pretrained features: 2.2 steps/s with two fits side by side
    # on the 2-core machine, so 1200 steps (about 9 min) keep every fit within 10 minutes
    steps=1200,
    seeds={1: (0, 1, 2), 2: (0, 1)},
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
    """The commit the numbers come from, and whether the tree had changes."""
    root = Path(__file__).resolve().parents[1]

    def git(*args: str) -> str:
        out = subprocess.run(["git", *args], cwd=root, capture_output=True, text=True)
        return out.stdout.strip() if out.returncode == 0 else ""

    return {
        "commit": git("rev-parse", "HEAD") or "unknown",
        "dirty": bool(git("status", "--porcelain")),
    }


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
    ):
        self.out, self.size, self.say, self.jobs = out, size, say, jobs
        self.report = report  # no fit or evaluation: the tables from what is finished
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

    def ensure_weights(self) -> None:
        """The synthetic-pretrained backbone's weights, built once (seed 0) and kept."""
        if self.weights.is_file():
            return
        argv = ["and-train", "pretrain-backbone", "--out", str(self.weights), "--seed", "0"]
        run_cli([*argv, *self.size.pretrain, "--quiet"], say=self.say)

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

    def fit(self, name: str, run: Run, seed: int) -> dict:
        """The run's fit for ``seed``: done earlier (its marker), resumed, or new."""
        key = f"{name}_s{seed}"
        marker = self.out / "done" / f"{key}.json"
        if marker.is_file():
            return json.loads(marker.read_text())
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
        done |= {"commit": self.commit["commit"], "dirty": self.commit["dirty"]}
        marker.parent.mkdir(parents=True, exist_ok=True)
        marker.write_text(json.dumps(done, indent=1) + "\n")  # written last
        return done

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

    def evaluate(self, key: str, methods: list[str]) -> dict:
        """``and-train eval`` of ``methods`` on the test streets, once."""
        folder = self.out / "eval" / key
        if not (folder / "results.json").is_file():
            run_cli(eval_argv(self.data, folder, methods, self.people), say=self.say)
        return json.loads((folder / "results.json").read_text())

    def run(self) -> dict:
        """Everything not done yet, then ``OUT/results.json``."""
        t = time.perf_counter()
        if not self.report:
            self.ensure_data()
        data_s = time.perf_counter() - t
        base = self.evaluate("baselines", [*BASELINES, *GOAL_BASELINES])
        rows: dict[str, dict] = {}
        for m, label in {**BASELINES, **GOAL_BASELINES}.items():
            rows[m] = _row(label, [base["methods"][m]], goal=m in GOAL_BASELINES, learned=False)
        todo = {n: r for n, r in self.runs.items() if not unavailable(r)}
        for backbone in sorted({r.backbone for r in todo.values()}):  # before any fit starts
            if self.report:
                break
            if any(f"train.features=FEATURES_{backbone}" in r.sets for r in todo.values()):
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
        for name, run in self.runs.items():
            why = unavailable(run)
            if why:
                rows[name] = {"label": run.label, "goal": run.goal, "missing": why}
                continue
            seeds = [s for s in self.seeds(run) if (name, s) in done]
            if not seeds:
                rows[name] = {"label": run.label, "goal": run.goal, "missing": "not run yet"}
                continue
            fits = [done[(name, s)][0] for s in seeds]
            evals = [done[(name, s)][1] for s in seeds]
            rows[name] = _row(run.label, evals, goal=run.goal, learned=True)
            rows[name]["seeds"] = seeds
            rows[name]["seeds_planned"] = list(self.seeds(run))
            rows[name]["fit_seconds"] = [f["seconds"] for f in fits]
            rows[name]["commands"] = [f["command"] for f in fits]
        result = {
            "kind": "and-bench-results",
            **self.commit,
            "made": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
            "data": {
                "preset": self.size.data.preset,
                "locations": [self.size.data.location_name(x) for x in self.size.data.locations],
                "test": list(self.size.data.test_locations),
                "duration_s": self.size.data.duration_s,
                "clips": base["methods"]["gt"]["clips"],
                "seconds": data_s,
            },
            # the commits the fits ran at (markers of older benches have none)
            "fit_commits": sorted({f.get("commit") for f, _ in done.values()} - {None}),
            "steps": self.size.steps,
            "seeds": {str(k): list(v) for k, v in self.size.seeds.items()},
            "lookout_backbone": lookout_backbone(),
            "eval_command": shlex.join(
                eval_argv(self.data, self.out / "eval" / "KEY", ["..."], self.people)
            ),
            "rows": rows,
            "complete": all(
                r.get("seeds") == r.get("seeds_planned", r.get("seeds"))
                for r in rows.values()
                if "missing" not in r
            )
            and not any(r.get("missing") == "not run yet" for r in rows.values()),
        }
        result["targets"] = targets(rows)
        (self.out / "results.json").write_text(json.dumps(result, indent=1) + "\n")
        return result


def _row(label: str, evals: list[dict], goal: bool, learned: bool) -> dict:
    """Mean and std (over seeds; 0 for one value) of every metric."""
    row = {"label": label, "goal": goal, "learned": learned, "n": len(evals)}
    for m in METRICS:
        vals = [e[m] for e in evals if e.get(m) is not None]
        if not vals:
            row[m] = None
            continue
        std = float(np.std(vals, ddof=1)) if len(vals) > 1 else 0.0
        row[m] = {"mean": float(np.mean(vals)), "std": std, "values": [float(v) for v in vals]}
    return row


def _has(rows: dict, *names: str) -> bool:
    return all(n in rows and "missing" not in rows[n] for n in names)


def targets(rows: dict) -> list[dict]:
    """The issue's targets, each met / not met / not measurable, with the numbers."""
    out = []

    def add(text: str, ok: bool | None, detail: str) -> None:
        out.append(
            {
                "target": text,
                "status": {True: "met", False: "not met", None: "n/a"}[ok],
                "detail": detail,
            }
        )

    def m(name: str, metric: str) -> tuple[float, float]:
        v = rows[name][metric]
        return v["mean"], v["std"]

    def pm(name: str, metric: str, digits: int = 3) -> str:
        a, sa = m(name, metric)
        return f"{a:.{digits}f} ± {sa:.{digits}f}"

    def beyond(good: str, bad: str, metric: str, lower: bool = True) -> tuple[bool, str]:
        """Whether ``good`` leads ``bad`` on ``metric`` by more than their spreads added (an
        order inside the spread is not a result), and a note where it leads inside it."""
        (a, sa), (b, sb) = m(good, metric), m(bad, metric)
        lead = (b - a) if lower else (a - b)
        note = " (ahead, but inside the seeds' spread)" if 0 < lead <= sa + sb else ""
        return lead > sa + sb, note

    for other in ("egocast", "const_vel"):
        label = rows.get(other, {}).get("label", other)
        text = f"LookOut below {label} on both L1 by more than the seeds' spread"
        if not _has(rows, "lookout", other):
            add(text, None, "a row is missing")
            continue
        parts, ok = [], True
        for metric in ("L1_trans", "L1_rot"):
            met, note = beyond("lookout", other, metric)
            ok &= met
            parts.append(f"{metric} {pm('lookout', metric)} vs {pm(other, metric)}{note}")
        add(text, ok, "; ".join(parts))
    text = "LookOut+goal best on L1_trans by more than the seeds' spread"
    if _has(rows, "lookout_goal"):
        others = [
            n for n, r in rows.items() if "missing" not in r and n not in ("gt", "lookout_goal")
        ]
        if others:
            nxt = min(others, key=lambda n: rows[n]["L1_trans"]["mean"])
            met, note = beyond("lookout_goal", nxt, "L1_trans")
            label = rows[nxt]["label"]
            detail = f"{pm('lookout_goal', 'L1_trans')}; next {label} {pm(nxt, 'L1_trans')}"
            add(text, met, detail + note)
        else:
            add(text, None, "no other row")
    else:
        add(text, None, "a row is missing")
    text = "LookOut's Col_dyn_avg above Const_Vel's by more than the seeds' spread"
    if _has(rows, "lookout", "const_vel"):
        met, note = beyond("lookout", "const_vel", "Col_dyn_avg", lower=False)
        add(
            text,
            met,
            f"{pm('lookout', 'Col_dyn_avg', 1)} vs {pm('const_vel', 'Col_dyn_avg', 1)}{note}",
        )
    else:
        add(text, None, "a row is missing")
    pairs = [  # Table 2: (text, better, worse, metric, lower is better)
        (
            "semantic features help (LookOut below w/o semantic features on L1_trans)",
            "lookout",
            "rgb",
            "L1_trans",
            True,
        ),
        ("3D helps over 2D only (L1_trans)", "lookout", "2d_only", "L1_trans", True),
        (
            "depth helps Col_dyn (RGB+Depth above LookOut on Col_dyn_avg)",
            "rgb_depth",
            "lookout",
            "Col_dyn_avg",
            False,
        ),
        (
            "the point cloud helps Col_stt (RGB+PCD above LookOut on Col_stt_avg)",
            "rgb_pcd",
            "lookout",
            "Col_stt_avg",
            False,
        ),
    ]
    for text, good, bad, metric, lower in pairs:
        text += ", by more than the seeds' spread"
        if not _has(rows, good, bad):
            add(text, None, "a row is not available in this build")
            continue
        if good == "lookout" and bad == "rgb" and lookout_backbone() == "rgb":
            add(
                text, None, "no semantic backbone in this build: LookOut's features are raw RGB too"
            )
            continue
        met, note = beyond(good, bad, metric, lower)
        add(text, met, f"{metric} {pm(good, metric)} vs {pm(bad, metric)}{note}")
    return out


# --- docs/results.md, from results.json alone -------------------------------------------------


def _cell(v: dict | None, metric: str, learned: bool) -> str:
    if v is None:
        return "–"
    digits = 2 if metric.startswith("L1") else 1
    s = f"{v['mean']:.{digits}f}"
    return f"{s} ± {v['std']:.{digits}f}" if learned and len(v["values"]) > 1 else s


def _provenance(res: dict) -> str:
    """Which commit the numbers come from: the fits' own (their markers), where an earlier
    call at another commit made them, and the commit of this rendering."""
    here = f"`{res['commit'][:12]}`" + (" (with uncommitted changes)" if res["dirty"] else "")
    fits = res.get("fit_commits", [])
    if set(fits) <= {res["commit"]}:
        return f"every number below is from commit {here}"
    named = "`, `".join(c[:12] for c in fits)
    return f"the fits ran at commit `{named}` (their markers), the report was made at {here}"


def render_markdown(res: dict) -> str:
    """docs/results.md: both tables, the targets and the provenance, from ``results.json``."""
    rows, d = res["rows"], res["data"]
    lines = [
        "# Results: Table 1 and Table 2 on held-out synthetic streets",
        "",
        "Generated by `python bench/results.py --docs docs/results.md` (`make results`) from",
        f"`results.json`; {_provenance(res)}, made {res['made']}.",
        "",
        f"Data: the `{d['preset']}` preset (`and_dataset.synthetic.presets`), streets "
        f"{', '.join(d['locations'])}, {d['duration_s']:g} s each; test split "
        f"{', '.join(d['test'])} ({d['clips']} clips). Learned rows: {res['steps']} steps each,"
        f" mean ± std over seeds {res['seeds']['1']} (Table 1) and {res['seeds']['2']} (Table 2);"
        f" LookOut's features: `{res['lookout_backbone']}`. Col_dyn: the exact synthetic people.",
        "",
    ]
    if not res.get("complete", True):
        lines += [
            "**A report of a bench not finished** (`--report`): a row with fewer seeds than "
            'planned names the seeds it has, and a row with none reads "not run yet"; '
            "the next `python bench/results.py` call continues the fits where they stopped.",
            "",
        ]
    lines += [
        "## Table 1",
        "",
    ]
    head = "| Method | " + " | ".join(METRICS) + " |"
    lines += [head, "|---" * (len(METRICS) + 1) + "|"]
    t1 = ["const_vel", "lin_ext", "egocast", "lookout", "gt"]
    goal = ["astar_lin_ext", "lookout_goal"]
    for name in t1 + ["*with goal*"] + goal:
        if name == "*with goal*":
            lines.append("| *with goal* |" + " |" * len(METRICS))
            continue
        lines.append(_md_row(rows, name, METRICS))
    t2m = ("L1_trans", "L1_rot", "Col_stt_avg", "Col_dyn_avg")
    lines += ["", "## Table 2", "", "| Method | " + " | ".join(t2m) + " |", "|---" * 5 + "|"]
    for name in (*TABLE2_ORDER, "lookout", "gt"):
        lines.append(_md_row(rows, name, t2m))
    lines += ["", "## Targets", "", "| target | status | numbers |", "|---|---|---|"]
    lines += [f"| {t['target']} | **{t['status']}** | {t['detail']} |" for t in res["targets"]]
    lines += [
        "",
        "A target is met when the means differ by more than the two rows' standard deviations"
        " over seeds added (a training-free row has none). What was tried where a target is"
        " not met, and what was measured, is in `docs/experiments.md`.",
    ]
    lines += ["", "## Commands", "", "```bash", "python bench/results.py --out out/results"]
    lines += [res["eval_command"]]
    for r in rows.values():
        if r.get("commands"):
            lines.append(r["commands"][0])
    lines += ["```", ""]
    fits = [(r["label"], s) for r in rows.values() for s in r.get("fit_seconds", [])]
    if fits:
        worst = max(fits, key=lambda x: x[1])
        lines += [f"Longest fit: {worst[0]}, {worst[1]:.0f} s (one thread)."]
    lines.append(f"Data built in {d['seconds']:.0f} s (0 when made by an earlier call).")
    return "\n".join(lines) + "\n"


def _md_row(rows: dict, name: str, metrics) -> str:
    if name not in rows:
        label = runs()[name].label if name in runs() else name
        return f"| {label} | " + " | ".join("not run" for _ in metrics) + " |"
    r = rows[name]
    if "missing" in r:
        return f"| {r['label']} | {r['missing']} |" + " |" * (len(metrics) - 1)
    label = r["label"]
    planned = r.get("seeds_planned", r.get("seeds"))
    if r.get("learned") and r.get("seeds") != planned:  # a report of a bench not finished
        label += f" (seeds {', '.join(map(str, r['seeds']))} of {', '.join(map(str, planned))})"
    return f"| {label} | " + " | ".join(_cell(r[m], m, r["learned"]) for m in metrics) + " |"


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument(
        "--out", type=Path, default=Path("out/results"), help="output folder (out/results)"
    )
    ap.add_argument("--size", choices=sorted(SIZES), default="full", help="full (default) or tiny")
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
    args = ap.parse_args(argv)
    names = [n for n in args.runs.split(",") if n] or None
    args.out.mkdir(parents=True, exist_ok=True)
    res = Bench(args.out, SIZES[args.size], names, jobs=max(1, args.jobs), report=args.report).run()
    if args.docs:
        args.docs.write_text(render_markdown(res))
    for t in res["targets"]:
        print(f"{t['status']:>8}  {t['target']}: {t['detail']}")
    return res


if __name__ == "__main__":
    main()
