"""``and-build demo``: the whole pipeline on a recording it synthesises itself.

Stages: synthesise (render only the frames the default clips use: every 6th frame of a
20 fps stream), ingest, blur (CenterFace; its face recall against the ground truth),
segment (default clips), then pictures.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from and_dataset.clips.segment import ClipConfig
from and_dataset.core.atomic import DEMO, in_place
from and_dataset.core.errors import AndError
from and_dataset.ingest.ingested import read_ingested
from and_dataset.run.face_recall import Recall, recording_recall


@dataclass
class DemoResult:
    out: Path
    frames: int
    clips: dict[str, int]
    faces_blurred: int
    face_recall: Recall | None = None  # against the synthetic ground truth
    sheet_faces: Recall | None = None  # the same, on the contact sheet's frames only
    face_threshold: float = 0.0  # CenterFace's score threshold the blur ran at
    face_runtime: str = ""  # and its runtime and precision, as the blur log records them
    seconds: dict[str, float] = field(default_factory=dict)
    pictures: list[Path] = field(default_factory=list)
    dataset: Path | None = None


def run_demo(
    out: Path,
    duration_s: float = 60.0,
    seed: int = 0,
    workers: int = 2,
    progress: bool = True,
    overwrite: bool = False,
    face_threshold: float | None = None,
    zoom_check: bool = True,
    precision: str = "auto",
) -> DemoResult:
    """Every stage into ``out`` (the blur: CenterFace at ``face_threshold``, its default
    where None, with its zoom check unless ``zoom_check`` is False, in OpenVINO at
    ``precision``); an earlier demo output
    there is replaced only with ``overwrite`` (it waits aside until the new one is done,
    and comes back on failure)."""
    clip = ClipConfig()
    if not duration_s >= (shortest := min_duration_s(clip)):
        raise AndError(
            f"--duration {duration_s:g} s is too short for one clip ({clip.length} frames "
            f"{clip.step_s:g} s apart): give at least {shortest:g} s"
        )
    with in_place(Path(out), DEMO, overwrite) as folder:
        result = _run_stages(
            folder, duration_s, seed, workers, progress, face_threshold, zoom_check, precision
        )
        marker = {"format": "and-demo", "seed": seed, "duration_s": duration_s}
        (folder / "demo.json").write_text(json.dumps(marker) + "\n")  # last: marks it done
    return result


def min_duration_s(clip: ClipConfig) -> float:
    """The shortest synthetic walk (s) that holds one clip: the stream frames from a
    clip's first to its last (``ClipFrames.span``), at 1 / fps each."""
    from and_dataset.synthetic.options import SynthOptions

    fps = SynthOptions().fps
    return clip.frames(fps).span / fps


def _run_stages(
    out: Path,
    duration_s: float,
    seed: int,
    workers: int,
    progress: bool,
    face_threshold: float | None = None,
    zoom_check: bool = True,
    precision: str = "auto",
) -> DemoResult:
    from and_dataset.blur.centerface import centerface_at
    from and_dataset.blur.engine import Engine
    from and_dataset.blur.recording import BlurConfig, blur_work
    from and_dataset.blur.records import summary_path
    from and_dataset.ingest.recording import IngestConfig, ingest_recording
    from and_dataset.shards.writer import SegmentConfig, build_dataset
    from and_dataset.sources.folder import open_synthetic_recording
    from and_dataset.synthetic import SynthOptions, synthesize
    from and_dataset.viz.pictures import birdseye, contact_sheet, sheet_positions

    out = Path(out)
    clip = ClipConfig()
    seconds = {}

    t = time.perf_counter()
    # Render only the frames of the clip step (synthetic recordings run at 20 fps).
    opts = SynthOptions(
        seed=seed, duration_s=duration_s, frame_stride=round(clip.step_s * SynthOptions().fps)
    )
    rec_dir = synthesize(
        out / "recordings", opts, name="demo_walk", workers=workers, progress=progress
    ).path
    seconds["synthesise"] = time.perf_counter() - t

    t = time.perf_counter()
    rec = open_synthetic_recording(rec_dir, location="synthetic_plaza")
    ingested = ingest_recording(
        rec,
        out / "work",
        IngestConfig(every_s=clip.step_s),
        progress=progress,
        frame_workers=workers,
    )
    seconds["ingest"] = time.perf_counter() - t

    t = time.perf_counter()
    faces = centerface_at(face_threshold, zoom_check, precision)
    with Engine(faces, workers=1) as engine:
        blurred, _ = blur_work(out / "work", engine, BlurConfig(), progress=progress)
    recall, face_list, hit = recording_recall(rec_dir, ingested.path)
    summary_file = summary_path(ingested.path)
    runtime = json.loads(summary_file.read_text())["this_run"]["detector"]["runtime"]
    seconds["blur"] = time.perf_counter() - t

    t = time.perf_counter()
    summary = build_dataset(
        [ingested.path], out / "dataset", SegmentConfig(clip=clip), progress=progress
    )
    seconds["segment"] = time.perf_counter() - t

    t = time.perf_counter()
    ing = read_ingested(ingested.path)
    from and_dataset.shards.reader import AndDataset, fixed_to_numpy

    clips = AndDataset(out / "dataset").clips(columns=["world_T_canon", "goal"])
    w_T_c = fixed_to_numpy(clips["world_T_canon"], (4, 4))
    goal = fixed_to_numpy(clips["goal"], (3,))
    goals_world = np.einsum("nij,nj->ni", w_T_c[:, :3, :3], goal) + w_T_c[:, :3, 3]
    pictures = [
        contact_sheet(ing, out / "contact_sheet.png"),
        birdseye(ing, out / "birdseye.png", goals_world=goals_world),
    ]
    seconds["pictures"] = time.perf_counter() - t
    shown = {int(i) for i in ing.frame_index[sheet_positions(len(ing))]}
    on_sheet = [k for k, f in enumerate(face_list) if f.counted and f.frame_index in shown]
    return DemoResult(
        out=out,
        frames=len(ing),
        clips=summary.clips,
        faces_blurred=sum(b.boxes for b in blurred),
        face_recall=recall,
        sheet_faces=Recall(int(hit[on_sheet].sum()), len(on_sheet)),
        face_threshold=faces.score_threshold,
        face_runtime=runtime,
        seconds=seconds,
        pictures=pictures,
        dataset=out / "dataset",
    )
