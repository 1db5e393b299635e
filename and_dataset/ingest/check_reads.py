"""What ``and-build check`` reads of a recording the way the next stage reads it, so that
its "pass" holds there: every record of a VRS (``blur-vrs`` refuses a file with records
that cannot be read), every frame file a frame folder lists (stat only, nothing decoded)
and the MPS point cloud and eye gaze, through ingest's own readers and checks.

Each function returns a finding's detail, or raises the ``InputError`` the next stage
would raise.
"""

from __future__ import annotations

import re
from pathlib import Path

from and_dataset.core.errors import InputError
from and_dataset.core.native_log import capture_native_stderr
from and_dataset.sources.folder import MAX_IMAGE_BYTES, file_problem

# What VRS's records checksum returns when it read every record; anything else (its
# "Failure! Checked <n> records out of <m>" when a record cannot be read) is looked into.
_CHECKSUM = re.compile(r"[0-9a-fA-F]+")


def vrs_records(path: Path) -> str:
    """Every record of the VRS read once by VRS's own record reader, as blur-vrs's copy
    reads them; a record it cannot read (a damaged header or payload) is counted and the
    first one named, as blur-vrs names them. VRS's records checksum reads them all in C++
    first; only a file it stops in is read again record by record, to count them."""
    import vrsbindings  # the `vrs` package (pyvrs)

    path = Path(path)
    bad: list[int] = []
    with capture_native_stderr():  # VRS logs each damaged record; the count says it here
        try:
            complete = _CHECKSUM.fullmatch(vrsbindings.records_checksum(str(path), False))
            reader = vrsbindings.Reader(str(path))
        except (RuntimeError, ValueError, OSError) as exc:
            raise InputError(f"not a VRS file pyvrs can read ({exc})", path) from exc
        total = reader.get_available_records_size()
        if not complete:
            reader.enable_all_streams()
            for index in range(total):
                try:
                    reader.read_record(index)
                except (RuntimeError, ValueError, OSError):
                    bad.append(index)
    if not bad:
        reader.close()
        return f"{total} records, every one readable"
    first = reader.get_records_info(bad[0], 1)[0]
    streams = sorted({reader.get_stream_id_for_index(i) for i in bad})
    reader.close()
    raise InputError(
        f"{len(bad)} record(s) of stream(s) {', '.join(streams)} cannot be read, the file "
        f"is damaged (first: record #{bad[0]} of {total}, stream {first['stream_id']} "
        f"{first['record_type']} at {first['record_timestamp']:.6f} s)",
        path,
    )


def _frame_problems(frames, index: int, max_bytes: int) -> list[str]:
    """What is wrong with frame ``index``'s image file (and its ray-distance PNG)."""
    image = frames.image_file(index)
    if image is None:
        found = [f"no {index:06d}.jpg or .png"]
    else:
        found = [f"{image.name} {p}" for p in [file_problem(image, max_bytes)] if p]
    if frames.has_ray_depth:
        depth = frames.ray_depth_file(index)
        found += [f"depth/{depth.name} {p}" for p in [file_problem(depth, max_bytes)] if p]
    return found


def frame_files(frames) -> str:
    """Every frame file the folder's ``frames.csv`` lists (and its ray-distance PNG where
    ``rgb/depth/`` is) exists, is a regular file and is not empty: one ``stat`` each,
    nothing decoded."""
    bad = [
        (index, problems)
        for index in frames.indices.tolist()
        if (problems := _frame_problems(frames, index, MAX_IMAGE_BYTES))
    ]
    n = len(frames.indices)
    depth = " and depth PNGs" if frames.has_ray_depth else ""
    if not bad:
        return f"{n} listed frame files{depth} present (not decoded)"
    index, problems = bad[0]
    raise InputError(
        f"frame file(s) missing, empty or not regular files: {len(bad)} of the {n} frames "
        f"frames.csv lists (first: frame {index}: {problems[0]})",
        frames.path,
    )


def point_cloud(path: Path, graph_uid: str) -> str:
    """The point cloud through ingest's reader and checks: the whole file read (a damaged
    gzip or CSV, a row it stops at), points of the trajectory's graph, finite values."""
    from and_dataset.sources.mps import read_points

    points = read_points(path, graph_uid)
    return f"{len(points.xyz_world)} points of graph {graph_uid} ({Path(path).name})"


def eye_gaze(path: Path | None) -> str | None:
    """The eye gaze through ingest's reader (every row read); None where there is none."""
    from and_dataset.sources.mps import read_eye_gaze

    if path is None:
        return None
    return f"{len(read_eye_gaze(path).t_ns)} rows ({Path(path).name})"
