"""The synthetic walker against people: the training-free rows and the walk's statistics from
synthetic worlds alone (no rendering), for calibrating the walker on training streets.

For each seed the world of a preset is built (``and_dataset.synthetic.world.build_world``:
the same scene, people and walk as ``and-build synth``) and cut into the dataset's clips
(8 past + 8 future camera poses 0.3 s apart, a clip every 0.3 s, the canonical frame of
``and_dataset.geometry.canonical``); Const_Vel and Lin_Ext are scored with the evaluator's
own functions (``and_dataset.lookout.evaluate``), so the numbers are those of
``and-train eval`` on the same streets (checked by tests/test_oracle.py). Beside them: the
walk's speed, its stops and the head's yaw rates, to hold against published figures for
people walking (docs/experiments.md, "Walking like people").

    python bench/walker_calibration.py [--seeds 101-106] [--duration 90] [--preset sight]
        [--set walker__glance_every_s=8 --set scene__timed_crossers=0.5 ...] [--json OUT]

Beside the totals, both rows by what the walker does in each clip's future (the classes of
bench/error_breakdown.py: steady, turn, slow/stop, start): which share of the clips each
class is and what it costs each row; the turning clips also by their cause in the
walker's behaviour over the future (a corner or U-turn of its route, people, a detour
round an obstacle).

Calibration seeds are never the results bench's streets (bench/results.py): seeds 101-106
(the default, straight streets) and 301-306 (corners streets) are used by nothing else.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from error_breakdown import CLASSES, classify  # noqa: E402

from and_dataset.clips.segment import ClipConfig  # noqa: E402
from and_dataset.core.errors import AndError  # noqa: E402
from and_dataset.geometry.canonical import to_canonical  # noqa: E402
from and_dataset.lookout.evaluate import baselines, metrics  # noqa: E402
from and_dataset.synthetic.behaviour import MODES, SIM_DT  # noqa: E402
from and_dataset.synthetic.options import SynthOptions, replace  # noqa: E402
from and_dataset.synthetic.presets import with_preset  # noqa: E402
from and_dataset.synthetic.world import World, build_world  # noqa: E402

GRAVITY = np.array([0.0, 0.0, -9.81])  # synthetic worlds are Z up
# the paper's Table 1 on real data (AND test split): L1_trans, L1_rot
PAPER = {"const_vel": (0.41, 0.77), "lin_ext": (0.45, 1.21)}


def world_clips(world: World, cfg: ClipConfig) -> tuple[np.ndarray, np.ndarray]:
    """Clips of a world's rendered frames: canon_T_camera (N, T, 4, 4) and t_ns (N, T)."""
    world_T_camera = world.frame_world_T_device @ world.device_T_camera
    t_ns = world.frame_t_ns
    step = int(round(cfg.step_s * 1e9 / np.median(np.diff(t_ns))))
    stride = max(1, int(round(cfg.stride_s / cfg.step_s)) * step)
    poses, times = [], []
    for start in range(0, len(t_ns) - (cfg.length - 1) * step, stride):
        rows = start + np.arange(cfg.length) * step
        canon, _ = to_canonical(world_T_camera[rows], cfg.past - 1, GRAVITY)
        poses.append(canon)
        times.append(t_ns[rows])
    return np.stack(poses), np.stack(times)


def predictions(poses: np.ndarray, t_ns: np.ndarray, past: int) -> dict[str, np.ndarray]:
    """Const_Vel's and Lin_Ext's futures (N, T2, 4, 4) of every clip."""
    out = {}
    for name, fn in (("const_vel", baselines.const_vel), ("lin_ext", baselines.lin_ext)):
        out[name] = np.stack(
            [fn(p[:past], t[:past], t[past:]) for p, t in zip(poses, t_ns, strict=True)]
        )
    return out


def baseline_errors(poses: np.ndarray, t_ns: np.ndarray, past: int) -> dict[str, tuple]:
    """Mean L1_trans and L1_rot of Const_Vel and Lin_Ext over clips."""
    return class_errors(poses, t_ns, past)["all"]["errors"]


# why a turning clip turns: the walker's behaviour modes over its future, first match wins
CAUSES = {
    "route turn": ("turn",),  # a corner of the route or a U-turn at an end wall
    "people": ("avoid", "yield"),  # a side-step round a person, or a stop for one
    "obstacle detour": ("reroute",),  # the lane's detour round a planter or furniture
}


