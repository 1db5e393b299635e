"""The epoch plan over many sizes: ranks and workers read every clip once, shares even."""

from __future__ import annotations

import numpy as np
import pytest

from and_dataset.loader.epoch_plan import epoch_blocks, worker_pieces


def _blocks(rng, n_shards: int, block: int, seed: int, epoch: int):
    sizes = rng.integers(0, 40, n_shards)
    shard = np.repeat(np.arange(n_shards), sizes)
    first_row = rng.permutation(len(shard))  # any order inside a shard
    return shard, first_row, epoch_blocks(shard, first_row, block, seed, epoch, True)


@pytest.mark.parametrize("trial", range(40))
def test_every_clip_once_and_shares_within_one(trial):
    rng = np.random.default_rng(trial)
    shard, first_row, blocks = _blocks(rng, int(rng.integers(1, 7)), int(rng.integers(1, 9)), 3, 1)
    n = len(shard)
    world, workers = int(rng.integers(1, 9)), int(rng.integers(1, 5))
    batch = int(rng.integers(1, 6))
    for even in (False, True):
        ranks = []
        for r in range(world):
            per_worker = [
                np.concatenate(worker_pieces(blocks, r, world, w, workers, even, batch) or [[]])
                for w in range(workers)
            ]
            sizes = [len(p) for p in per_worker]
            # workers of a rank: whole batches, at most one batch apart, one short batch
            assert sum(-(-s // batch) for s in sizes) == -(-sum(sizes) // batch)
            assert max(sizes) - min(sizes) <= batch
            ranks.append(np.concatenate(per_worker).astype(int))
        used = np.concatenate(ranks)
        assert len(np.unique(used)) == len(used)
        lengths = [len(x) for x in ranks]
        if even:
            assert lengths == [n // world] * world
        else:
            assert sorted(used.tolist()) == list(range(n))
            assert max(lengths) - min(lengths) <= 1


def test_blocks_are_neighbours_of_one_shard_and_shuffle_with_the_epoch():
    rng = np.random.default_rng(0)
    shard, first_row, blocks = _blocks(rng, 5, 4, seed=9, epoch=0)
    for b in blocks:
        assert len(set(shard[b])) == 1 and len(b) <= 4
        rows = np.sort(first_row[b])
        same = np.sort(first_row[shard == shard[b[0]]])
        start = np.searchsorted(same, rows[0])
        assert np.array_equal(rows, same[start : start + len(b)])  # consecutive in the shard
    again = epoch_blocks(shard, first_row, 4, 9, 0, True)
    other = epoch_blocks(shard, first_row, 4, 9, 1, True)
    assert all(np.array_equal(a, b) for a, b in zip(blocks, again, strict=True))
    assert not all(np.array_equal(a, b) for a, b in zip(blocks, other, strict=False))
