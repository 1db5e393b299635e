"""Shard frames as a model takes them: JPEG decoding with the decoder's DCT scaling, resizing
with the intrinsics that follow, CHW tensors (optionally ImageNet-normalised), and a cache
of decoded frames."""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass
from typing import TYPE_CHECKING

import cv2
import numpy as np
import pyarrow as pa
import torch

from and_dataset.core.depth_png import DEPTH_SHARD_COLUMN, decode_depth_png
from and_dataset.core.errors import AndError, InputError
from and_dataset.core.jpeg import decode_rgb
from and_dataset.geometry.camera import Pinhole
from and_dataset.geometry.gaze import gaze_in_camera
from and_dataset.shards.depth_frames import resize_depth
from and_dataset.shards.reader import (
    DAMAGED,
    AndDataset,
    check_blur_record,
    fixed_to_numpy,
    locate_row,
    read_row_group,
    row_group_starts,
)

if TYPE_CHECKING:
    from and_dataset.loader.config import SampleConfig

IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], np.float32)
IMAGENET_STD = np.array([0.229, 0.224, 0.225], np.float32)


def resized_pinhole(
    width: int, height: int, K: np.ndarray, size: int
) -> tuple[int, Pinhole, Pinhole]:
    """How ``decode_resized`` makes a ``size`` image of a ``width`` x ``height`` frame of
    intrinsics ``K``: the DCT reduction (1, 2, 4 or 8), the pinhole after it, and the
    pinhole of the ``size`` image (known before any pixel is decoded)."""
    pin = Pinhole(int(width), int(height), K[0, 0], K[1, 1], K[0, 2], K[1, 2])
    reduce = 1
    for f in (8, 4, 2):
        if pin.width % f == 0 and pin.height % f == 0 and min(pin.width, pin.height) // f >= size:
            reduce = f
            break
    decoded = pin.scaled(pin.width // reduce, pin.height // reduce) if reduce > 1 else pin
    final = (
        decoded if (decoded.width, decoded.height) == (size, size) else decoded.scaled(size, size)
    )
    return reduce, decoded, final


def decode_resized(
    jpeg: bytes, width: int, height: int, K: np.ndarray, size: int, where: str | None = None
) -> tuple[np.ndarray, Pinhole]:
    """JPEG to (size, size, 3) RGB and the pinhole of that image.

    The decoder's DCT scaling (1/2, 1/4, 1/8) is used when the image stays at least
    ``size`` wide and divides evenly; intrinsics follow each resize with the half-pixel term.
    A corrupt or truncated JPEG raises ``InputError`` naming ``where``.
    """
    reduce, pin, final = resized_pinhole(width, height, K, size)
    rgb = decode_rgb(jpeg, reduce, where)
    if rgb.shape[:2] != (pin.height, pin.width):
        raise AndError(
            f"{where}: decoded frame is {rgb.shape[1]}x{rgb.shape[0]}, expected "
            f"{pin.width}x{pin.height}"
        )
    if (pin.width, pin.height) != (size, size):
        rgb = cv2.resize(rgb, (size, size), interpolation=cv2.INTER_AREA)
    return rgb, final


def to_chw(images: np.ndarray, normalize: bool) -> torch.Tensor:
    """(T, 3, S, S) uint8 images as a tensor: as they are, or float32 ImageNet-normalised."""
    x = torch.from_numpy(np.ascontiguousarray(images))  # T, 3, S, S
    if not normalize:
        return x
    x = x.float() / 255.0
    mean = torch.from_numpy(IMAGENET_MEAN)[None, :, None, None]
    std = torch.from_numpy(IMAGENET_STD)[None, :, None, None]
    return (x - mean) / std


def check_frame(ids: tuple, i: int, row: int, clip: tuple, n: int, where) -> None:
    """Row ``i`` of a row group (``ids``: its recording ids, frame indices, t_ns) is frame
    ``n`` of ``clip`` (clip id, recording id, frame indices, t_ns), or it is refused: the
    clip's rows point into another frames table than the one it was built with."""
    rids, fis, tns = ids
    clip_id, rid, frame_indices, t_ns = clip
    if rids[i] == rid and fis[i] == frame_indices[n] and tns[i] == t_ns[n]:
        return
    got, want = (rids[i], fis[i], tns[i]), (rid, frame_indices[n], t_ns[n])
    raise not_the_clips_frame(row, got, clip_id, want, where)


def not_the_clips_frame(row: int, got: tuple, clip_id: str, want: tuple, where) -> InputError:
    """A frame row holding ``got`` (recording, frame index, t_ns) where clip ``clip_id``
    names ``want``: the frames table is not the one the clips were cut from."""
    return InputError(
        f"frame row {row} is {got[0]} frame {got[1]} (t_ns {got[2]}), but clip {clip_id} "
        f"names {want[0]} frame {want[1]} (t_ns {want[2]}) there: {DAMAGED}",
        where,
    )


GROUP_COLUMNS = (
    "recording_id",
    "frame_index",
    "t_ns",
    "jpeg",
    "width",
    "height",
    "K",
    "blur_record",
    "gaze_yaw",
    "gaze_pitch",
    "gaze_depth_m",
)


@dataclass
class _Group:
    """One row group's columns as read, with what follows from them without decoding:
    the intrinsics of the resized frames and the gaze; JPEG and depth stay encoded."""

    jpeg: pa.ChunkedArray
    records: list
    sizes: np.ndarray  # N, 2: width, height as stored
    stored_K: np.ndarray  # N, 3, 3 as stored
    K: np.ndarray  # N, 3, 3 float32, of the resized frames
    gaze: np.ndarray  # N, 3 (or 8 with cfg.gaze) float32
    ids: tuple  # recording ids, frame indices, t_ns
    depth: pa.ChunkedArray | None


def _recent(cache: OrderedDict, key, limit: int, make):
    """``cache[key]``, made by ``make()`` when missing; the ``limit`` most recently used
    entries stay."""
    if key not in cache:
        cache[key] = make()
        while len(cache) > limit:
            cache.popitem(last=False)
    cache.move_to_end(key)
    return cache[key]


class FrameCache:
    """Decoded, resized frames of one dataset's frames tables, kept per row.

    A row group's columns are read once (the ``max_groups`` most recent stay), and each
    frame is decoded when a clip first asks for it (the ``max_rows`` most recent stay;
    default ``64 * max_groups``), so a shuffled map-style loader decodes the frames its
    clips use rather than whole row groups, whatever the groups' sizes."""

    def __init__(
        self,
        ds: AndDataset,
        cfg: SampleConfig,
        max_groups: int = 8,
        allow_unblurred: bool = False,
        max_rows: int | None = None,
    ):
        self.ds, self.cfg, self.max_groups = ds, cfg, max_groups
        self.max_rows = 64 * max_groups if max_rows is None else max_rows
        self.allow_unblurred = allow_unblurred
        self._files: dict[int, object] = {}
        self._groups: OrderedDict = OrderedDict()  # (shard, group) -> _Group
        self._rows: OrderedDict = OrderedDict()  # (shard, row) -> (CHW image, depth | None)
        self._points: dict[str, np.ndarray] = {}
        self._row_starts: dict[int, np.ndarray] = {}

    def _file(self, shard: int):
        if shard not in self._files:
            self._files[shard] = self.ds.open_parquet(
                self.ds.shards_by_number[shard].frames, "frames"
            )
        return self._files[shard]

    def frames(self, shard: int, rows: np.ndarray, clip=None) -> dict[str, np.ndarray]:
        """Images (len(rows), S, S, 3) uint8 and K (len(rows), 3, 3) for frame rows.

        ``clip``: ``(clip_id, recording_id, frame_indices, t_ns)`` of the clip the rows
        are for; a row holding another frame than the clip names is refused.
        """
        pf = self._file(shard)
        starts = self._starts(shard, pf)
        out_img, out_K, out_gaze, out_depth = [], [], [], []
        where = self.ds.shards_by_number[shard].frames
        for n, row in enumerate(rows.tolist()):
            g, i = locate_row(starts, row, where)
            group = self._group(pf, shard, g)
            if clip is not None:
                check_frame(group.ids, i, row, clip, n, where)
            img, depth = self._row(shard, row, group, i)
            out_img.append(img)
            out_K.append(group.K[i])
            out_gaze.append(group.gaze[i])
            if depth is not None:
                out_depth.append(depth)
        out = {"images": np.stack(out_img), "K": np.stack(out_K), "gaze": np.stack(out_gaze)}
        if out_depth:
            out["depth"] = np.stack(out_depth)
        return out

    def _starts(self, shard: int, pf) -> np.ndarray:
        if shard not in self._row_starts:
            self._row_starts[shard] = row_group_starts(pf)
        return self._row_starts[shard]

    def _group(self, pf, shard: int, g: int) -> _Group:
        make = lambda: self._read_group(pf, g, shard)  # noqa: E731
        return _recent(self._groups, (shard, g), self.max_groups, make)

    def _row(self, shard: int, row: int, group: _Group, i: int):
        """Frame ``i`` of ``group`` (row ``row`` of the shard) decoded and resized."""
        make = lambda: self._decode_row(shard, group, i)  # noqa: E731
        return _recent(self._rows, (shard, row), self.max_rows, make)

    def _read_group(self, pf, g: int, shard: int) -> _Group:
        """Row group ``g``'s columns in one read: the frames', and the stored depth and
        the gaze's camera_T_cpf where the config asks for them."""
        path = self.ds.shards_by_number[shard].frames
        asked = ((DEPTH_SHARD_COLUMN, self.cfg.depth), ("camera_T_cpf", self.cfg.gaze))
        extra = [column for column, wanted in asked if wanted]
        missing = set(extra) - set(pf.schema_arrow.names)
        if DEPTH_SHARD_COLUMN in missing:
            raise AndError(f"{path}: no {DEPTH_SHARD_COLUMN} column (schema before 1.2)")
        if missing:
            raise AndError(
                f"{path}: no camera_T_cpf (schema 1.0); segment the recordings again for "
                "gaze_dir and gaze_uv"
            )
        t = read_row_group(pf, g, [*GROUP_COLUMNS, *extra], path)
        if t["blur_record"].null_count and not self.allow_unblurred:
            raise AndError(f"shard row group {g} holds frames without a blur record")
        S = self.cfg.image_size
        stored_K = fixed_to_numpy(t["K"], (3, 3))
        sizes = np.stack([t["width"].to_numpy(), t["height"].to_numpy()], axis=1)
        Ks = np.empty((t.num_rows, 3, 3), np.float32)
        for i, (w, h) in enumerate(sizes.tolist()):
            Ks[i] = resized_pinhole(w, h, stored_K[i], S)[2].K
        gaze = np.stack(
            [
                t[k].to_numpy(zero_copy_only=False)
                for k in ("gaze_yaw", "gaze_pitch", "gaze_depth_m")
            ],
            axis=1,
        )
        if self.cfg.gaze:  # N, 8: yaw, pitch, depth | direction (camera) | pixel
            C = fixed_to_numpy(t["camera_T_cpf"], (4, 4))
            seen = gaze_in_camera(*gaze.T, C, Ks.astype(np.float64), self.cfg.gaze_depth_m)
            gaze = np.concatenate([gaze, *seen], axis=1)
        depth = t[DEPTH_SHARD_COLUMN] if self.cfg.depth else None  # decoded per row
        ids = (t["recording_id"].to_pylist(), t["frame_index"].to_pylist(), t["t_ns"].to_pylist())
        records = t["blur_record"].to_pylist()
        return _Group(t["jpeg"], records, sizes, stored_K, Ks, gaze.astype(np.float32), ids, depth)

    def _decode_row(self, shard: int, group: _Group, i: int):
        path = self.ds.shards_by_number[shard].frames
        rids, fis, _ = group.ids
        where = f"{path}: {rids[i]} frame {fis[i]}"
        blob = group.jpeg[i].as_py()
        check_blur_record(blob, group.records[i], where)
        w, h = group.sizes[i].tolist()
        rgb, _ = decode_resized(blob, w, h, group.stored_K[i], self.cfg.image_size, where)
        image = np.ascontiguousarray(rgb.transpose(2, 0, 1))  # stored CHW, ready to stack
        depth = None
        if group.depth is not None:
            S = self.cfg.image_size
            depth = np.zeros((S, S), np.float32)  # 0 where a frame has none
            blob = group.depth[i].as_py()
            if blob is not None:
                depth = resize_depth(decode_depth_png(blob, where), S, S).astype(np.float32)
        return image, depth

    def points(self, recording_id: str) -> np.ndarray:
        if recording_id not in self._points:
            self._points[recording_id] = self.ds.points(recording_id).astype(np.float64)
        return self._points[recording_id]
