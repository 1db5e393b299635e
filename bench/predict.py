"""Per-frame latency of the deployment API (``LookOutPredictor.push``) at 20 Hz.

A frame arrives every 50 ms; each push resizes it to the model's size (``add``), picks
the T1 frames at the clip step, builds the canonical frame and runs the model
(``predict``: the backbone on the one new frame, its features kept for the next clips,
then the head on all T1), and derives the commands. Frames are 512 x 512 RGB noise or its JPEG bytes
(the ingested recordings' kind), the head walks straight at 1.2 m/s. Times: median and
max over ``--frames`` predictions after ``--warmup`` ones, per stage.

    python bench/predict.py [--frames 20] [--warmup 3] [--device cpu|cuda] [--threads N]
    python bench/predict.py --replay --models demo --threads 1 [--rounds 2]

``--replay``: ms per prediction when an ingested recording is replayed (``and-train
predict``: ``LookOutPredictor.stream``, one clip per model call and eight) beside ``and-train
eval``'s per clip, on the same synthetic street.

Models: ``tiny`` (the tests' cnn model), ``demo`` (``and-train demo``'s LookOut), ``paper``
(DINOv2 ViT-S/14 + 4 registers at 224 px, random init, 96 x 32 x 96 grid, T1 = T2 = 8).
"""

from __future__ import annotations

import argparse
import statistics
import time

import cv2
import numpy as np
import torch

from and_dataset.lookout.deploy.predictor import Frame, LookOutPredictor
from and_dataset.lookout.model.network import build_model
from and_dataset.lookout.train.config import load
from and_dataset.lookout.train.demo import MODEL as DEMO_MODEL

MODELS = {
    "tiny": [
        "model.backbone=cnn",
        "model.image_size=32",
        "model.feature_size=8",
        "model.cnn_dim=8",
        "model.T1=4",
        "model.T2=4",
        "model.grid_zyx=[16, 4, 16]",
        "model.voxel_m=[0.6, 0.5, 0.6]",
        "model.bev_dim=8",
        "model.head_dim=32",
    ],
    "paper": ["model.backbone=dinov2", "model.backbone_path=random"],
}
MODELS["demo"] = list(DEMO_MODEL)  # `and-train demo`'s LookOut: the replay table's model
SIZE, FOCAL, HZ = 512, 150.0, 20.0


def frames(n: int, jpeg: bool, seed: int = 0):
    """``n`` frames at 20 Hz of a straight walk along world +X (Z up, head at 1.6 m)."""
    rng = np.random.default_rng(seed)
    K = np.array([[FOCAL, 0, (SIZE - 1) / 2], [0, FOCAL, (SIZE - 1) / 2], [0, 0, 1.0]])
    R = np.array([[0.0, 0, 1], [-1, 0, 0], [0, -1, 0]])  # camera Z along world X, Y down
    base = rng.integers(0, 255, (SIZE, SIZE, 3), dtype=np.uint8)
    for i in range(n):
        P = np.eye(4)
        P[:3, :3], P[:3, 3] = R, [1.2 * i / HZ, 0.0, 1.6]
        img = np.roll(base, i, axis=1)
        if jpeg:
            img = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 90])[1].tobytes()
        yield Frame(int(i * 1e9 / HZ), img, K, P, (SIZE, SIZE))


def timed(obj, name: str, store: list) -> None:
    """Record the wall time of every call of ``obj.name`` into ``store``."""
    fn = getattr(obj, name)

    def wrapper(*a, **kw):
        t = time.perf_counter()
        out = fn(*a, **kw)
        store.append(time.perf_counter() - t)
        return out

    setattr(obj, name, wrapper)


