"""IterableClips across ranks and workers: every clip once per epoch, exact resume.

Ranks are simulated in one process (explicit ``rank``/``world_size``); workers are real
DataLoader worker processes under torchdata's ``StatefulDataLoader``. Clip ids are
checked against the clips tables read with pyarrow; resumed samples against the
uninterrupted run.
"""

from __future__ import annotations

import json
import pickle

import numpy as np
import pyarrow.parquet as pq
import pytest

torch = pytest.importorskip("torch")
stateful = pytest.importorskip("torchdata.stateful_dataloader")

from and_dataset.core.errors import AndError  # noqa: E402
from and_dataset.loader import ClipDataset, IterableClips, SampleConfig  # noqa: E402

pytestmark = pytest.mark.filterwarnings("ignore:'set_vital' is deprecated")
StatefulDataLoader = stateful.StatefulDataLoader
StatefulDistributedSampler = pytest.importorskip(
    "torchdata.stateful_dataloader.sampler"
).StatefulDistributedSampler
CFG = SampleConfig(image_size=32, gaze=True)
BATCH = 3


@pytest.fixture(scope="module")
def all_ids(synthetic_dataset) -> list[str]:
    """Every clip id of the dataset, straight from its clips tables."""
    files = sorted((synthetic_dataset / "shards").glob("*.clips.parquet"))
    return [c for f in files for c in pq.read_table(f, columns=["clip_id"])["clip_id"].to_pylist()]


def make(ds, rank, world, **kw):
    kw = {"block_clips": 4, "seed": 11, "even_ranks": False, **kw}
    return IterableClips(ds, config=CFG, rank=rank, world_size=world, allow_unblurred=True, **kw)


def loader(dataset, workers, **kw):
    return StatefulDataLoader(dataset, batch_size=BATCH, num_workers=workers, **kw)


def run(ld, stop=None):
    """Batches of ``ld`` (all, or the first ``stop``) and the loader state after them."""
    out = []
    for batch in ld:
        out.append(batch)
        if stop is not None and len(out) == stop:
            break
    return out, ld.state_dict()


def clip_ids(batches) -> list[str]:
    return [c for b in batches for c in b["clip_id"]]


def same_batches(a, b) -> bool:
    if len(a) != len(b):
        return False
    for x, y in zip(a, b, strict=True):
        if x.keys() != y.keys():
            return False
        for k in x:
            v, w = x[k], y[k]
            ok = torch.equal(v, w) if torch.is_tensor(v) else v == w
            if not ok:  # NaN gaze of frames without gaze compares unequal: compare bytes
                ok = torch.is_tensor(v) and v.numpy().tobytes() == w.numpy().tobytes()
            if not ok:
                return False
    return True


def resumed_in_pieces(ds, rank, world, workers, epoch, stops, even):
    """One epoch of one rank, stopped after each of ``stops`` batches and resumed anew."""
    got, state = [], None
    for stop in [*stops, None]:
        it = make(ds, rank, world, even_ranks=even)  # fresh (epoch 0): the state decides
        ld = loader(it, workers)
        if state is None:
            it.set_epoch(epoch)
        else:
            ld.load_state_dict(json.loads(json.dumps(state)))  # plain JSON-able types
        part, state = run(ld, stop)
        got += part
    return got


