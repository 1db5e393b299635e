"""The detector interface every blur backend implements: boxes and scores for a batch.

Images are (H, W, 3) uint8 **BGR** (as OpenCV decodes them) or (H, W) uint8 grey; boxes
are ``x1, y1, x2, y2`` in pixels of the image passed in (pixel edges, not centres).
"""

from __future__ import annotations

import importlib.util
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import cv2
import numpy as np

from and_dataset.core.errors import InputError

FACE = "face"
LICENSE_PLATE = "license_plate"


@dataclass(frozen=True)
class Detections:
    """What a detector found in one image."""

    boxes: np.ndarray  # (N, 4) float32 x1, y1, x2, y2, pixels
    scores: np.ndarray  # (N,) float32
    labels: tuple[str, ...] = field(default=())  # N class names (FACE, LICENSE_PLATE)

    def __post_init__(self) -> None:
        if not (len(self.boxes) == len(self.scores) == len(self.labels)):
            raise ValueError(
                f"{len(self.boxes)} boxes, {len(self.scores)} scores, {len(self.labels)} labels"
            )

    def __len__(self) -> int:
        return len(self.boxes)

    @staticmethod
    def empty() -> Detections:
        return Detections(np.zeros((0, 4), np.float32), np.zeros(0, np.float32), ())

    @staticmethod
    def concat(parts: Sequence[Detections]) -> Detections:
        parts = [p for p in parts if len(p)]
        if not parts:
            return Detections.empty()
        return Detections(
            np.concatenate([p.boxes for p in parts]).astype(np.float32),
            np.concatenate([p.scores for p in parts]).astype(np.float32),
            tuple(label for p in parts for label in p.labels),
        )

    def to_json(self) -> list[dict]:
        """Boxes as JSON records (rounded to 0.01 px) for the blur log."""
        return [
            {"label": label, "score": round(float(s), 4), "xyxy": [round(float(v), 2) for v in b]}
            for b, s, label in zip(self.boxes, self.scores, self.labels, strict=True)
        ]


class Detector(Protocol):
    """A loaded face / licence-plate detector."""

    name: str  # backend name written into every blur record, e.g. "centerface"

    def describe(self) -> dict:
        """Backend, model files with their sha256, thresholds, working size (for the log)."""
        ...

    def detect(self, images: Sequence[np.ndarray]) -> list[Detections]:
        """One ``Detections`` per image, boxes in that image's pixels."""
        ...


def as_bgr(image: np.ndarray) -> np.ndarray:
    """Three-channel BGR view of a BGR or grey image (detectors want three channels)."""
    if image.ndim == 2:
        return cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    if image.ndim == 3 and image.shape[2] == 3:
        return image
    if image.ndim == 3 and image.shape[2] == 4:
        return cv2.cvtColor(image, cv2.COLOR_BGRA2BGR)
    raise ValueError(f"expected an (H, W) or (H, W, 3) image, got shape {image.shape}")


def working_scale(height: int, width: int, working_size: int | None) -> float:
    """Factor that brings the longest side down to ``working_size`` (never up; 1 for None)."""
    if not working_size:
        return 1.0
    return min(1.0, working_size / max(height, width))


def nms(boxes: np.ndarray, scores: np.ndarray, score_threshold: float, iou: float) -> np.ndarray:
    """Indices kept by greedy non-maximum suppression of the boxes scoring above the threshold."""
    if len(boxes) == 0:
        return np.zeros(0, np.int64)
    xywh = np.stack(
        [boxes[:, 0], boxes[:, 1], boxes[:, 2] - boxes[:, 0], boxes[:, 3] - boxes[:, 1]], axis=1
    )
    keep = cv2.dnn.NMSBoxes(xywh.tolist(), scores.astype(float).tolist(), score_threshold, iou)
    return np.asarray(keep, np.int64).reshape(-1)


def box_iou(box: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """IoU of one (x0, y0, x1, y1) box with each of ``boxes`` (N, 4)."""
    w = np.clip(np.minimum(box[2], boxes[:, 2]) - np.maximum(box[0], boxes[:, 0]), 0, None)
    h = np.clip(np.minimum(box[3], boxes[:, 3]) - np.maximum(box[1], boxes[:, 1]), 0, None)
    area = (box[2] - box[0]) * (box[3] - box[1])
    areas = (boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1])
    return w * h / np.maximum(area + areas - w * h, 1e-9)


def clip_boxes(boxes: np.ndarray, height: int, width: int) -> np.ndarray:
    out = boxes.astype(np.float32, copy=True)
    out[:, 0::2] = np.clip(out[:, 0::2], 0, width)
    out[:, 1::2] = np.clip(out[:, 1::2], 0, height)
    return out


def packaged_file(package: str, relative: str, missing: str) -> Path:
    """A model file shipped inside an installed package, found without importing it;
    ``missing`` is the message when the package is not installed."""
    spec = importlib.util.find_spec(package)
    if spec is None or not spec.submodule_search_locations:
        raise InputError(missing)
    path = Path(next(iter(spec.submodule_search_locations))) / relative
    if not path.is_file():
        raise InputError(f"the installed '{package}' package has no {relative}", path)
    return path
