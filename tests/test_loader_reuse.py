"""ClipLoader: workers collate into reused shared buffers; the batches are DataLoader's own,
a batch is never rewritten while it is the one handed out, and epochs cut short go on."""

from __future__ import annotations

import threading
import time
from types import SimpleNamespace

import pytest

torch = pytest.importorskip("torch")

from torch.utils.data import DataLoader  # noqa: E402

from and_dataset.loader import ClipLoader, IterableClips  # noqa: E402
from and_dataset.loader import reuse as reuse_module  # noqa: E402

BATCH = 8


def _clips(dataset) -> IterableClips:
    return IterableClips(dataset, allow_unblurred=True, seed=0, batch_size=BATCH)


def _assert_same(got: list[dict], want: list[dict]) -> None:
    assert len(got) == len(want)
    for g, w in zip(got, want, strict=True):
        assert g.keys() == w.keys()
        for key, value in w.items():
            if isinstance(value, torch.Tensor):
                assert g[key].dtype == value.dtype and torch.equal(g[key], value), key
            else:
                assert g[key] == value, key


@pytest.mark.parametrize("workers,persistent", [(1, True), (2, False), (2, True)])
def test_batches_are_dataloaders_own_over_epochs(synthetic_dataset, workers, persistent):
    it = _clips(synthetic_dataset)
    loader = ClipLoader(it, batch_size=BATCH, num_workers=workers, persistent_workers=persistent)
    for epoch in (0, 1):
        it.set_epoch(epoch)
        want = list(DataLoader(it, batch_size=BATCH, num_workers=workers))
        got = [
            {k: v.clone() if isinstance(v, torch.Tensor) else v for k, v in b.items()}
            for b in loader
        ]
        assert len(want) > 6 and want[-1]["images"].shape[0] < BATCH  # a last, short batch
        _assert_same(got, want)


def test_in_process_it_is_a_plain_dataloader(synthetic_dataset):
    it = _clips(synthetic_dataset)
    _assert_same(list(ClipLoader(it, batch_size=BATCH)), list(DataLoader(it, batch_size=BATCH)))


def test_the_batch_handed_out_stays_intact_while_the_worker_runs_ahead(synthetic_dataset):
    it = _clips(synthetic_dataset)
    want = list(DataLoader(it, batch_size=BATCH, num_workers=1))
    # 2 slots for 2 batches in flight: the worker may fill the held batch's slot next
    loader = ClipLoader(it, batch_size=BATCH, num_workers=1, slots=2, timeout=60)
    kept = []
    for i, batch in enumerate(loader):
        time.sleep(0.05)  # the worker fills every slot it may meanwhile
        assert torch.equal(batch["images"], want[i]["images"]), i
        kept.append(batch["images"])
        if i == 2:  # the contract's other half: kept past the next one, a batch is reused
            assert torch.equal(kept[0], want[2]["images"])  # 2 slots: batch 2 is in 0's
            assert not torch.equal(want[0]["images"], want[2]["images"])


def test_a_worker_waits_while_its_slot_is_held(synthetic_dataset, monkeypatch):
    it = _clips(synthetic_dataset)
    samples = [s for _, s in zip(range(BATCH), it, strict=False)]
    flags = torch.zeros(1, 2, dtype=torch.int64)
    collate = reuse_module.RingCollate(flags)
    monkeypatch.setattr(reuse_module, "get_worker_info", lambda: SimpleNamespace(id=0))
    first = collate(samples)
    assert first[reuse_module.SLOT_KEY].tolist() == [0, 0] and flags.tolist() == [[1, 0]]
    collate(samples)  # slot 1
    done = threading.Event()
    worker = threading.Thread(target=lambda: (collate(samples), done.set()))
    worker.start()
    assert not done.wait(0.3)  # slot 0 is held: the third batch waits
    flags[0, 0] = 0  # the loader hands slot 0 back
    assert done.wait(10)
    worker.join()
    assert flags.tolist() == [[1, 1]]


def test_an_epoch_cut_short_and_the_next_one(synthetic_dataset):
    it = _clips(synthetic_dataset)
    loader = ClipLoader(
        it, batch_size=BATCH, num_workers=1, persistent_workers=True, slots=2, timeout=60
    )
    for _ in zip(range(2), loader, strict=False):  # the worker is left with slots in flight
        pass
    it.set_epoch(1)
    want = list(DataLoader(it, batch_size=BATCH, num_workers=1))
    got = [
        {k: v.clone() if isinstance(v, torch.Tensor) else v for k, v in b.items()} for b in loader
    ]
    _assert_same(got, want)


def test_its_own_collate_only():
    with pytest.raises(TypeError, match="no collate_fn"):
        ClipLoader([], collate_fn=list)
    with pytest.raises(ValueError, match="at least 1"):
        ClipLoader([], num_workers=1, slots=0)
