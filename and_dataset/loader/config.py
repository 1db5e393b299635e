"""What a loader sample holds (``SampleConfig``), and the check that a dataset stores it."""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass

import numpy as np

from and_dataset.core.errors import AndError, InputError
from and_dataset.geometry.gaze import DEFAULT_DEPTH_M
from and_dataset.shards.meta import info_problems
from and_dataset.shards.reader import AndDataset

IMAGE_SIZES = (8, 4096)  # pixels: the model's input side (224 in the paper, 32-128 on a CPU)
MAX_POINTS = 1_000_000  # point crop size (the trainer's default is 4096): 13 MB a sample
MAX_METRES = 1000.0  # crop radius, height bounds and gaze depth: a walk's scale, not a city's


class SampleConfigError(AndError, ValueError):
    """A ``SampleConfig`` value is invalid."""


def is_integer(value) -> bool:
    """A Python or numpy integer, not a bool (``True`` would be taken as 1)."""
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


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
    depth: bool = False  # per past frame: stored metric depth at the model input size

    def __post_init__(self):
        """Refuse, in one line naming the field, a value the loader cannot use as meant
        (NaN slips through comparisons, a string flag counts as true, 7.5 is no pixel size);
        numpy numbers and a list for ``points_height_m`` are kept as plain Python values."""
        for name in ("normalize", "future_images", "gaze", "depth"):
            _set(self, name, _flag(name, getattr(self, name)))
        lo, hi = IMAGE_SIZES
        _set(self, "image_size", _count("image_size", self.image_size, lo, hi, "pixels"))
        _set(self, "points", _count("points", self.points, 0, MAX_POINTS, "points"))
        for name in ("points_radius_m", "gaze_depth_m"):
            _set(self, name, _metres(name, getattr(self, name), positive=True))
        height = self.points_height_m
        if isinstance(height, (str, bytes)) or not hasattr(height, "__len__") or len(height) != 2:
            raise SampleConfigError(
                f"SampleConfig.points_height_m must be (low, high) in metres, got {height!r}"
            )
        low, high = (_metres("points_height_m", v, positive=False) for v in height)
        if not low < high:
            raise SampleConfigError(
                f"SampleConfig.points_height_m must be (low, high) with low < high, got {height!r}"
            )
        _set(self, "points_height_m", (low, high))


def _set(cfg: SampleConfig, name: str, value) -> None:
    object.__setattr__(cfg, name, value)  # frozen: the checked, plain-typed value


def _flag(name: str, value) -> bool:
    if not isinstance(value, (bool, np.bool_)):
        raise SampleConfigError(f"SampleConfig.{name} must be True or False, got {value!r}")
    return bool(value)


def _count(name: str, value, lo: int, hi: int, unit: str) -> int:
    if not is_integer(value) or not lo <= value <= hi:
        raise SampleConfigError(
            f"SampleConfig.{name} must be an integer in {lo}..{hi} ({unit}), got {value!r}"
        )
    return int(value)


def _metres(name: str, value, positive: bool) -> float:
    ok = isinstance(value, numbers.Real) and not isinstance(value, bool)
    if ok and math.isfinite(value) and abs(value) <= MAX_METRES and (value > 0 or not positive):
        return float(value)
    limits = f"in (0, {MAX_METRES:g}]" if positive else f"in [-{MAX_METRES:g}, {MAX_METRES:g}]"
    raise SampleConfigError(f"SampleConfig.{name} must be a number {limits} m, got {value!r}")


def check_sample_config(ds: AndDataset, cfg: SampleConfig) -> None:
    """Refuse, in one line, a sample that asks for what the dataset does not store."""
    if problems := info_problems(ds.info):  # its depth fields among them
        raise InputError(problems[0], f"{ds.root}/meta/info.json")
    if cfg.depth and not int((ds.info.get("depth") or {}).get("frames", 0)):
        raise AndError(
            f"{ds.root}: the dataset stores no depth (SampleConfig(depth=True)); segment "
            "recordings that have depth (import-release, synth) or drop depth=True"
        )
