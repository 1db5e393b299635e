"""Evaluate predictors on a split of an AND dataset with the paper's metrics (section 5).

A predictor maps clips to future poses ``canon_T_camera`` (T2, 4, 4) in each clip's
canonical frame. Built-in predictors are the training-free baselines; ``register_predictor``
adds more, and ``run:RUN_DIR`` (a trained model) is loaded from the module named in
``PLUGINS`` when that exists. ``evaluate`` returns every method's metrics overall and per
location; ``and_dataset.lookout.evaluate.report`` writes them.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np
from scipy.spatial import cKDTree
from tqdm import tqdm

from and_dataset.core.errors import AndError, InputError
from and_dataset.geometry.se3 import inverse, transform_points
from and_dataset.lookout.evaluate import astar as astar_mod
from and_dataset.lookout.evaluate import baselines, free_space, metrics
from and_dataset.lookout.evaluate.people import frame_cameras
from and_dataset.shards.reader import AndDataset, fixed_to_numpy


@dataclass(frozen=True)
class EvalClip:
    """One clip as a predictor sees it. ``future`` is the ground truth: only ``gt`` reads it;
    goal-conditioned methods read ``goal`` (its last translation), the paper's setting."""

    position: int  # row in the EvalSet
    clip_id: str
    recording_id: str
    location: str
    t_ns: np.ndarray  # (T,) int64, past then future
    frame_indices: np.ndarray  # (T,)
    past: np.ndarray  # (T1, 4, 4) canon_T_camera
    future: np.ndarray  # (T2, 4, 4)
    goal: np.ndarray  # (3,) canonical
    world_T_canon: np.ndarray  # (4, 4)

    @property
    def t_past_ns(self) -> np.ndarray:
        return self.t_ns[: len(self.past)]

    @property
    def t_future_ns(self) -> np.ndarray:
        return self.t_ns[len(self.past) :]


class EvalSet:
    """The clips of one split (poses, times, ids) and their recordings' point clouds."""

    def __init__(self, root: Path | str, split: str | None):
        self.ds = AndDataset(root)
        self.root, self.split = self.ds.root, split
        cols = ["clip_id", "recording_id", "location", "split", "frame_indices", "t_ns"]
        cols += ["canon_T_camera", "world_T_canon", "goal"]
        t = self.ds.clips(split, columns=cols)
        if t.num_rows == 0:
            raise InputError(f"no clips in split {split!r}", self.root)
        T, self.T1 = self.ds.T, self.ds.past
        self.clip_id = t["clip_id"].to_pylist()
        self.recording_id = t["recording_id"].to_pylist()
        self.location = t["location"].to_pylist()
        self.frame_indices = fixed_to_numpy(t["frame_indices"], (T,))
        self.t_ns = fixed_to_numpy(t["t_ns"], (T,)).astype(np.int64)
        self.poses = fixed_to_numpy(t["canon_T_camera"], (T, 4, 4)).astype(np.float64)
        self.world_T_canon = fixed_to_numpy(t["world_T_canon"], (4, 4)).astype(np.float64)
        self.goal = fixed_to_numpy(t["goal"], (3,)).astype(np.float64)
        self._points: dict[str, np.ndarray] = {}
        self._trees: dict[str, cKDTree] = {}

    def __len__(self) -> int:
        return len(self.clip_id)

    @property
    def future(self) -> np.ndarray:
        return self.poses[:, self.T1 :]

    def clip(self, i: int) -> EvalClip:
        return EvalClip(
            i,
            self.clip_id[i],
            self.recording_id[i],
            self.location[i],
            self.t_ns[i],
            self.frame_indices[i],
            self.poses[i, : self.T1],
            self.poses[i, self.T1 :],
            self.goal[i],
            self.world_T_canon[i],
        )

    def points_world(self, recording_id: str) -> np.ndarray:
        """The recording's filtered point cloud (N, 3), world frame."""
        if recording_id not in self._points:
            self._points[recording_id] = self.ds.points(recording_id).astype(np.float64)
        return self._points[recording_id]

    def points_canon(self, clip: EvalClip) -> np.ndarray:
        return transform_points(inverse(clip.world_T_canon), self.points_world(clip.recording_id))

    def tree(self, recording_id: str) -> cKDTree:
        if recording_id not in self._trees:
            self._trees[recording_id] = cKDTree(self.points_world(recording_id))
        return self._trees[recording_id]


