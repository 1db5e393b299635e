"""Outputs that appear whole or not at all, and never at the cost of a user's files.

Every folder a command writes is of a kind (an ingested recording, a dataset, an export,
...) that its own files identify. A command writes into a missing or empty folder, or
replaces an output of its own kind when asked to (``--overwrite``); anything else is
refused before work starts. The new output is built beside the final place and renamed;
an old one is moved aside and deleted only once the new one is in place.
"""

from __future__ import annotations

import contextlib
import json
import os
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

from and_dataset.core.errors import OutputError
from and_dataset.core.locks import hold, refuse_held_locks
from and_dataset.core.own_files import OwnFiles, read_marker
from and_dataset.core.replaced import (
    BUILDING_IN_PLACE,
    PARTIAL_MARK,
    aside_path,
    clear_partial,
    clear_stopped_build,
    finish_build,
    remove_aside,
    remove_marked,
    remove_own,
    restore_aside,
)
from and_dataset.core.safe_files import refuse_link, sync_dir, temp_name, write_atomic


@dataclass(frozen=True)
class OutputKind:
    """What a command writes, and how to recognise a folder it wrote earlier."""

    name: str  # "an AND dataset", as in "exists and is not an AND dataset"
    owns: Callable[[Path], bool]
    # the paths (core.own_files patterns, relative, "/"-separated) of every file an output
    # of this kind holds: --overwrite refuses an earlier output holding anything else (a
    # file its user put there). Or a function of the earlier output giving them (None: it does not
    # say, and is not replaced).
    files: tuple[str, ...] | Callable[[Path], tuple[str, ...] | None]


def _own_patterns(folder: Path, kind: OutputKind) -> tuple[str, ...] | None:
    return kind.files(folder) if callable(kind.files) else kind.files


def foreign_file(folder: Path, kind: OutputKind) -> str | None:
    """The first file (or link) in ``folder`` that no pattern of ``kind.files`` covers,
    relative to it; None when every one is the kind's own (and a regular file ``.<own
    file>.tmp``: a temporary of ours). ``OutputError`` for an earlier output that does not
    list its files."""
    patterns = _own_patterns(folder, kind)
    if patterns is None:
        why = "does not list its files (an older toolkit wrote it); nothing was replaced"
        raise OutputError(f"is {kind.name} that {why}: delete it or choose another output", folder)
    own = OwnFiles(patterns)
    for root, dirs, names in os.walk(folder):  # links are listed, never followed
        dirs.sort()
        base = Path(root).relative_to(folder)
        for name in sorted(names) + [d for d in dirs if (Path(root) / d).is_symlink()]:
            path, rel = Path(root, name), (base / name).as_posix()
            if name[:1] == "." and name[-4:] == ".tmp" and path.is_file() and not path.is_symlink():
                rel = (base / name[1:-4]).as_posix()  # a temporary of ours: ".<own file>.tmp"
            if rel != PARTIAL_MARK and not own.covers(rel):
                return (base / name).as_posix()
    return None


def json_field(relpath: str, key: str, value: str) -> Callable[[Path], bool]:
    """A test for folders whose ``relpath`` JSON file has ``key == value``."""

    def owns(folder: Path) -> bool:
        data = read_marker(folder, relpath)
        return data is not None and data.get(key) == value

    return owns


