"""The results bench's numbers, from ``results.json`` alone: the targets, each learned row's
share of the gap from Const_Vel to the re-simulated oracle, the committed ``bench/results/``
folder (written and checked) and ``docs/results.md``.

``bench/results.py`` runs the fits and evaluations; this module only reads what they wrote.
"""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from and_dataset.core.atomic import OutputKind, building, json_field  # noqa: E402
from and_dataset.core.errors import InputError  # noqa: E402
from and_dataset.core.locks import hold  # noqa: E402

METRICS = ("L1_trans", "L1_rot", "Col_stt_15", "Col_dyn_15", "Col_stt_25", "Col_dyn_25")
METRICS += ("Col_stt_35", "Col_dyn_35", "Col_stt_avg", "Col_dyn_avg")
T2_METRICS = ("L1_trans", "L1_rot", "Col_stt_avg", "Col_dyn_avg")
GAP_METRICS = ("L1_trans", "L1_rot")
KIND = "and-bench-results"
# Table 1: training-free rows, the learned ones, the ground truth; then the goal block
TABLE1 = ("const_vel", "lin_ext", "oracle", "egocast", "lookout", "lookout_positions", "gt")
TABLE1_GOAL = ("line_goal", "astar_lin_ext", "lookout_goal", "lookout_goal_line")
TABLE2 = ("pcd_only", "rgb_pcd", "depth_only", "rgb_depth", "rgb", "egocast_rgb", "2d_only")
TABLE2 += ("3d_conv", "lookout", "gt")
# The paper's Tables 1 and 2 (real AND data, LookOut with DINOv2), beside the bench's rows;
# a row: label, then the values in METRICS' (Table 1) or T2_METRICS' (Table 2) order.
PAPER_TABLE1 = (
    ("Const_Vel", (0.41, 0.77, 85.5, 91.2, 80.0, 81.3, 74.1, 73.1)),
    ("Lin_Ext", (0.45, 1.21, 86.5, 92.3, 77.6, 82.1, 73.3, 72.9)),
    ("EgoCast", (0.34, 0.63, 90.5, 94.6, 84.6, 86.2, 77.4, 77.8)),
    ("LookOut", (0.17, 0.16, 91.3, 97.2, 85.6, 90.3, 79.9, 83.1)),
    ("GT", (0, 0, 92.7, 97.7, 88.9, 93.0, 83.6, 85.1)),
    ("A*+Lin_Ext", (0.24, 1.21, 98.8, 82.4, 100.0, 76.5, 100.0, 61.9)),
    ("LookOut+goal", (0.11, 0.15, 91.7, 97.2, 86.3, 91.4, 82.0, 84.6)),
)
PAPER_TABLE2 = (
    ("PCD only", (0.40, 0.88, 83.2, 84.6)),
    ("RGB+PCD", (0.17, 0.14, 87.8, 90.1)),
    ("Depth only", (0.22, 0.23, 87.0, 91.6)),
    ("RGB+Depth", (0.15, 0.13, 87.4, 91.4)),
    ("w/o DINO", (0.35, 0.67, 84.5, 85.3)),
    ("2D Only", (0.26, 0.44, 84.9, 86.2)),
    ("3D Conv", (0.17, 0.19, 85.6, 89.9)),
    ("LookOut", (0.17, 0.16, 85.6, 90.2)),
    ("GT", (0, 0, 88.4, 91.9)),
)
# The committed copy of a bench: results.json (written last) and every fit's small files.
PUBLISHED = OutputKind(
    "a results bench's committed results",
    json_field("results.json", "kind", KIND),
    files=(
        "results.json",
        "eval/*.json",
        *(f"fits/*/{f}" for f in ("fit.json", "config.toml", "metrics.csv", "eval.json")),
        "fits/*/eval.run.json",
    ),
)


def row(label: str, evals: list[dict], goal: bool, learned: bool) -> dict:
    """Mean and std (over seeds; 0 for one value) of every metric."""
    out = {"label": label, "goal": goal, "learned": learned, "n": len(evals)}
    for m in METRICS:
        vals = [e[m] for e in evals if e.get(m) is not None]
        out[m] = _stats(vals) if vals else None
    return out


