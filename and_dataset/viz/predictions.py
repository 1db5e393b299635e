"""``and-train viz``: pictures of predictions on a split of a dataset.

The output folder (built beside its place, then renamed; ``viz.json`` written last):

    bev/<clip>.png      the clip's canonical frame from above (``trajectories.clip_birdseye``)
    frame/<clip>.png    its last past frame with the future on the ground (``frame_overlay``)
    grid.png            the examples side by side
    <recording>.mp4     every clip of one recording in time order: frame and world top view
    viz.json            method, clips, files and each picture's world-to-pixel map

Predictions come from an evaluation (``predictions/<method>.parquet`` of ``and-train
eval``) or from any evaluator method computed on the fly.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pyarrow.parquet as pq

from and_dataset.core.atomic import building
from and_dataset.core.errors import AndError, InputError, OutputError
from and_dataset.core.kinds import EVAL_KIND, VIZ
from and_dataset.geometry.se3 import inverse, transform_points
from and_dataset.interop.rerun_view import read_predictions_file
from and_dataset.loader.samples import ClipIndex
from and_dataset.lookout.evaluate.evaluation import EvalSet, make_predictor
from and_dataset.lookout.evaluate.same_data import check_made_from
from and_dataset.shards.reader import (
    check_blur_record,
    locate_row,
    read_row_group,
    row_group_starts,
)
from and_dataset.viz import trajectories as tr
from and_dataset.viz.pictures import fit_view, height_map, write_png


def read_predictions(path: Path | str, ds=None) -> dict[str, np.ndarray]:
    """clip_id -> predicted future poses (T2, 4, 4), canonical, from an eval parquet (its
    and.T2 in range, every pose finite), refused when made from other recordings than
    ``ds``'s of the same names (an ``AndDataset``; None: unchecked)."""
    path = Path(path)
    try:
        schema = pq.read_schema(path)
    except (OSError, ValueError) as exc:
        raise InputError(f"not a readable predictions parquet ({exc})", path) from exc
    meta = {k.decode(errors="replace"): v for k, v in (schema.metadata or {}).items()}
    if meta.get("and.kind") != EVAL_KIND.encode() or "poses" not in schema.names:
        raise InputError("not a predictions file of and-train eval", path)
    if ds is not None and "and.recordings" in meta:
        try:
            made_from = json.loads(meta["and.recordings"])
        except ValueError as exc:
            raise InputError(f"not a predictions file of and-train eval ({exc})", path) from exc
        on = meta.get("and.dataset", b"another dataset").decode(errors="replace")
        check_made_from(made_from, on, ds, path, "its predictions")
    return read_predictions_file(path)


def eval_predictions_file(folder: Path | str, method: str | None) -> Path:
    """``folder/predictions/<method>.parquet`` of an ``and-train eval`` output folder."""
    from and_dataset.lookout.evaluate.report import file_name

    folder = Path(folder)
    files = sorted((folder / "predictions").glob("*.parquet"))
    if not files:
        raise InputError("not an and-train eval output (no predictions/*.parquet)", folder)
    names = ", ".join(f.stem for f in files)
    if method is None:
        raise InputError(f"name one of its methods with --method: {names}", folder)
    path = folder / "predictions" / f"{file_name(method)}.parquet"
    if not path.is_file():
        raise InputError(f"no predictions of method {method!r} here (has: {names})", folder)
    return path


@dataclass
class Scene:
    """A split's clips (poses, point clouds) and their stored frames."""

    evalset: EvalSet
    index: ClipIndex

    @classmethod
    def open(cls, root: Path | str, split: str | None, allow_unblurred: bool = False) -> Scene:
        evalset = EvalSet(root, split)
        index = ClipIndex(root, split, allow_unblurred)
        if index.clip_id != evalset.clip_id:
            raise AndError(f"{evalset.root}: the loader's clips differ from the evaluator's")
        return cls(evalset, index)

    def frame(self, i: int, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Clip ``i``'s frame ``k`` at its stored size: RGB (H, W, 3) and K (3, 3)."""
        ds, shard = self.index.ds, int(self.index.shard[i])
        pf = ds.open_parquet(ds.shards_by_number[shard].frames, "frames")
        row = int(self.index.frame_rows[i, k])
        g, r = locate_row(row_group_starts(pf), row, ds.shards_by_number[shard].frames)
        t = read_row_group(pf, g, ["jpeg", "K", "blur_record"], ds.shards_by_number[shard].frames)
        if not t["blur_record"][r].is_valid and not self.index.allow_unblurred:
            raise AndError(f"{ds.root}: frame of clip {self.index.clip_id[i]} has no blur record")
        blob, fi = t["jpeg"][r].as_py(), int(self.index.frame_indices[i, k])
        where = f"{ds.shards_by_number[shard].frames}: {self.index.recording_id[i]} frame {fi}"
        check_blur_record(blob, t["blur_record"][r].as_py(), where)
        bgr = cv2.imdecode(np.frombuffer(blob, np.uint8), cv2.IMREAD_COLOR)
        if bgr is None:
            raise InputError(
                f"clip {self.index.clip_id[i]}: a stored frame does not decode", ds.root
            )
        K = np.asarray(t["K"][r].as_py(), dtype=np.float64).reshape(3, 3)
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), K


