"""One training sample of a clip: ``ClipIndex``
(every clip's metadata) and ``make_sample`` (images, poses, goal, gaze, points; the keys are
listed in ``and_dataset.loader.datasets``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from and_dataset.core.errors import AndError, InputError
from and_dataset.geometry.se3 import inverse
from and_dataset.loader.config import SampleConfig
from and_dataset.loader.frame_cache import FrameCache, not_the_clips_frame, to_chw
from and_dataset.shards.reader import DAMAGED, AndDataset, fixed_to_numpy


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
        canon_T_camera = fixed_to_numpy(t["canon_T_camera"], (T, 4, 4))
        check_anchor(self.ds, t, canon_T_camera)
        self.canon_T_camera = canon_T_camera.astype(np.float32)
        self.poses_9d = fixed_to_numpy(t["poses_9d"], (T, 9))
        self.world_T_canon = fixed_to_numpy(t["world_T_canon"], (4, 4))
        self.goal = fixed_to_numpy(t["goal"], (3,)).astype(np.float32)

    def __len__(self) -> int:
        return len(self.clip_id)


def check_anchor(ds: AndDataset, t, canon_T_camera: np.ndarray) -> None:
    """Every clip's last past pose is its canonical frame's origin (as segment writes it):
    otherwise meta/info.json's clip.past / clip.future split the clips elsewhere than their
    shards were cut, and past and future would be mixed up without a word."""
    off = ~(np.abs(canon_T_camera[:, ds.past - 1, :3, 3]).max(axis=1, initial=0.0) < 1e-9)
    if off.any():
        c = int(np.flatnonzero(off)[0])
        shard = ds.shards_by_number[int(t["shard"][c].as_py())].clips
        raise InputError(
            f"clip {t['clip_id'][c].as_py()}'s pose {ds.past} is not at its canonical origin: "
            f"meta/info.json's clip.past {ds.past} / clip.future {ds.future} are not the "
            "split its clips were cut with",
            shard,
        )


def make_sample(index: ClipIndex, i: int, cache: FrameCache, cfg: SampleConfig) -> dict:
    T1 = index.past
    rows = index.frame_rows[i]
    wanted = rows if cfg.future_images else rows[:T1]
    clip = (
        index.clip_id[i],
        index.recording_id[i],
        index.frame_indices[i].tolist(),
        index.t_ns[i].tolist(),
    )
    frames = cache.frames(int(index.shard[i]), wanted, clip)
    P = index.canon_T_camera[i]
    sample = {
        "images": to_chw(frames["images"][:T1], cfg.normalize),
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
        sample["future_images"] = to_chw(frames["images"][T1:], cfg.normalize)
    if cfg.gaze:
        sample["gaze"] = torch.from_numpy(frames["gaze"][:T1, :3])
        sample["gaze_dir"] = torch.from_numpy(frames["gaze"][:T1, 3:6])
        sample["gaze_uv"] = torch.from_numpy(frames["gaze"][:T1, 6:8])
    if cfg.depth:
        sample["depth"] = torch.from_numpy(frames["depth"][:T1])
    if cfg.points > 0:
        sample["points"], sample["points_mask"] = points_crop(index, i, cache, cfg)
    return sample


def points_crop(index: ClipIndex, i: int, cache: FrameCache, cfg: SampleConfig):
    """Up to ``cfg.points`` points (P, 3) of the clip's recording around it, canonical frame,
    and their mask (P,): a deterministic choice per clip."""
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


def check_frame_references(index: ClipIndex) -> None:
    """Every clip's frame rows hold the frames it names (recording, frame index, time),
    checked once from the frames tables' id columns (no image is read): for loaders that
    serve clips from per-row data such as a feature cache, which never read the frames."""
    for shard in np.unique(index.shard).tolist():
        entry = index.ds.shards_by_number[shard]
        t = index.ds.read_table(entry.frames, "frames", ["recording_id", "frame_index", "t_ns"])
        rid = np.asarray(t["recording_id"].to_pylist(), dtype=object)
        fi, tn = t["frame_index"].to_numpy(), t["t_ns"].to_numpy()
        clips = np.flatnonzero(index.shard == shard)
        rows = index.frame_rows[clips]
        if rows.size and (rows.min() < 0 or rows.max() >= len(fi)):
            raise InputError(f"clips point past its {len(fi)} frame rows: {DAMAGED}", entry.frames)
        want_rid = np.asarray([index.recording_id[c] for c in clips], dtype=object)[:, None]
        bad = (rid[rows] != want_rid) | (fi[rows] != index.frame_indices[clips])
        bad |= tn[rows] != index.t_ns[clips]
        if bad.any():
            c, k = (int(v[0]) for v in np.nonzero(bad))
            row = int(rows[c, k])
            got = (rid[row], fi[row], tn[row])
            want = (want_rid[c, 0], index.frame_indices[clips[c], k], index.t_ns[clips[c], k])
            raise not_the_clips_frame(row, got, index.clip_id[clips[c]], want, entry.frames)