def future_causes(world: World, t_ns: np.ndarray, past: int) -> np.ndarray:
    """(N,) the cause (``CAUSES``, else ``"other"``) of each clip's future, from the walker's
    behaviour modes at its future frames (from the last past one on)."""
    walk = world.walk
    at = np.searchsorted(walk.sim_t_s, world.walk_time(t_ns[:, past - 1 :]) - 1e-9)
    modes = walk.mode[np.clip(at, 0, len(walk.mode) - 1)]
    out = np.full(len(t_ns), "other", dtype=object)
    for cause, names in reversed(CAUSES.items()):  # the first cause listed wins
        hit = np.isin(modes, [MODES.index(n) for n in names]).any(axis=1)
        out[hit] = cause
    return out


def class_errors(
    poses: np.ndarray, t_ns: np.ndarray, past: int, causes: np.ndarray | None = None
) -> dict[str, dict]:
    """Both rows' mean L1_trans and L1_rot over all clips (``"all"``) and over each class of
    future (``error_breakdown.classify``), with each class's share of the clips; with
    ``causes`` (N,), also the turning clips by cause (``"turn: CAUSE"``)."""
    pred, gt = predictions(poses, t_ns, past), poses[:, past:]
    trans = {k: metrics.trans_errors(v, gt).mean(axis=1) for k, v in pred.items()}
    rot = {k: metrics.rot_errors(v, gt).mean(axis=1) for k, v in pred.items()}
    cls = classify(gt, pred["const_vel"])
    masks = {"all": np.ones(len(cls), bool)} | {c: cls == c for c in CLASSES}
    if causes is not None:
        for cause in (*CAUSES, "other"):
            masks[f"turn: {cause}"] = (cls == "turn") & (causes == cause)
    out = {}
    for name, m in masks.items():
        if not m.any():
            continue
        errors = {k: (float(trans[k][m].mean()), float(rot[k][m].mean())) for k in pred}
        out[name] = {"clips": int(m.sum()), "share": float(m.mean()), "errors": errors}
    return out


def walk_stats(world: World) -> dict[str, float]:
    """Speed, stops and head yaw rates of a world's walk (its 20 Hz behaviour log)."""
    walk = world.walk
    v = walk.speed
    moving = v > 0.2
    stopped = v < 0.1
    # a stop: the speed under 0.1 m/s for at least 0.5 s
    edges = np.flatnonzero(np.diff(np.concatenate([[0], stopped.astype(int), [0]])))
    runs = (edges[1::2] - edges[::2]) * SIM_DT
    stops = runs[runs >= 0.5]
    minutes = len(v) * SIM_DT / 60.0
    fwd = walk.world_T_cpf[:, :3, 2]  # CPF Z: where the head points
    yaw = np.unwrap(np.arctan2(fwd[:, 1], fwd[:, 0]))
    dt = np.diff(walk.t_s)
    # the head's yaw rate at 20 Hz (the trajectory is 1 kHz: 50 samples a step)
    yaw20 = yaw[::50]
    rate = np.degrees(np.abs(np.diff(yaw20))) / (50 * float(np.median(dt)))
    body = np.interp(walk.t_s[::50], walk.sim_t_s, np.unwrap(walk.body_heading))
    rel = np.degrees(yaw20 - body)
    return {
        "speed_walking_mps": float(np.mean(v[moving])),
        "stopped_share": float(np.mean(stopped)),
        "stops_per_min": float(len(stops) / minutes),
        "stop_mean_s": float(np.mean(stops)) if len(stops) else 0.0,
        "yaw_rate_median_dps": float(np.median(rate)),
        "yaw_rate_p95_dps": float(np.percentile(rate, 95)),
        "head_minus_heading_std_deg": float(np.std(rel - np.median(rel))),
    }


def parse_seeds(text: str) -> list[int]:
    out = []
    for part in text.split(","):
        a, _, b = part.partition("-")
        out += list(range(int(a), int(b) + 1)) if b else [int(a)]
    return out


def parse_value(text: str):
    try:
        return json.loads(text)
    except ValueError:
        return text


def measure(opts: SynthOptions, seeds: list[int], cfg: ClipConfig) -> dict:
    """Every seed's world: both baselines over all clips of all seeds, and mean stats."""
    poses, times, causes, stats = [], [], [], []
    for seed in seeds:
        world = build_world(replace(opts, seed=seed))
        p, t = world_clips(world, cfg)
        poses.append(p)
        times.append(t)
        causes.append(future_causes(world, t, cfg.past))
        stats.append(walk_stats(world))
    by_class = class_errors(
        np.concatenate(poses), np.concatenate(times), cfg.past, np.concatenate(causes)
    )
    mean_stats = {k: float(np.mean([s[k] for s in stats])) for k in stats[0]}
    err = by_class.pop("all")["errors"]
    turn_causes = {k: by_class.pop(k) for k in list(by_class) if k.startswith("turn: ")}
    return {
        "clips": int(sum(len(p) for p in poses)),
        "errors": err,
        "by_class": by_class,
        "turn_causes": turn_causes,
        "stats": mean_stats,
    }