def _stats(vals: list[float]) -> dict:
    std = float(np.std(vals, ddof=1)) if len(vals) > 1 else 0.0
    return {"mean": float(np.mean(vals)), "std": std, "values": [float(v) for v in vals]}


def _has(rows: dict, *names: str) -> bool:
    return all(n in rows and "missing" not in rows[n] for n in names)


def gap_shares(rows: dict) -> None:
    """Every learned row's share of the gap Const_Vel -> Oracle, per seed, then mean ± std:
    ``(Const_Vel - row) / (Const_Vel - Oracle)`` on L1_trans and L1_rot (0: no better than
    Const_Vel, 1: at the re-simulated floor). Set in place as ``row["gap_share"]``; None
    where the oracle is not below Const_Vel (no gap to share)."""
    if not _has(rows, "const_vel", "oracle"):
        return
    for r in rows.values():
        if not r.get("learned") or "missing" in r:
            continue
        share = {}
        for m in GAP_METRICS:
            cv, floor = rows["const_vel"][m]["mean"], rows["oracle"][m]["mean"]
            gap = cv - floor
            share[m] = _stats([(cv - v) / gap for v in r[m]["values"]]) if gap > 0 else None
        r["gap_share"] = share


def targets(rows: dict, lookout_backbone: str) -> list[dict]:
    """The benchmark's targets, each met / not met / not measurable, with the numbers."""
    out = []

    def add(text: str, ok: bool | None, detail: str) -> None:
        status = {True: "met", False: "not met", None: "n/a"}[ok]
        out.append({"target": text, "status": status, "detail": detail})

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

    looks = [("lookout", "egocast"), ("lookout", "const_vel")]
    if "lookout_positions" in rows:  # a bench from before the past-positions row has none
        looks.append(("lookout_positions", "egocast"))
    for row, other in looks:
        label = rows.get(other, {}).get("label", other)
        name = rows.get(row, {}).get("label", "LookOut")
        text = f"{name} below {label} on both L1 by more than the seeds' spread"
        if not _has(rows, row, other):
            add(text, None, "a row is missing")
            continue
        parts, ok = [], True
        for metric in ("L1_trans", "L1_rot"):
            met, note = beyond(row, other, metric)
            ok &= met
            parts.append(f"{metric} {pm(row, metric)} vs {pm(other, metric)}{note}")
        add(text, ok, "; ".join(parts))
    for goal_row in ("lookout_goal", "lookout_goal_line"):
        if goal_row not in rows:  # a bench from before the line prior
            continue
        label = rows[goal_row]["label"]
        text = f"{label} best on L1_trans by more than the seeds' spread"
        if not _has(rows, goal_row):
            add(text, None, "a row is missing")
            continue
        skip = ("gt", "oracle", goal_row)  # the ground truth and the floor are no rivals
        others = [n for n, r in rows.items() if "missing" not in r and n not in skip]
        if not others:
            add(text, None, "no other row")
            continue
        nxt = min(others, key=lambda n: rows[n]["L1_trans"]["mean"])
        met, note = beyond(goal_row, nxt, "L1_trans")
        detail = f"{pm(goal_row, 'L1_trans')}; next {rows[nxt]['label']} {pm(nxt, 'L1_trans')}"
        add(text, met, detail + note)
    text = "LookOut's Col_dyn_avg above Const_Vel's by more than the seeds' spread"
    if _has(rows, "lookout", "const_vel"):
        met, note = beyond("lookout", "const_vel", "Col_dyn_avg", lower=False)
        detail = f"{pm('lookout', 'Col_dyn_avg', 1)} vs {pm('const_vel', 'Col_dyn_avg', 1)}"
        add(text, met, detail + note)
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
            gone = [rows[n] for n in (good, bad) if n in rows and "missing" in rows[n]]
            add(text, None, "; ".join(f"{r['label']}: {r['missing']}" for r in gone))
            continue
        if good == "lookout" and bad == "rgb" and lookout_backbone == "rgb":
            add(
                text, None, "no semantic backbone in this build: LookOut's features are raw RGB too"
            )
            continue
        met, note = beyond(good, bad, metric, lower)
        add(text, met, f"{metric} {pm(good, metric)} vs {pm(bad, metric)}{note}")
    return out


