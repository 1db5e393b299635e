"""The frames of a release session: ``rgb_info.pkl`` (frame numbers and capture times, through
the plain-data unpickler) and the PNG / metric-depth files of ``rgb_data/undistorted_aa/``,
each checked before it is read (regular files, one name per frame number, the size a PNG
declares)."""

from __future__ import annotations

import json
import re
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from and_dataset.core.checks import check_frame_clock
from and_dataset.core.errors import InputError
from and_dataset.core.provenance import sha256_bytes
from and_dataset.core.untrusted import (
    check_regular,
    contained,
    load_data_pickle,
    png_size,
    present,
    read_regular,
)

FRAMES_DIR = "rgb_data/undistorted_aa"
FRAME_RE = re.compile(r"^(\d+)_undistorted_(\d+)_(\d+(?:\.\d+)?)\.png$")
DEPTH_SUFFIX = "_depth_metric.npy"
MAX_FRAME_SIDE = 16384  # px; the release's frames are 512, Aria Gen2's largest 4032
MAX_FRAME_BYTES = 512 * 2**20
# A session that `and-build export --format lookout-release --allow-unblurred` wrote from
# a dataset with frames that have no blur record lists them here; import-release logs no
# upstream blur for them, so `segment` needs --allow-unblurred again.
UNBLURRED_FILE = "and_unblurred.json"
MAX_UNBLURRED_BYTES = 64 * 2**20


def read_unblurred(session: Path, frame_indices: set[int]) -> frozenset[int]:
    """The frames ``UNBLURRED_FILE`` lists (none without the file), each one of the
    session's ``frame_indices``."""
    path = contained(session, UNBLURRED_FILE, session)
    if not path.exists() and not path.is_symlink():
        return frozenset()
    try:
        listed = json.loads(read_regular(path, MAX_UNBLURRED_BYTES))["unblurred_frames"]
    except (ValueError, KeyError, TypeError, RecursionError) as exc:
        raise InputError(f"not a readable list of unblurred frames ({exc})", path) from exc
    if not isinstance(listed, list) or not all(
        isinstance(i, int) and not isinstance(i, bool) for i in listed
    ):
        raise InputError("unblurred_frames must be a list of frame indices", path)
    if unknown := sorted(set(listed) - frame_indices):
        raise InputError(f"lists frame {unknown[0]}, which rgb_info.pkl does not list", path)
    return frozenset(listed)


def read_rgb_info(path: Path) -> tuple[list[tuple[int, int]], int]:
    """``[(frame_index, t_ns)]`` from ``rgb_info.pkl`` (through the plain-data unpickler)
    and the number of extra fields per entry (allowed, not used)."""
    info = load_data_pickle(path)
    if isinstance(info, np.ndarray) and info.ndim == 2:
        info = [tuple(row) for row in info]  # an (N, >= 2) integer array: the same entries
    if not isinstance(info, list | tuple) or not info:
        raise InputError(
            f"holds a {type(info).__name__}, not a list of (frame_index, capture_timestamp_ns)",
            path,
        )
    out, extra = [], 0
    for n, entry in enumerate(info):
        if isinstance(entry, np.ndarray) and entry.ndim == 1:
            entry = tuple(entry)
        if not isinstance(entry, list | tuple) or len(entry) < 2:
            raise InputError(
                f"entry {n} is {entry!r:.60}, not (frame_index, capture_timestamp_ns, ...)", path
            )
        index, t = entry[0], entry[1]
        if not all(isinstance(v, int | np.integer) and not isinstance(v, bool) for v in (index, t)):
            raise InputError(
                f"entry {n}: frame_index and capture_timestamp_ns must be integers, got "
                f"{type(index).__name__} and {type(t).__name__}",
                path,
            )
        extra = max(extra, len(entry) - 2)
        out.append((int(index), int(t)))
    indices = [i for i, _ in out]
    if len(set(indices)) != len(indices):
        raise InputError("lists a frame_index twice", path)
    order = sorted(range(len(out)), key=indices.__getitem__)
    check_frame_clock([indices[i] for i in order], [out[i][1] for i in order], path)
    times = np.array([t for _, t in out], np.int64)
    if np.any(np.diff(times[order]) <= 0):
        raise InputError("capture timestamps do not increase with frame_index", path)
    return [out[i] for i in order], extra


