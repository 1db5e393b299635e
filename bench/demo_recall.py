"""The demo's face recall and stray boxes at several face score thresholds, side by side.

    python bench/demo_recall.py [--out out/demo_recall] [--thresholds 0.2,0.12,0.08]
        [--duration 60] [--seed 0]

Synthesises and ingests the demo's walk once (``and-build demo``'s settings, unblurred),
then for each threshold blurs a copy of the ingested frames with CenterFace at that score
threshold (everything else the default) and counts, against the synthetic ground truth
(``and_dataset.run.face_recall``). A threshold written ``0.2+zoom`` adds the zoom check
(``and_dataset.blur.zoom_check``) at its defaults, ``0.2+zoom:FROM:PX:CONTEXT`` at those
settings, ``0.2+zoom-nomirror`` without its mirrored look, ``0.2+nozoom`` runs without it.

- the demo's recall line (faces >= 16 px wide, turned <= 90 degrees from the camera);
- the faces of that kind missed, each with its frame, width and yaw;
- the blur boxes that overlap no face of the ground truth at all (any width, any yaw,
  IoU > 0): blurred pixels that show no face.

Prints a markdown table. Counts only: the machine's load does not change them.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from and_dataset.blur.centerface import CenterFaceSpec  # noqa: E402
from and_dataset.blur.engine import Engine  # noqa: E402
from and_dataset.blur.recording import BlurConfig, blur_work  # noqa: E402
from and_dataset.blur.zoom_check import ZoomCheck  # noqa: E402
from and_dataset.clips.segment import ClipConfig  # noqa: E402
from and_dataset.ingest.recording import IngestConfig, ingest_recording  # noqa: E402
from and_dataset.run.face_recall import blur_log_boxes, recording_recall  # noqa: E402
from and_dataset.sources.folder import open_synthetic_recording  # noqa: E402
from and_dataset.synthetic import SynthOptions, synthesize  # noqa: E402


def iou(a, b) -> float:
    w = min(a[2], b[2]) - max(a[0], b[0])
    h = min(a[3], b[3]) - max(a[1], b[1])
    if w <= 0 or h <= 0:
        return 0.0
    inter = w * h
    return inter / ((a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter)


def unblurred(out: Path, duration_s: float, seed: int) -> tuple[Path, Path]:
    """The demo's recording and its ingested, not yet blurred, work folder (built once)."""
    clip = ClipConfig()
    opts = SynthOptions(
        seed=seed, duration_s=duration_s, frame_stride=round(clip.step_s * SynthOptions().fps)
    )
    rec = synthesize(out / "recordings", opts, name="demo_walk", workers=1, progress=False).path
    work = out / "work"
    if not (work / "demo_walk").is_dir():
        ingest_recording(
            open_synthetic_recording(rec, location="synthetic_plaza"),
            work,
            IngestConfig(every_s=clip.step_s),
            progress=False,
        )
    return rec, work


def spec_of(row: str) -> CenterFaceSpec:
    """``0.2``, ``0.2+zoom``, ``0.2+zoom:FROM:PX:CONTEXT`` or ``0.2+nozoom`` as a spec."""
    threshold, _, zoom = row.partition("+")
    t = float(threshold)
    if not 0 < t <= 1:
        raise SystemExit(f"--thresholds must be in (0, 1], got {row}")
    if not zoom:
        return CenterFaceSpec(score_threshold=t)
    if zoom == "nozoom":
        return CenterFaceSpec(score_threshold=t, zoom_check=None)
    if zoom == "zoom-nomirror":
        return CenterFaceSpec(score_threshold=t, zoom_check=ZoomCheck(mirror=False))
    name, *args = zoom.split(":")
    if name != "zoom" or len(args) not in (0, 3):
        raise SystemExit(f"--thresholds: {row!r} is not T, T+zoom or T+zoom:FROM:PX:CONTEXT")
    check = (
        ZoomCheck(float(args[0]), float(args[1]), context=float(args[2])) if args else ZoomCheck()
    )
    return CenterFaceSpec(score_threshold=t, zoom_check=check)


def measure(rec: Path, work: Path, out: Path, row: str) -> dict:
    """Blur a copy of ``work`` with the detector of ``row`` and count against the truth."""
    scratch = Path(tempfile.mkdtemp(prefix="blurred_", dir=out))
    copy = scratch / "work"
    shutil.copytree(work, copy)
    with Engine(spec_of(row), workers=1) as engine:
        blur_work(copy, engine, BlurConfig(), progress=False)
    recall, faces, hit = recording_recall(rec, copy / "demo_walk")
    boxes = blur_log_boxes(copy / "demo_walk")
    by_frame: dict[int, list] = {}
    for f in faces:
        by_frame.setdefault(f.frame_index, []).append(f.box)
    stray = sum(
        1
        for frame, bs in boxes.items()
        for b in bs
        if not any(iou(b, fb) > 0 for fb in by_frame.get(frame, []))
    )
    small = [h for f, h in zip(faces, hit, strict=True) if 10 <= f.width < 16 and f.yaw_deg <= 90]
    missed = [
        f"{f.frame_index} ({f.width:.0f} px, {f.yaw_deg:.0f} deg)"
        for f, h in zip(faces, hit, strict=True)
        if f.counted and not h
    ]
    shutil.rmtree(scratch)  # made above
    return {
        "threshold": row,
        "recall": recall,
        "small": (sum(small), len(small)),
        "stray": stray,
        "boxes": sum(len(bs) for bs in boxes.values()),
        "frames": len(boxes),
        "missed": missed,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("out/demo_recall"))
    ap.add_argument("--thresholds", default="0.2,0.12,0.08")
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    thresholds = a.thresholds.split(",")
    for t in thresholds:
        spec_of(t)  # a bad row stops before the build
    a.out.mkdir(parents=True, exist_ok=True)
    rec, work = unblurred(a.out, a.duration, a.seed)
    rows = [measure(rec, work, a.out, t) for t in thresholds]
    head = "| threshold | faces >= 16 px found | 10-16 px found | blur boxes | boxes on no face "
    print(head + "| missed >= 16 px: frame (width, yaw) |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        rc = r["recall"]
        share = 100 * rc.found / max(rc.visible, 1)
        missed = ", ".join(r["missed"]) or "none"
        print(
            f"| {r['threshold']} | {rc.found}/{rc.visible} ({share:.1f} %) | "
            f"{r['small'][0]}/{r['small'][1]} | {r['boxes']} "
            f"in {r['frames']} frames | {r['stray']} | {missed} |"
        )


if __name__ == "__main__":
    main()
