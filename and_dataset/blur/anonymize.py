"""Blur the detected regions of an image: elliptical or box masks, Gaussian or pixelation.

Strength is tied to the box size so that a large face is blurred as much (relative to
its size) as a small one: Gaussian sigma = ``strength`` x the box's longer side, or
pixel blocks of ``strength`` x that side (``1 / strength`` blocks across).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import cv2
import numpy as np

SHAPES = ("ellipse", "box")
METHODS = ("gaussian", "pixelate")


@dataclass(frozen=True)
class BlurStyle:
    """How detections are blurred; the defaults are the toolkit's."""

    box_scale: float = 1.3  # boxes grown about their centre by this factor before blurring
    shape: str = "ellipse"  # ellipse inscribed in the (scaled) box, or the box itself
    method: str = "gaussian"
    strength: float = 0.2  # sigma (gaussian) or block size (pixelate) / box's longer side

    def check(self) -> None:
        if self.box_scale < 1.0:
            raise ValueError(f"box scale must be at least 1, got {self.box_scale}")
        if self.shape not in SHAPES:
            raise ValueError(f"shape must be one of {SHAPES}, got {self.shape!r}")
        if self.method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {self.method!r}")
        if not 0.05 <= self.strength <= 1.0:
            raise ValueError(f"strength must be in [0.05, 1], got {self.strength}")

    def to_dict(self) -> dict:
        return asdict(self)


def scale_boxes(boxes: np.ndarray, factor: float, height: int, width: int) -> np.ndarray:
    """Grow ``(N, 4)`` x1, y1, x2, y2 boxes about their centres, clipped to the image."""
    boxes = np.asarray(boxes, np.float64).reshape(-1, 4)
    centre = (boxes[:, :2] + boxes[:, 2:]) / 2
    half = (boxes[:, 2:] - boxes[:, :2]) * factor / 2
    out = np.concatenate([centre - half, centre + half], axis=1)
    out[:, 0::2] = np.clip(out[:, 0::2], 0, width)
    out[:, 1::2] = np.clip(out[:, 1::2], 0, height)
    return out


def anonymize(image: np.ndarray, boxes: np.ndarray, style: BlurStyle) -> np.ndarray:
    """A copy of ``image`` ((H, W) or (H, W, C) uint8) with every box region blurred."""
    out = image.copy()
    height, width = image.shape[:2]
    for x1, y1, x2, y2 in scale_boxes(boxes, style.box_scale, height, width):
        c0, r0 = int(np.floor(x1)), int(np.floor(y1))
        c1, r1 = int(np.ceil(x2)), int(np.ceil(y2))
        if c1 - c0 < 1 or r1 - r0 < 1:
            continue
        roi = out[r0:r1, c0:c1]
        blurred = _blur_patch(roi, style)
        if style.shape == "box":
            roi[...] = blurred
            continue
        mask = np.zeros(roi.shape[:2], np.uint8)
        centre = ((x1 + x2) / 2 - c0, (y1 + y2) / 2 - r0)
        axes = ((x2 - x1) / 2, (y2 - y1) / 2)
        _fill_ellipse(mask, centre, axes)
        roi[mask > 0] = blurred[mask > 0]
    return out


def _fill_ellipse(mask: np.ndarray, centre, axes) -> None:
    """Fill the axis-aligned ellipse (sub-pixel centre and axes) with 255."""
    shift = 4  # cv2.ellipse takes fixed-point coordinates with `shift` fractional bits
    k = 1 << shift
    cv2.ellipse(
        mask,
        (round(centre[0] * k), round(centre[1] * k)),
        (max(1, round(axes[0] * k)), max(1, round(axes[1] * k))),
        0,
        0,
        360,
        255,
        -1,
        cv2.LINE_8,
        shift,
    )


def _blur_patch(roi: np.ndarray, style: BlurStyle) -> np.ndarray:
    h, w = roi.shape[:2]
    size = max(h, w)
    if style.method == "pixelate":
        cells = max(1, round(1 / style.strength))
        small = cv2.resize(
            roi,
            (max(1, round(w * cells / size)), max(1, round(h * cells / size))),
            interpolation=cv2.INTER_AREA,
        )
        return cv2.resize(small, (w, h), interpolation=cv2.INTER_NEAREST)
    sigma = style.strength * size
    # Blur a downsampled copy (sigma >= 2 px there) and bring it back: the same low-pass
    # result at a fraction of the cost of a kernel several hundred pixels wide.
    factor = max(1.0, sigma / 2.0)
    if factor > 1.0:
        small = cv2.resize(
            roi,
            (max(1, round(w / factor)), max(1, round(h / factor))),
            interpolation=cv2.INTER_AREA,
        )
        small = cv2.GaussianBlur(small, (0, 0), sigma / factor, borderType=cv2.BORDER_REPLICATE)
        return cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)
    return cv2.GaussianBlur(roi, (0, 0), sigma, borderType=cv2.BORDER_REPLICATE)
