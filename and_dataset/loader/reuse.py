"""``ClipLoader``: a DataLoader whose workers collate each batch into one of a few shared
buffers, reused batch after batch, instead of fresh shared memory for every batch.

What it saves: a batch of 8 clips is 9.2 MiB of uint8 pixels; in fresh shared memory every
4 KiB page of it is a page fault in the worker and again in the training process
(``bench/shm_handover.py``). Reused buffers are faulted in once.

The contract: **a batch is valid until the next one is asked for** (or a new epoch starts).
The loader then hands its buffer back to the worker that filled it, which may overwrite
it. Keep what must outlive the step with ``.clone()``; a training step that reads the
batch, or copies it to a GPU, before taking the next one needs nothing.

How a worker knows a buffer is free: a shared table of flags (worker x slot), made in the
training process before any worker starts, so forked and spawned workers see the same
memory. A worker marks a slot taken when it fills it and waits while its next slot is
still taken; the loader clears a slot when the batch in it is done with. With
``prefetch_factor`` batches in flight per worker and one held by the training loop,
``prefetch_factor + 2`` slots (the default) mean a worker never waits in a plain loop;
fewer are safe too, but hold a worker back.
"""

from __future__ import annotations

import time

import torch
from torch.utils.data import DataLoader, get_worker_info
from torch.utils.data._utils.collate import default_collate

SLOT_KEY = "_buffer_slot"  # (worker, slot) of a batch's buffer; the loader removes it
WAIT_S = 0.0005  # a worker's poll while its next slot is held


class RingCollate:
    """Collate for ``ClipLoader``: a worker stacks each tensor key of its samples into its
    next free slot's buffers (made on first use, in the worker, in shared memory); keys
    that are not tensors of one shape and dtype are collated as PyTorch does."""

    def __init__(self, flags: torch.Tensor):
        self.flags = flags  # (workers, slots) int64 in shared memory: 1 while held
        self._buffers: list[dict[str, torch.Tensor]] = []
        self._next = 0

    def __call__(self, samples: list[dict]) -> dict:
        info = get_worker_info()
        if info is None:  # in the training process: nothing is handed over
            return default_collate(samples)
        slots = self.flags.shape[1]
        if not self._buffers:
            self._buffers = [{} for _ in range(slots)]
        slot, self._next = self._next, (self._next + 1) % slots
        flag = self.flags[info.id, slot]
        while int(flag):  # the training process still holds this slot's batch
            time.sleep(WAIT_S)
        flag.fill_(1)
        out = {}
        for key in samples[0]:
            values = [s[key] for s in samples]
            out[key] = self._stack(slot, key, values)
        out[SLOT_KEY] = torch.tensor([info.id, slot])
        return out

    def _stack(self, slot: int, key: str, values: list):
        first = values[0]
        same = isinstance(first, torch.Tensor) and all(
            isinstance(v, torch.Tensor) and v.shape == first.shape and v.dtype == first.dtype
            for v in values
        )
        if not same:
            return default_collate(values)
        shape = (len(values), *first.shape)
        buf = self._buffers[slot].get(key)
        fits = buf is not None and buf.dtype == first.dtype and buf.shape[1:] == first.shape
        if not fits or buf.shape[0] < len(values):  # new, other samples, or a larger batch
            buf = torch.empty(shape, dtype=first.dtype).share_memory_()
            self._buffers[slot][key] = buf
        view = buf[: len(values)]
        torch.stack(values, out=view)
        return view


class ClipLoader(DataLoader):
    """``torch.utils.data.DataLoader`` with reused batch buffers in its workers (see the
    module's contract: a batch is valid until the next is asked for). Takes DataLoader's
    arguments but ``collate_fn``; samples must be dicts (``IterableClips``, ``ClipDataset``).
    With ``num_workers=0`` it is a plain DataLoader."""

    def __init__(self, dataset, *args, slots: int | None = None, **kwargs):
        if "collate_fn" in kwargs:
            raise TypeError("ClipLoader collates into its own buffers: no collate_fn")
        workers = int(kwargs.get("num_workers", 0))
        prefetch = kwargs.get("prefetch_factor") or 2
        n = slots if slots is not None else prefetch + 2
        if n < 1:
            raise ValueError(f"slots must be at least 1, got {n}")
        self._flags = torch.zeros(max(workers, 1), n, dtype=torch.int64).share_memory_()
        collate = RingCollate(self._flags) if workers else None
        super().__init__(dataset, *args, collate_fn=collate, **kwargs)

    def __iter__(self):
        # A new epoch: every earlier batch is done with (those the old iterator still had
        # in flight included), so no worker waits on a slot while the iterator resets.
        self._flags.zero_()
        return _released(super().__iter__(), self._flags)


def _released(batches, flags: torch.Tensor):
    """The batches without their slot key; each one's slot is cleared when the next is asked
    for, before the worker is asked for more, and when the iteration ends or is dropped."""
    held = None
    try:
        while True:
            if held is not None:
                flags[held] = 0
                held = None
            try:
                batch = next(batches)
            except StopIteration:
                return
            except Exception:  # a worker's error: stop the workers now, not when the error's
                stop = getattr(batches, "_shutdown_workers", None)  # traceback is freed
                if stop is not None:  # (torch's shutdown then waits 5 s for each worker)
                    stop()
                raise
            slot = batch.pop(SLOT_KEY, None) if isinstance(batch, dict) else None
            if slot is not None:
                held = (int(slot[0]), int(slot[1]))
            yield batch
    finally:
        if held is not None:
            flags[held] = 0
