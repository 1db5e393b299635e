"""A second look at CenterFace's doubtful faces, enlarged.

CenterFace finds a 16 px face less surely than the same face at 32 px. A detection that
scores below the threshold but at least ``ZoomCheck.from_score`` is a candidate: its
neighbourhood (``context`` times its size, so the shoulders under a face are in view) is
cut from the full-resolution image, enlarged until the candidate is ``face_px`` wide (at
most ``max_zoom`` times) and run through the same network. The candidate is a face when
that enlarged pass finds one overlapping it (IoU >= ``MATCH_IOU``) at the detector's own
threshold; its box and score are then the enlarged pass's, mapped back. A candidate that
crop does not confirm is looked at once more in its mirror image (``mirror``): the network
is not symmetric, and a face turned to profile one way can score under the threshold
where its mirror, turned the other way, scores over it. A candidate already ``face_px``
wide is not enlarged (zoom 1): its crop would show the network the pixels it has scored,
at the same scale, so it is looked for only in the mirror, and in one mirrored pass over
the whole image for all such candidates of a frame (a crop four times a large face's size
costs more than the frame's own pass). The threshold a face must pass
is unchanged: only where it is looked at changes.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass

import cv2
import numpy as np

from and_dataset.blur.detector import Detections, box_iou, clip_boxes
from and_dataset.core.errors import InputError

MATCH_IOU = 0.3
ALIGN = 32  # the network takes sizes that are multiples of 32


@dataclass(frozen=True)
class ZoomCheck:
    """Which candidates get the enlarged second pass, and how large."""

    from_score: float = 0.05  # candidates score at least this (and below the threshold)
    face_px: float = 40.0  # the candidate is enlarged to this width ...
    max_zoom: float = 4.0  # ... by at most this factor (never shrunk)
    context: float = 4.0  # the crop's side, in candidate sizes
    mirror: bool = True  # an unconfirmed candidate's crop is run once more, mirrored

    def __post_init__(self):
        if not 0.0 < self.from_score <= 1.0:
            raise InputError(f"zoom check score must be in (0, 1], got {self.from_score}")
        if not (self.face_px > 0 and self.max_zoom >= 1.0 and self.context >= 1.0):
            raise InputError("zoom check: face_px must be > 0, max_zoom and context >= 1")

    def describe(self) -> dict:
        return asdict(self)


def canvas_side(check: ZoomCheck, side: int) -> int:
    """The square a crop of ``side`` enlarged pixels is padded to: one size for every crop
    that fits ``context * face_px`` (160 px at the defaults), else a multiple of 128. Few
    sizes, because OpenVINO compiles the network once per input size."""
    base = -(-int(np.ceil(check.context * check.face_px)) // ALIGN) * ALIGN
    return base if side <= base else -(-side // 128) * 128


def zoom_of(box: np.ndarray, check: ZoomCheck) -> float:
    """How much a candidate's crop is enlarged: to ``face_px`` wide, at most ``max_zoom``
    times, never shrunk (1: a candidate already that wide)."""
    size = float(max(box[2] - box[0], box[3] - box[1], 1.0))
    return float(np.clip(check.face_px / size, 1.0, check.max_zoom))


def enlarged(image: np.ndarray, box: np.ndarray, check: ZoomCheck):
    """``(crop, (x0, y0), zoom)``: the candidate's neighbourhood enlarged onto a square of
    ``canvas_side`` pixels, the window moved inside the image where the candidate is near
    its edge (black only where the image is smaller than the window); a crop point (u, v)
    (pixel edges) is the image point ``(x0 + u / zoom, y0 + v / zoom)``."""
    height, width = image.shape[:2]
    size = float(max(box[2] - box[0], box[3] - box[1], 1.0))
    zoom = zoom_of(box, check)
    side = canvas_side(check, int(np.ceil(check.context * size * zoom)))
    window = side / zoom  # image pixels across the crop
    corner = []
    for centre, extent in (((box[0] + box[2]) / 2, width), ((box[1] + box[3]) / 2, height)):
        corner.append(float(max(0.0, min(centre - window / 2, extent - window))))
    x0, y0 = corner
    # pixel centres: crop u + 0.5 = zoom * (image x + 0.5 - x0)
    shift = [zoom * (0.5 - x0) - 0.5, zoom * (0.5 - y0) - 0.5]
    matrix = np.array([[zoom, 0.0, shift[0]], [0.0, zoom, shift[1]]])
    crop = cv2.warpAffine(image, matrix, (side, side), flags=cv2.INTER_LINEAR, borderValue=0)
    return crop, (x0, y0), zoom


def confirm(
    image: np.ndarray,
    found: Detections,
    threshold: float,
    check: ZoomCheck,
    detect_crop: Callable[[np.ndarray], Detections],
    detect_image: Callable[[np.ndarray], Detections] | None = None,
) -> Detections:
    """``found`` (scored from ``check.from_score``) reduced to the faces: those at the
    threshold, and the candidates below it that ``detect_crop`` (the network on one
    enlarged crop, at the threshold) finds again, or its mirror does. Candidates at zoom 1
    are looked for in one pass of ``detect_image`` (the detector's own pass, at the
    threshold) over the whole image mirrored, which ``check.mirror`` needs."""
    sure = found.scores >= threshold
    labels = np.asarray(found.labels, dtype=object)
    kept = [Detections(found.boxes[sure], found.scores[sure], tuple(labels[sure]))]
    matches: dict[int, tuple] = {}
    whole = []  # not enlarged: their crop is the pixels the first pass scored, at its scale
    for k in np.flatnonzero(~sure):
        if zoom_of(found.boxes[k], check) <= 1.0:
            whole.append(k)
            continue
        crop, corner, zoom = enlarged(image, found.boxes[k], check)
        match = _match(found.boxes[k], detect_crop(crop), corner, zoom, image.shape[:2])
        if match is None and check.mirror:
            mirrored = _unmirror(detect_crop(np.ascontiguousarray(crop[:, ::-1])), crop.shape[1])
            match = _match(found.boxes[k], mirrored, corner, zoom, image.shape[:2])
        if match is not None:
            matches[k] = match
    if whole and check.mirror:
        if detect_image is None:
            raise ValueError("the zoom check's mirror needs detect_image")
        flipped = np.ascontiguousarray(image[:, ::-1])
        mirrored = _unmirror(detect_image(flipped), image.shape[1])
        for k in whole:
            match = _match(found.boxes[k], mirrored, (0.0, 0.0), 1.0, image.shape[:2])
            if match is not None:
                matches[k] = match
    for k in sorted(matches):
        box, score = matches[k]
        kept.append(Detections(box[None], np.array([score], np.float32), (labels[k],)))
    return Detections.concat(kept)


def _unmirror(found: Detections, width: int) -> Detections:
    """Boxes found in an image mirrored left to right, in the image's own coordinates."""
    b = found.boxes
    boxes = np.stack([width - b[:, 2], b[:, 1], width - b[:, 0], b[:, 3]], axis=1)
    return Detections(boxes.reshape(-1, 4).astype(np.float32), found.scores, found.labels)


def _match(candidate, again: Detections, corner, zoom: float, hw) -> tuple | None:
    """The best-scoring detection of the enlarged crop that overlaps the candidate, as
    ``(box in image pixels, score)``; None where there is none."""
    if not len(again):
        return None
    x0, y0 = corner
    boxes = clip_boxes(again.boxes / zoom + np.array([x0, y0, x0, y0], np.float32), *hw)
    overlap = box_iou(candidate, boxes)
    j = int(np.argmax(np.where(overlap >= MATCH_IOU, again.scores, -1.0)))
    if overlap[j] < MATCH_IOU:
        return None
    return boxes[j], float(again.scores[j])