# --- bench/results/: the committed copy ------------------------------------------------------


def publish(out: Path, dest: Path, result: dict) -> None:
    """Copy ``result`` and the small files of every fit and evaluation in it (no data,
    features or checkpoints) from the bench folder ``out`` into ``dest``: built beside it and
    renamed into place (``results.json`` written last), replacing only an earlier copy."""
    with hold(dest, "--results"), building(dest, PUBLISHED, overwrite=True) as tmp:
        (tmp / "eval").mkdir()
        for key in result["evals"]:
            shutil.copyfile(out / "eval" / key / "results.json", tmp / "eval" / f"{key}.json")
            _copy_marker(out / "done" / "eval" / f"{key}.json", tmp / "eval" / f"{key}.run.json")
        for key in result["fits"]:
            folder = tmp / "fits" / key
            folder.mkdir(parents=True)
            src = {
                "fit.json": out / "done" / f"{key}.json",
                "config.toml": out / "runs" / key / "config.toml",
                "metrics.csv": out / "runs" / key / "metrics.csv",
                "eval.json": out / "eval" / key / "results.json",
            }
            for name, path in src.items():
                shutil.copyfile(path, folder / name)
            _copy_marker(out / "done" / "eval" / f"{key}.json", folder / "eval.run.json")
        (tmp / "results.json").write_text(json.dumps(result, indent=1) + "\n")


def _copy_marker(src: Path, dst: Path) -> None:
    """An evaluation's marker (its command and commit), where its bench wrote one."""
    if src.is_file():
        shutil.copyfile(src, dst)


def _metrics(path: Path, method: str | None = None) -> dict:
    """A method's metrics in an evaluation's results.json (None: its only method)."""
    try:
        methods = json.loads(path.read_text())["methods"]
        return methods[method] if method else next(iter(methods.values()))
    except (OSError, ValueError, KeyError, StopIteration) as exc:
        raise InputError(f"not a readable evaluation ({exc})", path) from exc


def load_published(folder: Path) -> dict:
    """``folder/results.json``, after checking that every number of its rows is the one its
    fit's or evaluation's own file there holds (``InputError`` naming the file if not)."""
    path = Path(folder) / "results.json"
    try:
        res = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise InputError(f"no readable bench results ({exc})", path) from exc
    if res.get("kind") != KIND:
        raise InputError("not a results.json of bench/results.py", path)
    for name, r in res["rows"].items():
        if "missing" in r:
            continue
        if r["learned"]:
            files = [Path(folder) / "fits" / f"{name}_s{s}" / "eval.json" for s in r["seeds"]]
            evals = [_metrics(f) for f in files]
        else:
            files = [Path(folder) / "eval" / f"{r['eval']}.json"]
            evals = [_metrics(files[0], r["method"])]
        for m in METRICS:
            got = r[m]["values"] if r[m] else [None] * len(files)
            for f, e, v in zip(files, evals, got, strict=True):
                if e.get(m) != v:
                    raise InputError(f"row {r['label']!r} has {m} {v}, its file {e.get(m)}", f)
    return res


# --- docs/results.md, from results.json alone -------------------------------------------------


def _cell(v: dict | None, metric: str, learned: bool) -> str:
    if v is None:
        return "–"
    digits = 2 if metric.startswith("L1") else 1
    s = f"{v['mean']:.{digits}f}"
    return f"{s} ± {v['std']:.{digits}f}" if learned and len(v["values"]) > 1 else s


def _commits(marks: list[dict]) -> str:
    """``a``, ``a and b`` or ``a, b and c``, each marked where its tree had uncommitted
    changes."""
    names = sorted(
        {f"`{c['commit'][:12]}`" + (" (uncommitted changes)" if c["dirty"] else "") for c in marks}
    )
    if not names:
        return "(not recorded)"
    return names[0] if len(names) == 1 else ", ".join(names[:-1]) + " and " + names[-1]


