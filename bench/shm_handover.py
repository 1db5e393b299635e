"""What a DataLoader worker pays to hand a batch to the training process, side by side:
each batch in fresh shared memory (what PyTorch does with every batch a worker collates)
against a few shared buffers reused batch after batch.

    python bench/shm_handover.py [--batches 50] [--rounds 2]

Ready uint8 batches of the loader's shape (8 clips of 8 x 3 x 224 x 224), no reading or
decoding: the ceiling of a worker's hand-over alone. Each row runs in one persistent
worker; the rows alternate, ``--rounds`` times each, so a busy machine slows them alike.
The reused row is a measurement only: a worker that rewrites a buffer the training process
still holds would change its batch, so a loader needs a way to learn when a buffer is free.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

SHAPE = (8, 8, 3, 224, 224)  # batch 8 of 8 past frames
RING = 6  # more than the DataLoader keeps in flight for one worker (prefetch 2)


class Fresh(torch.utils.data.IterableDataset):
    """Each batch a new tensor: the worker moves it to fresh shared memory to send it."""

    def __init__(self, batches: int):
        self.batches = batches

    def __iter__(self):
        x = np.zeros(SHAPE, np.uint8)
        for _ in range(self.batches):
            yield {"images": torch.from_numpy(x.copy())}


class Reused(torch.utils.data.IterableDataset):
    """Each batch written into one of ``RING`` shared buffers made once."""

    def __init__(self, batches: int):
        self.batches = batches

    def __iter__(self):
        x = np.zeros(SHAPE, np.uint8)
        ring = [torch.empty(SHAPE, dtype=torch.uint8).share_memory_() for _ in range(RING)]
        for i in range(self.batches):
            ring[i % RING].numpy()[...] = x
            yield {"images": ring[i % RING]}


def rate(kind, batches: int) -> float:
    """Clips per second through one persistent worker, over two epochs after a warm-up."""
    loader = torch.utils.data.DataLoader(
        kind(batches), batch_size=None, num_workers=1, persistent_workers=True
    )
    rates = []
    for epoch in range(3):
        n, start = 0, time.perf_counter()
        for batch in loader:
            n += batch["images"].shape[0]
        if epoch:
            rates.append(n / (time.perf_counter() - start))
    return float(np.median(rates))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batches", type=int, default=50, help="batches per epoch (default 50)")
    ap.add_argument("--rounds", type=int, default=2, help="runs of each row (default 2)")
    a = ap.parse_args()
    torch.set_num_threads(1)
    got: dict[str, list[float]] = {"fresh": [], "reused": []}
    for _ in range(a.rounds):
        got["fresh"].append(rate(Fresh, a.batches))
        got["reused"].append(rate(Reused, a.batches))
    mb = np.prod(SHAPE) / 8 / 2**20
    print(f"hand-over of ready batches, {mb:.2f} MiB per clip, one worker")
    print("| batches in | clips/s (each round) | ratio |")
    print("|---|---|---|")
    base = np.median(got["fresh"])
    for name, label in (("fresh", "fresh shared memory"), ("reused", f"{RING} reused buffers")):
        cells = ", ".join(f"{r:.0f}" for r in got[name])
        print(f"| {label} | {cells} | {np.median(got[name]) / base:.2f}x |")


if __name__ == "__main__":
    main()
