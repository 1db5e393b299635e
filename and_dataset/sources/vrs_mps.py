"""A Recording from an Aria VRS file and its MPS folder (projectaria-tools)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from projectaria_tools.core import data_provider
from projectaria_tools.core.sensor_data import TimeDomain
from projectaria_tools.core.stream_id import StreamId

from and_dataset.errors import InputError
from and_dataset.native_log import capture_native_stderr
from and_dataset.sources import mps as mps_io
from and_dataset.sources.recording import Recording

RGB_STREAM = "214-1"
RGB_LABEL = "camera-rgb"


class VrsFrames:
    """RGB frames of a VRS file, decoded with projectaria-tools on demand."""

    def __init__(self, path: Path):
        self.path = Path(path)
        if not self.path.is_file():
            raise InputError("VRS file not found", self.path)
        with capture_native_stderr() as log:
            provider = data_provider.create_vrs_data_provider(str(self.path))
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
        self.t_ns = np.asarray(
            provider.get_timestamps_ns(self.stream, TimeDomain.DEVICE_TIME), dtype=np.int64
        )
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

    def __len__(self) -> int:
        return len(self.t_ns)

    # Pickled by path: a worker process opens its own decoder.
    def __getstate__(self) -> dict:
        return {"path": str(self.path)}

    def __setstate__(self, state: dict) -> None:
        self.__init__(Path(state["path"]))

    def decode(self, index: int) -> np.ndarray:
        """Frame ``index`` as (H, W, 3) uint8 RGB, sensor orientation."""
        image, record = self._provider.get_image_data_by_index(self.stream, int(index))
        pixels = image.to_numpy_array() if image.is_valid() else None
        if pixels is None or pixels.shape[:2] != (self.size[1], self.size[0]):
            raise InputError(f"RGB frame {index} cannot be decoded", self.path)
        if pixels.ndim == 2:  # a monochrome RGB stream is not an Aria configuration we use
            raise InputError(f"RGB frame {index} is single-channel", self.path)
        return pixels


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