def bench(name: str, args) -> list[str]:
    _, cfg = load(None, MODELS[name])
    torch.manual_seed(0)
    model = build_model(cfg)
    rows = []
    for jpeg in (False, True):
        t_backbone, t_head = [], []
        timed(model, "encode_frames", t_backbone)
        timed(model, "head", t_head)
        pred = LookOutPredictor(model, step_s=0.3, device=args.device)
        need = int(round((cfg.T1 - 1) * 0.3 * HZ)) + 1  # frames before the first prediction
        t_add, t_pred, done = [], [], 0
        for f in frames(need + args.warmup + args.frames, jpeg):
            t0 = time.perf_counter()
            pred.add(f)
            t1 = time.perf_counter()
            out = pred.predict()
            if args.device.startswith("cuda"):
                torch.cuda.synchronize()
            t2 = time.perf_counter()
            if out is None:
                continue
            done += 1
            if done > args.warmup:
                t_add.append(t1 - t0)
                t_pred.append(t2 - t1)
            else:
                t_backbone.clear()  # the first prediction encodes all T1 frames
                t_head.clear()
        del model.encode_frames, model.head  # the instance wrappers: back to the methods
        total = [a + b for a, b in zip(t_add, t_pred, strict=True)]
        kind = "JPEG bytes" if jpeg else "RGB array"
        stages = (
            ("add (resize)", t_add),
            ("backbone", t_backbone),
            ("head", t_head),
            ("predict", t_pred),
            ("push total", total),
        )
        for stage, ts in stages:
            rows.append(
                f"| {name:5s} | {kind:10s} | {stage:13s} | {1e3 * statistics.median(ts):9.1f} "
                f"| {1e3 * max(ts):8.1f} |"
            )
    return rows


def replay(name: str, args) -> list[str]:
    """ms per prediction of ``and-train predict`` (``LookOutPredictor.stream`` over an
    ingested recording, one clip per model call and eight) beside ``and-train eval``'s per
    clip (``ModelPredictor``: the loader's samples, batches of 8), on the same street: two
    20 s synthetic streets at the demo's sizes, the second held out, a random-init model."""
    import tempfile
    from pathlib import Path

    from and_dataset.ingest.ingested import read_ingested
    from and_dataset.lookout.deploy.model_predictor import ModelPredictor
    from and_dataset.lookout.deploy.predictor import frames_from_ingested
    from and_dataset.lookout.evaluate.evaluation import EvalSet
    from and_dataset.lookout.train.pipeline import (
        Location,
        SynthDatasetConfig,
        build_synthetic_dataset,
    )

    _, cfg = load(None, MODELS[name])
    torch.manual_seed(0)
    model = build_model(cfg).eval()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        data = SynthDatasetConfig(locations=(Location(1), Location(2)), duration_s=20.0)
        ds = build_synthetic_dataset(data, Path(tmp), say=lambda *a: None)
        ing = read_ingested(Path(tmp) / "work" / data.test_location)
        for _ in range(args.rounds):
            for b in (1, 8):
                pred = LookOutPredictor(model, step_s=0.3, device=args.device)
                t = time.perf_counter()
                n = sum(1 for _ in pred.stream(frames_from_ingested(ing), None, b))
                ms = 1e3 * (time.perf_counter() - t) / n
                rows.append(
                    f"| {name} | `and-train predict` (`stream`), batch {b} | {n} | {ms:.1f} |"
                )
            evalset = EvalSet(ds, "test")
            clips = [evalset.clip(i) for i in range(len(evalset))]
            method = ModelPredictor(model, evalset, allow_unblurred=True, device=args.device)
            t = time.perf_counter()
            method.predict(clips)
            ms = 1e3 * (time.perf_counter() - t) / len(clips)
            rows.append(
                f"| {name} | `and-train eval` (`ModelPredictor`), batch 8 | {len(clips)} "
                f"| {ms:.1f} |"
            )
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=20)
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--threads", type=int, default=0)
    ap.add_argument("--models", default="tiny,paper")
    ap.add_argument("--rounds", type=int, default=2, help="--replay: rounds, interleaved")
    ap.add_argument(
        "--replay",
        action="store_true",
        help="ms per prediction of a replayed recording (and-train predict) against eval's",
    )
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    print(f"device {args.device}, torch threads {torch.get_num_threads()}, {args.frames} frames")
    if args.replay:
        print("| model | path | predictions | ms per prediction |")
        print("|---|---|---|---|")
        for name in args.models.split(","):
            for row in replay(name, args):
                print(row)
        return
    print("| model | input      | stage         | median ms |   max ms |")
    print("|-------|------------|---------------|-----------|----------|")
    for name in args.models.split(","):
        for row in bench(name, args):
            print(row)


if __name__ == "__main__":
    main()
