"""People's 3D points at a frame's time, for the dynamic non-collision score (``Col_dyn``).

A provider answers ``points(recording_id, frame_index, t_ns) -> (P, 3)`` world points of
every person at that instant. Two are built in:

- ``SyntheticPeople``: the exact people of a synthetic recording (``and-build synth``),
  rebuilt from its ``ground_truth/scene.json`` and sampled on their surfaces.
- ``DepthMaskPeople``: per-frame person masks and metric depth the user brings (any depth
  and segmentation model), unprojected with the dataset's intrinsics and poses; where a
  frame has no depth file, the depth the dataset stores (``frames.depth_png``) is used.

The layout of the user's files is in docs/metrics.md.
"""

from __future__ import annotations

import json
import os
import stat
import tokenize
from pathlib import Path
from typing import Protocol

import cv2
import numpy as np

from and_dataset.core.errors import AndError, InputError
from and_dataset.core.untrusted import NUMERIC_KINDS, png_size, read_regular
from and_dataset.geometry.camera import Pinhole
from and_dataset.lookout.evaluate.same_data import check_people_json, synthetic_check
from and_dataset.lookout.evaluate.stored_depth import StoredDepth
from and_dataset.shards.depth_frames import resize_depth
from and_dataset.shards.reader import AndDataset, fixed_to_numpy


class PeopleProvider(Protocol):
    """Where the people are: world points (P, 3) at one frame of a recording."""

    name: str

    def points(
        self,
        recording_id: str,
        frame_index: int,
        t_ns: int,
        near: np.ndarray | None = None,
        radius_m: float = np.inf,
    ) -> np.ndarray:
        """World points (P, 3); all of those within ``radius_m`` of ``near`` (M, 3) at least."""
        ...


# --- synthetic recordings: exact people ------------------------------------------------------


def _cylinder_surface(xy, radius: float, top: float, spacing: float) -> np.ndarray:
    """Points on a vertical cylinder's side (z in [0, top]) and top disc, ``spacing`` apart."""
    n_a = max(8, int(np.ceil(2 * np.pi * radius / spacing)))
    n_z = max(2, int(np.ceil(top / spacing)) + 1)
    a = np.linspace(0, 2 * np.pi, n_a, endpoint=False)
    z = np.linspace(0.0, top, n_z)
    A, Z = np.meshgrid(a, z)
    side = np.stack([radius * np.cos(A), radius * np.sin(A), Z], axis=-1).reshape(-1, 3)
    rings = [np.zeros((1, 3))]
    for r in np.linspace(spacing, radius, max(1, int(np.ceil(radius / spacing)))):
        n = max(6, int(np.ceil(2 * np.pi * r / spacing)))
        b = np.linspace(0, 2 * np.pi, n, endpoint=False)
        rings.append(np.stack([r * np.cos(b), r * np.sin(b), np.zeros(n)], axis=1))
    cap = np.concatenate(rings) + [0.0, 0.0, top]
    return np.concatenate([side, cap]) + [xy[0], xy[1], 0.0]


def _ellipsoid_surface(centre, radii, yaw: float, spacing: float) -> np.ndarray:
    """Points on an ellipsoid (semi-axes forward, sideways, up; forward at ``yaw``)."""
    n_lat = max(6, int(np.ceil(np.pi * max(radii) / spacing)) + 1)
    n_lon = max(8, int(np.ceil(2 * np.pi * max(radii) / spacing)))
    lat = np.linspace(-np.pi / 2, np.pi / 2, n_lat)
    lon = np.linspace(0, 2 * np.pi, n_lon, endpoint=False)
    La, Lo = np.meshgrid(lat, lon)
    local = np.stack(
        [
            radii[0] * np.cos(La) * np.cos(Lo),
            radii[1] * np.cos(La) * np.sin(Lo),
            radii[2] * np.sin(La),
        ],
        axis=-1,
    ).reshape(-1, 3)
    c, s = np.cos(yaw), np.sin(yaw)
    world = np.stack(
        [c * local[:, 0] - s * local[:, 1], s * local[:, 0] + c * local[:, 1], local[:, 2]], axis=1
    )
    return world + np.asarray(centre)


