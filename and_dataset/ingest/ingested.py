"""Reading API for ingested recordings: ``read_ingested(path)``."""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from and_dataset.core.atomic import DATASET, PARTIAL_MARK, SYNTHETIC
from and_dataset.core.checks import (
    check_frame_clock,
    location_problem,
    name_problem,
    split_problem,
)
from and_dataset.core.depth_png import DEPTH_DIR, DEPTH_FILE_COLUMN
from and_dataset.core.errors import InputError
from and_dataset.core.jpeg import decode_rgb
from and_dataset.core.untrusted import check_listed_files
from and_dataset.geometry.camera import Pinhole
from and_dataset.sources.mps import MAX_GRAVITY, MAX_WORLD_M  # the bounds MPS is read with

FORMAT = "and-ingested"
FORMAT_VERSION = "1.0"
MANIFEST = "manifest.json"
FOCAL_RANGE = 1000.0  # camera.json focal lengths within side/1000..side*1000 (shards.validate's)
MAX_SIDE = 8192  # px, a stored frame's side ingest makes: the largest Aria frame is 4032 px


def is_complete(folder: Path) -> bool:
    """True when ``folder`` holds a finished ingest (manifest with the complete marker)."""
    try:
        return json.loads((Path(folder) / MANIFEST).read_text()).get("complete") is True
    except (OSError, ValueError, RecursionError, AttributeError):
        return False


@dataclass
class IngestedRecording:
    """One ingested recording. Row ``i`` of every array is the ``i``-th stored frame."""

    path: Path
    manifest: dict
    camera: dict

    @cached_property
    def _frames(self):
        source = self.path / "frames.parquet"
        try:
            table = pq.read_table(source)
            names = set(table.column_names)  # decoded here: damaged names raise here
        except (OSError, pa.ArrowInvalid, UnicodeDecodeError) as exc:
            raise InputError(f"cannot read the frames table ({exc})", source) from exc
        missing = {"frame_index", "t_ns", "file", "world_T_camera", "gravity_world", "pose_valid"}
        missing -= names
        if missing:
            raise InputError(f"has no column {', '.join(sorted(missing))}", source)
        check_frame_clock(table["frame_index"].to_numpy(), table["t_ns"].to_numpy(), source)
        _check_increasing(table, source)
        _check_poses(table, source)
        for column, folder in (("file", "frames"), (DEPTH_FILE_COLUMN, DEPTH_DIR)):
            if column in table.column_names:
                check_listed_files(self.path, table[column].to_pylist(), folder, source)
        return table

    @property
    def name(self) -> str:
        return self.manifest["name"]

    def __len__(self) -> int:
        return self._frames.num_rows

    @property
    def pinhole(self) -> Pinhole:
        c = self.camera
        return Pinhole(c["width"], c["height"], c["fx"], c["fy"], c["cx"], c["cy"])

    @property
    def K(self) -> np.ndarray:
        """(3, 3) intrinsics of every stored (upright) frame."""
        return np.asarray(self.camera["K"], dtype=np.float64)

    @property
    def device_T_camera(self) -> np.ndarray:
        """(4, 4) the stored upright camera in the device frame."""
        return np.asarray(self.camera["device_T_camera"], dtype=np.float64)

    @property
    def device_T_cpf(self) -> np.ndarray:
        """(4, 4) the central pupil frame (CPF: X left, Y up, Z forward) in the device frame."""
        return self._matrix("device_T_cpf")

    @property
    def camera_T_cpf(self) -> np.ndarray:
        """(4, 4) the CPF in the stored upright camera frame (eye gaze lives in the CPF)."""
        return self._matrix("camera_T_cpf")

    @property
    def upright_turn_cw_deg(self) -> int:
        """Clockwise turn (0, 90, 180, 270) from the sensor image to the stored frames."""
        return int(self._required("upright_turn_cw_deg"))

    def _matrix(self, key: str) -> np.ndarray:
        return np.asarray(self._required(key), dtype=np.float64).reshape(4, 4)

    def _required(self, key: str):
        if key not in self.camera:
            raise InputError(
                f"camera.json has no {key} (ingested by an older version); ingest the "
                "recording again, replacing this output",
                self.path,
            )
        return self.camera[key]

    @cached_property
    def t_ns(self) -> np.ndarray:
        return self._frames["t_ns"].to_numpy()

    @cached_property
    def frame_index(self) -> np.ndarray:
        return self._frames["frame_index"].to_numpy()

    @cached_property
    def world_T_camera(self) -> np.ndarray:
        flat = self._frames["world_T_camera"].combine_chunks().flatten().to_numpy()
        return flat.reshape(-1, 4, 4)

    @cached_property
    def gravity_world(self) -> np.ndarray:
        return self._frames["gravity_world"].combine_chunks().flatten().to_numpy().reshape(-1, 3)

    @cached_property
    def pose_valid(self) -> np.ndarray:
        return self._frames["pose_valid"].to_numpy(zero_copy_only=False)

    @property
    def column_names(self) -> list[str]:
        return self._frames.column_names

    def column(self, name: str) -> np.ndarray:
        """Any per-frame column of frames.parquet (``pose_dt_ns``, ``gaze_yaw``, ...); one
        it does not have (``gaze_*`` without eye gaze, ``depth_file`` without depth) raises
        ``InputError`` listing those it has (``column_names``)."""
        if name not in self._frames.column_names:
            raise InputError(
                f"has no column {name} (its columns: {', '.join(self.column_names)})",
                self.path / "frames.parquet",
            )
        return self._frames[name].to_numpy(zero_copy_only=False)

    def image_path(self, i: int) -> Path:
        return self.path / self._frames["file"][int(i)].as_py()

    def image(self, i: int) -> np.ndarray:
        """Stored frame ``i`` as (H, W, 3) uint8 RGB, upright. A truncated or corrupt JPEG
        raises ``InputError`` naming the file (strict decoding: never a part-grey image)."""
        path = self.image_path(i)
        try:
            data = path.read_bytes()
        except OSError as exc:
            raise InputError("frame image missing or unreadable", path) from exc
        return decode_rgb(data, where=path)

    @cached_property
    def points(self) -> np.ndarray:
        """Filtered point cloud (M, 3) float32 in the world frame."""
        path = self.path / "points.parquet"
        try:
            t = pq.read_table(path, columns=["x", "y", "z"])
            xyz = np.stack([t[k].to_numpy() for k in ("x", "y", "z")], axis=1)
        except (OSError, ValueError, KeyError, TypeError) as exc:  # ArrowInvalid: a ValueError
            why = " ".join(str(exc).split())[:160]
            raise InputError(f"not a readable point cloud ({why})", path) from exc
        if not np.isfinite(xyz).all():
            raise InputError("point cloud holds NaN or infinite coordinates", path)
        return xyz


