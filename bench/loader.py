"""Shard size and loader throughput, side by side in one run.

Builds a dataset from a synthetic recording (default 60 s, the paper's clip parameters),
then prints: shard bytes per clip against the bytes of the unique frames the clips
reference and against one-row-per-clip embedding; clips/s of the iterable loader with
one and two DataLoader workers at 8 x 224 x 224, each also through ``ClipLoader`` (the
workers' batch buffers reused), beside the JPEG-decode floor (measured between the
loader's epochs in the same process); the peak RSS of a worker; and the transfer ceiling
of one worker (ready clips, no decoding), both ways.

    python bench/loader.py [--duration 60] [--epochs 2] [--keep DIR]
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import pyarrow.parquet as pq
import torch


def build(root: Path, duration: float) -> Path:
    from and_dataset.ingest.recording import IngestConfig, ingest_recording
    from and_dataset.shards.writer import SegmentConfig, build_dataset
    from and_dataset.sources.folder import open_synthetic_recording
    from and_dataset.synthetic import SynthOptions, synthesize

    rec_dir = synthesize(
        root / "synth", SynthOptions(duration_s=duration), workers=2, progress=False
    ).path
    rec = open_synthetic_recording(rec_dir, location="bench")
    res = ingest_recording(rec, root / "work", IngestConfig(every_s=0.3), progress=False)
    build_dataset([res.path], root / "ds", SegmentConfig(allow_unblurred=True), progress=False)
    return root / "ds"


def sizes(ds: Path, export_dir: Path) -> dict:
    from and_dataset.shards.export import export_embedded

    files = json.loads((ds / "meta" / "shards.json").read_text())
    shard_bytes = sum(f["bytes"] for f in files if f["table"] in ("frames", "clips"))
    clips = sum(f["rows"] for f in files if f["table"] == "clips")
    jpeg = 0
    for f in files:
        if f["table"] == "frames":
            jpeg += sum(
                len(b) for b in pq.read_table(ds / f["file"], columns=["jpeg"])["jpeg"].to_pylist()
            )
    from and_dataset.core.atomic import EXPORT

    if not EXPORT.owns(export_dir):  # --keep DIR: a second run reuses the export it kept
        export_embedded(ds, export_dir, progress=False)
    embedded = sum(p.stat().st_size for p in export_dir.glob("*.parquet"))
    return {
        "clips": clips,
        "shard_bytes": shard_bytes,
        "unique_jpeg_bytes": jpeg,
        "embedded_bytes": embedded,
    }


def decode_floor(ds: Path) -> float:
    """Seconds to JPEG-decode every stored frame once at full size (a clip adds one frame)."""
    t = 0.0
    for path in sorted((ds / "shards").glob("*.frames.parquet")):
        blobs = pq.read_table(path, columns=["jpeg"])["jpeg"].to_pylist()
        start = time.perf_counter()
        for b in blobs:
            cv2.imdecode(np.frombuffer(b, np.uint8), cv2.IMREAD_COLOR)
        t += time.perf_counter() - start
    return t


BATCH = 8  # samples per DataLoader batch: one transfer per batch from a worker


def throughput(ds: str, workers: int, epochs: int, reuse: bool) -> None:
    """Child process: iterate the loader (``reuse``: ``ClipLoader``, its workers' batch
    buffers reused; else a plain DataLoader); prints clips/s, the decode floor measured
    between its epochs (same process, same minutes: the VM's speed drifts by 2-3x over a
    day) and the peak RSS of a worker."""
    from and_dataset.loader import ClipLoader, IterableClips

    cv2.setNumThreads(1)
    torch.set_num_threads(1)
    it = IterableClips(ds, allow_unblurred=True, seed=0)
    kind = ClipLoader if reuse else torch.utils.data.DataLoader
    loader = kind(it, batch_size=BATCH, num_workers=workers, persistent_workers=workers > 0)
    clips = len(it)
    rates, ratios = [], []
    for epoch in range(epochs + 1):  # epoch 0 warms up (worker start, page cache)
        it.set_epoch(epoch)
        floor_s = decode_floor(Path(ds))
        n, start = 0, time.perf_counter()
        for batch in loader:
            assert batch["images"].shape[1:] == (8, 3, 224, 224)
            n += batch["images"].shape[0]
        elapsed = time.perf_counter() - start
        if epoch >= 1:
            rates.append(n / elapsed)
            ratios.append(floor_s / elapsed * n / clips)
    del loader  # workers exit, so their peak RSS shows in RUSAGE_CHILDREN
    import gc

    gc.collect()
    time.sleep(0.5)
    self_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    child_kb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    rss = child_kb if workers > 0 else self_kb
    print(
        json.dumps(
            {
                "clips_per_s": float(np.median(rates)),
                "floor_ratio": float(np.median(ratios)),
                "worker_peak_rss_mb": rss / 1024,
            }
        )
    )


class ReadyClips(torch.utils.data.IterableDataset):
    """Ready uint8 clips of the loader's shape, for the transfer ceiling."""

    def __init__(self, clips: int):
        self.clips = clips

    def __iter__(self):
        x = np.zeros((8, 3, 224, 224), np.uint8)
        for _ in range(self.clips):
            yield {"images": torch.from_numpy(x.copy())}


