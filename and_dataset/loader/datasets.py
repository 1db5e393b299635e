"""PyTorch loaders for AND shards (needs the ``train`` extra: torch).

``ClipDataset`` is map-style (random access, any sampler). ``IterableClips`` is
shard-aware: it walks blocks of neighbouring clips, decodes each frame once per block,
shuffles deterministically from ``(seed, epoch)``, gives each distributed rank, then
each DataLoader worker, a contiguous share (``and_dataset.loader.epoch_plan``), and resumes
exactly under torchdata's ``StatefulDataLoader`` (guarantees: docs/format.md).

A sample (dict):

    images        (T1, 3, S, S) uint8, or float32 normalised (ImageNet mean/std)
    K             (T1, 3, 3) float32 intrinsics of the resized frames
    past_poses    (T1, 4, 4) float32, canonical frame;  past_9d (T1, 9)
    future_poses  (T2, 4, 4);  future_9d (T2, 9);  goal (3,)
    t_ns          (T,) int64;  frame_indices (T,) int64
    clip_id, recording_id, location, split   (str)
    optional: points (P, 3) + points_mask (P,) canonical-frame crop;
              gaze (T1, 3) yaw, pitch, depth (NaN unknown), gaze_dir (T1, 3) unit
              direction to the gaze point in the upright camera, gaze_uv (T1, 2) its pixel
              in the resized frame (NaN unknown); future_images (T2, 3, S, S);
              depth (T1, S, S) float32 metres, z along the camera axis, 0 = no depth,
              resized like the frame but by nearest sampling (no blend of depth and none)
"""

from __future__ import annotations

import hashlib
import math
import operator
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset, IterableDataset, get_worker_info

from and_dataset.core.errors import AndError
from and_dataset.loader.config import SampleConfig, check_sample_config, is_integer
from and_dataset.loader.epoch_plan import epoch_blocks, share, worker_pieces
from and_dataset.loader.frame_cache import FrameCache
from and_dataset.loader.samples import ClipIndex, make_sample

__all__ = ["ClipDataset", "IterableClips"]


class ClipDataset(Dataset):
    """Map-style dataset of clips (random access): any sampler, e.g. ``DistributedSampler``.

    Picklable at any time (the frame cache is per process and is not pickled), so it
    works with spawned DataLoader workers.
    """

    def __init__(
        self,
        root: Path | str,
        split: str | None = None,
        config: SampleConfig | None = None,
        allow_unblurred: bool = False,
    ):
        self.index = ClipIndex(root, split, allow_unblurred)
        self.config = config or SampleConfig()
        check_sample_config(self.index.ds, self.config)
        self._cache = None

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, i: int) -> dict:
        i = clip_position(i, len(self.index))
        if self._cache is None:  # one per worker process, created there
            self._cache = FrameCache(
                self.index.ds, self.config, allow_unblurred=self.index.allow_unblurred
            )
        return make_sample(self.index, i, self._cache, self.config)

    def __getstate__(self) -> dict:
        return {**self.__dict__, "_cache": None}