# --- predictors -------------------------------------------------------------------------------


class Predictor(Protocol):
    """Future poses (N, T2, 4, 4) for clips; ``uses_goal`` puts it in the goal block."""

    name: str
    uses_goal: bool

    def predict(self, clips: Sequence[EvalClip]) -> np.ndarray: ...


@dataclass
class FunctionPredictor:
    """A per-clip callable ``clip -> (T2, 4, 4)`` as a predictor; ``info`` goes to results."""

    name: str
    fn: Callable[[EvalClip], np.ndarray]
    uses_goal: bool = False
    info: dict = field(default_factory=dict)

    def predict(self, clips: Sequence[EvalClip]) -> np.ndarray:
        return np.stack([np.asarray(self.fn(c), dtype=np.float64) for c in clips])


Factory = Callable[[EvalSet, str | None, dict], Predictor]
PREDICTORS: dict[str, Factory] = {}
# Predictors from modules that may not exist yet: prefix -> "module:function" (a Factory).
PLUGINS = {
    "run": "and_dataset.lookout.deploy.run_predictor:make_run_predictor",
    "oracle": "and_dataset.lookout.evaluate.oracle:make_oracle",
}


def register_predictor(name: str) -> Callable[[Factory], Factory]:
    """Decorator: ``@register_predictor("x")`` makes method ``x`` (or ``x:ARG``) available."""

    def deco(factory: Factory) -> Factory:
        PREDICTORS[name] = factory
        return factory

    return deco


def make_predictor(spec: str, evalset: EvalSet, options: dict | None = None) -> Predictor:
    """The predictor for a method spec ``name`` or ``name:ARG`` (``run:RUN_DIR``)."""
    name, _, arg = spec.partition(":")
    options = options or {}
    if name in PREDICTORS:
        return PREDICTORS[name](evalset, arg or None, options)
    if name in PLUGINS:
        module, _, fn = PLUGINS[name].partition(":")
        try:
            factory = getattr(importlib.import_module(module), fn)
        except (ImportError, AttributeError) as exc:
            raise AndError(
                f"method {spec!r} needs {PLUGINS[name]}, which this toolkit does not have yet"
            ) from exc
        return factory(evalset, arg or None, options)
    known = ", ".join(sorted([*PREDICTORS, *(f"{p}:ARG" for p in PLUGINS)]))
    raise AndError(f"unknown method {spec!r} (known: {known})")


def _no_arg(name: str, arg: str | None) -> None:
    if arg:
        raise AndError(f"method {name!r} takes no argument (got {name}:{arg})")


@register_predictor("const_vel")
def _const_vel(evalset: EvalSet, arg: str | None, options: dict) -> Predictor:
    _no_arg("const_vel", arg)
    twist = options.get("const_vel_twist", False)
    return FunctionPredictor(
        "const_vel", lambda c: baselines.const_vel(c.past, c.t_past_ns, c.t_future_ns, twist)
    )


@register_predictor("lin_ext")
def _lin_ext(evalset: EvalSet, arg: str | None, options: dict) -> Predictor:
    _no_arg("lin_ext", arg)
    return FunctionPredictor(
        "lin_ext", lambda c: baselines.lin_ext(c.past, c.t_past_ns, c.t_future_ns)
    )


@register_predictor("line_goal")
def _line_goal(evalset: EvalSet, arg: str | None, options: dict) -> Predictor:
    _no_arg("line_goal", arg)  # the straight line to the goal at a steady pace: a goal row
    fn = lambda c: baselines.line_to_goal(c.past, c.t_past_ns, c.t_future_ns, c.goal)  # noqa: E731
    return FunctionPredictor("line_goal", fn, uses_goal=True)


@register_predictor("gt")
def _gt(evalset: EvalSet, arg: str | None, options: dict) -> Predictor:
    _no_arg("gt", arg)
    return FunctionPredictor("gt", lambda c: baselines.gt_future(c.future))


