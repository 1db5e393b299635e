"""JPEG decodes per clip and clips/s of the loaders by access pattern, side by side in one run.

Builds one dataset from a synthetic walk (default 360 s: 1200 stored frames, 19 row
groups of 64), then, in a fresh process per measurement, counts the frames decoded and
times three reads at 224 px: ``ClipDataset`` in a shuffled order (as a
``DistributedSampler`` reads it), one ``IterableClips`` epoch, and the same epoch on a
copy whose frames shards were written again by pyarrow with 7-row groups (another
writer's layout; ``meta/shards.json`` updated to match). A clip needs 8 decodes (its
past frames) at most; every stored frame once is the floor of an epoch.

    python bench/loader_access.py [--duration 360] [--clips 300] [--repeat 3] [--baseline CHECKOUT]

``--baseline CHECKOUT`` (another checkout, e.g. ``git worktree add /tmp/base <commit>``)
runs every measurement on that code too, on the same dataset, and prints the ratio; the
two codes take turns, ``--repeat`` times each, and each keeps its fastest run.
"""

from __future__ import annotations

import argparse
import hashlib
import itertools
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
from build import check_checkout, code_path  # bench/build.py: another checkout's code

READS = ("ClipDataset, shuffled", "IterableClips, one epoch", "IterableClips, 7-row groups")
SIZE = 224


def build(root: Path, duration: float) -> Path:
    from and_dataset.ingest.recording import IngestConfig, ingest_recording
    from and_dataset.shards.writer import SegmentConfig, build_dataset
    from and_dataset.sources.folder import open_synthetic_recording
    from and_dataset.synthetic import SynthOptions, synthesize

    opts = SynthOptions(duration_s=duration, frame_stride=6)  # the kept frames only
    rec_dir = synthesize(root / "synth", opts, workers=2, progress=False).path
    rec = open_synthetic_recording(rec_dir, location="bench")
    res = ingest_recording(rec, root / "work", IngestConfig(every_s=0.3), progress=False)
    build_dataset([res.path], root / "ds", SegmentConfig(allow_unblurred=True), progress=False)
    return root / "ds"


def regrouped(ds: Path, out: Path, rows: int) -> Path:
    """A copy of ``ds`` whose frames shards have ``rows``-row groups (pyarrow's writer),
    their sizes and sha256 listed again in meta/shards.json."""
    import shutil

    shutil.copytree(ds, out)
    entries = json.loads((out / "meta" / "shards.json").read_text())
    for e in entries:
        if e["table"] == "frames":
            path = out / e["file"]
            table = pq.ParquetFile(path).read()
            pq.write_table(table, path, row_group_size=rows, compression="zstd")
            e["bytes"] = path.stat().st_size
            e["sha256"] = hashlib.sha256(path.read_bytes()).hexdigest()
    (out / "meta" / "shards.json").write_text(json.dumps(entries, indent=2) + "\n")
    return out


def one(ds: str, read: str, clips: int) -> dict:
    """One read in this process: decodes and seconds (printed as JSON by --one)."""
    import cv2
    import torch

    from and_dataset.loader import ClipDataset, IterableClips, SampleConfig, frame_cache

    cv2.setNumThreads(1)
    torch.set_num_threads(1)
    count = [0]
    real = frame_cache.decode_resized

    def counted(*args, **kwargs):
        count[0] += 1
        return real(*args, **kwargs)

    frame_cache.decode_resized = counted  # both codes call it through the module
    cfg = SampleConfig(image_size=SIZE)
    start = time.perf_counter()
    if read == READS[0]:
        data = ClipDataset(ds, config=cfg, allow_unblurred=True)
        order = np.random.default_rng(0).permutation(len(data))[:clips].tolist()
        for i in order:
            data[i]
        n = len(order)
    else:
        n = sum(1 for _ in IterableClips(ds, config=cfg, allow_unblurred=True, seed=0))
    return {"clips": n, "decodes": count[0], "seconds": time.perf_counter() - start}


def commit(where: Path) -> str:
    run = subprocess.run(
        ["git", "-C", str(where), "rev-parse", "--short", "HEAD"], capture_output=True, text=True
    )
    return run.stdout.strip() or "unknown"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=360.0, help="walk length, s")
    ap.add_argument("--clips", type=int, default=300, help="clips of the shuffled read")
    ap.add_argument("--repeat", type=int, default=3, help="runs of each read (fastest kept)")
    ap.add_argument("--baseline", type=Path, help="another checkout to run beside this code")
    ap.add_argument("--one", nargs=3, metavar=("DS", "READ", "CLIPS"), help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.one:
        print(json.dumps(one(a.one[0], a.one[1], int(a.one[2]))))
        return
    if a.baseline is not None:
        check_checkout(a.baseline)  # before minutes of rendering
    with tempfile.TemporaryDirectory() as tmp:
        site = Path(tmp)
        ds = build(site, a.duration)
        small = regrouped(ds, site / "ds7", 7)
        frames = sum(
            e["rows"]
            for e in json.loads((ds / "meta" / "shards.json").read_text())
            if e["table"] == "frames"
        )
        here = Path(__file__).resolve().parent.parent
        codes = [("this code", code_path(site / "this_code", here))]
        if a.baseline is not None:
            codes.append(("baseline", code_path(site / "baseline_code", a.baseline)))
        rows = {}
        # the codes take turns, each read --repeat times; each keeps its fastest run
        for read, _, (name, path) in itertools.product(READS, range(a.repeat), codes):
            pythonpath = os.pathsep.join([path, os.environ.get("PYTHONPATH", "")])
            target = small if read == READS[2] else ds
            cmd = [sys.executable, __file__, "--one", str(target), read, str(a.clips)]
            run = subprocess.run(
                cmd, capture_output=True, text=True, env={**os.environ, "PYTHONPATH": pythonpath}
            )
            if run.returncode != 0:
                raise SystemExit(f"{read} ({name}): {run.stderr.strip()[-2000:]}")
            r = json.loads(run.stdout.strip().splitlines()[-1])
            if (read, name) not in rows or r["seconds"] < rows[read, name]["seconds"]:
                rows[read, name] = r
    print(f"this code {commit(here)}", end="")
    print(f", baseline {commit(a.baseline)}" if a.baseline else "", end="")
    print(f"; {frames} stored frames, {SIZE} px, {os.cpu_count()} CPUs")
    print("| read | code | clips | decodes per clip | clips/s | speed vs baseline |")
    print("| --- | --- | --- | --- | --- | --- |")
    for read in READS:
        for name, _ in codes:
            r = rows[read, name]
            rate = r["clips"] / r["seconds"]
            vs = ""
            if a.baseline is not None and name == "this code":
                b = rows[read, "baseline"]
                vs = f"{rate / (b['clips'] / b['seconds']):.2f}x"
            per = r["decodes"] / r["clips"]
            print(f"| {read} | {name} | {r['clips']} | {per:.2f} | {rate:.1f} | {vs} |")


if __name__ == "__main__":
    main()
