"""What a loader sample holds (``SampleConfig``), and the check that a dataset stores it."""

from __future__ import annotations

from dataclasses import dataclass

from and_dataset.core.errors import AndError
from and_dataset.geometry.gaze import DEFAULT_DEPTH_M
from and_dataset.shards.reader import AndDataset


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


def check_sample_config(ds: AndDataset, cfg: SampleConfig) -> None:
    """Refuse, in one line, a sample that asks for what the dataset does not store."""
    if cfg.depth and not int((ds.info.get("depth") or {}).get("frames", 0)):
        raise AndError(
            f"{ds.root}: the dataset stores no depth (SampleConfig(depth=True)); segment "
            "recordings that have depth (import-release, synth) or drop depth=True"
        )
