"""``and-build export DATASET --format hub``: the dataset as a Hugging Face dataset repository.

The folder holds the dataset's files as they are (``shards/``, ``points/``, ``meta/``,
``schemas/``: byte for byte, each checked against ``meta/shards.json``), so it is still an
AND dataset that ``AndDataset`` (and ``hf://`` roots) read, plus:

- ``README.md``, the dataset card: YAML ``configs`` for the Hub's viewer and
  ``datasets.load_dataset`` (``clips``, the default, ``frames`` and ``points``, and one
  ``clips_<split>`` per split, filtered on the ``split`` column, as shards hold clips of
  several splits), ``license``, and in its text the splits, the privacy record (blur
  models, blurred and unblurred frames) and how to read the tables;
- ``croissant.json``: the MLCommons Croissant 1.1 description (``hub_croissant``);
- ``export.json``, written last: the marker of a complete export.
"""

from __future__ import annotations

import json
import re
import shutil
from datetime import UTC, datetime
from pathlib import Path

from tqdm import tqdm

from and_dataset.core.atomic import EXPORT, building, check_output
from and_dataset.core.errors import InputError
from and_dataset.core.provenance import sha256_file
from and_dataset.core.untrusted import check_regular, read_regular
from and_dataset.core.version import __version__
from and_dataset.interop.hub_croissant import croissant, read_schema
from and_dataset.shards.export import check_source, check_stored_frames
from and_dataset.shards.meta import info_problems, own_file_problem, stats_problems
from and_dataset.shards.reader import MAX_META_BYTES, AndDataset

KIND = "hub"
LICENSE_ID = re.compile(r"[a-z0-9][a-z0-9.+-]*")  # a Hugging Face licence id
TABLE_CONFIG = {"clips": "shards/*.clips.parquet", "frames": "shards/*.frames.parquet"}
META = ("meta/info.json", "meta/recordings.json", "meta/stats.json", "meta/shards.json")
SCHEMA = "schemas/and_shard.v1.json"
# what a hub export holds besides export.json, listed there (core.atomic.EXPORT)
SHARDS = ("shards/<n>.frames.parquet", "shards/<n>.clips.parquet")
FILES = (*META, SCHEMA, *SHARDS, "points/*.parquet", "README.md", "croissant.json")


def _yaml_str(text: str) -> str:
    return json.dumps(str(text), ensure_ascii=False)  # a JSON string is a YAML string


def glob_escape(name: str) -> str:
    """``name`` matched as it is by the glob patterns of ``datasets`` data files: each of
    ``* ? [ ]`` in a bracket of its own (``rec[B]`` -> ``rec[[]B[]]``)."""
    return re.sub(r"([*?\[\]])", r"[\1]", name)


def _cell(text: str) -> str:
    """``text`` as one cell of a markdown table: ``|``, newlines and HTML escaped."""
    text = str(text).replace("\\", "\\\\").replace("|", "\\|")
    text = text.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")
    return re.sub(r"\r\n|[\r\n]", "<br>", text)


def splits_of(ds: AndDataset) -> dict[str, dict]:
    """``{split: {clips, recordings, locations}}`` in train, val, test order."""
    out: dict[str, dict] = {}
    for name, rec in sorted(ds.recordings.items()):
        s = out.setdefault(rec["split"], {"clips": 0, "recordings": [], "locations": set()})
        s["clips"] += int(rec.get("clips", 0))
        s["recordings"].append(name)
        s["locations"].add(rec["location"])
    order = {"train": 0, "val": 1, "test": 2}
    return {
        k: {**v, "locations": sorted(v["locations"])}
        for k, v in sorted(out.items(), key=lambda kv: (order.get(kv[0], 3), kv[0]))
    }


