"""A Recording from a folder of fisheye frames + MPS outputs (what ``and-build synth`` writes).

Layout::

    <root>/rgb/000000.jpg ...      raw fisheye RGB frames (sensor orientation), name = index
    <root>/rgb/frames.csv          index,t_ns (stream index, increasing; may skip frames)
    <root>/rgb/calibration.json    camera-rgb Fisheye624: label, model, params, width, height,
                                   valid_radius, max_solid_angle, device_T_camera (4x4), and
                                   the device's device_T_cpf (4x4, the central pupil frame)
    <root>/rgb/depth/000000.png    (optional) per frame, the distance along each pixel
                                   centre's ray to the surface it sees: 16-bit PNG, mm, 0 =
                                   nothing (``and_dataset.core.depth_png``); ingest turns it
                                   into the stored camera's z-depth
    <root>/mps/                    MPS outputs, as for a VRS recording
"""

from __future__ import annotations

import csv
import io
import json
import os
import stat
from pathlib import Path

import cv2
import numpy as np
from projectaria_tools.core import calibration as pa_calibration
from projectaria_tools.core.sophus import SE3

from and_dataset.core.checks import check_frame_clock
from and_dataset.core.depth_png import decode_depth_png
from and_dataset.core.errors import InputError
from and_dataset.core.untrusted import read_regular
from and_dataset.sources import mps as mps_io
from and_dataset.sources.jpeg import decode_jpeg, reduced_size
from and_dataset.sources.recording import Recording

RAY_DEPTH_DIR = "depth"  # rgb/depth/NNNNNN.png: ray distance per fisheye pixel, mm


FISHEYE624_PARAMS = 15  # f, cx, cy, k0..k5, p0, p1, s0..s3 (one focal length)
FINITE = "holds values that are not finite numbers"
# Every file of the folder is read whole, as a regular file (a FIFO there would block the
# read forever: refused by name), of at most these sizes.
MAX_SPEC_BYTES = 2**20  # calibration.json (a few kB)
MAX_LIST_BYTES = 2**28  # frames.csv (about 25 bytes a frame)
MAX_IMAGE_BYTES = 2**28  # one frame image or depth PNG


def _read_spec(path: Path) -> dict:
    data = read_regular(path, MAX_SPEC_BYTES)
    try:
        spec = json.loads(data)
    except (ValueError, RecursionError) as exc:
        raise InputError(f"cannot read camera calibration ({exc})", path) from exc
    if not isinstance(spec, dict):
        raise InputError("camera calibration is not a JSON object", path)
    return spec


def _rigid(spec: dict, key: str, path: Path) -> np.ndarray:
    """``spec[key]`` as a (4, 4) rotation plus translation, checked before any use."""
    try:
        T = np.asarray(spec[key], dtype=np.float64)
    except (ValueError, TypeError) as exc:
        raise InputError(f"{key} is not a 4x4 matrix ({exc})", path) from exc
    if T.shape != (4, 4):
        raise InputError(f"{key} must be a rigid 4x4 matrix, got shape {T.shape}", path)
    if not np.isfinite(T).all():
        raise InputError(f"{key} {FINITE}", path)
    R = T[:3, :3]
    rotation = np.allclose(R.T @ R, np.eye(3), atol=1e-6) and np.linalg.det(R) > 0
    if not rotation or not np.allclose(T[3], [0, 0, 0, 1]):
        raise InputError(f"{key} is not a rotation plus translation", path)
    return T


def _params(spec: dict, path: Path) -> np.ndarray:
    """The FISHEYE624 projection parameters: exactly 15 finite numbers, focal positive."""
    params = np.asarray(spec["params"], dtype=np.float64)  # ValueError: not numbers
    if params.shape != (FISHEYE624_PARAMS,):
        raise InputError(
            f"params holds {params.size} values, FISHEYE624 needs {FISHEYE624_PARAMS} "
            "(f, cx, cy, k0-k5, p0, p1, s0-s3)",
            path,
        )
    if not np.isfinite(params).all():
        raise InputError(f"params {FINITE}", path)
    if params[0] <= 0:
        raise InputError(f"params: the focal length must be positive, got {params[0]:g}", path)
    return params