def list_frames(session: Path) -> tuple[dict[int, Path], dict[int, Path], tuple[int, float]]:
    """PNG frames and metric depth files by frame index, and the (size, focal) their names
    give; other files in the folder (the depth visualisations) are left alone."""
    folder = contained(session, FRAMES_DIR, session)
    if not present(session, FRAMES_DIR, session, folder=True):
        raise InputError(f"{FRAMES_DIR}/ is missing (the frames); not a release session", session)
    pngs, depths, named = {}, {}, set()
    try:
        names = sorted(p.name for p in folder.iterdir())
    except OSError as exc:
        raise InputError(f"cannot list the frames ({exc.strerror})", folder) from exc
    for name in names:
        if (m := FRAME_RE.match(name)) is not None:
            found, index = pngs, int(m[1])
            named.add((int(m[2]), float(m[3])))
        elif name.endswith(DEPTH_SUFFIX) and FRAME_RE.match(name[: -len(DEPTH_SUFFIX)] + ".png"):
            found, index = depths, int(name.split("_", 1)[0])
        else:
            continue
        path = contained(session, f"{FRAMES_DIR}/{name}", session)
        if index in found:
            raise InputError(
                f"{found[index].name} and {name} are both frame {index} (numbers written "
                "two ways); remove one",
                folder,
            )
        check_regular(path)
        found[index] = path
    if not pngs:
        raise InputError(
            "no frame named <N>_undistorted_<size>_<focal>.png; not a release frame folder",
            folder,
        )
    if len(named) > 1:
        raise InputError(f"frames of several cameras in one session: {sorted(named)}", folder)
    return pngs, depths, named.pop()


def _png_size(path: Path) -> tuple[int, int]:
    """The size a frame's PNG header declares, refused above MAX_FRAME_SIDE (the frames are
    decoded at this size: a small file can declare gigapixels)."""
    size = png_size(read_regular(path, MAX_FRAME_BYTES)[:64])
    if size is None:
        raise InputError("not a readable PNG (no PNG header)", path)
    if max(size) > MAX_FRAME_SIDE or min(size) < 1:
        raise InputError(
            f"declares a {size[0]}x{size[1]} image; frames of 1..{MAX_FRAME_SIDE} px a side "
            "are read",
            path,
        )
    return size


def frame_changes(final: Path, manifest: dict, session, threads: int = 1) -> list[str]:
    """The PNG frames of ``session`` that are not those an earlier import (``final``, its
    ``manifest``) read: the sha256 of the ``<png name> <sha256>`` listing that the
    manifest's ``inputs.frames`` records, against the frames now (each PNG is read and
    hashed: a rerun reads a session's frames once; the same bytes elsewhere are the same
    frames), and the number of frames with a depth file (no hash of one is recorded)."""
    recorded = (manifest.get("inputs") or {}).get("frames") or {}
    counts = manifest.get("counts") or {}
    depth_files = recorded.get("depth_files", counts.get("depth"))  # older: counts.depth
    folder = str((session.path / FRAMES_DIR).resolve())

    def sha(frame) -> str:
        return sha256_bytes(read_regular(frame.png, MAX_FRAME_BYTES))

    with ThreadPoolExecutor(max(1, threads)) as pool:
        shas = list(pool.map(sha, session.frames))
    listing = "".join(f"{f.png.name} {s}\n" for f, s in zip(session.frames, shas, strict=True))
    depth = sum(f.depth is not None for f in session.frames)
    if recorded.get("sha256") == sha256_bytes(listing.encode()) and depth_files == depth:
        return []
    try:  # which frames differ, by the work folder's own record of each
        columns = ["frame_index", "source_sha256"]
        table = pq.read_table(Path(final) / "frames.parquet", columns=columns).to_pydict()
        before = dict(zip(table["frame_index"], table["source_sha256"], strict=True))
    except (OSError, KeyError, ValueError, pa.ArrowException):
        before = {}
    frames = zip(session.frames, shas, strict=True)
    changed = [str(f.png) for f, s in frames if before.get(f.frame_index) != s]
    return changed or [folder]