@pytest.mark.parametrize("even", [False, True])
@pytest.mark.parametrize("workers", [0, 1, 2])
@pytest.mark.parametrize("world", [1, 2, 3])
def test_ranks_workers_stop_and_resume(synthetic_dataset, all_ids, world, workers, even):
    """Each rank stopped twice at random batches and resumed in a new loader: the same
    batches as the uninterrupted run; every clip once per epoch, or with ``even_ranks``
    100 // world per rank (the issue's 3 ranks x 2 workers read 60 of 100, now 99)."""
    rng = np.random.default_rng(100 * world + 10 * workers + even)
    per_rank = []
    for rank in range(world):
        it = make(synthetic_dataset, rank, world, even_ranks=even)
        it.set_epoch(2)
        full, _ = run(loader(it, workers))
        stops = sorted(rng.choice(np.arange(1, len(full)), size=2, replace=False).tolist())
        stops = [stops[0], stops[1] - stops[0]]  # batches per interrupted piece
        again = resumed_in_pieces(synthetic_dataset, rank, world, workers, 2, stops, even)
        assert same_batches(again, full), (rank, stops)  # same order, same content
        ids = clip_ids(full)
        assert len(ids) == len(it) and len(set(ids)) == len(ids)
        per_rank.append(ids)
    everything = [c for ids in per_rank for c in ids]
    assert len(set(everything)) == len(everything) and len(all_ids) == 100
    if even:
        assert [len(ids) for ids in per_rank] == [100 // world] * world
        assert set(everything) <= set(all_ids)
    else:
        assert sorted(everything) == sorted(all_ids)
        assert max(map(len, per_rank)) - min(map(len, per_rank)) <= 1


def test_in_process_resume_without_a_dataloader(synthetic_dataset):
    it = make(synthetic_dataset, 1, 2)
    it.set_epoch(3)
    full = [s["clip_id"] for s in it]
    for stop in (0, 7, len(full)):
        first = make(synthetic_dataset, 1, 2)
        first.set_epoch(3)
        stream = iter(first)
        head = [next(stream)["clip_id"] for _ in range(stop)]
        state = first.state_dict()
        assert state["epoch"] == 3 and state["samples_done"] == stop
        rest = make(synthetic_dataset, 1, 2)
        rest.load_state_dict(state)
        assert head + [s["clip_id"] for s in rest] == full
        rest.set_epoch(4)  # the next epoch starts from its beginning
        assert len([s["clip_id"] for s in rest]) == len(full)


def test_set_epoch_reaches_persistent_workers(synthetic_dataset, all_ids):
    """Epoch 1 in persistent workers is epoch 1, not a replay of epoch 0."""
    it = make(synthetic_dataset, 0, 1)
    ld = loader(it, 2, persistent_workers=True)
    epochs = []
    for e in range(2):
        it.set_epoch(e)
        epochs.append(clip_ids(run(ld)[0]))
    fresh = make(synthetic_dataset, 0, 1)
    fresh.set_epoch(1)
    assert epochs[1] == clip_ids(run(loader(fresh, 2))[0])
    assert epochs[0] != epochs[1] and sorted(epochs[1]) == sorted(all_ids)


@pytest.mark.parametrize("workers", [0, 2])
def test_next_epoch_after_a_resumed_one_is_whole(synthetic_dataset, all_ids, workers):
    it = make(synthetic_dataset, 0, 1)
    ld = loader(it, workers)
    it.set_epoch(5)
    _, state = run(ld, stop=4)
    it2 = make(synthetic_dataset, 0, 1)
    ld2 = loader(it2, workers)
    ld2.load_state_dict(state)
    rest = clip_ids(run(ld2)[0])
    assert len(rest) == 100 - 4 * BATCH
    it2.set_epoch(6)
    assert sorted(clip_ids(run(ld2)[0])) == sorted(all_ids)


def test_state_of_another_setup_is_refused(synthetic_dataset):
    state = make(synthetic_dataset, 0, 2).state_dict()
    with pytest.raises(AndError, match="rank=0, this loader has rank=1"):
        make(synthetic_dataset, 1, 2).load_state_dict(state)
    with pytest.raises(AndError, match="seed=11, this loader has seed=12"):
        make(synthetic_dataset, 0, 2, seed=12).load_state_dict(state)
    with pytest.raises(AndError, match="samples done of 50"):
        make(synthetic_dataset, 0, 2).load_state_dict({**state, "samples_done": 51})
    with pytest.raises(AndError, match="world_size=2, this loader has world_size=3"):
        make(synthetic_dataset, 0, 3).load_state_dict(state)
    with pytest.raises(AndError, match="both rank and world_size"):
        IterableClips(synthetic_dataset, rank=0, allow_unblurred=True)
    _, two_workers = run(loader(make(synthetic_dataset, 0, 1), 2), stop=2)
    other = loader(make(synthetic_dataset, 0, 1), 1)
    other.load_state_dict(two_workers)
    with pytest.raises(AndError, match="workers=2, this loader has workers=1"):
        next(iter(other))  # raised in the worker, re-raised here


def test_clip_dataset_with_distributed_samplers(synthetic_dataset, all_ids):
    """Map-style clips under DistributedSampler, and torchdata's stateful one resumes."""
    from torch.utils.data import DataLoader, DistributedSampler

    ds = ClipDataset(synthetic_dataset, config=CFG, allow_unblurred=True)
    first = ds[5]  # opens the frame cache (parquet files) in this process
    clone = pickle.loads(pickle.dumps(ds))  # as spawned workers get it: without the cache
    assert same_batches([clone[5]], [first])
    seen = []
    for rank in range(3):
        sampler = DistributedSampler(ds, num_replicas=3, rank=rank, seed=4, drop_last=True)
        sampler.set_epoch(1)
        seen += clip_ids(DataLoader(ds, BATCH, sampler=sampler, num_workers=2))
    assert len(seen) == len(set(seen)) == 99 and set(seen) <= set(all_ids)

    def sampled(rank, state=None, stop=None):
        sampler = StatefulDistributedSampler(ds, num_replicas=2, rank=rank, seed=4)
        ld = StatefulDataLoader(ds, BATCH, sampler=sampler, num_workers=2)
        if state is not None:
            ld.load_state_dict(state)
        return run(ld, stop)

    for rank in range(2):
        full, _ = sampled(rank)
        head, state = sampled(rank, stop=5)
        assert same_batches(head + sampled(rank, state)[0], full)


@pytest.mark.parametrize("world,workers", [(1, 2), (3, 2)])
def test_whole_batches_per_worker(synthetic_dataset, world, workers):
    """With the DataLoader's batch size, a rank yields ceil(n / B) batches, one short."""
    for rank in range(world):
        it = make(synthetic_dataset, rank, world, batch_size=BATCH)
        ld = loader(it, workers)
        sizes = [len(b["clip_id"]) for b in run(ld)[0]]
        assert len(sizes) == len(ld) == -(-len(it) // BATCH)
        assert sum(sizes) == len(it) and all(s == BATCH for s in sizes[:-1])


def test_dataset_state_after_worker_reading_is_refused(synthetic_dataset):
    it = make(synthetic_dataset, 0, 1)
    assert len(clip_ids(torch.utils.data.DataLoader(it, batch_size=BATCH, num_workers=2))) == 100
    with pytest.raises(AndError, match="read by DataLoader workers"):
        it.state_dict()
    list(it)  # read in this process again: its own state is valid
    assert it.state_dict()["samples_done"] == 100
