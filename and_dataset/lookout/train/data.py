"""Training data: the loader's clips (or cached features), each rank its share, in an
order fixed by ``(seed, epoch)`` so a run resumes at the exact next batch.

The one place that adapts the loader (``and_dataset.loader.datasets``) to the trainer.
"""

from __future__ import annotations

import functools
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, DistributedSampler, Sampler

from and_dataset.core.errors import InputError
from and_dataset.core.interrupts import ignore_sigint
from and_dataset.loader import ClipDataset, ClipLoader
from and_dataset.loader.config import SampleConfig
from and_dataset.loader.frame_cache import FrameCache
from and_dataset.loader.samples import (  # points_crop: the loader's own crop
    ClipIndex,
    check_frame_references,
    points_crop,
)
from and_dataset.lookout.train.cache import FeatureCache

# The keys a training sample carries to the model and the loss.
MODEL_KEYS = ("K", "past_poses", "future_9d", "goal", "points", "points_mask", "depth")


def sample_config(model_cfg, train_cfg=None, points: int | None = None) -> SampleConfig:
    """The loader's options for a model: normalised frames at its size, the point crop
    when it takes occupancy, the past frames' depth maps when it takes depth."""
    if points is None:
        points = train_cfg.points
    points = points if getattr(model_cfg, "occupancy", False) else 0
    return SampleConfig(
        image_size=model_cfg.image_size,
        normalize=True,
        points=points,
        depth=bool(getattr(model_cfg, "depth", False)),
    )


def check_stored_depth(root: Path | str, model_cfg, who: str = "the model") -> None:
    """A depth model (``model.depth``) on a dataset that stores no depth, said in the
    model's own key (the loader's own check names ``SampleConfig(depth=True)``)."""
    from and_dataset.shards.meta import info_problems
    from and_dataset.shards.reader import AndDataset

    info = AndDataset(root).info
    if not getattr(model_cfg, "depth", False) or info_problems(info):  # the loader names it
        return
    if not int((info.get("depth") or {}).get("frames", 0)):
        raise InputError(
            f"the dataset stores no depth, which {who} takes (model.depth = true); use a "
            "dataset of recordings with depth (import-release, synth), or train with "
            "--set model.depth=false",
            root,
        )


def check_clip_lengths(index: ClipIndex, model_cfg, root: Path | str) -> None:
    """The dataset's clips must have the model's T1 past and T2 future frames."""
    T1, T2 = index.past, index.T - index.past
    if (T1, T2) != (model_cfg.T1, model_cfg.T2):
        raise InputError(
            f"clips have {T1} past + {T2} future frames, the model takes "
            f"{model_cfg.T1} + {model_cfg.T2} (set model.T1 / model.T2)",
            root,
        )


class CachedClips(Dataset):
    """Clips with ``feats`` (T1, C, h, w) from the feature cache in place of ``images``."""

    def __init__(
        self,
        root: Path | str,
        split: str,
        cache_dir: Path,
        feature_id: str,
        cfg: SampleConfig,
        allow_unblurred: bool = False,
    ):
        self.clips = ClipDataset(root, split, cfg, allow_unblurred)
        self.index = self.clips.index
        self.cache = FeatureCache(cache_dir, self.index.ds, feature_id, cfg.image_size)
        check_frame_references(self.index)  # the features are per frame row, read unchecked
        self._points = None

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, i: int) -> dict:
        ix, T1 = self.index, self.index.past
        feats, K = self.cache.frames(int(ix.shard[i]), ix.frame_rows[i, :T1])
        P = ix.canon_T_camera[i]
        sample = {
            "feats": torch.from_numpy(feats.astype(np.float32)),
            "K": torch.from_numpy(np.ascontiguousarray(K)),
            "past_poses": torch.from_numpy(P[:T1]),
            "future_9d": torch.from_numpy(ix.poses_9d[i, T1:]),
            "goal": torch.from_numpy(ix.goal[i]),
            "clip_id": ix.clip_id[i],
        }
        if getattr(self.clips.config, "depth", False):
            # the loader's depth maps; its sample decodes the frames too (images unused)
            sample["depth"] = self.clips[i]["depth"]
        if self.clips.config.points > 0:
            if self._points is None:  # holds point clouds only; no frame is decoded
                self._points = FrameCache(ix.ds, self.clips.config)
            sample["points"], sample["points_mask"] = points_crop(
                ix, i, self._points, self.clips.config
            )
        return sample