def read_ingested(path: Path | str) -> IngestedRecording:
    """Open an ingested recording folder; refuses one whose ingest did not complete."""
    path = Path(path)
    if not path.is_dir():
        raise InputError("ingested recording not found", path)
    if not is_complete(path):
        _refuse_other_kind(path)
        if not (path / MANIFEST).exists():  # ingest renames its folder into place complete
            why = "is not an ingested recording (no manifest.json)"
            raise InputError(f"{why}; ingest it first with `and-build ingest`", path)
        raise InputError("ingest is incomplete (no complete manifest.json); rerun ingest", path)
    manifest = _json_object(path / MANIFEST)
    if manifest.get("format") != FORMAT:
        raise InputError(f"not an ingested recording (format {manifest.get('format')!r})", path)
    _check_manifest(manifest, path / MANIFEST)
    camera = _json_object(path / "camera.json")
    _check_camera(camera, path / "camera.json")
    return IngestedRecording(path=path, manifest=manifest, camera=camera)


def _check_poses(table, source: Path) -> None:
    """Every valid pose a finite rigid transform within MAX_WORLD_M of the origin, every
    gravity finite: an edited frames.parquet with 1e308 or NaN there is refused."""
    if not {"world_T_camera", "pose_valid", "gravity_world"} <= set(table.column_names):
        return
    T = table["world_T_camera"].combine_chunks().flatten().to_numpy().reshape(-1, 4, 4)
    g = table["gravity_world"].combine_chunks().flatten().to_numpy().reshape(-1, 3)
    valid = table["pose_valid"].to_numpy(zero_copy_only=False).astype(bool)
    with np.errstate(all="ignore"):
        R = T[:, :3, :3]
        rigid = np.abs(np.swapaxes(R, 1, 2) @ R - np.eye(3)).max(axis=(1, 2)) < 1e-4
        ok = (
            np.isfinite(T).all(axis=(1, 2))
            & (np.abs(T[:, :3, 3]).max(axis=1) <= MAX_WORLD_M)
            & rigid
            & (np.abs(T[:, 3] - [0.0, 0.0, 0.0, 1.0]).max(axis=1) < 1e-9)
            & np.isfinite(g).all(axis=1)
            & (np.abs(g).max(axis=1) < MAX_GRAVITY)
        )
    bad = np.flatnonzero(valid & ~ok)
    if len(bad):
        raise InputError(
            f"row {int(bad[0])}: world_T_camera / gravity_world is not a finite rigid pose "
            f"within {MAX_WORLD_M:g} m of the origin ({len(bad)} rows); ingest the recording "
            "again",
            source,
        )


