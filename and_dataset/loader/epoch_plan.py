"""Which clips each rank and DataLoader worker reads in an epoch, and in which order.

The epoch's order is a list of blocks (neighbouring clips of one shard), shuffled from
``(seed, epoch)``. Rank ``r`` of ``W`` takes a contiguous run of that order, cut at any
sample (not only at block boundaries), so ranks differ by at most one sample; with
``even`` every rank takes ``N // W`` and the last ``N mod W`` samples of the order are
left out. Inside a rank, worker ``w`` of ``k`` takes a contiguous run of the rank's share
the same way (in whole batches when given the batch size). Pure numpy, no torch.
"""

from __future__ import annotations

import numpy as np


def epoch_blocks(
    shard: np.ndarray, first_row: np.ndarray, block_clips: int, seed: int, epoch: int, shuffle: bool
) -> list[np.ndarray]:
    """Blocks of clip positions (at most ``block_clips`` neighbours of one shard), in order."""
    order = np.lexsort((first_row, shard))
    shards = shard[order]
    blocks = []
    for s in np.unique(shards):
        members = order[shards == s]
        blocks += [members[k : k + block_clips] for k in range(0, len(members), block_clips)]
    if shuffle:
        rng = np.random.default_rng([seed, epoch])
        blocks = [blocks[j] for j in rng.permutation(len(blocks))]
        blocks = [
            b[np.random.default_rng([seed, epoch, 1 + k]).permutation(len(b))]
            for k, b in enumerate(blocks)
        ]
    return blocks


def share(n: int, part: int, parts: int, even: bool = False) -> tuple[int, int]:
    """``[start, stop)`` of part ``part`` of ``parts`` contiguous parts of ``n`` items.

    Parts differ by at most one item; with ``even`` each has ``n // parts`` and the
    last ``n mod parts`` items belong to no part.
    """
    if not 0 <= part < parts:
        raise ValueError(f"part {part} is not in 0..{parts - 1}")  # callers check ranks
    if even:
        per = n // parts
        return part * per, (part + 1) * per
    return part * n // parts, (part + 1) * n // parts


def cut(blocks: list[np.ndarray], start: int, stop: int) -> list[np.ndarray]:
    """The pieces of ``blocks`` that cover samples ``[start, stop)`` of their concatenation."""
    pieces, pos = [], 0
    for b in blocks:
        lo, hi = max(start, pos), min(stop, pos + len(b))
        if lo < hi:
            pieces.append(b[lo - pos : hi - pos])
        pos += len(b)
    return pieces


def worker_pieces(
    blocks: list[np.ndarray],
    rank: int,
    world: int,
    worker: int,
    workers: int,
    even: bool,
    batch: int = 1,
) -> list[np.ndarray]:
    """The pieces of the epoch's blocks one worker of one rank reads, in its order.

    Workers' runs are cut at multiples of ``batch`` samples of the rank's share, so with
    ``batch`` = the DataLoader's batch size only the rank's last batch can be short.
    """
    n = sum(len(b) for b in blocks)
    r0, r1 = share(n, rank, world, even)
    b0, b1 = share(-(-(r1 - r0) // batch), worker, workers)
    return cut(blocks, r0 + b0 * batch, r0 + min(b1 * batch, r1 - r0))