@dataclass
class AStarLinExt:
    """``astar_lin_ext`` over an EvalSet's point clouds; ``info`` counts unreachable goals,
    clips whose path needed a shrunk clearance and clips without ground under the walker."""

    evalset: EvalSet
    cfg: astar_mod.AStarConfig
    name: str = "astar_lin_ext"
    uses_goal: bool = True
    info: dict = field(default_factory=dict)

    def predict(self, clips: Sequence[EvalClip]) -> np.ndarray:
        info = {"unreachable": 0, "unreachable_clips": [], "cell_m": self.cfg.cell_m}
        info |= {"clearance_m": self.cfg.clearance_m, "shrunk": 0, "shrunk_clips": []}
        info |= {"comfort_m": self.cfg.comfort_m, "comfort_weight": self.cfg.comfort_weight}
        info |= {"feet_assumed": 0, "carved_points": 0, "seen_through_points": 0}
        past_views = free_space.PastViews(self.evalset.ds) if self.cfg.see_through else None
        info["depth_views"] = bool(past_views and past_views.has_depth)
        out = []
        for c in clips:
            frames = c.frame_indices[: len(c.past)]
            views = past_views.of(c.recording_id, frames, c.past) if past_views else []
            pts = self.evalset.points_canon(c)
            poses, res = baselines.astar_lin_ext(
                c.past, c.t_past_ns, c.t_future_ns, c.goal, pts, self.cfg, views
            )
            if not res.reachable:
                info["unreachable"] += 1
                info["unreachable_clips"].append(c.clip_id)
            elif res.clearance_m < self.cfg.clearance_m:
                info["shrunk"] += 1
                info["shrunk_clips"].append(c.clip_id)
            info["feet_assumed"] += int(not res.feet_measured)
            info["carved_points"] += res.carved
            info["seen_through_points"] += res.seen_through
            out.append(poses)
        self.info = info
        return np.stack(out)


@register_predictor("astar_lin_ext")
def _astar_lin_ext(evalset: EvalSet, arg: str | None, options: dict) -> Predictor:
    _no_arg("astar_lin_ext", arg)
    return AStarLinExt(evalset, options.get("astar", astar_mod.AStarConfig()))


# --- evaluation -------------------------------------------------------------------------------


@dataclass
class EvalResult:
    split: str | None
    dataset: str
    order: list[str]  # methods in table order (no-goal block, then goal block)
    uses_goal: dict[str, bool]
    methods: dict[str, dict]  # name -> metric -> value
    per_location: dict[str, dict[str, dict]]  # location -> name -> metric -> value
    predictions: dict[str, np.ndarray]  # name -> (N, T2, 4, 4)
    static_m: dict[str, np.ndarray]  # name -> (N, T2) distance to the point cloud
    dynamic_m: dict[str, np.ndarray | None]  # name -> (N, T2) to people (None: no provider)
    info: dict[str, dict]
    options: dict
    evalset: EvalSet


def check_predictions(name: str, pred: np.ndarray, n: int, T2: int) -> np.ndarray:
    """Refuse predictions of the wrong shape or with non-finite values."""
    pred = np.asarray(pred, dtype=np.float64)
    if pred.shape != (n, T2, 4, 4):
        raise AndError(f"method {name!r} returned shape {pred.shape}, expected ({n}, {T2}, 4, 4)")
    if not np.all(np.isfinite(pred)):
        raise AndError(f"method {name!r} returned non-finite poses")
    return pred


def static_distances(evalset: EvalSet, pred: np.ndarray) -> np.ndarray:
    """Distance (N, T2) from each predicted position to its recording's point cloud."""
    xyz = metrics.canon_to_world(evalset.world_T_canon, pred[..., :3, 3])
    out = np.empty(xyz.shape[:2])
    rids = np.array(evalset.recording_id)
    for rid in np.unique(rids):
        sel = rids == rid
        d = metrics.nearest_distances(evalset.tree(rid), xyz[sel].reshape(-1, 3))
        out[sel] = d.reshape(-1, xyz.shape[1])
    return out


PEOPLE_RANGE_M = 5.0  # people farther than this from every query are left out (d = inf)


def _future_frames(evalset: EvalSet) -> dict[tuple[str, int], list[tuple[int, int]]]:
    """(recording, frame index) of every future step -> its (clip row, step) pairs."""
    T1, keys = evalset.T1, {}
    for i in range(len(evalset)):
        for k in range(evalset.poses.shape[1] - T1):
            key = (evalset.recording_id[i], int(evalset.frame_indices[i, T1 + k]))
            keys.setdefault(key, []).append((i, k))
    return keys