def turn_share_in_range(parts: dict[str, dict], turning: str = "turn") -> dict[str, tuple]:
    """Per row, (L1_trans, L1_rot): the share of the ``turning`` clips at which the row
    reaches the top of the paper's range (+25 %), where those clips give way to steady
    ones (or steady ones to them) and every other part keeps its share; each part (disjoint,
    together all clips: the classes, or the classes with the turning clips by cause) keeps
    its cost. ``"always"``: the row is below the top at every share; ``"never"``: above it
    at every share. Where turning clips cost more than steady ones (every family measured)
    the row is at or below the top up to that share."""
    if "steady" not in parts or turning not in parts:
        return {}
    rest = [c for k, c in parts.items() if k not in ("steady", turning)]
    other = sum(c["share"] for c in rest)
    out = {}
    for name, paper in PAPER.items():
        shares = []
        for m in (0, 1):
            st = parts["steady"]["errors"][name][m]
            tu = parts[turning]["errors"][name][m]
            fixed = sum(c["share"] * c["errors"][name][m] for c in rest)
            top = 1.25 * paper[m]
            ends = [fixed + st * (1.0 - other), fixed + tu * (1.0 - other)]  # all steady, all turns
            if max(ends) <= top:
                shares.append("always")
            elif min(ends) > top:
                shares.append("never")
            else:
                shares.append(float((top - ends[0]) / (tu - st)))
        out[name] = tuple(shares)
    return out


def by_cause(res: dict) -> dict[str, dict]:
    """The classes with the turning clips split by cause: disjoint parts of all clips."""
    parts = {k: c for k, c in res["by_class"].items() if k != "turn"}
    return parts | res["turn_causes"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", default="101-106")
    ap.add_argument("--duration", type=float, default=90.0)
    ap.add_argument("--preset", default="sight")
    ap.add_argument("--set", action="append", default=[], metavar="PART__FIELD=VALUE")
    ap.add_argument("--json", type=Path, default=None, help="also write the numbers here")
    args = ap.parse_args(argv)
    cfg = ClipConfig()
    opts = SynthOptions(duration_s=args.duration, image_size=32, frame_stride=6)
    opts = with_preset(opts, args.preset or None)
    bad = [s for s in args.set if "=" not in s]
    if bad:
        ap.error(f"--set takes PART__FIELD=VALUE, got {bad[0]!r}")
    changes = dict(s.split("=", 1) for s in args.set)
    try:
        opts = replace(opts, **{k: parse_value(v) for k, v in changes.items()})
    except (AndError, TypeError) as exc:  # an unknown field is a TypeError of the dataclass
        ap.error(f"--set {' '.join(args.set)}: {exc}")
    t = time.perf_counter()
    res = measure(opts, parse_seeds(args.seeds), cfg)
    res |= {"seeds": args.seeds, "preset": args.preset, "set": args.set}
    res["seconds"] = round(time.perf_counter() - t, 1)
    print(
        f"preset {args.preset}, {' '.join(args.set) or 'no changes'}, seeds {args.seeds}, "
        f"{res['clips']} clips, {res['seconds']} s"
    )
    print("| row | L1_trans | L1_rot | paper (real data) |")
    print("|---|---|---|---|")
    for name, (tr, ro) in res["errors"].items():
        ptr, pro = PAPER[name]
        print(f"| {name} | {tr:.3f} | {ro:.3f} | {ptr:.2f} / {pro:.2f} |")
    print("| class of future | share of clips | Const_Vel | Lin_Ext |")
    print("|---|---|---|---|")
    for name, c in {**res["by_class"], **res["turn_causes"]}.items():
        cv, le = c["errors"]["const_vel"], c["errors"]["lin_ext"]
        row = f"| {name} | {100 * c['share']:.0f} % | {cv[0]:.3f} / {cv[1]:.3f} |"
        print(f"{row} {le[0]:.3f} / {le[1]:.3f} |")
    res["turn_share_in_range"] = turn_share_in_range(res["by_class"])
    res["route_turn_share_in_range"] = turn_share_in_range(by_cause(res), "turn: route turn")
    for key, what in (
        ("turn_share_in_range", "turning"),
        ("route_turn_share_in_range", "route turn"),
    ):
        for name, shares in res[key].items():
            text = [f if isinstance(f, str) else f"{100 * f:.0f} %" for f in shares]
            print(f"{name} at the range's top with {what} clips at: {text[0]} / {text[1]}")
    print("| walk | value |")
    print("|---|---|")
    for k, v in res["stats"].items():
        print(f"| {k} | {v:.3f} |")
    if args.json:
        args.json.write_text(json.dumps(res, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
