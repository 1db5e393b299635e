"""PyTorch loaders for AND shards (needs the ``train`` extra: torch).

``ClipDataset`` is map-style (random access, any sampler). ``IterableClips`` is
shard-aware: it walks blocks of neighbouring clips, decodes each frame once per block,
shuffles deterministically from ``(seed, epoch)``, splits blocks across DataLoader
workers and distributed ranks, and resumes mid-epoch from ``state_dict()``.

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

import math
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset, IterableDataset, get_worker_info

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
    """Map-style dataset of clips (random access)."""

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


class IterableClips(IterableDataset):
    """Shard-aware iterable dataset: blocks of neighbouring clips, each frame decoded once."""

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
    ):
        self.index = ClipIndex(root, split, allow_unblurred)
        self.config = config or SampleConfig()
        self.block_clips, self.seed, self.shuffle = block_clips, seed, shuffle
        self.rank, self.world_size, self.even_ranks = rank, world_size, even_ranks
        self.epoch = 0
        self.skip = 0  # samples of this epoch already consumed (global order)

    def set_epoch(self, epoch: int) -> None:
        self.epoch, self.skip = int(epoch), 0

    def state_dict(self, samples_done: int) -> dict:
        """Resume point after ``samples_done`` samples of the current epoch."""
        return {"epoch": self.epoch, "seed": self.seed, "samples_done": int(samples_done)}

    def load_state_dict(self, state: dict) -> None:
        self.epoch, self.seed, self.skip = state["epoch"], state["seed"], state["samples_done"]

    def blocks(self) -> list[np.ndarray]:
        """This epoch's blocks (clip positions) in their global order."""
        order = np.lexsort((self.index.frame_rows[:, 0], self.index.shard))
        shards = self.index.shard[order]
        blocks = []
        for s in np.unique(shards):
            members = order[shards == s]
            blocks += [
                members[k : k + self.block_clips] for k in range(0, len(members), self.block_clips)
            ]
        if self.shuffle:
            rng = np.random.default_rng([self.seed, self.epoch])
            blocks = [blocks[j] for j in rng.permutation(len(blocks))]
            blocks = [
                b[np.random.default_rng([self.seed, self.epoch, 1 + k]).permutation(len(b))]
                for k, b in enumerate(blocks)
            ]
        return blocks

    def _world(self) -> tuple[int, int]:
        if self.rank is not None:
            return self.rank, self.world_size or 1
        if torch.distributed.is_available() and torch.distributed.is_initialized():
            return torch.distributed.get_rank(), torch.distributed.get_world_size()
        return 0, 1

    def assignment(self, rank: int, world: int, worker: int, workers: int):
        """``[(block, global offset of its first sample)]`` for one worker of one rank."""
        blocks = self.blocks()
        offsets = np.concatenate([[0], np.cumsum([len(b) for b in blocks])])
        slots = world * workers
        mine = [
            (b, int(offsets[j]))
            for j, b in enumerate(blocks)
            if j % slots == rank * workers + worker
        ]
        if self.even_ranks and world > 1:  # every rank the same number of samples
            per_rank = [
                sum(len(b) for j, b in enumerate(blocks) if (j % slots) // workers == r)
                for r in range(world)
            ]
            budget = min(per_rank)
            mine = self._trim_rank(blocks, slots, rank, workers, worker, budget, offsets)
        return mine

    @staticmethod
    def _trim_rank(blocks, slots, rank, workers, worker, budget, offsets):
        """Keep a rank's first ``budget`` samples (in global order), then take this worker's."""
        out, used = [], 0
        for j, b in enumerate(blocks):
            if (j % slots) // workers != rank:
                continue
            take = min(len(b), budget - used)
            if take <= 0:
                break
            if j % slots == rank * workers + worker:
                out.append((b[:take], int(offsets[j])))
            used += take
        return out

    def __len__(self) -> int:
        rank, world = self._world()
        return sum(len(b) for b, _ in self.assignment(rank, world, 0, 1))

    def __iter__(self):
        rank, world = self._world()
        info = get_worker_info()
        worker, workers = (info.id, info.num_workers) if info is not None else (0, 1)
        cache = FrameCache(
            self.index.ds,
            self.config,
            max_groups=max(4, math.ceil(self.block_clips / 16) + 2),
            allow_unblurred=self.index.allow_unblurred,
        )
        for block, offset in self.assignment(rank, world, worker, workers):
            for k, i in enumerate(block):
                if offset + k < self.skip:
                    continue
                yield make_sample(self.index, int(i), cache, self.config)
