"""A Recording from an Aria VRS file and its MPS folder (projectaria-tools)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from projectaria_tools.core import data_provider
from projectaria_tools.core.sensor_data import TimeDomain
from projectaria_tools.core.stream_id import StreamId

from and_dataset.core.errors import InputError
from and_dataset.core.native_log import capture_native_stderr
from and_dataset.core.untrusted import check_regular
from and_dataset.sources import mps as mps_io
from and_dataset.sources.jpeg import decode_jpeg, reduced_size
from and_dataset.sources.recording import Recording

RGB_STREAM = "214-1"
RGB_LABEL = "camera-rgb"


class VrsFrames:
    """RGB frames of a VRS file, decoded on demand: by projectaria-tools (the reference),
    or read raw with pyvrs and decoded by libjpeg-turbo, DCT-scaled (``jpeg``; the
    same pixels at scale 1, sources/jpeg.py)."""

    def __init__(self, path: Path):
        self.path = Path(path)
        if not self.path.exists():
            raise InputError("VRS file not found", self.path)
        check_regular(self.path)  # a FIFO or folder: refused by name, never opened
        try:
            with capture_native_stderr() as log:
                provider = data_provider.create_vrs_data_provider(str(self.path))
        except RuntimeError as exc:  # a file cut short: "Fail to read all configuration records"
            raise InputError(f"not a readable VRS file ({exc})", self.path) from exc
        if provider is None:
            why = log.lines("ERROR")
            raise InputError(f"not a readable VRS file ({why[0] if why else 'open failed'})", path)
        dropped = log.lines("beyond the end of the file")
        if dropped:
            raise InputError(f"truncated VRS file: {dropped[0]}", self.path)
        self.stream = StreamId(RGB_STREAM)
        streams = {str(s) for s in provider.get_all_streams()}
        if RGB_STREAM not in streams:
            raise InputError(
                f"no RGB stream {RGB_STREAM} (streams: {', '.join(sorted(streams))})", self.path
            )
        self._provider = provider
        with capture_native_stderr():  # reads every RGB record; a damaged one is logged
            t_ns = provider.get_timestamps_ns(self.stream, TimeDomain.DEVICE_TIME)
        self.t_ns = np.asarray(t_ns, dtype=np.int64)
        if len(self.t_ns) == 0:
            raise InputError(f"RGB stream {RGB_STREAM} holds no frames", self.path)
        self.indices = np.arange(len(self.t_ns), dtype=np.int64)
        self.stream_length = len(self.t_ns)
        calib = provider.get_device_calibration()
        self.calibration = None if calib is None else calib.get_camera_calib(RGB_LABEL)
        if self.calibration is None:
            raise InputError(f"no factory calibration for {RGB_LABEL}", self.path)
        # (4, 4) the central pupil frame (CPF) in the device frame: the wearer's head axes.
        self.device_T_cpf = calib.get_transform_device_cpf().to_matrix()
        w, h = (int(x) for x in self.calibration.get_image_size())
        self.size = (w, h)
        # projectaria-tools' video decoder of the RGB stream ("H.265/SW/hevc"; HW where its
        # build finds CUDA), as its open log says; "" for JPEG streams.
        self.video_decoder = _video_decoder(log, self.size)
        self._records = None  # pyvrs records of the RGB stream, opened on first raw read
        self._payload = None

    def __len__(self) -> int:
        return len(self.t_ns)

    @property
    def provider(self):
        """The projectaria-tools ``VrsDataProvider`` of the file (every stream)."""
        return self._provider

    # Pickled by path: a worker process opens its own decoder.
    def __getstate__(self) -> dict:
        return {"path": str(self.path)}

    def __setstate__(self, state: dict) -> None:
        self.__init__(Path(state["path"]))

    def decode(self, index: int, scale: int = 1, decoder: str = "projectaria") -> np.ndarray:
        """Frame ``index`` as (H, W, 3) uint8 RGB, sensor orientation; ``decoder="jpeg"``
        decodes the raw payload at 1/``scale`` size (H / scale, W / scale rounded up)."""
        if decoder == "jpeg":
            return self._decode_jpeg(int(index), scale)
        if scale != 1:
            raise ValueError("projectaria-tools decodes at full size only")
        image, record = self._provider.get_image_data_by_index(self.stream, int(index))
        pixels = image.to_numpy_array() if image.is_valid() else None
        if pixels is None or pixels.shape[:2] != (self.size[1], self.size[0]):
            raise InputError(f"RGB frame {index} cannot be decoded", self.path)
        if pixels.ndim == 2:  # a monochrome RGB stream is not an Aria configuration we use
            raise InputError(f"RGB frame {index} is single-channel", self.path)
        return pixels

    @property
    def payload(self) -> str:
        """The RGB payload format: "jpg" (Gen1), "video/H.265" (Gen2), or another VRS
        image format, from the stream's first data record."""
        if self._payload is None:
            from pyvrs import ImageConversion, SyncVRSReader

            with capture_native_stderr():
                reader = SyncVRSReader(str(self.path))
                reader.set_stream_image_conversion(RGB_STREAM, ImageConversion.RAW_BUFFER)
                records = reader.filtered_by_fields(stream_ids={RGB_STREAM}, record_types={"data"})
                spec = records[0].image_specs[0] if len(records) else None
                reader.close()
            if spec is None:
                raise InputError(
                    f"RGB stream {RGB_STREAM}: no data record pyvrs can read", self.path
                )
            fmt = str(spec.image_format)
            self._payload = f"video/{spec.codec_name}" if fmt == "video" else fmt
        return self._payload

    def _raw_records(self):
        if self._records is None:
            from pyvrs import ImageConversion, SyncVRSReader

            with capture_native_stderr():
                reader = SyncVRSReader(str(self.path))
                reader.set_stream_image_conversion(RGB_STREAM, ImageConversion.RAW_BUFFER)
                records = reader.filtered_by_fields(stream_ids={RGB_STREAM}, record_types={"data"})
            if len(records) != self.stream_length:
                raise InputError(
                    f"pyvrs finds {len(records)} RGB records, projectaria-tools "
                    f"{self.stream_length}; use --decoder projectaria",
                    self.path,
                )
            self._records = records
        return self._records

    def raw_jpeg(self, index: int) -> np.ndarray:
        """The JPEG payload of frame ``index`` as stored in the VRS, (bytes,) uint8; a
        record pyvrs cannot read (damaged bytes) is an ``InputError`` naming the frame."""
        records = self._raw_records()
        try:  # not inside capture_native_stderr: it would swap fds 1 and 2 under the other
            record = records[index]  # threads on every frame (VRS logs a damaged record)
        except RuntimeError as exc:  # pyvrs: "Read error: invalid data (#1011)"
            raise InputError(f"RGB frame {index} cannot be decoded", self.path) from exc
        spec = record.image_specs[0]
        if spec.image_format != "jpg":
            raise InputError(
                f"RGB frames are {spec.image_format}, not JPEG: use --decoder projectaria",
                self.path,
            )
        if abs(record.timestamp * 1e9 - self.t_ns[index]) > 1e3:
            raise InputError(
                f"RGB record {index} is at {record.timestamp:.6f} s, projectaria-tools' frame "
                f"at {self.t_ns[index] / 1e9:.6f} s; use --decoder projectaria",
                self.path,
            )
        return record.image_blocks[0]

    def _decode_jpeg(self, index: int, scale: int) -> np.ndarray:
        pixels = decode_jpeg(self.raw_jpeg(index), scale)
        w, h = reduced_size(self.size, scale)
        if pixels is None or pixels.shape != (h, w, 3):
            raise InputError(f"RGB frame {index} cannot be decoded", self.path)
        return pixels


def _video_decoder(log, size: tuple[int, int]) -> str:
    """ "H.265/SW/hevc" from projectaria-tools' open log line for a ``size`` video stream."""
    tag = f"video/{size[0]}x{size[1]}/"
    for line in log.lines("make_xprs_decoder"):
        if tag in line and ": " in line:
            return line.rsplit(": ", 1)[-1].split(",")[0].strip()
    return ""


def open_vrs_recording(
    vrs: Path,
    mps_root: Path,
    name: str | None = None,
    location: str = "",
    split: str | None = None,
    online_calibration: bool = False,
) -> Recording:
    """Open a VRS + MPS pair; every file is checked here, before any output is written."""
    vrs, mps_root = Path(vrs), Path(mps_root)
    frames = VrsFrames(vrs)
    return mps_io.assemble_recording(
        name or vrs.stem,
        frames,
        mps_root,
        location,
        split,
        online_calibration,
        extra_inputs={"vrs": vrs},
    )