def method_predictions(scene: Scene, spec: str, rows: list[int], options=None) -> dict:
    """clip_id -> poses of evaluator method ``spec`` (``lin_ext``, ``run:RUN_DIR``, ...)."""
    es = scene.evalset
    clips = [es.clip(i) for i in rows]
    poses = make_predictor(spec, es, options or {}).predict(clips)
    return {c.clip_id: np.asarray(p, dtype=np.float64) for c, p in zip(clips, poses, strict=True)}


def _people_world(people, es: EvalSet, i: int) -> np.ndarray | None:
    """People (P, 3) at clip ``i``'s last past frame, world frame (None: no provider)."""
    if people is None:
        return None
    T1 = es.T1
    return people.points(
        es.recording_id[i],
        int(es.frame_indices[i, T1 - 1]),
        int(es.t_ns[i, T1 - 1]),
        near=es.world_T_canon[i][None, :3, 3],
        radius_m=12.0,
    )


def _people_canon(people, es: EvalSet, i: int) -> np.ndarray | None:
    pts = _people_world(people, es, i)
    if pts is None or not len(pts):
        return pts
    return transform_points(inverse(es.world_T_canon[i]), pts)


def clip_pictures(scene: Scene, i: int, pred: np.ndarray | None, people=None, label: str = ""):
    """``(bird's-eye view, frame overlay, view)`` of clip ``i`` (BGR images)."""
    es = scene.evalset
    c = es.clip(i)
    pts = es.points_canon(c)
    view = tr.canonical_view(np.concatenate([c.past, c.future] + ([] if pred is None else [pred])))
    bev = tr.clip_birdseye(pts, c.past, c.future, pred, _people_canon(people, es, i), view, label)
    rgb, K = scene.frame(i, es.T1 - 1)
    frame = tr.frame_overlay(rgb, K, c.past, c.future, pred, tr.ground_height(pts), label=label)
    return bev, frame, view


def _file(clip_id: str) -> str:
    return clip_id.replace("/", "_") + ".png"


def _label(es: EvalSet, i: int, pred: np.ndarray | None) -> str:
    if pred is None:
        return es.clip_id[i]
    err = np.abs(pred[:, :3, 3] - es.future[i, :, :3, 3]).sum(axis=1).mean()
    return f"{es.clip_id[i]}  L1 {err:.2f} m"


def pick_clips(es: EvalSet, preds: dict, n: int) -> list[int]:
    """``n`` clips with predictions, evenly spread over the split."""
    have = [i for i, cid in enumerate(es.clip_id) if cid in preds]
    if not have:
        raise InputError(f"the predictions hold no clip of split {es.split!r}", es.root)
    T2 = es.poses.shape[1] - es.T1
    first = preds[es.clip_id[have[0]]]
    if first is not None and np.shape(first) != (T2, 4, 4):
        raise InputError(
            f"the predictions have {np.shape(first)[0]} future steps, the clips {T2}", es.root
        )
    keep = np.unique(np.round(np.linspace(0, len(have) - 1, min(n, len(have)))).astype(int))
    return [have[k] for k in keep]


def rows_needed(es: EvalSet, n: int, video: str | None) -> list[int]:
    """The clips ``write_viz`` draws when every clip has a prediction: the examples and
    the video's recording (so a method computed on the fly runs on these alone)."""
    rows = list(pick_clips(es, dict.fromkeys(es.clip_id), n))
    if video is not None:
        rid = video or es.recording_id[rows[0]]
        rows += [i for i, r in enumerate(es.recording_id) if r == rid]
    return sorted(set(rows))