# The kinds, each recognised by the manifest its own command writes last.
INGESTED = OutputKind(
    "an ingested recording",
    json_field("manifest.json", "format", "and-ingested"),
    files=(
        "manifest.json",
        "camera.json",
        "frames.parquet",
        "points.parquet",
        "frames/<n>.jpg",
        "frames/.<n>.jpg.<n>.blurtmp",  # a blurred frame a killed blur left before its rename
        "depth/<n>.png",
        "blur/log.jsonl",
        "blur/summary.json",
    ),
)
FEATURE_CACHE_FORMAT = "and-feature-cache"  # info.json's "format"
FEATURE_CACHE = OutputKind(
    "a feature cache",
    json_field("info.json", "format", FEATURE_CACHE_FORMAT),
    files=("info.json", "<n>.feats.npy", "<n>.K.npy"),
)
DATASET = OutputKind(
    "an AND dataset",
    json_field("meta/info.json", "format", "and-dataset"),
    # and the feature caches and-train keeps in it by default (DATASET/features/<id>)
    files=(
        *(f"meta/{name}.json" for name in ("info", "recordings", "stats", "shards")),
        "schemas/and_shard.v<n>.json",
        *(f"shards/<n>.{table}.parquet" for table in ("frames", "clips")),
        "points/*.parquet",
        *(f"features/*/{p}" for p in FEATURE_CACHE.files),
        "features/.*.lock",  # a cache's lock and build folder, left by a killed cache-features
        "features/.*.partial/*",
    ),
)


def _listed_in_marker(folder: Path) -> tuple[str, ...] | None:
    """An export's files: ``export.json`` and the patterns of its ``file_patterns`` (each
    export format lists there what it writes)."""
    listed = (read_marker(folder, "export.json") or {}).get("file_patterns")
    ok = isinstance(listed, list) and all(isinstance(p, str) for p in listed)
    return ("export.json", *listed) if ok else None


EXPORT = OutputKind(
    "an AND export", json_field("export.json", "format", "and-export"), _listed_in_marker
)
# The "generator" tag of a synthetic recording's scene.json: a format tag that recordings on
# disk carry (the generator's module path when the format was made), not an import path.
SYNTHETIC_GENERATOR = "and_dataset.sources.synthetic"
SYNTHETIC = OutputKind(
    "a synthetic recording",
    json_field("ground_truth/scene.json", "generator", SYNTHETIC_GENERATOR),
    files=(
        "rgb/<n>.jpg",
        "rgb/<n>.png",
        "rgb/depth/<n>.png",
        "rgb/frames.csv",
        "rgb/calibration.json",
        "mps/slam/closed_loop_trajectory.csv",
        "mps/slam/semidense_points.csv.gz",
        "ground_truth/scene.json",
        "ground_truth/*.parquet",
    ),
)
WORK_MARKER = ".and-work.json"
DEMO = OutputKind(
    "an and-build demo output",
    json_field("demo.json", "format", "and-demo"),
    # its marker and pictures, and the stages' own outputs inside it
    files=(
        "demo.json",
        "contact_sheet.png",
        "birdseye.png",
        *(f"recordings/*/{p}" for p in SYNTHETIC.files),
        f"work/{WORK_MARKER}",
        *(f"work/*/{p}" for p in INGESTED.files),
        *(f"dataset/{p}" for p in DATASET.files),
    ),
)
# what ``and-build blur --image`` reads and writes (either case)
IMAGE_EXTENSIONS = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp")
BLURRED_IMAGES = OutputKind(
    "a folder of blurred images",
    json_field(".and-blur.json", "format", "and-blurred-images"),
    # its marker and the blurred images
    files=(".and-blur.json", *(f"*{e}" for x in IMAGE_EXTENSIONS for e in (x, x.upper()))),
)


def _resolved(path: Path) -> Path:
    return Path(os.path.realpath(Path(path).expanduser()))  # symlinks followed


def _inside(a: Path, b: Path) -> bool:
    """True when ``a`` is ``b`` or lies under it (both resolved)."""
    return a == b or b in a.parents


def refuse_special(out: Path, option: str = "--out") -> None:
    """Refuse ``/``, the home folder and the current folder (or one holding it) as outputs."""
    path = _resolved(out)
    cwd = _resolved(Path.cwd())
    if path == Path(path.anchor) or path == _resolved(Path.home()) or _inside(cwd, path):
        raise OutputError(
            f"{option} must be a folder of its own, not /, the home folder or the current "
            "folder (or a folder holding it)",
            out,
        )