def calibration_from_json(path: Path):
    """A projectaria-tools ``CameraCalibration`` from ``calibration.json`` (every field
    checked here: projectaria-tools would fail later, or give black frames for NaN)."""
    spec = _read_spec(path)
    try:
        if spec["model"] != "FISHEYE624":
            raise InputError(f"camera model {spec['model']} is not FISHEYE624", path)
        params = _params(spec, path)
        T = _rigid(spec, "device_T_camera", path)
        width, height = int(spec["width"]), int(spec["height"])
        radius, solid = spec.get("valid_radius"), float(spec["max_solid_angle"])
        radius = None if radius is None else float(radius)
        if width <= 0 or height <= 0:
            raise InputError(f"width and height must be positive, got {width}x{height}", path)
        if not all(np.isfinite(x) for x in (solid, 0.0 if radius is None else radius)):
            raise InputError(f"valid_radius or max_solid_angle {FINITE}", path)
        return pa_calibration.CameraCalibration(
            spec.get("label", "camera-rgb"),
            pa_calibration.CameraModelType.FISHEYE624,
            params,
            SE3.from_matrix(T),
            width,
            height,
            radius,
            solid,
            spec.get("serial", "synthetic"),
        )
    except (ValueError, KeyError, TypeError, OverflowError, RuntimeError) as exc:
        raise InputError(f"cannot read camera calibration ({exc})", path) from exc


def device_T_cpf_from_json(path: Path) -> np.ndarray:
    """The (4, 4) ``device_T_cpf`` of ``calibration.json``: ingest turns frames upright by it."""
    spec = _read_spec(path)
    if "device_T_cpf" not in spec:
        raise InputError(
            "no device_T_cpf (the device's central pupil frame, needed to turn frames "
            "upright); add it (projectaria-tools get_transform_device_cpf) or rerun synth",
            path,
        )
    return _rigid(spec, "device_T_cpf", path)


class FolderFrames:
    """Frames stored as image files, listed in ``frames.csv``."""

    def __init__(self, rgb_dir: Path):
        self.path = Path(rgb_dir)
        table = self.path / "frames.csv"
        if not table.exists():
            raise InputError("frame list not found", table)
        data = read_regular(table, MAX_LIST_BYTES)
        try:
            rows = list(csv.DictReader(io.StringIO(data.decode("utf-8"), newline="")))
        except (UnicodeDecodeError, csv.Error) as exc:  # binary or damaged
            raise InputError(f"frame list is not a readable CSV file ({exc})", table) from exc
        try:
            self.indices = np.array([int(r["index"]) for r in rows], dtype=np.int64)
            self.t_ns = np.array([int(r["t_ns"]) for r in rows], dtype=np.int64)
        except (KeyError, ValueError, TypeError, OverflowError) as exc:
            raise InputError(f"frame list needs integer columns index,t_ns ({exc})", table) from exc
        if len(rows) == 0:
            raise InputError("frame list is empty", table)
        if self.indices[0] < 0 or np.any(np.diff(self.indices) <= 0):
            raise InputError("frame indices must be increasing and non-negative", table)
        if np.any(np.diff(self.t_ns) <= 0):
            raise InputError("frame times must be increasing", table)
        check_frame_clock(self.indices, self.t_ns, table)
        # A folder may hold only some frames of the stream (e.g. every 6th, those clips use):
        # indices are stream indices, and the stream runs to the last one listed.
        self.stream_length = int(self.indices[-1]) + 1
        self.calibration = calibration_from_json(self.path / "calibration.json")
        self.device_T_cpf = device_T_cpf_from_json(self.path / "calibration.json")
        self.size = tuple(int(x) for x in self.calibration.get_image_size())
        self._files = {}
        for ext in (".jpg", ".png"):
            for f in sorted(self.path.glob(f"*{ext}")):
                if f.stem.isdigit():
                    if int(f.stem) in self._files:
                        raise InputError(
                            f"{self._files[int(f.stem)].name} and {f.name} are both frame "
                            f"{int(f.stem)} (numbers written two ways); remove one",
                            self.path,
                        )
                    self._files[int(f.stem)] = f
        self.has_ray_depth = (self.path / RAY_DEPTH_DIR).is_dir()

    # JPEG (or PNG) files, which OpenCV decodes on the fast path: ``--decoder auto`` picks it.
    payload = "jpg"
    video_decoder = ""

    def __len__(self) -> int:
        return len(self.t_ns)

    def __getstate__(self) -> dict:  # the calibration object does not pickle: reopen
        return {"path": str(self.path)}

    def __setstate__(self, state: dict) -> None:
        self.__init__(Path(state["path"]))

    def ray_depth(self, index: int) -> np.ndarray:
        """Frame ``index``'s ray distance (H, W) float32 m at full size, 0 = nothing seen;
        only for a folder with ``rgb/depth/`` (``has_ray_depth``)."""
        path = self.ray_depth_file(index)
        depth = decode_depth_png(read_regular(path, MAX_IMAGE_BYTES), path)
        w, h = self.size
        if depth.shape != (h, w):
            raise InputError(
                f"depth is {depth.shape[1]}x{depth.shape[0]}, the frames are {w}x{h}", path
            )
        return depth

    def image_file(self, index: int) -> Path | None:
        """Frame ``index``'s image file (``NNNNNN.jpg`` or ``.png``); None where none is."""
        return self._files.get(int(index))

    def ray_depth_file(self, index: int) -> Path:
        """Frame ``index``'s ray-distance PNG (read only where ``has_ray_depth``)."""
        return self.path / RAY_DEPTH_DIR / f"{int(index):06d}.png"

    def decode(self, index: int, scale: int = 1, decoder: str = "projectaria") -> np.ndarray:
        """Frame ``index`` as (H, W, 3) uint8 RGB; with ``decoder="jpeg"`` at 1/``scale``
        size (DCT-scaled JPEG; block means of the full image for PNG). OpenCV decodes both."""
        if decoder != "jpeg" and scale != 1:
            raise ValueError("the reference decoder decodes at full size only")
        path = self.image_file(index)
        if path is None:
            raise InputError(f"frame {index} listed but its image file is missing", self.path)
        jpeg = path.suffix == ".jpg"  # DCT-scaled; other formats: full size, block means
        rgb = decode_jpeg(read_regular(path, MAX_IMAGE_BYTES), scale if jpeg else 1)
        if not jpeg and scale > 1 and rgb is not None:
            rgb = cv2.resize(rgb, reduced_size(self.size, scale), interpolation=cv2.INTER_AREA)
        w, h = reduced_size(self.size, scale)
        if rgb is None or rgb.shape != (h, w, 3):
            raise InputError("frame image cannot be decoded or has the wrong size", path)
        return rgb