def _check_increasing(table, source: Path) -> None:
    """Frame numbers and capture times increase row by row, as ingest writes them."""
    for column in ("frame_index", "t_ns"):
        values = table[column].to_numpy()
        back = np.flatnonzero(np.diff(values) <= 0)
        if len(back):
            k = int(back[0]) + 1
            raise InputError(
                f"row {k}: {column} {int(values[k])} is not after row {k - 1}'s "
                f"{int(values[k - 1])}; frame numbers and times must increase",
                source,
            )


def _count(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool) and 0 <= v <= 2**31


def _check_manifest(manifest: dict, path: Path) -> None:
    """The fields later stages read: name, location, split, counts."""
    bad = [k for k in ("name",) if not isinstance(manifest.get(k), str) or not manifest[k]]
    bad += [k for k in ("location", "split") if not isinstance(manifest.get(k), str | None)]
    counts = manifest.get("counts")
    if not isinstance(counts, dict) or not _count(counts.get("frames_in_stream")):
        bad.append("counts.frames_in_stream")
    if bad:
        raise InputError(f"damaged: {', '.join(bad)} missing or of the wrong type", path)
    for field, problem in (
        ("name", name_problem(manifest["name"])),
        ("location", location_problem(manifest.get("location") or "")),  # None: no location
        ("split", split_problem(manifest.get("split"))),
    ):
        if problem:
            raise InputError(f"damaged: {field} {problem}", path)


def _check_camera(camera: dict, path: Path) -> None:
    """Size, pinhole numbers and the 3x3 / 4x4 matrices, as numbers of the right shape."""
    bad = [k for k in ("width", "height") if not _count(camera.get(k)) or camera[k] < 1]
    for k in ("fx", "fy", "cx", "cy"):
        v = camera.get(k)
        if not (isinstance(v, int | float) and not isinstance(v, bool) and _finite(v)):
            bad.append(k)
    for k, shape, required in (
        ("K", (3, 3), True),
        ("device_T_camera", (4, 4), True),
        ("device_T_cpf", (4, 4), False),
        ("camera_T_cpf", (4, 4), False),
    ):
        if k not in camera and not required:
            continue
        try:
            m = np.asarray(camera.get(k), dtype=np.float64)
        except (ValueError, TypeError, OverflowError):  # an int beyond float64 too
            m = None
        if m is None or m.shape != shape or not np.isfinite(m).all():
            bad.append(k)
    if bad:
        raise InputError(f"damaged: {', '.join(bad)} missing or not numbers of their shape", path)
    _check_pinhole(camera, path)


def _check_pinhole(camera: dict, path: Path) -> None:
    """fx/fy/cx/cy and K are the pinhole of a width x height frame: the rule
    ``and-build validate`` applies to the frames a dataset stores (focal lengths within
    side / FOCAL_RANGE .. side * FOCAL_RANGE, principal point inside, no skew)."""
    w, h = camera["width"], camera["height"]
    side = max(w, h)
    K = np.asarray(camera["K"], dtype=np.float64)
    given = (camera["fx"], camera["fy"], camera["cx"], camera["cy"])
    for name, (fx, fy, cx, cy) in (
        ("fx, fy, cx, cy", given),
        ("K", (K[0, 0], K[1, 1], K[0, 2], K[1, 2])),
    ):
        ok = (
            side / FOCAL_RANGE <= min(fx, fy)
            and max(fx, fy) <= side * FOCAL_RANGE
            and -0.5 <= cx <= w - 0.5
            and -0.5 <= cy <= h - 0.5
        )
        if name == "K":
            ok = ok and max(abs(K[0, 1]), abs(K[1, 0])) < 1e-9 and list(K[2]) == [0.0, 0.0, 1.0]
        if not ok:
            raise InputError(
                f"{name} (fx {fx:g}, fy {fy:g}, cx {cx:g}, cy {cy:g}) is not the pinhole of a "
                f"{w}x{h} frame (focal lengths within side/{FOCAL_RANGE:g}..side*"
                f"{FOCAL_RANGE:g}, no skew, principal point inside the frame)",
                path,
            )