def refuse_overlap(out: Path, inputs: Iterable[Path], option: str = "--out") -> None:
    """Refuse ``out`` equal to, inside, or holding any input file or folder."""
    path = _resolved(out)
    for given in inputs:
        inp = _resolved(given)
        if _inside(path, inp) or _inside(inp, path):
            where = "is" if path == inp else "is inside" if _inside(path, inp) else "holds"
            raise OutputError(f"{option} {where} the input {given}; choose another {option}", out)


def _is_empty_dir(path: Path) -> bool:
    return path.is_dir() and not any(path.iterdir())


def _holds_only_builds(folder: Path) -> bool:
    """True for a folder holding only ``.<name>.partial`` folders, ``.<name>.lock`` files
    and its marker's temporary: builds, a killed run's or one starting beside this one."""
    ours = (".lock", temp_name(folder / WORK_MARKER).name)
    return all(
        p.name.startswith(".")
        and (p.name.endswith(".partial") if p.is_dir() else p.is_file() and p.name.endswith(ours))
        for p in folder.iterdir()
    )


def check_output(
    out: Path,
    kind: OutputKind,
    overwrite: bool = False,
    inputs: Iterable[Path] = (),
    option: str = "--out",
) -> None:
    """Raise ``OutputError`` unless ``out`` may receive a new output of ``kind``."""
    out = Path(out)
    refuse_special(out, option)
    refuse_overlap(out, inputs, option)
    clear_stopped_build(out, lambda folder: _only_own(folder, kind))
    restore_aside(out, kind)
    if not out.exists() and not out.is_symlink():
        return
    if out.is_symlink():
        raise OutputError(f"is a symlink; not followed: choose another {option}", out)
    if not out.is_dir():
        raise OutputError(f"exists and is not a folder; choose another {option}", out)
    if _is_empty_dir(out):
        return
    if not kind.owns(out):
        raise OutputError(
            f"exists and is not {kind.name}; nothing was changed: choose another {option} "
            "or empty it",
            out,
        )
    if not overwrite:
        raise OutputError(f"{kind.name} is already here; use --overwrite to replace it", out)
    foreign = foreign_file(out, kind)
    if foreign is not None:
        raise OutputError(
            f"holds {foreign}, which this toolkit did not write; nothing was replaced: move it "
            f"out of the folder or choose another {option}",
            out,
        )
    own = _own_patterns(out, kind)  # not None: foreign_file refused that above
    locks = (p for g in own if g.endswith(".lock") for p in out.glob(g))
    refuse_held_locks(locks, out, option)  # a cache-features building in a dataset


def _only_own(folder: Path, kind: OutputKind) -> bool:
    try:
        return foreign_file(folder, kind) is None
    except OutputError:
        return False


def check_container(
    folder: Path, kind: OutputKind, inputs: Iterable[Path] = (), option: str = "--out"
) -> None:
    """Refuse a folder meant to hold outputs of ``kind`` (a work folder) that holds other
    things: it must be missing, empty, marked as a work folder, or hold such an output."""
    folder = Path(folder)
    refuse_special(folder, option)
    refuse_overlap(folder, inputs, option)
    if not folder.exists():
        return
    if not folder.is_dir():
        raise OutputError(f"exists and is not a folder; choose another {option}", folder)
    if _holds_only_builds(folder) or json_field(WORK_MARKER, "holds", kind.name)(folder):
        return
    if any(kind.owns(child) for child in folder.iterdir() if child.is_dir()):
        return
    raise OutputError(
        f"is not empty and holds no {kind.name.split(' ', 1)[1]}; choose another {option}",
        folder,
    )