def transfer_ceiling(clips: int, epochs: int, reuse: bool) -> None:
    """Child process: clips/s of one DataLoader worker that only hands over ready clips
    (no reading, no decoding): the most any loader can send through a worker here."""
    from and_dataset.loader import ClipLoader

    torch.set_num_threads(1)
    kind = ClipLoader if reuse else torch.utils.data.DataLoader
    loader = kind(ReadyClips(clips), batch_size=BATCH, num_workers=1, persistent_workers=True)
    rates = []
    for epoch in range(epochs + 1):
        n, start = 0, time.perf_counter()
        for batch in loader:
            n += batch["images"].shape[0]
        if epoch >= 1:
            rates.append(n / (time.perf_counter() - start))
    print(json.dumps({"clips_per_s": float(np.median(rates))}))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--epochs", type=int, default=2)
    ap.add_argument("--keep", type=Path, help="build in DIR and keep it (reused if present)")
    ap.add_argument("--child", nargs=3, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:  # a count (clips, or workers) ending in "r": ClipLoader (reused buffers)
        where, count, epochs = args.child
        reuse, count = count.endswith("r"), int(count.rstrip("r"))
        if where == "transfer":
            transfer_ceiling(count, int(epochs), reuse)
        else:
            throughput(where, count, int(epochs), reuse)
        return
    tmp = tempfile.TemporaryDirectory()
    root = args.keep or Path(tmp.name)
    ds = (
        root / "ds" if (root / "ds" / "meta" / "info.json").exists() else build(root, args.duration)
    )
    s = sizes(ds, root / "export")
    floor = s["clips"] / decode_floor(ds)

    def child(where, workers: str) -> dict:
        argv = [sys.executable, __file__, "--child", str(where), workers, str(args.epochs)]
        out = subprocess.run(argv, capture_output=True, text=True, check=True)
        return json.loads(out.stdout.strip().splitlines()[-1])

    # each ClipLoader row right after its DataLoader row: the VM's drift hits both alike
    runs = {w: child(ds, w) for w in ("0", "1", "1r", "2", "2r")}
    ceiling = {w: child("transfer", f"{s['clips']}{w}")["clips_per_s"] for w in ("", "r")}
    c = s["clips"]
    print(
        f"\ndataset: {c} clips of 8 + 8 frames (step 0.3 s, stride 0.3 s), "
        f"{args.duration:.0f} s synthetic recording"
    )
    print("| measure | value | ratio |")
    print("|---|---|---|")
    print(
        f"| shard bytes per clip | {s['shard_bytes'] / c / 1024:.1f} KiB | "
        f"{s['shard_bytes'] / s['unique_jpeg_bytes']:.3f}x unique frame bytes |"
    )
    print(
        f"| unique frame JPEG bytes per clip | {s['unique_jpeg_bytes'] / c / 1024:.1f} KiB | 1x |"
    )
    print(
        f"| one-row-per-clip (embedded) bytes per clip | {s['embedded_bytes'] / c / 1024:.1f} KiB"
        f" | {s['embedded_bytes'] / s['shard_bytes']:.2f}x shards |"
    )
    print(
        f"| JPEG-decode floor (each stored frame decoded once, full size) | {floor:.0f} clips/s "
        "| 1x |"
    )
    names = {
        "0": "in-process (main)",
        "1": "1 worker",
        "1r": "1 worker, ClipLoader (reused buffers)",
        "2": "2 workers",
        "2r": "2 workers, ClipLoader (reused buffers)",
    }
    for workers, name in names.items():
        r = runs[workers]
        print(
            f"| IterableClips, {name}, 8x224x224 uint8, batch {BATCH} | "
            f"{r['clips_per_s']:.0f} clips/s | "
            f"{r['floor_ratio']:.2f}x floor measured between its epochs; worker peak RSS "
            f"{r['worker_peak_rss_mb']:.0f} MB |"
        )
    for w, name in (("", "DataLoader"), ("r", "ClipLoader")):
        print(
            f"| 1 worker handing over ready clips (no read, no decode), {name}, batch {BATCH} | "
            f"{ceiling[w]:.0f} clips/s | transfer ceiling of a worker |"
        )
    tmp.cleanup()


if __name__ == "__main__":
    main()
