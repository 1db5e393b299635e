"""Recordings manifests (TOML or CSV): which recordings to build, at which location, split.

TOML::

    [[recording]]
    vrs = "walks/rec01.vrs"      # or: folder = "synthetic/rec01" (rgb/ + mps/)
    mps = "walks/rec01_mps"
    location = "campus_plaza"
    split = "train"              # optional; otherwise derived from held-out locations
    name = "rec01"               # optional; defaults to the VRS / folder name
    on_device = true             # optional, Aria Gen2 without mps: the glasses' own VIO
                                 # poses and eye gaze (open loop, no point cloud)

CSV: a header row with ``vrs,mps,location`` and optionally ``split,name,folder,on_device``.
Relative paths are relative to the manifest file.
"""

from __future__ import annotations

import csv
import tomllib
from dataclasses import dataclass
from pathlib import Path

from and_dataset.core.checks import location_problem, name_problem, split_problem
from and_dataset.core.errors import InputError


@dataclass(frozen=True)
class RecordingEntry:
    name: str
    location: str
    split: str | None
    vrs: Path | None = None
    mps: Path | None = None
    folder: Path | None = None
    on_device: bool = False  # a Gen2 VRS without MPS: on-device VIO poses and eye gaze

    def open(self, online_calibration: bool = False):
        """The ``Recording`` this entry names (every input is checked here)."""
        if self.on_device:
            from and_dataset.sources.on_device import open_on_device_recording

            if online_calibration:
                raise InputError("--calibration online needs MPS (not --on-device)", self.vrs)
            return open_on_device_recording(self.vrs, self.name, self.location, self.split)
        if self.folder is not None:
            from and_dataset.sources.folder import open_folder_recording

            return open_folder_recording(
                self.folder, self.name, self.location, self.split, online_calibration
            )
        from and_dataset.sources.vrs_mps import open_vrs_recording

        return open_vrs_recording(
            self.vrs, self.mps, self.name, self.location, self.split, online_calibration
        )


FIELDS = ("vrs", "mps", "folder", "location", "split", "name", "on_device")
TRUE, FALSE = ("true", "1", "yes"), ("false", "0", "no", "")


def _check_fields(names, what: str, path: Path) -> None:
    unknown = [str(n) for n in names if n not in FIELDS]
    if unknown:
        raise InputError(f"unknown {what} {', '.join(unknown)} (known: {', '.join(FIELDS)})", path)


def _entry(raw: dict, base: Path, where: str, path: Path) -> RecordingEntry:
    def resolve(key):
        value = (raw.get(key) or "").strip() if isinstance(raw.get(key), str) else raw.get(key)
        if value and "\0" in str(value):
            raise InputError(f"{where}: {key} holds a NUL character", path)
        return None if not value else (base / str(value)).resolve()

    vrs, mps, folder = resolve("vrs"), resolve("mps"), resolve("folder")
    flag = raw.get("on_device", False)
    flag = flag if isinstance(flag, bool) else str(flag).strip().lower()
    if flag not in (True, False, *TRUE, *FALSE):
        raise InputError(f"{where}: on_device must be true or false, got {flag}", path)
    on_device = flag is True or flag in TRUE
    if on_device and (vrs is None or mps is not None or folder is not None):
        raise InputError(f"{where}: on_device needs a vrs and no mps or folder", path)
    if folder is not None and (vrs is not None or mps is not None):
        raise InputError(f"{where}: give vrs and mps, or folder, not both", path)
    if not on_device and folder is None and (vrs is None or mps is None):
        raise InputError(f"{where}: needs vrs and mps, or folder", path)
    location = str(raw.get("location") or "").strip()
    if not location:
        raise InputError(f"{where}: location is missing", path)
    name = str(raw.get("name") or "").strip() or (folder or vrs).stem
    split = str(raw.get("split") or "").strip() or None
    for field, problem in (
        ("name", name_problem(name)),
        ("location", location_problem(location)),
        ("split", split_problem(split)),
    ):
        if problem:
            raise InputError(f"{where}: {field} {problem}", path)
    return RecordingEntry(name, location, split, vrs, mps, folder, on_device)


def read_manifest(path: Path | str) -> list[RecordingEntry]:
    """Entries of a ``.toml`` or ``.csv`` recordings manifest; names must be unique."""
    path = Path(path)
    if path.is_dir():
        raise InputError("is a folder, not a recordings manifest (.toml or .csv)", path)
    if not path.is_file():
        raise InputError("recordings manifest not found", path)
    base = path.parent
    try:
        if path.suffix.lower() == ".toml":
            rows = tomllib.loads(path.read_text()).get("recording", [])
            if not isinstance(rows, list) or not all(isinstance(r, dict) for r in rows):
                raise InputError("[[recording]] tables expected", path)
            for row in rows:
                _check_fields(row, "key", path)
        elif path.suffix.lower() == ".csv":
            with path.open(newline="") as fh:
                reader = csv.DictReader(fh)
                _check_fields(reader.fieldnames or [], "column", path)
                rows = list(reader)
        else:
            raise InputError("recordings manifest must be .toml or .csv", path)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"invalid TOML ({exc})", path) from exc
    except (UnicodeDecodeError, csv.Error, RecursionError) as exc:
        raise InputError(f"not a readable text manifest ({str(exc)[:160]})", path) from exc
    entries = [_entry(r, base, f"entry {i + 1}", path) for i, r in enumerate(rows)]
    if not entries:
        raise InputError("no recordings listed", path)
    names = [e.name for e in entries]
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise InputError(f"recording names must be unique: {', '.join(dupes)}", path)
    return entries
