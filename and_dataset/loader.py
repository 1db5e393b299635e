"""PyTorch loaders for AND shards (needs the ``train`` extra: torch).

``ClipDataset`` is map-style (random access, any sampler). ``IterableClips`` is
shard-aware: it walks blocks of neighbouring clips, decodes each frame once per block,
shuffles deterministically from ``(seed, epoch)``, gives each distributed rank, then
each DataLoader worker, a contiguous share (``and_dataset.epoch_plan``), and resumes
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
              in the resized frame (NaN unknown); future_images (T2, 3, S, S)
"""

from __future__ import annotations

import hashlib
import math
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset, IterableDataset, get_worker_info

from and_dataset.epoch_plan import epoch_blocks, share, worker_pieces
from and_dataset.errors import AndError
from and_dataset.geometry.camera import Pinhole
from and_dataset.geometry.gaze import DEFAULT_DEPTH_M, gaze_in_camera
from and_dataset.geometry.se3 import inverse
from and_dataset.jpeg import decode_rgb
from and_dataset.shards.reader import AndDataset, fixed_to_numpy

IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], np.float32)
IMAGENET_STD = np.array([0.229, 0.224, 0.225], np.float32)


@dataclass(frozen=True)
class SampleConfig:
    image_size: int = 224
    normalize: bool = False  # False: uint8; True: float32 (x / 255 - mean) / std
    future_images: bool = False
    gaze: bool = False
    gaze_depth_m: float = DEFAULT_DEPTH_M  # gaze point depth where MPS has none (gaze_uv)
    points: int = 0  # > 0: a crop of up to this many points around the clip, canonical frame
    points_radius_m: float = 8.0
    points_height_m: tuple[float, float] = (-3.0, 2.0)  # canonical Y range kept


class ClipIndex:
    """Every clip's metadata (poses, frame rows) of a dataset, optionally one split.

    Privacy guard: a dataset holding frames without a blur record is refused unless
    ``allow_unblurred=True`` (and the frames themselves are checked as they are read).
    """

    def __init__(self, root: Path | str, split: str | None = None, allow_unblurred: bool = False):
        self.ds = AndDataset(root)
        self.allow_unblurred = allow_unblurred
        unblurred = int(self.ds.info["privacy"]["unblurred_frames"])
        if unblurred and not allow_unblurred:
            raise AndError(
                f"{self.ds.root}: {unblurred} frames have no blur record (built with "
                "--allow-unblurred); pass allow_unblurred=True to load them"
            )
        t = self.ds.clips(split)
        T = self.ds.T
        self.T, self.past = T, self.ds.past
        self.clip_id = t["clip_id"].to_pylist()
        self.recording_id = t["recording_id"].to_pylist()
        self.location = t["location"].to_pylist()
        self.split = t["split"].to_pylist()
        self.shard = t["shard"].to_numpy()
        self.frame_rows = fixed_to_numpy(t["frame_rows"], (T,))
        self.frame_indices = fixed_to_numpy(t["frame_indices"], (T,))
        self.t_ns = fixed_to_numpy(t["t_ns"], (T,))
        self.canon_T_camera = fixed_to_numpy(t["canon_T_camera"], (T, 4, 4)).astype(np.float32)
        self.poses_9d = fixed_to_numpy(t["poses_9d"], (T, 9))
        self.world_T_canon = fixed_to_numpy(t["world_T_canon"], (4, 4))
        self.goal = fixed_to_numpy(t["goal"], (3,)).astype(np.float32)

    def __len__(self) -> int:
        return len(self.clip_id)


