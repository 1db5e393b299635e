"""The fast decode path: JPEG payloads decoded by libjpeg-turbo (OpenCV), DCT-scaled.

libjpeg decodes a JPEG at 1/2, 1/4 or 1/8 of its size in the DCT domain (fewer
coefficients, faster), and a reduced pixel is the mean of its s x s block of full-size
pixels: pixel i of the reduced image sits at full-size coordinate s * i + (s - 1) / 2,
which is what projectaria-tools' ``CameraCalibration.rescale(size / s, 1 / s)`` assumes
(pixel centres at integer coordinates). The scale is chosen so that the reduced source is
still at least as dense as the output everywhere the output sees the fisheye.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from and_dataset.core.errors import AndError, InputError

DECODERS = ("auto", "jpeg", "projectaria")
SCALES = (1, 2, 4, 8)
_FLAGS = {  # RGB out: IMREAD_COLOR_RGB replaces the colour bit of the reduced flags
    1: cv2.IMREAD_COLOR_RGB,
    2: (cv2.IMREAD_REDUCED_COLOR_2 & ~cv2.IMREAD_COLOR) | cv2.IMREAD_COLOR_RGB,
    4: (cv2.IMREAD_REDUCED_COLOR_4 & ~cv2.IMREAD_COLOR) | cv2.IMREAD_COLOR_RGB,
    8: (cv2.IMREAD_REDUCED_COLOR_8 & ~cv2.IMREAD_COLOR) | cv2.IMREAD_COLOR_RGB,
}


@dataclass(frozen=True)
class Decode:
    """How frames are decoded: ``decoder`` "jpeg" (raw payload, libjpeg-turbo, at
    1/``scale`` size) or "projectaria" (projectaria-tools, full size, the reference)."""

    decoder: str = "projectaria"
    scale: int = 1

    def frame(self, frames, index: int) -> np.ndarray:
        return frames.decode(int(index), scale=self.scale, decoder=self.decoder)


def reduced_size(size: tuple[int, int], scale: int) -> tuple[int, int]:
    """(W, H) of an image decoded at 1/``scale`` (libjpeg rounds up)."""
    return (math.ceil(size[0] / scale), math.ceil(size[1] / scale))


def decode_jpeg(data, scale: int = 1) -> np.ndarray | None:
    """(H', W', 3) uint8 RGB of JPEG bytes at 1/``scale`` size; None if not decodable."""
    buf = np.frombuffer(data, np.uint8) if isinstance(data, bytes | bytearray) else data
    if buf.size == 0:  # OpenCV asserts on an empty buffer (a 0-byte frame file)
        return None
    try:
        return cv2.imdecode(buf, _FLAGS[scale])
    except cv2.error:
        return None


def source_density(source, target) -> np.ndarray:
    """Source pixels per output pixel along the sparsest direction, (H, W), NaN where the
    output pixel does not see the fisheye; ``source`` a Fisheye624, ``target`` a Pinhole.

    The smallest singular value of the Jacobian of the map output pixel -> source pixel,
    by central differences of the projection of rays half a pixel apart.
    """
    rays = target.rays().reshape(-1, 3)  # (H W, 3), z = 1
    h = 0.5
    du = np.array([h / target.fx, 0.0, 0.0])
    dv = np.array([0.0, h / target.fy, 0.0])
    J = np.stack(
        [
            (source.project(rays + du) - source.project(rays - du)) / (2 * h),
            (source.project(rays + dv) - source.project(rays - dv)) / (2 * h),
        ],
        axis=-1,
    )  # (H W, 2, 2)
    sigma_min = _smallest_singular_value(J)
    seen = source.visible(rays, source.project(rays))
    return np.where(seen, sigma_min, np.nan).reshape(target.height, target.width)


def _smallest_singular_value(J: np.ndarray) -> np.ndarray:
    """Smallest singular value of each 2 x 2 matrix in ``J`` (N, 2, 2), in closed form
    (|det| / largest; a batched SVD of a frame's 262k Jacobians takes over a second)."""
    frob2 = (J**2).sum(axis=(1, 2))
    det = np.abs(J[:, 0, 0] * J[:, 1, 1] - J[:, 0, 1] * J[:, 1, 0])
    largest = np.sqrt((frob2 + np.sqrt(np.maximum(frob2**2 - 4 * det**2, 0.0))) / 2)
    return np.divide(det, largest, out=np.zeros_like(det), where=largest > 0)


def choose_scale(source, target) -> int:
    """The largest DCT scale s (1, 2, 4, 8) with density / s >= 1 over the whole output,
    among those that divide the source size (whole 8 x 8 blocks at the borders)."""
    density = source_density(source, target)
    least = float(np.nanmin(density)) if np.isfinite(density).any() else 1.0
    fits = [s for s in SCALES if source.width % s == 0 and source.height % s == 0]
    return max(s for s in fits if s == 1 or least / s >= 1.0)


def rescaled_calibration(calib, scale: int):
    """The projectaria-tools ``CameraCalibration`` of images decoded at 1/``scale``."""
    if scale == 1:
        return calib
    w, h = reduced_size(tuple(int(x) for x in calib.get_image_size()), scale)
    return calib.rescale(np.array([w, h]), 1.0 / scale, np.array([0.0, 0.0]))


def check_decode(decoder: str, scale: int) -> None:
    """The ``--decoder`` and ``--decode-scale`` options (scale 0: chosen per recording)."""
    if decoder not in DECODERS:
        raise AndError(f"--decoder must be one of {', '.join(DECODERS)}, got {decoder}")
    if scale not in (0, *SCALES):
        raise AndError(f"--decode-scale must be auto, 1, 2, 4 or 8, got {scale}")
    if decoder == "projectaria" and scale > 1:
        raise AndError("--decode-scale above 1 needs --decoder jpeg")


def describe_payload(payload: str) -> str:
    """``"JPEG"`` or ``"H.265 video"``: how a payload format reads in messages."""
    return {"jpg": "JPEG"}.get(payload, payload.replace("video/", "") + " video")


def resolve_decoder(decoder: str, payload: str, scale: int, where) -> tuple[str, str]:
    """``(decoder, why)`` for an RGB stream whose payload is ``payload`` ("jpg", or
    "video/<codec>"): ``auto`` picks the raw JPEG path for JPEG and projectaria-tools'
    decoder (its video decoder) for anything else; ``jpeg`` on video is an error."""
    kind = describe_payload(payload)
    if payload == "jpg":
        chosen = "jpeg" if decoder == "auto" else decoder
    elif decoder == "jpeg":
        raise InputError(
            f"RGB frames are {kind}, not JPEG: --decoder jpeg reads JPEG streams only "
            "(use --decoder auto or projectaria)",
            where,
        )
    else:
        chosen = "projectaria"
        if scale > 1:
            raise InputError(
                f"RGB frames are {kind}: --decode-scale above 1 needs JPEG frames", where
            )
    how = "chosen by --decoder auto" if decoder == "auto" else f"--decoder {decoder}"
    return chosen, f"RGB {kind}: decoder {chosen} ({how})"


def plan_decode(calib, target, decoder: str, scale: int = 0):
    """``(Decode, calibration of the decoded images)`` for undistorting to ``target``;
    ``scale`` 0 chooses it (``choose_scale``), the "projectaria" decoder always uses 1
    (``decoder`` resolved already: "jpeg" or "projectaria", see ``resolve_decoder``)."""
    from and_dataset.geometry.camera import Fisheye624

    check_decode(decoder, scale)
    if decoder == "auto":
        raise ValueError("resolve --decoder auto per recording first (resolve_decoder)")
    if decoder == "projectaria":
        return Decode(decoder, 1), calib
    source = Fisheye624.from_calibration(calib)
    if scale == 0:
        scale = choose_scale(source, target)
    elif source.width % scale or source.height % scale:
        raise AndError(
            f"--decode-scale {scale} does not divide the {source.width}x{source.height} frames"
        )
    return Decode(decoder, scale), rescaled_calibration(calib, scale)