def rollout_video(scene: Scene, preds: dict, recording_id: str, path: Path, people=None) -> dict:
    """MP4 (mp4v) of every clip of a recording with a prediction, in time order: the frame
    overlay beside the recording's world top view with the clip drawn in the world."""
    es = scene.evalset
    T1 = es.T1
    rows = [
        i for i, r in enumerate(es.recording_id) if r == recording_id and es.clip_id[i] in preds
    ]
    if not rows:
        raise InputError(f"no clip of recording {recording_id!r} has a prediction", es.root)
    rows.sort(key=lambda i: es.t_ns[i, T1 - 1])
    pts = es.points_world(recording_id)
    path_world = (es.world_T_canon[rows][:, None] @ es.poses[rows])[:, :, :3, 3].reshape(-1, 3)
    up = es.world_T_canon[rows[0]][:3, 1]  # canonical Y: against gravity
    view = fit_view(up, pts, path_world, 0.1, 3)
    background = height_map(view, pts)
    whole = np.round(view.to_px(path_world[:: es.poses.shape[1]])).astype(np.int32)
    cv2.polylines(background, [whole.reshape(-1, 1, 2)], False, (128, 128, 128), 1, cv2.LINE_AA)
    anchors = es.t_ns[rows, T1 - 1]
    fps = float(np.clip(1e9 / np.median(np.diff(anchors)), 1, 30)) if len(rows) > 1 else 5.0
    writer, n = None, 0
    try:
        for i in rows:
            c = es.clip(i)
            pred = preds[c.clip_id]
            _, frame, _ = clip_pictures(scene, i, pred, people, _label(es, i, pred))
            top = background.copy()
            crowd = _people_world(people, es, i)
            if crowd is not None and len(crowd):
                for p in np.round(view.to_px(crowd)).astype(int):
                    cv2.circle(top, (int(p[0]), int(p[1])), 1, tr.PEOPLE, -1, cv2.LINE_8)
            w = c.world_T_canon
            tr.draw_steps(top, view, w @ c.past, w @ c.future, w @ pred)
            image = _even(tr.side_by_side([frame, top], 480))
            if writer is None:
                writer = cv2.VideoWriter(
                    str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, image.shape[1::-1]
                )
                if not writer.isOpened():
                    raise OutputError("cannot open an mp4v video writer", path)
            writer.write(image)
            n += 1
    finally:
        if writer is not None:
            writer.release()
    return {
        "file": path.name,
        "recording_id": recording_id,
        "frames": n,
        "fps": fps,
        "top_view": view.as_json(),
    }


def _even(img: np.ndarray) -> np.ndarray:
    return img[: img.shape[0] // 2 * 2, : img.shape[1] // 2 * 2]


def write_viz(
    scene: Scene,
    preds: dict,
    method: str,
    out: Path | str,
    clips: int = 8,
    video: str | None = "",
    people=None,
    overwrite: bool = False,
    examples: list[int] | None = None,
) -> dict:
    """Write the pictures (module docstring); ``video`` a recording id, "" for the first
    example's recording, None for none; ``examples`` (clip rows) default to ``clips``
    clips spread over those with predictions. Returns ``viz.json``'s content."""
    es = scene.evalset
    rows = examples if examples is not None else pick_clips(es, preds, clips)
    info = {"format": "and-viz", "method": method, "dataset": str(es.root), "split": es.split}
    with building(Path(out), VIZ, overwrite) as tmp:
        tiles, entries = [], []
        for i in rows:
            pred = preds[es.clip_id[i]]
            bev, frame, view = clip_pictures(scene, i, pred, people, _label(es, i, pred))
            name = _file(es.clip_id[i])
            write_png(tmp / "bev" / name, bev)
            write_png(tmp / "frame" / name, frame)
            tiles.append((bev, frame))
            entries.append(
                {
                    "clip_id": es.clip_id[i],
                    "bev": f"bev/{name}",
                    "frame": f"frame/{name}",
                    "bev_view": view.as_json(),
                }
            )
        widths = [max(tr.resized_width(t[k], 360) for t in tiles) for k in (0, 1)]
        tiles = [tr.side_by_side(list(t), 360, widths=widths) for t in tiles]
        write_png(tmp / "grid.png", tr.tile(tiles, 2))
        info["clips"] = entries
        info["grid"] = "grid.png"
        if video is not None:
            rid = video or es.recording_id[rows[0]]
            name = rid.replace("/", "_") + ".mp4"
            info["video"] = rollout_video(scene, preds, rid, tmp / name, people)
        info["colours"] = tr.__doc__.split("\n\n")[1].replace("\n", " ")
        (tmp / "viz.json").write_text(json.dumps(info, indent=1) + "\n")
    return info