class FrameCache:
    """Decoded, resized frames of recently read row groups of one shard's frames table."""

    def __init__(
        self, ds: AndDataset, cfg: SampleConfig, max_groups: int = 8, allow_unblurred: bool = False
    ):
        self.ds, self.cfg, self.max_groups = ds, cfg, max_groups
        self.allow_unblurred = allow_unblurred
        self._files: dict[int, object] = {}
        self._groups: OrderedDict = OrderedDict()
        self._points: dict[str, np.ndarray] = {}

    def _file(self, shard: int):
        if shard not in self._files:
            self._files[shard] = self.ds.open_parquet(
                self.ds.shards_by_number[shard].frames, "frames"
            )
        return self._files[shard]

    def frames(self, shard: int, rows: np.ndarray) -> dict[str, np.ndarray]:
        """Images (len(rows), S, S, 3) uint8 and K (len(rows), 3, 3) for frame rows."""
        pf = self._file(shard)
        size = pf.metadata.row_group(0).num_rows
        out_img, out_K, out_gaze = [], [], []
        for row in rows.tolist():
            g = row // size
            key = (shard, g)
            if key not in self._groups:
                self._groups[key] = self._decode_group(pf, g, shard)
                while len(self._groups) > self.max_groups:
                    self._groups.popitem(last=False)
            self._groups.move_to_end(key)
            img, K, gaze = self._groups[key]
            out_img.append(img[row - g * size])
            out_K.append(K[row - g * size])
            out_gaze.append(gaze[row - g * size])
        return {"images": np.stack(out_img), "K": np.stack(out_K), "gaze": np.stack(out_gaze)}

    def _decode_group(self, pf, g: int, shard: int):
        t = pf.read_row_group(
            g,
            columns=[
                "recording_id",
                "frame_index",
                "jpeg",
                "width",
                "height",
                "K",
                "blur_record",
                "gaze_yaw",
                "gaze_pitch",
                "gaze_depth_m",
            ],
        )
        if t["blur_record"].null_count and not self.allow_unblurred:
            raise AndError(f"shard row group {g} holds frames without a blur record")
        S = self.cfg.image_size
        K = fixed_to_numpy(t["K"], (3, 3))
        images = np.empty((t.num_rows, 3, S, S), np.uint8)  # stored CHW, ready to stack
        Ks = np.empty((t.num_rows, 3, 3), np.float32)
        widths, heights = t["width"].to_numpy(), t["height"].to_numpy()
        rids, fis = t["recording_id"].to_pylist(), t["frame_index"].to_pylist()
        for i, blob in enumerate(t["jpeg"].to_pylist()):
            where = f"{self.ds.shards_by_number[shard].frames}: {rids[i]} frame {fis[i]}"
            rgb, pin = decode_resized(blob, widths[i], heights[i], K[i], S, where)
            images[i] = rgb.transpose(2, 0, 1)
            Ks[i] = pin.K
        gaze = np.stack(
            [
                t[k].to_numpy(zero_copy_only=False)
                for k in ("gaze_yaw", "gaze_pitch", "gaze_depth_m")
            ],
            axis=1,
        )
        if self.cfg.gaze:  # N, 8: yaw, pitch, depth | direction (camera) | pixel
            gaze = np.concatenate([gaze, *self._gaze_in_image(pf, g, shard, gaze, Ks)], axis=1)
        return images, Ks, gaze.astype(np.float32)

    def _gaze_in_image(self, pf, g: int, shard: int, gaze: np.ndarray, Ks: np.ndarray):
        """Gaze direction in the upright camera (N, 3) and pixel of the resized frame (N, 2)."""
        if "camera_T_cpf" not in pf.schema_arrow.names:
            raise AndError(
                f"{self.ds.shards_by_number[shard].frames}: no camera_T_cpf (schema 1.0); "
                "segment the recordings again for gaze_dir and gaze_uv"
            )
        C = fixed_to_numpy(pf.read_row_group(g, columns=["camera_T_cpf"])["camera_T_cpf"], (4, 4))
        return gaze_in_camera(
            gaze[:, 0], gaze[:, 1], gaze[:, 2], C, Ks.astype(np.float64), self.cfg.gaze_depth_m
        )

    def points(self, recording_id: str) -> np.ndarray:
        if recording_id not in self._points:
            self._points[recording_id] = self.ds.points(recording_id).astype(np.float64)
        return self._points[recording_id]