def configs_yaml(ds: AndDataset, splits: dict[str, dict]) -> list[str]:
    """The card's ``configs:`` block (one line a list item)."""
    q = _yaml_str
    lines = ["configs:"]
    for i, (name, glob) in enumerate(TABLE_CONFIG.items()):
        lines += [f"- config_name: {name}"] + (["  default: true"] if i == 0 else [])
        lines += ["  data_files:", "  - split: full", f"    path: {q(glob)}"]
    lines += ["- config_name: points", "  data_files:"]
    for split, s in splits.items():
        lines.append(f"  - split: {q(split)}")
        lines.append("    path:")
        lines += [f"    - {q(f'points/{glob_escape(r)}.parquet')}" for r in s["recordings"]]
    for split in splits:
        lines += [f"- config_name: {q(f'clips_{split}')}", "  data_files:"]
        lines += [f"  - split: {q(split)}", f"    path: {q(TABLE_CONFIG['clips'])}"]
        lines += ["  filters:", f"  - {json.dumps(['split', '==', split], ensure_ascii=False)}"]
    return lines


def _privacy_text(privacy: dict) -> list[str]:
    blurred = sum(int(v) for v in (privacy.get("blurred_frames") or {}).values())
    unblurred = int(privacy.get("unblurred_frames", 0))
    said = (
        f"**{unblurred} of the stored frames were not blurred**: the dataset was built with "
        "`--allow-unblurred`, and faces and licence plates in those frames are as recorded; "
        "it is not for publication. Faces in the other frames"
        if unblurred
        else "Faces"
    )
    lines = [
        f"{said} (and licence plates where a plate model ran) were blurred before "
        "segmenting; each frame's `blur_backend`, `blur_record` and `blur_boxes` columns "
        "say how (a frame without a blur record was not blurred).",
        "",
        f"- blurred frames: {blurred}"
        + (f" ({', '.join(f'{k} {v}' for k, v in privacy['blurred_frames'].items())})"
           if privacy.get("blurred_frames") else ""),
        f"- unblurred frames: {unblurred}"
        + (" (built with --allow-unblurred: not for publication)" if unblurred else ""),
    ]  # fmt: skip
    for label, models in sorted((privacy.get("models") or {}).items()):
        for m in models if isinstance(models, list) else [models]:
            lines.append(f"- {label} model: `{json.dumps(m, sort_keys=True)}`")
    boxes = privacy.get("boxes_by_label") or {}
    if boxes:
        lines.append(f"- regions blurred: {', '.join(f'{k} {v}' for k, v in boxes.items())}")
    return lines


def card(ds: AndDataset, splits: dict[str, dict], license_id: str, name: str) -> str:
    """The README.md dataset card."""
    info = ds.info
    clip = info["clip"]
    n_clips = sum(s["clips"] for s in splits.values())
    size = "n<1K" if n_clips < 1000 else "1K<n<10K" if n_clips < 10_000 else "10K<n<100K"
    lines = ["---", f"pretty_name: {_yaml_str(name)}", f"license: {license_id}"]
    lines += ["task_categories:", "- robotics", f"size_categories:\n- {size}"]
    lines += ["tags:", "- project-aria", "- egocentric", "- navigation", "- trajectory"]
    lines += configs_yaml(ds, splits) + ["---", "", f"# {name}", ""]
    lines += [
        "Aria Navigation Dataset clips (the LookOut paper's format), exported by the AND "
        f"toolkit {__version__} (`and-build export --format hub`). Each clip is "
        f"{clip['past']} past + {clip['future']} future upright, undistorted, posed frames "
        f"{clip['step_s']:g} s apart ({clip['span_s']:g} s); the files are the dataset's "
        "own shards, so the folder is also an AND dataset (`AndDataset(root)`, "
        "`hf://datasets/...` roots).",
        "",
        "## Splits",
        "",
        "| split | clips | recordings | locations |",
        "|---|---|---|---|",
    ]
    for split, s in splits.items():
        lines.append(
            f"| {_cell(split)} | {s['clips']} | {len(s['recordings'])} | "
            f"{_cell(', '.join(s['locations']))} |"
        )
    lines += [
        "",
        "Each recording is in one split (`meta/info.json` `build.split`: held-out "
        "locations). A shard holds clips of several splits: the `clips` config has every "
        "clip (its `split` column says which), `clips_<split>` only those of one split; "
        "`points` has the dataset's splits as its splits.",
        "",
        "## Configs",
        "",
        "| config | rows | files |",
        "|---|---|---|",
        "| `clips` | one clip: `clip_id`, `split`, `frame_rows` (rows of the same shard's "
        "frames), poses | `shards/*.clips.parquet` |",
        "| `frames` | one stored frame: `jpeg`, `K`, `world_T_camera`, blur and gaze columns,"
        " `depth_png` | `shards/*.frames.parquet` |",
        "| `points` | one point of a recording's filtered point cloud (world frame, m) | "
        "`points/<recording>.parquet` |",
        "",
        "```python",
        "from datasets import load_dataset",
        'clips = load_dataset("REPO", "clips_train")["train"]',
        "```",
        "",
        "Column types, shapes and meanings: `schemas/and_shard.v1.json`; conventions "
        "(frames, units, intrinsics): `meta/info.json`. `croissant.json` describes the "
        "same tables in MLCommons Croissant 1.1.",
        "",
        "## Licence",
        "",
        f"`{license_id}` (set with `and-build export --license`). The blur models keep "
        "their own licences (see the toolkit's NOTICE).",
        "",
        "## Privacy",
        "",
        *_privacy_text(info.get("privacy") or {}),
        "",
    ]
    return "\n".join(lines)


