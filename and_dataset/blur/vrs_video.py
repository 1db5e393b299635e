"""H.265 image streams of a VRS (Aria Gen2 RGB and SLAM) for ``blur-vrs``: decoded in
record order with FFmpeg's HEVC decoder, re-encoded with libx265 (PyAV, the ``av``
package: ``pip install 'and-toolkit[gen2]'``).

A re-encoded frame is an intra frame (its own key frame) carrying its parameter sets, so
it decodes on its own, as the Gen2 recordings' frames do; only the pixels that the blur
changed are replaced, in the decoded YUV planes, so the rest of the frame carries only
the encoder's error. A frame with nothing found is written back byte for byte while its
group of pictures is untouched (a key frame, or an inter frame whose references were not
re-encoded); after a re-encoded frame, the inter frames up to the next key frame are
re-encoded from their decoded pixels, since their references changed.

The record's image spec (``video``, ``H.265``, size, pixel format, key-frame fields) is
written back as it was: the pyvrs build cannot change it. It stays true of the output:
the codec, size and pixel format are the source's, and a key frame of the source is still
a key frame, so decoding from it onward gives every frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path

import numpy as np

from and_dataset.core.errors import InputError

CODECS = {"H.265": ("hevc", "libx265")}
PRESETS = ("ultrafast", "superfast", "veryfast", "faster", "fast", "medium", "slow")
DEFAULT_CRF = 12.0  # libx265 constant rate factor (0-51, lower is closer to the source)
DEFAULT_PRESET = "veryfast"


@dataclass(frozen=True)
class VideoConfig:
    """How blurred video frames are re-encoded (libx265)."""

    crf: float = DEFAULT_CRF
    preset: str = DEFAULT_PRESET

    def check(self) -> None:
        if not 0 <= self.crf <= 51:
            raise InputError(f"--video-crf must be 0..51, got {self.crf:g}")
        if self.preset not in PRESETS:
            raise InputError(f"--video-preset must be one of {', '.join(PRESETS)}")

    def to_dict(self) -> dict:
        return {"encoder": "libx265", "crf": self.crf, "preset": self.preset, "keyint": 1}


def unsupported(codec_name: str) -> str | None:
    """Why ``codec_name`` video cannot be blurred here, or None when it can."""
    if codec_name not in CODECS:
        return f"{codec_name} video cannot be decoded here"
    try:
        import av  # noqa: F401
    except ImportError:
        return f"{codec_name} video needs PyAV (pip install 'and-toolkit[gen2]')"
    return None


def _av():
    try:
        import av
    except ImportError:
        raise InputError(
            "H.265 streams need PyAV: pip install 'and-toolkit[gen2]' (or pip install av)"
        ) from None
    return av


@dataclass
class VideoStream:
    """One H.265 stream of a VRS: a decoder fed every record in order, an encoder made on
    the first frame that needs one, and whether the current group of pictures changed."""

    stream_id: str
    codec_name: str
    cfg: VideoConfig
    source: Path | None = None  # the VRS file, named in errors
    decoder: object = None
    encoder: object = None
    gop_changed: bool = False
    frames_reencoded: int = 0
    frames_copied: int = 0
    _pts: int = 0
    _fmt: str = field(default="")

    def __post_init__(self) -> None:
        if self.codec_name not in CODECS:
            raise InputError(
                f"stream {self.stream_id}: {self.codec_name} video cannot be decoded", self.source
            )
        av = _av()
        self.decoder = av.CodecContext.create(CODECS[self.codec_name][0], "r")
        self.decoder.thread_type = "SLICE"  # frame threads would hold frames back

    def decode(self, payload: bytes):
        """``(frame, image)`` of the next record: the PyAV frame and its pixels for the
        detector, (H, W, 3) RGB or (H, W) grey."""
        av = _av()
        try:
            frames = self.decoder.decode(av.Packet(payload))
        except av.error.FFmpegError as exc:
            raise InputError(
                f"stream {self.stream_id}: a frame did not decode ({exc})", self.source
            ) from None
        if len(frames) != 1:
            raise InputError(
                f"stream {self.stream_id}: the decoder gave {len(frames)} frames for one "
                "record (reordered frames are not supported)",
                self.source,
            )
        frame = frames[0]
        self._fmt = frame.format.name
        if self._fmt in ("gray", "gray8"):
            return frame, frame.to_ndarray()
        return frame, frame.to_ndarray(format="rgb24")

    def keep(self, frame) -> bool:
        """Whether a frame with nothing found can be copied byte for byte (and note it)."""
        if frame.key_frame:
            self.gop_changed = False
        if self.gop_changed:
            return False
        self.frames_copied += 1
        return True

    def reencode(self, frame, image: np.ndarray, changed: np.ndarray) -> bytes:
        """The H.265 bytes of ``frame`` with the pixels where ``changed`` ((H, W) bool)
        taken from ``image`` (the blurred detector image), as one intra frame."""
        av = _av()
        if frame.key_frame:
            self.gop_changed = False
        planes = frame.to_ndarray()  # yuv420p: (3 H / 2, W); gray: (H, W)
        h, w = frame.height, frame.width
        if h % 4 or w % 2:
            raise InputError(
                f"stream {self.stream_id}: {w}x{h} frames are not supported", self.source
            )
        if changed.any():
            if self._fmt in ("gray", "gray8"):
                planes = np.where(changed, image, planes).astype(np.uint8)
            else:
                blurred = av.VideoFrame.from_ndarray(np.ascontiguousarray(image), format="rgb24")
                yuv = blurred.reformat(format=self._fmt).to_ndarray()
                planes = _paste_yuv420(planes, yuv, changed, h, w)
        out = av.VideoFrame.from_ndarray(np.ascontiguousarray(planes), format=self._fmt)
        out.pts = self._pts
        self._pts += 1
        packets = self._encoder(w, h).encode(out)
        data = b"".join(bytes(p) for p in packets)
        if not data:
            raise InputError(f"stream {self.stream_id}: the encoder held a frame back", self.source)
        self.gop_changed = True
        self.frames_reencoded += 1
        return data

    def _encoder(self, width: int, height: int):
        if self.encoder is None:
            av = _av()
            enc = av.CodecContext.create(CODECS[self.codec_name][1], "w")
            enc.width, enc.height, enc.pix_fmt = width, height, self._fmt
            enc.time_base = Fraction(1, 1000)
            params = [
                "keyint=1",  # every frame its own key frame, as EgoBlur's Gen2 tool writes
                "repeat-headers=1",  # VPS/SPS/PPS in each record: each decodes on its own
                "frame-threads=1",  # no frame held back: one record in, one out
                "bframes=0",
                f"crf={self.cfg.crf:g}",
                "log-level=error",
            ]
            enc.options = {"preset": self.cfg.preset, "x265-params": ":".join(params)}
            enc.open()
            self.encoder = enc
        return self.encoder


def _paste_yuv420(planes, yuv, changed, h: int, w: int) -> np.ndarray:
    """``planes`` (yuv420p as PyAV lays it out: Y, then U, then V rows) with ``yuv``'s
    values where ``changed`` (luma), and its chroma where any luma of the 2x2 block
    changed."""
    out = planes.copy()
    out[:h] = np.where(changed, yuv[:h], planes[:h])
    ch, cw = (h + 1) // 2, (w + 1) // 2
    pad = np.zeros((2 * ch, 2 * cw), bool)
    pad[:h, :w] = changed
    block = pad.reshape(ch, 2, cw, 2).any(axis=(1, 3))
    u0, v0 = h, h + h // 4
    for start in (u0, v0):  # each chroma plane: h / 4 rows of w, i.e. (h/2, w/2)
        src = yuv[start : start + h // 4].reshape(ch, cw)
        dst = out[start : start + h // 4].reshape(ch, cw)
        dst[...] = np.where(block, src, dst)
    return out
