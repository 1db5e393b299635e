"""Writing a synthetic recording folder (layout in ``and_dataset.synthetic``): frames, MPS
files, ground truth, and ``scene.json`` last; built beside its place and renamed when complete."""

from __future__ import annotations

import csv
import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from and_dataset.core.atomic import SYNTHETIC, SYNTHETIC_GENERATOR, building, check_output
from and_dataset.core.checks import name_problem
from and_dataset.core.errors import OutputError
from and_dataset.core.version import __version__
from and_dataset.sources.folder import RAY_DEPTH_DIR, file_problem, open_synthetic_recording
from and_dataset.synthetic.frames import render_frames
from and_dataset.synthetic.groundtruth import ground_truth_tables, points_table
from and_dataset.synthetic.mps import make_points, write_points, write_trajectory
from and_dataset.synthetic.options import SynthError, SynthOptions
from and_dataset.synthetic.world import World, build_world

GENERATOR = SYNTHETIC_GENERATOR  # written to scene.json (a format tag, see atomic)
FORMAT_VERSION = 1


def _manifest(opts: SynthOptions, world: World, counts: dict) -> dict:
    return {
        "generator": GENERATOR,
        "format_version": FORMAT_VERSION,
        "toolkit_version": __version__,
        "seed": opts.seed,
        "options": opts.to_json(),
        "graph_uid": world.graph_uid,
        "device_T_cpf": world.device_T_cpf.tolist(),
        "walker": {
            "preferred_speed_mps": world.walk.preferred_speed,
            "eye_height_m": world.walk.eye_height,
        },
        "time": {
            "first_frame_ns": int(world.frame_t_ns[0]),
            "fps": opts.fps,
            "frame_stride": opts.frame_stride,
            "trajectory_start_ns": int(world.traj_t_ns[0]),
            "trajectory_end_ns": int(world.traj_t_ns[-1]),
            "walk_clock_zero_ns": world.t0_ns,
        },
        "counts": counts,
        "scene": world.scene.to_json(),
        "complete": True,
    }


def is_complete(root: Path, opts: SynthOptions) -> bool:
    """Whether ``root`` holds a finished synthetic recording made with ``opts``."""
    path = Path(root) / "ground_truth" / "scene.json"
    try:
        meta = json.loads(path.read_text())
    except (OSError, ValueError):
        return False
    return (
        meta.get("generator") == GENERATOR
        and meta.get("format_version") == FORMAT_VERSION
        and meta.get("complete") is True
        and meta.get("options") == json.loads(json.dumps(opts.to_json()))
    )


def _scene(root: Path) -> dict:
    try:
        scene = json.loads((root / "ground_truth" / "scene.json").read_text())
    except (OSError, ValueError):
        return {}
    return scene if isinstance(scene, dict) else {}


def _is_ours(root: Path) -> bool:
    return _scene(root).get("generator") == GENERATOR


@dataclass(frozen=True)
class SynthResult:
    path: Path
    status: str  # "written" or "skipped" (complete with the same options)
    frames: int
    seconds: float
    # frames that show fewer pixels of static surface within reach than the points asked
    # of them (one point a pixel at most): they hold fewer points (PointOptions.per_second)
    short_of_points: int = 0


def synthesize(
    out_dir: Path,
    opts: SynthOptions,
    name: str | None = None,
    workers: int = 1,
    progress: bool = True,
    overwrite: bool = False,
) -> SynthResult:
    """Write a synthetic recording to ``out_dir/name``.

    A complete recording made with the same options is kept as it is; one made with other
    options is rebuilt only with ``overwrite``. A folder there that is not a synthetic
    recording is never touched. The folder is built beside it and renamed when complete.
    """
    start = time.perf_counter()
    out_dir = Path(out_dir)
    name = f"synth_seed{opts.seed}" if name is None else name
    if (why := name_problem(name)) is not None:
        raise SynthError(f"bad recording name {name!r}: {why}")
    root = out_dir / name
    if is_complete(root, opts):
        counts = _scene(root).get("counts")
        damage = _damage(root, opts, counts)
        if damage is None:
            short = int(counts.get("frames_short_of_points", 0))
            return SynthResult(root, "skipped", counts["frames"], 0.0, short)
        if not overwrite:
            raise OutputError(
                f"a synthetic recording made with these options, but {damage}; use "
                "--overwrite to rebuild it",
                root,
            )
    complete_other = _is_ours(root) and _scene(root).get("complete") is True
    replace = overwrite or not complete_other  # an incomplete one of ours is redone
    check_output(root, SYNTHETIC, replace)
    try:
        with building(root, SYNTHETIC, replace) as tmp:
            for d in ("rgb", "mps/slam", "ground_truth"):
                (tmp / d).mkdir(parents=True)
            world, world_counts = _write_recording(tmp, opts, workers, progress)
    except OSError as exc:
        raise OutputError(f"cannot write the recording ({exc.strerror or exc})", root) from exc
    took, short = time.perf_counter() - start, world_counts["frames_short_of_points"]
    return SynthResult(root, "written", len(world.frame_t_ns), took, short)