def _check_meta(ds: AndDataset) -> None:
    """The meta and schema files the export copies as they are: regular files of the
    dataset's own (a symlink's target, any file at all, would be published), their fields
    in range (``shards.meta``'s checks; recordings.json: ``ds.recordings``)."""
    for rel in (SCHEMA, *META):
        if (why := own_file_problem(ds.root, rel)) is not None:
            raise InputError(why, ds.root / rel)
    if problems := info_problems(ds.info):
        raise InputError(problems[0], ds.root / "meta/info.json")
    if problems := stats_problems(ds._json("meta/stats.json")):
        raise InputError(problems[0], ds.root / "meta/stats.json")


def export_hub(
    root: Path | str,
    out: Path,
    license_id: str = "unknown",
    name: str | None = None,
    progress: bool = True,
    overwrite: bool = False,
) -> dict:
    """Write ``out`` as a Hugging Face dataset repository; returns its ``export.json``."""
    out = Path(out)
    if not LICENSE_ID.fullmatch(license_id):
        raise InputError(f"not a licence id (lower case, e.g. cc-by-4.0): {license_id!r}")
    check_output(out, EXPORT, overwrite, inputs=[Path(root)])
    ds = AndDataset(root)
    if ds.remote is not None:
        raise InputError("export --format hub needs a local dataset folder", str(root))
    _check_meta(ds)
    splits = splits_of(ds)  # meta/recordings.json's fields checked (ds.recordings)
    if not splits:
        raise InputError("the dataset has no recordings to export", ds.root)
    check_source(ds)
    check_stored_frames(ds)  # a JPEG its blur record does not name is never published
    name = name or Path(ds.root).resolve().name
    files = [dict(e) for e in ds.files]
    with building(out, EXPORT, overwrite) as tmp:
        for rel in (SCHEMA, *META):  # checked above: regular files of the dataset's own
            (tmp / rel).parent.mkdir(parents=True, exist_ok=True)
            (tmp / rel).write_bytes(read_regular(ds.root / rel, MAX_META_BYTES))
        schema = read_schema((tmp / SCHEMA).read_bytes(), ds.root / SCHEMA)
        for entry in tqdm(files, desc="hub", unit="file", disable=not progress):
            dst = tmp / entry["file"]
            dst.parent.mkdir(parents=True, exist_ok=True)
            check_regular(ds.root / entry["file"])  # a FIFO would block the copy for ever
            shutil.copyfile(ds.root / entry["file"], dst)
            if sha256_file(dst) != entry["sha256"]:
                raise InputError(
                    "does not match its sha256 in meta/shards.json; run and-build validate",
                    ds.root / entry["file"],
                )
        (tmp / "README.md").write_text(card(ds, splits, license_id, name))
        published = datetime.now(UTC).date().isoformat()
        doc = croissant(ds, files, splits, license_id, name, published, schema)
        (tmp / "croissant.json").write_text(json.dumps(doc, indent=2, ensure_ascii=False) + "\n")
        marker = {
            "format": "and-export",
            "kind": KIND,
            "files": len(files),
            "clips": sum(s["clips"] for s in splits.values()),
            "splits": {k: v["clips"] for k, v in splits.items()},
            "license": license_id,
            "file_patterns": list(FILES),
        }
        (tmp / "export.json").write_text(json.dumps(marker, indent=2) + "\n")  # last
    return marker
