"""Remote-read throughput against local, side by side in one run.

Builds (or reuses, ``--keep``) the dataset of bench/loader.py, serves it from a loopback
HTTP server with range requests (``and_dataset.storage.http_serve``), with no added
latency and with ``--latency-ms`` per request (an object store's), and reads it:
(a) every frames shard's JPEG column, whole, MB/s of shard bytes; (b) ``ClipDataset``
samples (8 + 8 frames at 224 px) in shuffled order, clips/s. Remote rows run with an
empty block cache (cold) and again with the cache it filled (warm).

    python bench/remote.py [--duration 60] [--latency-ms 20] [--keep DIR]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))


def read_shards(root: str | Path, cache: Path | None) -> tuple[float, int]:
    """Seconds and shard bytes to read every frames shard's ``jpeg`` column."""
    from and_dataset.shards.reader import AndDataset

    start = time.perf_counter()
    ds = AndDataset(root, cache_dir=cache)
    total = 0
    for shard in ds.shards:
        pf = ds.open_parquet(shard.frames, "frames")
        pf.read(columns=["jpeg"])
        total += pf.metadata.serialized_size
        total += sum(
            pf.metadata.row_group(g).column(3).total_compressed_size
            for g in range(pf.num_row_groups)
        )
    return time.perf_counter() - start, total


def read_clips(root: str | Path, cache: Path | None, n: int, seed: int = 0) -> float:
    """Clips/s of ``ClipDataset`` samples in a seeded shuffled order (n clips)."""
    from and_dataset.loader import ClipDataset, SampleConfig

    if cache is not None:
        os.environ["AND_CACHE_DIR"] = str(cache)  # the loader's remote roots cache here
    start = time.perf_counter()
    ds = ClipDataset(root, config=SampleConfig(image_size=224), allow_unblurred=True)
    order = np.random.default_rng(seed).permutation(len(ds))[:n]
    for i in order:
        ds[int(i)]
    return len(order) / (time.perf_counter() - start)


def main() -> None:
    from loader import build

    from and_dataset.shards.reader import AndDataset
    from and_dataset.storage.http_serve import serve_folder

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--latency-ms", type=float, default=20.0)
    ap.add_argument("--clips", type=int, default=120, help="clips read per loader row")
    ap.add_argument("--keep", type=Path, help="build the dataset here once and reuse it")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp_s:
        tmp = Path(tmp_s)
        root = args.keep or tmp / "b"
        ds = (
            root / "ds"
            if (root / "ds" / "meta" / "info.json").is_file()
            else build(root, args.duration)
        )
        rows = []
        with serve_folder(ds.parent) as (url, _):  # warm-up: imports, the HTTP client
            AndDataset(f"{url}/ds", cache_dir=tmp / "warmup")
        read_clips(ds, None, 10)  # warm-up: torch, the decoder
        secs, nbytes = read_shards(ds, None)
        clips_local = read_clips(ds, None, args.clips)
        rows.append(("local folder", "-", nbytes / secs / 1e6, clips_local))
        for latency in (0.0, args.latency_ms):
            delay = latency / 1e3
            with serve_folder(ds.parent, max_requests=1_000_000, delay_s=delay) as (url, _):
                for temp in ("cold", "warm"):
                    secs, nbytes = read_shards(f"{url}/ds", tmp / f"shards_{latency}")
                    rate = read_clips(f"{url}/ds", tmp / f"clips_{latency}", args.clips)
                    rows.append((f"http, {latency:g} ms/request", temp, nbytes / secs / 1e6, rate))
        print(f"dataset: {ds} ({args.clips} clips per loader row, 224 px)")
        print("| root | cache | shards, MB/s | ClipDataset, clips/s | vs local |")
        print("|---|---|---|---|---|")
        for name, temp, mbs, cps in rows:
            print(f"| {name} | {temp} | {mbs:.1f} | {cps:.0f} | {cps / clips_local:.2f}x |")


if __name__ == "__main__":
    main()