def open_split(root, split: str, model_cfg, train_cfg, cache_dir=None, feature_id=None):
    """The clips of one split, from the cache when ``cache_dir`` is given; None if empty."""
    cfg = sample_config(model_cfg, train_cfg)
    check_stored_depth(root, model_cfg)
    if cache_dir is not None:
        ds = CachedClips(root, split, cache_dir, feature_id, cfg, train_cfg.allow_unblurred)
    else:
        ds = ClipDataset(root, split, cfg, train_cfg.allow_unblurred)
    check_clip_lengths(ds.index, model_cfg, root)
    return ds if len(ds) else None


class EpochSampler(Sampler[int]):
    """This rank's indices of one epoch (``DistributedSampler``: shuffled by seed + epoch,
    every rank the same count), cut to whole batches, from batch ``skip`` on (resume)."""

    def __init__(self, n: int, batch_size: int, rank: int, world: int, seed: int):
        self.inner = DistributedSampler(
            range(n), num_replicas=world, rank=rank, shuffle=True, seed=seed, drop_last=True
        )
        self.batch_size = batch_size
        self.batches = len(self.inner) // batch_size
        self.skip = 0
        if self.batches == 0:
            raise InputError(
                f"{n} training clips give no batch of {batch_size} per rank on {world} rank(s); "
                f"pass a smaller --set train.batch_size"
            )

    def set_position(self, epoch: int, skip: int) -> None:
        self.inner.set_epoch(epoch)
        self.skip = skip

    def __iter__(self) -> Iterator[int]:
        order = list(self.inner)[: self.batches * self.batch_size]
        return iter(order[self.skip * self.batch_size :])

    def __len__(self) -> int:
        return (self.batches - self.skip) * self.batch_size


@dataclass
class Position:
    """Where the data stream stands: epoch and batches of it already consumed."""

    epoch: int = 0
    batch: int = 0


def _loader(workers: int):
    """DataLoader's class and collate for ``workers``: with workers, ``ClipLoader`` (their
    batch buffers reused: each step is done with its batch before it takes the next)."""
    if workers > 0:
        return ClipLoader
    return functools.partial(DataLoader, collate_fn=_collate)


def _collate(samples: list[dict]) -> dict:
    out = {}
    for key in samples[0]:
        values = [s[key] for s in samples]
        out[key] = torch.stack(values) if isinstance(values[0], torch.Tensor) else values
    return out


class TrainStream:
    """Endless batches of the train split for this rank; ``position`` says where it is."""

    def __init__(
        self, dataset: Dataset, batch_size: int, rank: int, world: int, seed: int, workers: int
    ):
        self.sampler = EpochSampler(len(dataset), batch_size, rank, world, seed)
        self.loader = _loader(workers)(
            dataset,
            batch_size=batch_size,
            sampler=self.sampler,
            num_workers=workers,
            drop_last=True,
            # Its own generator: worker seeds never draw from the global RNG, so a
            # resumed run's RNG stream matches an uninterrupted one.
            generator=torch.Generator().manual_seed(seed),
            worker_init_fn=_worker_ignores_sigint,
        )
        self.position = Position()

    def __iter__(self) -> Iterator[dict]:
        while True:
            self.sampler.set_position(self.position.epoch, self.position.batch)
            for batch in self.loader:
                self.position.batch += 1  # counts the batch handed out
                yield batch
            self.position = Position(self.position.epoch + 1, 0)


def _worker_ignores_sigint(worker_id: int) -> None:
    """Ctrl-C reaches DataLoader workers too; fit alone stops (after its step)."""
    ignore_sigint()


def val_batches(
    dataset: Dataset, batch_size: int, rank: int, world: int, workers: int, limit: int = 0
):
    """This rank's share of a held-out split in order (every clip once across ranks)."""
    indices = list(range(rank, len(dataset), world))
    if limit:
        indices = indices[: limit * batch_size]
    return _loader(workers)(
        torch.utils.data.Subset(dataset, indices),
        batch_size=batch_size,
        num_workers=workers,
        generator=torch.Generator().manual_seed(0),  # leaves the global RNG alone
        worker_init_fn=_worker_ignores_sigint,
    )


def to_device(batch: dict, device: torch.device) -> dict:
    return {
        k: v.to(device, non_blocking=True) if isinstance(v, torch.Tensor) else v
        for k, v in batch.items()
    }