def file_problem(path: Path | str, max_bytes: int | None = None) -> str | None:
    """Why ``path`` cannot be a file a reader takes (missing, not a regular file, empty,
    over ``max_bytes``), from one ``stat`` that follows links as the readers do; None when
    it can."""
    try:
        st = os.stat(path)
    except FileNotFoundError:
        return "is missing"
    except OSError as exc:
        return f"cannot be read ({exc.strerror})"
    except ValueError:  # a NUL byte in the name (a hand-edited list)
        return "cannot be read (its name holds a NUL byte)"
    if not stat.S_ISREG(st.st_mode):
        return "is not a regular file"
    if st.st_size == 0:
        return "is empty"
    if max_bytes is not None and st.st_size > max_bytes:
        return f"is {st.st_size:,} bytes, more than the {max_bytes:,} a frame file may have"
    return None


def open_folder_frames(root: Path) -> FolderFrames:
    """The frames of the recording folder ``root`` (``rgb/``), refused by name when
    ``root`` is missing or a file."""
    root = Path(root)
    if root.is_file():
        raise InputError("is a file, not a recording folder (rgb/ + mps/)", root)
    if not root.is_dir():
        raise InputError("recording folder not found", root)
    return FolderFrames(root / "rgb")


def open_folder_recording(
    root: Path,
    name: str | None = None,
    location: str = "",
    split: str | None = None,
    online_calibration: bool = False,
) -> Recording:
    """Open ``root`` (``rgb/`` + ``mps/``) as a Recording."""
    frames = open_folder_frames(root)
    root = Path(root)
    return mps_io.assemble_recording(
        name or root.name,
        frames,
        root / "mps",
        location,
        split,
        online_calibration,
        extra_inputs={"frames": frames.path / "frames.csv"},
    )


def open_synthetic_recording(root: Path, name: str | None = None, location: str = "synthetic"):
    """The ``Recording`` of a synthetic folder (``and-build synth``), read as any frame folder."""
    return open_folder_recording(Path(root), name=name, location=location)