class SyntheticPeople:
    """The people of synthetic recordings, exact: body cylinders and head ellipsoids.

    ``root`` is one synthetic recording folder or a folder of them; a dataset recording
    ``rid`` is read from ``root/rid`` (or ``root`` itself when its name is ``rid``).
    Surfaces are sampled about ``spacing_m`` apart, so a distance to them is exact to
    about ``spacing_m / 2``.
    """

    name = "synthetic"

    def __init__(self, root: Path | str, spacing_m: float = 0.02, dataset=None):
        self.root, self.spacing = Path(root), float(spacing_m)
        self.same = None if dataset is None else synthetic_check(dataset)  # refuses another walk
        self._scenes: dict[str, tuple] = {}
        self._templates: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}

    def _folder(self, recording_id: str) -> Path:
        for folder in (self.root / recording_id, self.root):
            if folder.name == recording_id and (folder / "ground_truth" / "scene.json").is_file():
                if self.same is not None:
                    self.same.check(folder, recording_id)
                return folder
        raise InputError(
            f"no synthetic recording {recording_id!r} here (wanted "
            f"{recording_id}/ground_truth/scene.json)",
            self.root,
        )

    def _scene(self, recording_id: str):
        if recording_id not in self._scenes:
            from and_dataset.synthetic.scene import Person

            path = self._folder(recording_id) / "ground_truth" / "scene.json"
            try:
                meta = json.loads(path.read_text())
                people = tuple(_person(Person, p) for p in meta["scene"]["people"])
                zero_ns = int(meta["time"]["walk_clock_zero_ns"])
            except (OSError, ValueError, KeyError, TypeError) as exc:
                raise InputError(f"not a readable synthetic scene ({exc})", path) from exc
            reach = np.array([[p.radius + max(p.HEAD_RADII)] for p in people]).reshape(-1, 1)
            lo = np.array([p.path_xy.min(axis=0) for p in people]).reshape(-1, 2) - reach
            hi = np.array([p.path_xy.max(axis=0) for p in people]).reshape(-1, 2) + reach
            self._scenes[recording_id] = (people, zero_ns, lo, hi)
        return self._scenes[recording_id]

    def _template(self, p) -> tuple[np.ndarray, np.ndarray]:
        """A person's body (z of the side in 0..1, cap at 1) and head, in local axes."""
        key = (p.person_id, p.radius, p.body_top)
        if key not in self._templates:
            body = _cylinder_surface((0.0, 0.0), p.radius, p.body_top, self.spacing)
            body[:, 2] /= p.body_top
            head = _ellipsoid_surface((0.0, 0.0, 0.0), p.HEAD_RADII, 0.0, self.spacing)
            self._templates[key] = (body, head)
        return self._templates[key]

    def points(
        self,
        recording_id: str,
        frame_index: int,
        t_ns: int,
        near: np.ndarray | None = None,
        radius_m: float = np.inf,
    ) -> np.ndarray:
        """Surface points (P, 3) of every person; with ``near`` (M, 3), people whose whole
        path stays farther than ``radius_m`` from the box around ``near`` may be left out."""
        from and_dataset.synthetic.primitives import people_state

        people, zero_ns, lo, hi = self._scene(recording_id)
        keep = np.ones(len(people), bool)
        if near is not None and len(near) and np.isfinite(radius_m):
            qlo, qhi = near[:, :2].min(axis=0) - radius_m, near[:, :2].max(axis=0) + radius_m
            keep = np.all((hi >= qlo) & (lo <= qhi), axis=1)
        chosen = tuple(p for p, k in zip(people, keep, strict=True) if k)
        if not chosen:
            return np.zeros((0, 3))
        state = people_state(chosen, (int(t_ns) - zero_ns) * 1e-9)
        parts = []
        for j, p in enumerate(chosen):
            body, head = self._template(p)
            top = p.body_top + state.bob[j]
            parts.append(body * [1.0, 1.0, top] + [state.xy[j, 0], state.xy[j, 1], 0.0])
            c, sn = np.cos(state.heading[j]), np.sin(state.heading[j])
            R = np.array([[c, -sn, 0.0], [sn, c, 0.0], [0.0, 0.0, 1.0]])
            parts.append(head @ R.T + state.head_center[j])
        return np.concatenate(parts)


def _person(cls, d: dict):
    """A ``Person`` from its scene.json entry."""
    fields = {k: v for k, v in d.items() if k not in ("head_radii", "dodge_t", "dodge_xy")}
    for k in ("path_xy", "shirt", "trousers", "skin", "hair"):
        fields[k] = np.asarray(fields[k], dtype=np.float64)
    if "dodge_t" in d:  # side-steps for the walker (synthetic.give_way)
        fields["dodge"] = (
            np.asarray(d["dodge_t"], dtype=np.float64),
            np.asarray(d["dodge_xy"], dtype=np.float64).reshape(-1, 2),
        )
    return cls(**fields)


# --- user-brought depth and person masks ------------------------------------------------------