def _finite(v: int | float) -> bool:
    """Whether a JSON number is a finite float64 (an int beyond its range is not)."""
    try:
        return bool(np.isfinite(float(v)))
    except OverflowError:
        return False


def _json_object(path: Path) -> dict:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise InputError(f"cannot read ({exc.strerror})", path) from exc
    except (ValueError, RecursionError) as exc:
        raise InputError(f"not valid JSON ({str(exc)[:160]})", path) from exc
    if not isinstance(data, dict):
        raise InputError(f"holds a JSON {type(data).__name__}, an object expected", path)
    return data


def _refuse_other_kind(path: Path) -> None:
    """Name what ``path`` is when it is a dataset or a work folder, not one recording."""
    if DATASET.owns(path):
        raise InputError(
            "is an AND dataset, not an ingested recording; give one recording of the work "
            "folder `and-build ingest` wrote (WORK/<name>)",
            path,
        )
    if SYNTHETIC.owns(path):
        why = "is a synthetic recording, not an ingested one; ingest it first with"
        raise InputError(f"{why} `and-build ingest --folder PATH ...`", path)
    names = [c.name for c in sorted(path.iterdir()) if c.is_dir() and is_complete(c)]
    if names:
        raise InputError(
            f"is a work folder, not one ingested recording; give one of its recordings "
            f"(e.g. {path / names[0]})",
            path,
        )


def interrupted_replacement(aside: Path) -> bool:
    """True for ``.<name>.replaced``, a complete recording that an ``--overwrite`` set
    aside and was stopped before its new one arrived (``<name>`` is missing): the next
    ingest or import of ``<name>`` puts it back."""
    name = aside.name
    if not (name.startswith(".") and name.endswith(".replaced")) or aside.is_symlink():
        return False
    final = aside.parent / name[1 : -len(".replaced")]
    return aside.is_dir() and is_complete(aside) and not final.exists()


def unfinished_build(partial: Path) -> bool:
    """True for ``.<name>.partial`` holding the mark of an atomic build (``core.atomic``):
    an ingest that was killed, or is still running, before ``<name>`` (missing) arrived."""
    if not (partial.name[:1] == "." and partial.name.endswith(".partial")) or partial.is_symlink():
        return False
    final = partial.parent / partial.name[1 : -len(".partial")]
    return partial.is_dir() and (partial / PARTIAL_MARK).is_file() and not final.exists()


def find_recordings(path: Path | str) -> tuple[list[Path], list[Path]]:
    """``(complete, incomplete)`` ingested recordings in a work folder, or ``path`` itself
    when it is one recording folder."""
    path = Path(path)
    if not path.is_dir():
        raise InputError("work folder not found", path)
    if DATASET.owns(path):
        raise InputError(
            "is an AND dataset, not ingested recordings (give the work folder of "
            "`and-build ingest`; `and-build info` reads datasets)",
            path,
        )
    if (path / MANIFEST).exists() or (path / "frames.parquet").exists():
        return ([path], []) if is_complete(path) else ([], [path])
    complete, incomplete = [], []
    for child in sorted(path.iterdir()):
        if interrupted_replacement(child) or unfinished_build(child):
            final = child.parent / child.name[1:].rsplit(".", 1)[0]
            incomplete += [] if final in incomplete else [final]
        if child.is_dir() and not child.name.startswith("."):
            if is_complete(child):
                complete.append(child)
            elif (child / MANIFEST).exists() or (child / "frames.parquet").exists():
                incomplete.append(child)  # other folders (a dataset, notes) are not ours
    return complete, incomplete