def provenance(res: dict) -> str:
    """Which code made the numbers (the fits' and evaluations' own markers) and which code
    collected them into results.json, each named apart (the page itself is rendered from
    results.json alone, the same bytes at any commit)."""
    runs, here = res["run_commits"], {"commit": res["commit"], "dirty": res["dirty"]}
    lost = res["unrecorded_commits"]
    if runs and not lost and all(c == here for c in runs):
        every = "the fits, the evaluations and `results.json` are all from commit"
        return f"{every} {_commits([here])}"
    word = "commit" if len({(c["commit"], c["dirty"]) for c in runs}) < 2 else "commits"
    ran = f"the fits and evaluations ran at {word} {_commits(runs)} (their markers)"
    if lost:
        ran += f", {lost} of them at a commit their markers do not record"
    return f"{ran}; `results.json` was written at commit {_commits([here])}"


# a comparison's status in results.json ("targets"), as the page says it
HOLDS = {"met": "yes", "not met": "no", "n/a": "not measurable"}


def render_markdown(res: dict) -> str:
    """docs/results.md: both tables, the gap shares, the comparisons and the provenance, from
    ``results.json`` alone (the same bytes for the same file, whatever commit renders it)."""
    rows, d = res["rows"], res["data"]
    lines = [
        "# Results: Table 1 and Table 2 on held-out synthetic streets",
        "",
        f"Rendered from `bench/results/results.json` (made {res['made']}) by",
        "`python bench/results.py --render --results bench/results --docs docs/results.md`;",
        "`make results` runs the bench itself again (hours) and replaces `bench/results/`.",
        f"{provenance(res)[0].upper()}{provenance(res)[1:]}. Every fit's",
        "`config.toml`, `metrics.csv`, marker and evaluation are in `bench/results/fits/`, the",
        "training-free evaluations in `bench/results/eval/`.",
        "",
        f"Data: the `{d['preset']}` preset (`and_dataset.synthetic.presets`), streets "
        f"{', '.join(d['locations'])}, {d['duration_s']:g} s each; training streets "
        f"{', '.join(x for x in d['locations'] if x not in d['test'])}, test split "
        f"{', '.join(d['test'])} ({d['clips']} clips). Learned rows: {res['steps']} steps each,"
        f" mean ± std over seeds {res['seeds']['1']} (Table 1) and {res['seeds']['2']} (Table 2);"
        f" LookOut's and EgoCast's features: `{res['lookout_backbone']}` (`EgoCast (rgb)` in"
        " Table 2: EgoCast on the raw-RGB features). Col_dyn: the exact synthetic people.",
        "",
    ]
    if res.get("pretrain_command"):  # older benches did not record it
        lines.insert(
            -1,
            f"The synthetic-pretrained backbone: `{res['pretrain_command']}` (its frames from"
            " streets of its own, seeds above 10^6, of the layouts it names).",
        )
    if not res.get("complete", True):
        lines += [
            "**A bench not finished**: a row with fewer seeds than planned names the seeds it "
            'has, and a row with none reads "not run yet"; the next `python bench/results.py` '
            "call continues the fits where they stopped.",
            "",
        ]
    lines += ["## Table 1", "", "| Method | " + " | ".join(METRICS) + " |"]
    lines += ["|---" * (len(METRICS) + 1) + "|"]
    lines += [_md_row(rows, n, METRICS) for n in TABLE1 if n in rows]  # older: no positions
    lines += ["| *with goal* |" + " |" * len(METRICS)]
    lines += [_md_row(rows, n, METRICS) for n in TABLE1_GOAL if n in rows]  # older: no line
    lines += ["", "## Table 2", "", "| Method | " + " | ".join(T2_METRICS) + " |", "|---" * 5 + "|"]
    more = [n for n, r in rows.items() if r.get("table") == 2 and n not in TABLE2]
    t2 = [*TABLE2[:-2], *more, *TABLE2[-2:]]  # rows of no fixed place before LookOut and GT
    lines += [_md_row(rows, n, T2_METRICS) for n in t2]
    lines += _gap_section(rows)
    lines += _paper_section()
    lines += ["", "## The bench's comparisons", "", "| comparison | holds | numbers |"]
    lines += ["|---|---|---|"]
    lines += [
        f"| {t['target']} | **{HOLDS[t['status']]}** | {t['detail']} |" for t in res["targets"]
    ]
    lines += [
        "",
        "A comparison holds when the means differ by more than the two rows' standard deviations"
        " over seeds added (a training-free row has none). What was tried where one does not"
        " hold, and what was measured, is in `docs/experiments.md`.",
    ]
    lines += ["", "## Commands", "", "```bash", "python bench/results.py --out out/results"]
    lines += res["eval_commands"]
    lines += [r["commands"][0] for r in rows.values() if r.get("commands")]
    lines += ["```", ""]
    fits = [(r["label"], s) for r in rows.values() for s in r.get("fit_seconds", [])]
    if fits:
        worst = max(fits, key=lambda x: x[1])
        lines += [f"Longest fit: {worst[0]}, {worst[1]:.0f} s (one thread)."]
    lines.append(f"Data built in {d['seconds']:.0f} s (0 when made by an earlier call).")
    return "\n".join(lines) + "\n"