class DepthMaskPeople:
    """People from per-frame metric depth and person masks the user brings.

    ``folder/<recording_id>/<frame_index:06d>.depth.npy``: (H, W) z-depth in metres along
    the stored upright pinhole camera's axis (0, NaN or inf: unknown);
    ``<frame_index:06d>.mask.png`` (8-bit, no alpha; or ``.mask.npy``): (H, W), nonzero =
    person. H x W is the stored frame's size or a resize of it (its aspect ratio, 1/16 to 4
    times its sides; intrinsics scaled to match), checked in each file's header before it
    is read. Without a ``.depth.npy``, the frame's stored depth (``frames.depth_png``: the
    release's Depth Pro maps, synth's exact depth) is read, resized to the mask's size by
    nearest sampling (``depth_frames.resize_depth``).
    """

    name = "depth-mask"

    def __init__(self, folder: Path | str, dataset: AndDataset, stride: int = 1):
        self.folder, self.ds, self.stride = Path(folder), dataset, max(1, int(stride))
        if not self.folder.is_dir():
            raise InputError("people folder does not exist", self.folder)
        check_people_json(self.folder, dataset)  # made from this dataset's recordings
        self._cameras: dict[tuple[str, int], tuple[Pinhole, np.ndarray]] | None = None
        self.stored_depth = StoredDepth(dataset)

    def _camera(self, recording_id: str, frame_index: int) -> tuple[Pinhole, np.ndarray]:
        if self._cameras is None:
            self._cameras = frame_cameras(self.ds)
        return self._cameras[(recording_id, int(frame_index))]

    def _read(self, recording_id: str, frame_index: int) -> tuple[np.ndarray, np.ndarray]:
        base = self.folder / recording_id / f"{int(frame_index):06d}"
        frame = self._camera(recording_id, frame_index)[0]
        depth_path = base.with_name(base.name + ".depth.npy")
        depth = _npy(depth_path, "depth map", frame) if os.path.lexists(depth_path) else None
        if depth is None and not self.stored_depth.has(recording_id, frame_index):
            why = "none for this frame" if self.stored_depth.frames else "no depth"
            raise InputError(f"depth file is missing (and the dataset stores {why})", depth_path)
        png, npy = base.with_name(base.name + ".mask.png"), base.with_name(base.name + ".mask.npy")
        if png.exists() or not npy.exists():
            mask_path, mask = png, _png_mask(png, frame)
        else:
            mask_path, mask = npy, _npy(npy, "mask", frame)
            if mask.dtype.kind == "f" and not np.isfinite(mask).all():
                raise InputError("mask holds NaN or infinite values (nonzero = person)", npy)
        if mask.ndim == 3:
            mask = mask.max(axis=2)
        if depth is None:  # the dataset's stored depth, at the mask's size
            stored = self.stored_depth.read(recording_id, frame_index)
            depth = resize_depth(stored, mask.shape[1], mask.shape[0])
        if depth.ndim != 2 or mask.shape != depth.shape:
            raise InputError(
                f"depth {depth.shape} and mask {mask.shape} must be the same (H, W)", mask_path
            )
        return depth.astype(np.float64), mask != 0

    def points(
        self,
        recording_id: str,
        frame_index: int,
        t_ns: int,
        near: np.ndarray | None = None,
        radius_m: float = np.inf,
    ) -> np.ndarray:
        """Every person pixel's 3D point (``near`` is not used: all are returned)."""
        pin, world_T_camera = self._camera(recording_id, frame_index)
        depth, mask = self._read(recording_id, frame_index)
        H, W = depth.shape
        if (W, H) != (pin.width, pin.height):
            pin = pin.scaled(W, H)
        v, u = np.nonzero(mask[:: self.stride, :: self.stride])
        v, u = v * self.stride, u * self.stride
        z = depth[v, u]
        ok = np.isfinite(z) & (z > 0)
        u, v, z = u[ok], v[ok], z[ok]
        xyz_cam = np.stack([(u - pin.cx) / pin.fx * z, (v - pin.cy) / pin.fy * z, z], axis=1)
        return xyz_cam @ world_T_camera[:3, :3].T + world_T_camera[:3, 3]


def _size_problem(shape: tuple, frame: Pinhole, what: str) -> str | None:
    """Why (H, W[, 3]) is not the frame's size or a resize (its aspect, 1/16 to 4 times)."""
    if len(shape) not in (2, 3) or (len(shape) == 3 and shape[2] != 3):
        return f"{what} has shape {tuple(shape)}, not (H, W)"
    (H, W), fw, fh = shape[:2], frame.width, frame.height
    if fw / 16 <= W <= 4 * fw and fh / 16 <= H <= 4 * fh and abs(H * fw - W * fh) <= max(fw, fh):
        return None
    return (f"{what} is {W}x{H}, not the stored frame's {fw}x{fh} or a resize of it (the same "
            "aspect ratio, 1/16 to 4 times its sides)")  # fmt: skip