def mark_container(folder: Path, kind: OutputKind) -> None:
    """Create ``folder`` (if needed) and mark it as a work folder for outputs of ``kind``."""
    folder = Path(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        marker = folder / WORK_MARKER
        if marker.is_symlink() or (marker.exists() and not marker.is_file()):
            raise refuse_link(marker, "its work-folder marker")
        if not marker.exists():
            record = json.dumps({"format": "and-work", "holds": kind.name}) + "\n"
            try:
                write_atomic(marker, record.encode())  # never through a link planted meanwhile
            except OSError:
                if not (marker.is_file() and not marker.is_symlink()):
                    raise  # else another process wrote it meanwhile (the same temporary name)
    except OSError as exc:
        raise OutputError(f"output folder is not writable ({exc.strerror})", folder) from exc


@contextlib.contextmanager
def building(final: Path, kind: OutputKind, overwrite: bool = False) -> Iterator[Path]:
    """Yield an empty ``.<name>.partial`` folder beside ``final``; on success it takes the
    place of ``final`` (an old output there is moved aside, then deleted), on any error it
    is removed, so a later stage never sees a half-built one. All of it under ``final``'s
    lock (``core.locks``): a second writer of ``final`` refuses, and a ``.partial`` is
    only ever removed by the one process that may write there."""
    final = Path(final)
    with hold(final):
        check_output(final, kind, overwrite)
        tmp = final.parent / f".{final.name}.partial"
        try:
            final.parent.mkdir(parents=True, exist_ok=True)
            clear_partial(tmp, final, kind)
            tmp.mkdir()
            ino = os.lstat(tmp).st_ino
            (tmp / PARTIAL_MARK).write_text(json.dumps({"pid": os.getpid()}) + "\n")
        except OSError as exc:  # a full disk, say: the folder just made is not left behind
            if tmp.is_dir() and not tmp.is_symlink() and set(os.listdir(tmp)) <= {PARTIAL_MARK}:
                remove_marked(tmp, PARTIAL_MARK)
            raise OutputError(f"output folder is not writable ({exc.strerror})", final) from exc
        moved = False
        try:
            yield tmp
            finish_build(tmp, ino)  # on disk first: the check comes right before the rename
            check_output(final, kind, overwrite)  # nothing else appeared there meanwhile
            old = aside_path(final)
            if final.is_dir() and not any(final.iterdir()):
                final.rmdir()  # empty: nothing to keep
            elif final.exists():
                os.rename(final, old)  # old is free: check_output refuses anything there
                moved = True
            os.rename(tmp, final)
            sync_dir(final.parent)
            if moved:
                remove_aside(old)
        except OSError as exc:  # named by the output, not by the temporary folder
            remove_own(tmp, ino)
            raise OutputError(f"cannot write the output ({exc.strerror or exc})", final) from exc
        except BaseException:
            remove_own(tmp, ino)  # never a folder someone else put at its name meanwhile
            raise


@contextlib.contextmanager
def in_place(final: Path, kind: OutputKind, overwrite: bool = False) -> Iterator[Path]:
    """Like ``building`` for outputs whose files record their own paths: the new output is
    built at ``final`` itself (its marker written last), the old one waits aside meanwhile
    and comes back if the build fails."""
    final = Path(final)
    with hold(final), _in_place(final, kind, overwrite) as folder:
        yield folder


@contextlib.contextmanager
def _in_place(final: Path, kind: OutputKind, overwrite: bool) -> Iterator[Path]:
    check_output(final, kind, overwrite)
    BUILDING_IN_PLACE.add(final.absolute())  # its mark is not a stopped build's
    try:
        yield from _in_place_build(final)
    finally:
        BUILDING_IN_PLACE.discard(final.absolute())


def _in_place_build(final: Path) -> Iterator[Path]:
    old = aside_path(final)
    existed, moved = final.exists(), False
    try:
        if existed and not _is_empty_dir(final):
            os.rename(final, old)  # old is free: check_output refuses anything there
            existed, moved = False, True
        final.mkdir(parents=True, exist_ok=True)
        ino = os.lstat(final).st_ino
        (final / PARTIAL_MARK).touch()  # a crash before the end leaves it known as ours
    except OSError as exc:
        raise OutputError(f"output folder is not writable ({exc.strerror})", final) from exc
    try:
        yield final
        finish_build(final, ino)
    except BaseException:
        remove_own(final, ino)
        if moved:
            os.rename(old, final)
        elif existed:
            final.mkdir()
        raise
    if moved:
        remove_aside(old)