# What a finished recording holds besides its frames (``ground_truth/scene.json`` is read).
_FILES = (
    "rgb/calibration.json",
    "rgb/frames.csv",
    "mps/slam/closed_loop_trajectory.csv",
    "mps/slam/semidense_points.csv.gz",
    "ground_truth/frames.parquet",
    "ground_truth/people.parquet",
    "ground_truth/points.parquet",
)


def _damage(root: Path, opts: SynthOptions, counts) -> str | None:
    """What is missing from a finished recording (a file deleted or emptied since, a frame
    or its depth among them), or None: one stat a file, no file read but the frame list.
    A removed ``rgb/depth/`` folder is no damage (troubleshooting: ingest without depth)."""
    frames = counts.get("frames") if isinstance(counts, dict) else None
    if not isinstance(frames, int) or isinstance(frames, bool):
        return "ground_truth/scene.json holds no frame count"
    try:
        with (root / "rgb" / "frames.csv").open(newline="") as fh:
            index = [int(row["index"]) for row in csv.DictReader(fh)]
    except (OSError, ValueError, KeyError, TypeError, csv.Error) as exc:
        return f"rgb/frames.csv cannot be read ({exc})"
    if len(index) != frames:
        return f"rgb/frames.csv lists {len(index)} frames, ground_truth/scene.json {frames}"
    fmt = opts.image_format
    frame_files = (f"rgb/{i:06d}.{fmt}" for i in index)
    has_depth = (root / "rgb" / RAY_DEPTH_DIR).is_dir()
    depth_files = (f"rgb/{RAY_DEPTH_DIR}/{i:06d}.png" for i in index if has_depth)
    for rel in (*_FILES, *frame_files, *depth_files):
        if (problem := file_problem(root / rel)) is not None:
            return f"{rel} {problem}"
    return None


def _write_recording(
    tmp: Path, opts: SynthOptions, workers: int, progress: bool
) -> tuple[World, dict]:
    rgb_dir, slam_dir, gt_dir = tmp / "rgb", tmp / "mps" / "slam", tmp / "ground_truth"
    world = build_world(opts)
    write_trajectory(slam_dir / "closed_loop_trajectory.csv", world)
    (rgb_dir / "calibration.json").write_text(json.dumps(world.calibration, indent=1))
    with (rgb_dir / "frames.csv").open("w", newline="") as fh:
        writer = csv.writer(fh, lineterminator="\n")
        writer.writerow(["index", "t_ns"])
        writer.writerows(zip(world.frame_index.tolist(), world.frame_t_ns.tolist(), strict=True))
    pixels, samples, short = render_frames(world, opts, rgb_dir, workers, progress)
    points = make_points(samples, world, opts.points, np.random.default_rng([opts.seed, 1]))
    write_points(slam_dir / "semidense_points.csv.gz", world, points)
    frames_gt, people_gt = ground_truth_tables(world, pixels)
    pq.write_table(frames_gt, gt_dir / "frames.parquet")
    pq.write_table(people_gt, gt_dir / "people.parquet")
    pq.write_table(points_table(points), gt_dir / "points.parquet")
    counts = {
        "frames": len(world.frame_t_ns),
        "trajectory_rows": len(world.traj_t_ns),
        "points": int(len(points.uid)),
        "outliers": int(points.outlier.sum()),
        "people": len(world.scene.people),
        "frames_short_of_points": short,
    }
    # Written last: its presence (with "complete") marks a finished recording.
    (gt_dir / "scene.json").write_text(json.dumps(_manifest(opts, world, counts), indent=1))
    return world, counts


def synthetic_recording(
    out_dir: Path,
    opts: SynthOptions,
    name: str | None = None,
    workers: int = 1,
    progress: bool = True,
    location: str = "synthetic",
):
    """Write (or reuse) a synthetic recording and open it as a ``Recording``."""
    result = synthesize(out_dir, opts, name=name, workers=workers, progress=progress)
    return open_synthetic_recording(result.path, location=location)
