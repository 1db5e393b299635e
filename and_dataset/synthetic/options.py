"""What to synthesise: ``SynthOptions`` (with its scene, walker and point options), the
recording's clock, and ``replace`` for changes by name."""

from __future__ import annotations

import dataclasses
from dataclasses import asdict, dataclass, field

import numpy as np

from and_dataset.core.errors import AndError
from and_dataset.synthetic.devices import rgb_calibration
from and_dataset.synthetic.route import WalkOptions
from and_dataset.synthetic.scene import SceneOptions

FIRST_FRAME_NS = 1_000_000_000  # device time of frame 0
TRAJECTORY_MARGIN_NS = 500_000_000  # trajectory starts this long before frame 0 and ends after
TRAJECTORY_DT_NS = 1_000_000  # 1 kHz, as MPS closed-loop trajectories


class SynthError(AndError):
    """The synthetic recording cannot be made with these options."""


@dataclass(frozen=True)
class PointOptions:
    """Semidense points: sampled where the walker's camera sees static, textured surfaces.

    The uncertainties follow the fixture MPS sample (inv_dist_std median about 0.003 1/m,
    dist_std = inv_dist_std * d^2); each point is displaced along its viewing ray by its own
    inverse-depth noise. ``outlier_share`` of the points are wrong (floating in free space
    in front of the surface, or anywhere over the walkway) with the same kind of
    uncertainties, so only geometry can tell them apart.
    """

    per_second: float = 2000.0
    outlier_share: float = 0.05
    max_distance_m: float = 15.0
    inv_dist_std_median: float = 0.003
    inv_dist_std_log_sigma: float = 1.3

    def __post_init__(self):
        if self.per_second < 0:
            raise ValueError(f"points per second must be >= 0, got {self.per_second}")
        if not 0.0 <= self.outlier_share < 1.0:
            raise ValueError(f"outlier_share must be in [0, 1), got {self.outlier_share}")


MAX_DURATION_S = 3600.0  # the longest walk synthesised, s


@dataclass(frozen=True)
class SynthOptions:
    """What to synthesise. The RGB stream runs at ``fps`` (20 in the paper's recording
    profile); ``frame_stride`` renders every n-th frame of it only (the recording then holds
    fps / n frames per second, e.g. the frames of 20 fps clips with dilation 6)."""

    seed: int = 0
    duration_s: float = 60.0
    image_size: int = 512  # frame width, px: the factory calibration rescaled (Gen1 square)
    camera: str = "gen1"  # "gen1" (1408x1408, sensor sideways) or "gen2" (2016x1512, upright)
    fps: float = 20.0  # RGB stream rate; frame i is at FIRST_FRAME_NS + round(i * 1e9 / fps)
    frame_stride: int = 1
    antialias: int = 1  # sub-samples per pixel side
    image_format: str = "jpg"  # "jpg" (quality 95) or "png"
    scene: SceneOptions = field(default_factory=SceneOptions)
    walker: WalkOptions = field(default_factory=WalkOptions)
    points: PointOptions = field(default_factory=PointOptions)

    def __post_init__(self):
        if not 0 < self.duration_s <= MAX_DURATION_S:
            raise ValueError(
                f"duration must be in (0, {MAX_DURATION_S:g}] s, got {self.duration_s}"
            )
        if not 1.0 <= self.fps <= 120.0:
            raise ValueError(f"fps must be in [1, 120], got {self.fps}")
        if self.frame_stride < 1:
            raise ValueError(f"frame_stride must be >= 1, got {self.frame_stride}")
        if self.image_format not in ("jpg", "png"):
            raise ValueError(f"image_format must be jpg or png, got {self.image_format!r}")
        cal = rgb_calibration(self.image_size, self.camera)  # validates camera and size
        pixels = cal["width"] * cal["height"]
        per_frame = self.points.per_second * self.frame_stride / self.fps
        if per_frame > pixels:  # a point is drawn at a pixel, at most one a pixel
            top = pixels * self.fps / self.frame_stride
            raise ValueError(
                f"points per second {self.points.per_second:g} asks {per_frame:g} points of "
                f"each {cal['width']}x{cal['height']} frame, more than its {pixels} pixels; "
                f"at most {top:g} at this size, fps and frame stride"
            )
        if self.antialias < 1 or self.antialias > 4:
            raise ValueError(f"antialias must be in [1, 4], got {self.antialias}")
        if self.duration_s * self.fps / self.frame_stride < 1:
            raise ValueError("duration and frame_stride leave no frame to render")

    def to_json(self) -> dict:
        return asdict(self) | {"scene": self.scene.to_json()}

    def frame_times_ns(self, index: np.ndarray) -> np.ndarray:
        """Device times (int64 ns) of stream frames ``index``, without drift at any fps."""
        return FIRST_FRAME_NS + np.round(np.asarray(index) * (1e9 / self.fps)).astype(np.int64)


def replace(opts: SynthOptions, **changes) -> SynthOptions:
    """``opts`` with top-level or nested changes (``scene__crowd_per_100m2=...``); invalid
    values raise ``SynthError`` with the reason."""
    nested: dict[str, dict] = {}
    top = {}
    for key, value in changes.items():
        if "__" in key:
            part, sub = key.split("__", 1)
            nested.setdefault(part, {})[sub] = value
        else:
            top[key] = value
    try:
        for part, sub in nested.items():
            top[part] = dataclasses.replace(getattr(opts, part), **sub)
        return dataclasses.replace(opts, **top)
    except ValueError as exc:
        raise SynthError(str(exc)) from exc