def _npy(path: Path, what: str, frame: Pinhole) -> np.ndarray:
    """A numeric .npy via one descriptor (no FIFO), its header's shape checked first."""
    fmt = np.lib.format
    try:
        with os.fdopen(os.open(path, os.O_RDONLY | os.O_NONBLOCK), "rb") as fh:
            if not stat.S_ISREG(os.fstat(fh.fileno()).st_mode):
                raise InputError(f"{what} is not a regular file; refused", path)
            header = {1: fmt.read_array_header_1_0, 2: fmt.read_array_header_2_0}
            if (major := fmt.read_magic(fh)[0]) not in header:
                raise ValueError(f"format version {major}.x")
            shape, _, dtype = header[major](fh)
            if dtype.kind not in NUMERIC_KINDS:
                raise ValueError(f"dtype {dtype}; numbers expected")
            if problem := _size_problem(shape, frame, what):
                raise InputError(problem, path)
            if int(np.prod(shape)) * dtype.itemsize > os.fstat(fh.fileno()).st_size - fh.tell():
                raise ValueError(f"it holds less data than its shape {shape} needs")
            fh.seek(0)
            return fmt.read_array(fh, allow_pickle=False)
    except (OSError, ValueError, SyntaxError, EOFError, tokenize.TokenError) as e:
        raise InputError(f"not a readable .npy {what} ({e})", path) from e


def _png_mask(path: Path, frame: Pinhole) -> np.ndarray:
    """An 8-bit PNG mask (grey or colour, no alpha), its header's size checked first."""
    if not path.exists():
        raise InputError("person mask is missing (.mask.png or .mask.npy)", path)
    data = read_regular(path, 256 * 2**20)
    size = png_size(data)
    if size is not None and (problem := _size_problem(size[::-1], frame, "mask")):
        raise InputError(problem, path)
    try:
        mask = None if size is None else cv2.imdecode(np.frombuffer(data, np.uint8), -1)
    except cv2.error as exc:
        raise InputError(f"not a readable PNG mask ({str(exc).strip()[:120]})", path) from exc
    if mask is None or mask.shape[:2] != size[::-1]:
        raise InputError("not a readable PNG mask", path)
    if mask.dtype != np.uint8 or mask.ndim == 3 and mask.shape[2] != 3:
        got = f"{mask.dtype} x {1 if mask.ndim == 2 else mask.shape[2]} channels"
        raise InputError(f"mask must be 8-bit grey or colour without alpha, got {got}", path)
    return mask


def people_provider(spec: str | None, evalset) -> PeopleProvider | None:
    """The provider of a ``--people`` value, ``synthetic:PATH`` or ``depth-mask:PATH`` (None:
    no Col_dyn); ``evalset`` (an ``EvalSet``) gives the dataset a depth-mask reads with."""
    if spec is None:
        return None
    kind, _, path = spec.partition(":")
    if not path:
        raise AndError(f"--people {spec!r}: expected synthetic:PATH or depth-mask:PATH")
    if kind == "synthetic":
        return SyntheticPeople(Path(path), dataset=evalset.ds)
    if kind == "depth-mask":
        return DepthMaskPeople(Path(path), evalset.ds)
    raise AndError(f"--people {spec!r}: unknown provider {kind!r} (synthetic, depth-mask)")


def frame_cameras(ds: AndDataset) -> dict[tuple[str, int], tuple[Pinhole, np.ndarray]]:
    """Every stored frame's pinhole and ``world_T_camera``, by (recording_id, frame_index)."""
    out = {}
    cols = ["recording_id", "frame_index", "width", "height", "K", "world_T_camera"]
    for shard in ds.shards:
        t = ds.read_table(shard.frames, "frames", cols)
        K = fixed_to_numpy(t["K"], (3, 3))
        P = fixed_to_numpy(t["world_T_camera"], (4, 4))
        w, h = t["width"].to_numpy(), t["height"].to_numpy()
        for i, (rid, fi) in enumerate(
            zip(t["recording_id"].to_pylist(), t["frame_index"].to_pylist(), strict=True)
        ):
            pin = Pinhole(int(w[i]), int(h[i]), K[i, 0, 0], K[i, 1, 1], K[i, 0, 2], K[i, 1, 2])
            out[(rid, int(fi))] = (pin, P[i])
    return out
