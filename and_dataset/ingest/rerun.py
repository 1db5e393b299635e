"""What a rerun keeps: a complete recording is skipped only when the earlier run built it
at the same place, with the same parameters and from the same input files; otherwise the
rerun refuses it, naming what differs, until ``--overwrite`` rebuilds it."""

from __future__ import annotations

import json
from pathlib import Path

from and_dataset.core.errors import AndError, OutputError
from and_dataset.core.provenance import sha256_file
from and_dataset.ingest.ingested import MANIFEST
from and_dataset.ingest.stored import stored_damage

# Inputs of at most this size are hashed again on a rerun (MPS files, a frame list), and
# the same bytes are the same input wherever they are now (a project moved to another
# disk still skips); a larger one (a VRS of gigabytes) is compared by path and size only,
# as hashing it again on every rerun would take minutes.
HASH_ON_RERUN = 256 << 20


def parameter_changes(old: dict, new: dict, prefix: str = "") -> list[str]:
    """``["every 1 -> 6", ...]``: the parameters (flattened) that differ between runs."""
    changes = []
    for key in sorted(set(old) | set(new)):
        a, b = old.get(key), new.get(key)
        if isinstance(a, dict) and isinstance(b, dict):
            changes += parameter_changes(a, b, f"{prefix}{key}.")
        elif a != b:
            changes.append(f"{prefix}{key} {a} -> {b}")
    return changes


def placement_changes(manifest: dict, location: str, split: str | None) -> list[str]:
    """``["location 'a' -> 'b'"]``: where a rerun puts a recording that an earlier run
    put elsewhere (kept recordings keep their manifest's location and split)."""
    changes = []
    for key, new in (("location", location), ("split", split)):
        old = manifest.get(key)
        if old != new:
            changes.append(f"{key} {old!r} -> {new!r}")
    return changes


def input_changes(recorded, current: dict, skip=()) -> list[str]:
    """The input files of a rerun (``current``: role -> path) that are not those a
    manifest's ``inputs`` (``recorded``) describes: a role added or gone, another size,
    and other contents (sha256) for a file of at most HASH_ON_RERUN bytes, another path
    for a larger one. Roles in ``skip`` are compared by the caller."""
    recorded = recorded if isinstance(recorded, dict) else {}
    changed = []
    for role in sorted((set(recorded) | set(current)) - set(skip)):
        old, path = recorded.get(role), current.get(role)
        old = old if isinstance(old, dict) else {}
        if path is None:
            changed.append(str(old.get("path") or role))
            continue
        path = Path(path).resolve()
        try:
            size = path.stat().st_size
        except OSError:
            size = None
        same = size is not None and old.get("bytes") == size
        if same and size <= HASH_ON_RERUN:
            same = old.get("sha256") == sha256_file(path)
        elif same:
            same = old.get("path") == str(path)
        if not same:
            changed.append(str(path))
    return changed


def describe_changed(files: list[str]) -> str:
    """``a and 2 more``: the first of the changed files, and how many others."""
    return files[0] + (f" and {len(files) - 1} more" if len(files) > 1 else "")


def kept_manifest(
    final: Path, location, split, params: dict, inputs: dict, verb: str, skip=()
) -> dict:
    """The manifest of the complete recording ``final`` that a rerun keeps (``verb``:
    "ingested" or "imported"); refused when the rerun would put it elsewhere, build it
    with other parameters or from other input files, or when a file its frames.parquet
    lists is missing or empty since."""
    manifest = json.loads((Path(final) / MANIFEST).read_text())
    changes = placement_changes(manifest, location, split)
    changes += parameter_changes(manifest.get("parameters") or {}, params)
    if changes:
        raise AndError(
            f"already {verb} with other parameters ({', '.join(changes)}); "
            "use --overwrite to rebuild it",
            final,
        )
    changed = input_changes(manifest.get("inputs"), inputs, skip)
    if changed:
        raise changed_inputs(final, verb, changed)
    if (damage := stored_damage(final)) is not None:
        raise OutputError(f"already {verb}, but {damage}; use --overwrite to rebuild it", final)
    return manifest


def changed_inputs(final: Path, verb: str, files: list[str]) -> AndError:
    """The refusal of a rerun whose input files are not those ``final`` was built from."""
    return AndError(
        f"already {verb} from other files ({describe_changed(files)} changed); "
        "use --overwrite to rebuild it",
        final,
    )