def dynamic_distances(
    evalset: EvalSet, preds: dict[str, np.ndarray], people, variant: str, progress: bool
) -> dict[str, np.ndarray]:
    """Per method (N, T2): distance (or ``depth``) from predictions to people at each step.

    Values above ``PEOPLE_RANGE_M`` are inf (the scores count up to 35 cm only).
    """
    if variant not in metrics.DYN_VARIANTS:
        raise AndError(f"unknown Col_dyn variant {variant!r} ({', '.join(metrics.DYN_VARIANTS)})")
    T1 = evalset.T1
    out = {name: np.empty((len(evalset), pred.shape[1])) for name, pred in preds.items()}
    world = {name: evalset.world_T_canon[:, None] @ pred for name, pred in preds.items()}
    cameras = frame_cameras(evalset.ds) if variant == "depth" else None
    for (rid, fi), members in tqdm(
        _future_frames(evalset).items(), desc="people", disable=not progress
    ):
        i0, k0 = members[0]
        ii, kk = np.array(members).T
        near = np.concatenate([w[ii, kk, :3, 3] for w in world.values()])  # queries, world
        pts = people.points(
            rid, fi, int(evalset.t_ns[i0, T1 + k0]), near=near, radius_m=PEOPLE_RANGE_M
        )
        box = np.all(
            (pts >= near.min(0) - PEOPLE_RANGE_M) & (pts <= near.max(0) + PEOPLE_RANGE_M), axis=1
        )
        pts = pts[box]
        tree = cKDTree(pts, balanced_tree=False) if len(pts) else None
        for name, w in world.items():
            d = metrics.nearest_distances(tree, w[ii, kk, :3, 3])
            if variant == "depth":
                pin = cameras[(rid, fi)][0]
                d = metrics.min_depths(pts, w[ii, kk], pin)
            d[d > PEOPLE_RANGE_M] = np.inf
            out[name][ii, kk] = d
    return out


def _summaries(trans, rot, static, dynamic, rows=None) -> dict:
    sel = slice(None) if rows is None else rows
    return metrics.summarize(
        trans[sel], rot[sel], static[sel], None if dynamic is None else dynamic[sel]
    )


def evaluate(
    evalset: EvalSet,
    predictors: Sequence[Predictor],
    people=None,
    rot_form: str = "transpose",
    dyn_variant: str = metrics.DEFAULT_DYN_VARIANT,
    progress: bool = True,
) -> EvalResult:
    """All metrics of every predictor on ``evalset``, overall and per location."""
    names = [p.name for p in predictors]
    if len(set(names)) != len(names):
        raise AndError(f"methods must be named once each: {', '.join(names)}")
    gt = evalset.future
    clips = [evalset.clip(i) for i in range(len(evalset))]
    preds = {}
    for p in tqdm(predictors, desc="methods", disable=not progress):
        preds[p.name] = check_predictions(p.name, p.predict(clips), len(clips), gt.shape[1])
    static = {name: static_distances(evalset, pred) for name, pred in preds.items()}
    dynamic = (
        dynamic_distances(evalset, preds, people, dyn_variant, progress)
        if people is not None
        else dict.fromkeys(preds)
    )
    locations = np.array(evalset.location)
    methods, per_location = {}, {str(loc): {} for loc in sorted(set(evalset.location))}
    for name, pred in preds.items():
        trans = metrics.trans_errors(pred, gt)
        rot = metrics.rot_errors(pred, gt, rot_form)
        methods[name] = _summaries(trans, rot, static[name], dynamic[name])
        for loc in per_location:
            rows = locations == loc
            per_location[loc][name] = _summaries(trans, rot, static[name], dynamic[name], rows)
    goal = {p.name: bool(p.uses_goal) for p in predictors}
    order = [n for n in names if not goal[n] and n != "gt"] + [n for n in names if n == "gt"]
    order += [n for n in names if goal[n]]
    options = {
        "rot_form": rot_form,
        "dyn_variant": dyn_variant,
        "people": None if people is None else people.name,
        "k_cm": list(metrics.K_CM),
    }
    return EvalResult(
        split=evalset.split,
        dataset=str(evalset.root),
        order=order,
        uses_goal=goal,
        methods=methods,
        per_location=per_location,
        predictions=preds,
        static_m=static,
        dynamic_m=dynamic,
        info={p.name: dict(getattr(p, "info", {}) or {}) for p in predictors},
        options=options,
        evalset=evalset,
    )
