"""EgoBlur's per-camera score thresholds for Aria Gen2 streams (``blur-vrs --backend
egoblur --egoblur-gen 2`` on a Gen2 recording).

The values are those EgoBlur's Gen2 tool uses per camera (``gen2/script/constants.py``
of facebookresearch/EgoBlur, Apache-2.0): faces 0.67416 on the RGB camera, 0.69862 on the
front SLAM cameras and 0.68160 on the side ones; licence plates 0.74475 on RGB and
0.95245 / 0.95242 on the SLAM cameras. The detector runs at the lowest of them (its
generation-2 defaults, the RGB values) and each stream keeps the detections at or above
its camera's threshold: a box kept at a higher threshold is also kept at a lower one, and
NMS only removes a box for a higher-scoring one, so this equals a run per camera.
"""

from __future__ import annotations

import numpy as np

from and_dataset.blur.detector import FACE, LICENSE_PLATE, Detections

FACE_THRESHOLDS = {
    "camera-rgb": 0.67416,
    "slam-front-left": 0.69862,
    "slam-front-right": 0.69862,
    "slam-side-left": 0.68160,
    "slam-side-right": 0.68160,
}
LP_THRESHOLDS = {
    "camera-rgb": 0.74475,
    "slam-front-left": 0.95245,
    "slam-front-right": 0.95245,
    "slam-side-left": 0.95242,
    "slam-side-right": 0.95242,
}


def camera_thresholds(label: str) -> dict[str, float] | None:
    """``{face: t, license_plate: t}`` of a Gen2 camera label, None for another camera."""
    if label not in FACE_THRESHOLDS:
        return None
    return {FACE: FACE_THRESHOLDS[label], LICENSE_PLATE: LP_THRESHOLDS[label]}


def keep_above(dets: Detections, thresholds: dict[str, float]) -> Detections:
    """The detections whose score reaches their class's threshold (others kept as they
    are: a class without a threshold here is not filtered)."""
    if not len(dets):
        return dets
    limits = np.array([thresholds.get(label, -np.inf) for label in dets.labels])
    keep = dets.scores >= limits
    return Detections(dets.boxes[keep], dets.scores[keep], tuple(np.array(dets.labels)[keep]))