def decode_resized(
    jpeg: bytes, width: int, height: int, K: np.ndarray, size: int, where: str | None = None
) -> tuple[np.ndarray, Pinhole]:
    """JPEG to (size, size, 3) RGB and the pinhole of that image.

    The decoder's DCT scaling (1/2, 1/4, 1/8) is used when the image stays at least
    ``size`` wide and divides evenly; intrinsics follow each resize with the half-pixel term.
    A corrupt or truncated JPEG raises ``InputError`` naming ``where``.
    """
    pin = Pinhole(int(width), int(height), K[0, 0], K[1, 1], K[0, 2], K[1, 2])
    reduce = 1
    for f in (8, 4, 2):
        if pin.width % f == 0 and pin.height % f == 0 and min(pin.width, pin.height) // f >= size:
            reduce = f
            break
    rgb = decode_rgb(jpeg, reduce, where)
    pin = pin.scaled(pin.width // reduce, pin.height // reduce) if reduce > 1 else pin
    if rgb.shape[:2] != (pin.height, pin.width):
        raise AndError(
            f"{where}: decoded frame is {rgb.shape[1]}x{rgb.shape[0]}, expected "
            f"{pin.width}x{pin.height}"
        )
    if (pin.width, pin.height) != (size, size):
        rgb = cv2.resize(rgb, (size, size), interpolation=cv2.INTER_AREA)
        pin = pin.scaled(size, size)
    return rgb, pin


def _to_chw(images: np.ndarray, normalize: bool) -> torch.Tensor:
    x = torch.from_numpy(np.ascontiguousarray(images))  # T, 3, S, S
    if not normalize:
        return x
    x = x.float() / 255.0
    mean = torch.from_numpy(IMAGENET_MEAN)[None, :, None, None]
    std = torch.from_numpy(IMAGENET_STD)[None, :, None, None]
    return (x - mean) / std


def make_sample(index: ClipIndex, i: int, cache: FrameCache, cfg: SampleConfig) -> dict:
    T1 = index.past
    rows = index.frame_rows[i]
    wanted = rows if cfg.future_images else rows[:T1]
    frames = cache.frames(int(index.shard[i]), wanted)
    P = index.canon_T_camera[i]
    sample = {
        "images": _to_chw(frames["images"][:T1], cfg.normalize),
        "K": torch.from_numpy(frames["K"][:T1]),
        "past_poses": torch.from_numpy(P[:T1]),
        "future_poses": torch.from_numpy(P[T1:]),
        "past_9d": torch.from_numpy(index.poses_9d[i, :T1]),
        "future_9d": torch.from_numpy(index.poses_9d[i, T1:]),
        "goal": torch.from_numpy(index.goal[i]),
        "t_ns": torch.from_numpy(index.t_ns[i]),
        "frame_indices": torch.from_numpy(index.frame_indices[i]),
        "clip_id": index.clip_id[i],
        "recording_id": index.recording_id[i],
        "location": index.location[i],
        "split": index.split[i],
    }
    if cfg.future_images:
        sample["future_images"] = _to_chw(frames["images"][T1:], cfg.normalize)
    if cfg.gaze:
        sample["gaze"] = torch.from_numpy(frames["gaze"][:T1, :3])
        sample["gaze_dir"] = torch.from_numpy(frames["gaze"][:T1, 3:6])
        sample["gaze_uv"] = torch.from_numpy(frames["gaze"][:T1, 6:8])
    if cfg.points > 0:
        sample["points"], sample["points_mask"] = _points_crop(index, i, cache, cfg)
    return sample


def _points_crop(index: ClipIndex, i: int, cache: FrameCache, cfg: SampleConfig):
    xyz_world = cache.points(index.recording_id[i])
    canon_T_world = inverse(index.world_T_canon[i])
    xyz = xyz_world @ canon_T_world[:3, :3].T + canon_T_world[:3, 3]
    keep = np.hypot(xyz[:, 0], xyz[:, 2]) <= cfg.points_radius_m
    keep &= (xyz[:, 1] >= cfg.points_height_m[0]) & (xyz[:, 1] <= cfg.points_height_m[1])
    xyz = xyz[keep]
    if len(xyz) > cfg.points:  # deterministic per clip
        seed = int.from_bytes(index.clip_id[i].encode()[-8:].ljust(8, b"\0"), "little")
        xyz = xyz[np.sort(np.random.default_rng(seed).choice(len(xyz), cfg.points, False))]
    out = np.zeros((cfg.points, 3), np.float32)
    mask = np.zeros(cfg.points, bool)
    out[: len(xyz)] = xyz
    mask[: len(xyz)] = True
    return torch.from_numpy(out), torch.from_numpy(mask)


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
        self._cache = None

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, i: int) -> dict:
        if self._cache is None:  # one per worker process, created there
            self._cache = FrameCache(
                self.index.ds, self.config, allow_unblurred=self.index.allow_unblurred
            )
        return make_sample(self.index, int(i), self._cache, self.config)

    def __getstate__(self) -> dict:
        return {**self.__dict__, "_cache": None}


class IterableClips(IterableDataset):
    """Shard-aware iterable dataset: blocks of neighbouring clips, each frame decoded once.

    ``rank``/``world_size`` (both or neither; default: torch.distributed's when the
    dataset is made, else 0 of 1) choose this rank's contiguous share of the epoch's
    order (``and_dataset.epoch_plan``); DataLoader workers split that share, in whole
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
        if block_clips < 1 or batch_size < 1:
            raise AndError(f"block_clips and batch_size must be >= 1: {block_clips}, {batch_size}")
        self.index = ClipIndex(root, split, allow_unblurred)
        self.config = config or SampleConfig()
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
        self._shared[0] = int(epoch)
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
        n = sum(len(p) for p in self.pieces(state["epoch"], **_slot(here)))
        if not 0 <= state["samples_done"] <= n:
            raise AndError(f"loader state has {state['samples_done']} samples done of {n}")
        self._shared[0] = int(state["epoch"])
        self._skip, self._at = int(state["samples_done"]), None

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


def _distributed_rank() -> tuple[int, int]:
    if torch.distributed.is_available() and torch.distributed.is_initialized():
        return torch.distributed.get_rank(), torch.distributed.get_world_size()
    return 0, 1


def _slot(where: dict) -> dict:
    keys = ("rank", "world_size", "worker", "workers")
    return {k: where[k] for k in keys}