def _paper_section() -> list[str]:
    """The paper's own rows (real data), to read the bench's against: its Table 1 has no
    ``Col_*_avg`` columns (averaged here over k = 15, 25, 35, as the paper defines them)."""
    lines = ["", "## The paper's rows (real AND data), for reference", ""]
    lines += [
        "LookOut paper, Tables 1 and 2: people walking with Aria glasses, unseen places,"
        " DINOv2 features. Not comparable number for number with synthetic streets; the"
        ' bench compares the order of its own rows ("The bench\'s comparisons" below).',
        "",
        "| Method | " + " | ".join(METRICS) + " |",
        "|---" * (len(METRICS) + 1) + "|",
    ]
    for label, vals in PAPER_TABLE1:
        stt, dyn = np.mean(vals[2::2]), np.mean(vals[3::2])
        cells = [f"{v:.2f}" for v in vals[:2]] + [f"{v:.1f}" for v in (*vals[2:], stt, dyn)]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    lines += ["", "| Method | " + " | ".join(T2_METRICS) + " |", "|---" * 5 + "|"]
    for label, vals in PAPER_TABLE2:
        cells = [f"{v:.2f}" for v in vals[:2]] + [f"{v:.1f}" for v in vals[2:]]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return lines


def _gap_section(rows: dict) -> list[str]:
    head = ["", "## Share of the gap from Const_Vel to the oracle", ""]
    if not _has(rows, "const_vel", "oracle"):
        why = rows.get("oracle", {}).get("missing", "no oracle row")
        return head + [f"Not measured: the oracle row is {why}."]
    lines = head + [
        "(Const_Vel − row) / (Const_Vel − Oracle) per seed, mean ± std over seeds: 0 is no"
        " better than constant velocity, 1 is the re-simulated floor.",
        "",
        "| Method | " + " | ".join(GAP_METRICS) + " |",
        "|---" * (len(GAP_METRICS) + 1) + "|",
    ]
    for r in rows.values():
        if "gap_share" not in r:
            continue
        cells = [
            _cell(r["gap_share"][m], "L1", True) if r["gap_share"][m] else "no gap"
            for m in GAP_METRICS
        ]
        lines.append(f"| {r['label']} | " + " | ".join(cells) + " |")
    return lines


def _md_row(rows: dict, name: str, metrics) -> str:
    r = rows[name]
    if "missing" in r:
        return f"| {r['label']} | {r['missing']} |" + " |" * (len(metrics) - 1)
    label = r["label"]
    planned = r.get("seeds_planned", r.get("seeds"))
    if r.get("learned") and r.get("seeds") != planned:  # a report of a bench not finished
        label += f" (seeds {', '.join(map(str, r['seeds']))} of {', '.join(map(str, planned))})"
    return f"| {label} | " + " | ".join(_cell(r[m], m, r["learned"]) for m in metrics) + " |"