class IterableClips(IterableDataset):
    """Shard-aware iterable dataset: blocks of neighbouring clips, each frame decoded once
    per block.

    ``rank``/``world_size`` (both or neither; default: torch.distributed's when the
    dataset is made, else 0 of 1) choose this rank's contiguous share of the epoch's
    order (``and_dataset.loader.epoch_plan``); DataLoader workers split that share, in whole
    batches when ``batch_size`` is the DataLoader's (a rank then yields exactly
    ``ceil(len / batch_size)`` batches). Resume: ``state_dict()``/``load_state_dict()``
    (the torchdata Stateful protocol) hold what this rank's worker consumed; with
    workers, use torchdata's ``StatefulDataLoader``, which keeps one state per worker.
    """

    def __init__(
        self,
        root: Path | str,
        split: str | None = None,
        config: SampleConfig | None = None,
        block_clips: int = 32,
        seed: int = 0,
        shuffle: bool = True,
        rank: int | None = None,
        world_size: int | None = None,
        even_ranks: bool = True,
        allow_unblurred: bool = False,
        batch_size: int = 1,
    ):
        if (rank is None) != (world_size is None):
            raise AndError(f"give both rank and world_size or neither (got {rank}, {world_size})")
        if rank is not None and not 0 <= rank < world_size:
            raise AndError(f"rank {rank} is not in 0..{world_size - 1}")
        if not all(is_integer(v) and v >= 1 for v in (block_clips, batch_size)):
            raise AndError(
                f"block_clips and batch_size must be integers >= 1: {block_clips!r}, {batch_size!r}"
            )
        if not is_integer(seed) or not 0 <= seed < 2**63:
            raise AndError(f"seed must be an integer in 0..2**63-1, got {seed!r}")
        self.index = ClipIndex(root, split, allow_unblurred)
        self.config = config or SampleConfig()
        check_sample_config(self.index.ds, self.config)
        self.block_clips, self.seed, self.shuffle = block_clips, seed, shuffle
        if rank is None:  # read here: spawned DataLoader workers have no process group
            rank, world_size = _distributed_rank()
        self.rank, self.world_size, self.even_ranks = rank, world_size, even_ranks
        self.batch_size = batch_size
        # Shared memory, so that set_epoch in the main process reaches persistent workers
        # and the main process knows when workers did the reading: [epoch, in_workers].
        self._shared = torch.zeros(2, dtype=torch.int64).share_memory_()
        self._skip = 0  # samples of this worker's share the next __iter__ skips (resume)
        self._at: dict | None = None  # the running iteration's position (see state_dict)
        self._clips_sha1 = hashlib.sha1("\n".join(self.index.clip_id).encode()).hexdigest()

    @property
    def epoch(self) -> int:
        return int(self._shared[0])

    def set_epoch(self, epoch: int) -> None:
        """Start epoch ``epoch`` from its beginning at the next ``iter()``."""
        self._shared[0] = _epoch(epoch, "epoch")
        self._skip, self._at = 0, None

    def _where(self) -> dict:
        rank, world = self.rank, self.world_size
        info = get_worker_info()
        worker, workers = (info.id, info.num_workers) if info is not None else (0, 1)
        return {
            "version": 1,
            "clips_sha1": self._clips_sha1,
            "seed": self.seed,
            "shuffle": self.shuffle,
            "block_clips": self.block_clips,
            "even_ranks": self.even_ranks,
            "batch_size": self.batch_size,
            "rank": rank,
            "world_size": world,
            "worker": worker,
            "workers": workers,
        }

    def state_dict(self) -> dict:
        """This worker's (or the in-process iteration's) position: epoch and samples done."""
        if get_worker_info() is None and int(self._shared[1]):
            raise AndError(
                "this IterableClips was read by DataLoader workers: take the resume state "
                "from torchdata's StatefulDataLoader.state_dict(), not from the dataset"
            )
        if self._at is not None:
            return dict(self._at)
        return {**self._where(), "epoch": self.epoch, "samples_done": self._skip}

    def load_state_dict(self, state: dict) -> None:
        """Resume where ``state`` stopped; raises if it was saved by another setup."""
        if not isinstance(state, dict) or not {"epoch", "samples_done"} <= state.keys():
            raise AndError("not an IterableClips state: it needs epoch and samples_done")
        here = self._where()
        for key, value in here.items():
            if state.get(key) != value:
                raise AndError(
                    f"loader state was saved with {key}={state.get(key)!r}, "
                    f"this loader has {key}={value!r}"
                )
        epoch = _epoch(state["epoch"], "loader state's epoch")
        done = state["samples_done"]
        if not is_integer(done):
            raise AndError(f"loader state's samples_done must be an integer, got {done!r}")
        n = sum(len(p) for p in self.pieces(epoch, **_slot(here)))
        if not 0 <= done <= n:
            raise AndError(f"loader state has {done} samples done of {n}")
        self._shared[0] = epoch
        self._skip, self._at = int(done), None

    def pieces(
        self, epoch: int, rank: int, world_size: int, worker: int = 0, workers: int = 1
    ) -> list[np.ndarray]:
        """Clip positions one worker of one rank reads in ``epoch``, in order."""
        blocks = epoch_blocks(
            self.index.shard,
            self.index.frame_rows[:, 0],
            self.block_clips,
            self.seed,
            epoch,
            self.shuffle,
        )
        return worker_pieces(
            blocks, rank, world_size, worker, workers, self.even_ranks, self.batch_size
        )

    def __len__(self) -> int:
        """Samples this rank reads per epoch (all its workers together)."""
        start, stop = share(len(self.index), self.rank, self.world_size, self.even_ranks)
        return stop - start

    def __iter__(self):
        here = self._where()
        self._shared[1] = int(get_worker_info() is not None)
        pieces = self.pieces(self.epoch, **_slot(here))
        skip, self._skip = self._skip, 0
        self._at = {**here, "epoch": self.epoch, "samples_done": skip}
        return self._samples(pieces, skip, self._at)

    def _samples(self, pieces: list[np.ndarray], skip: int, at: dict):
        cache = FrameCache(
            self.index.ds,
            self.config,
            max_groups=max(4, math.ceil(self.block_clips / 16) + 2),
            allow_unblurred=self.index.allow_unblurred,
        )
        order = np.concatenate(pieces) if pieces else np.zeros(0, np.int64)
        for i in order[skip:].tolist():
            sample = make_sample(self.index, i, cache, self.config)
            at["samples_done"] += 1
            yield sample


def clip_position(i, n: int) -> int:
    """Index ``i`` of ``n`` clips as a position: an integer (Python, numpy or a one-element
    integer tensor), negative from the end; a float, string, bool or slice is refused, not
    cast (``int(1.5)`` would quietly give clip 1)."""
    if isinstance(i, slice):
        raise TypeError(
            f"clip index must be an integer, not a slice ({i}): take a range of clips with "
            "torch.utils.data.Subset(dataset, range(...))"
        )
    boolean = isinstance(i, (bool, np.bool_)) or (
        isinstance(i, torch.Tensor) and i.dtype == torch.bool
    )
    try:
        pos = None if boolean else operator.index(i)
    except TypeError:
        pos = None
    if pos is None:
        shown = repr(i)
        shown = f" ({shown})" if len(shown) <= 40 and shown.isprintable() else ""
        raise TypeError(f"clip index must be an integer, not {type(i).__name__}{shown}")
    if not -n <= pos < n:
        raise IndexError(f"clip index {pos} is out of range: the dataset has {n} clips")
    return pos + n if pos < 0 else pos


def _epoch(value, name: str) -> int:
    """An epoch number: an integer the shared epoch counter (int64) holds, >= 0."""
    if not is_integer(value) or not 0 <= value < 2**63:
        raise AndError(f"{name} must be an integer in 0..2**63-1, got {value!r}")
    return int(value)


def _distributed_rank() -> tuple[int, int]:
    if torch.distributed.is_available() and torch.distributed.is_initialized():
        return torch.distributed.get_rank(), torch.distributed.get_world_size()
    return 0, 1


def _slot(where: dict) -> dict:
    keys = ("rank", "world_size", "worker", "workers")
    return {k: where[k] for k in keys}
