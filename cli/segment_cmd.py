"""``and-build segment / info / validate / export``: clips, shards and the dataset manifest."""

from __future__ import annotations

import json
import sys
from collections import Counter
from pathlib import Path

import click

from and_cli.common import (
    FINITE,
    NON_NEGATIVE_INT,
    dataset_input,
    overwrite_option,
    plural,
    quiet_option,
    user_errors,
    writes,
)
from and_dataset.clips.segment import ClipConfig, SplitConfig
from and_dataset.core.atomic import DATASET, EXPORT, check_output
from and_dataset.core.errors import InputError
from and_dataset.ingest.ingested import find_recordings
from and_dataset.shards.writer import SegmentConfig, build_dataset

C = ClipConfig()
S = SegmentConfig()
CLIP_KEYS = ("past", "future", "step_s", "stride_s", "tolerance", "span_s")
LEGACY_KEYS = ("dilation", "stride")  # in frames, datasets built before timing in seconds


def resolve_recordings(paths: tuple[Path, ...]) -> list[Path]:
    """Recording folders from work folders and/or recording folders; incomplete ones skipped."""
    found, unfinished = [], []
    for path in paths:
        complete, incomplete = find_recordings(path)
        found.extend(complete)
        unfinished.extend(incomplete)
    where = paths[0] if paths else None
    if not found and unfinished:
        names = ", ".join(f"{p.name} ({_unfinished(p)})" for p in unfinished)
        raise InputError(f"no complete ingested recording; ingest is incomplete for {names}", where)
    if not found:
        raise InputError("holds no ingested recording (run `and-build ingest` first)", where)
    for p in unfinished:
        click.echo(f"skipping {p}: {_unfinished(p)}", err=True)
    return found


def _unfinished(p: Path) -> str:
    """Why an unfinished recording is left out: an interrupted ``--overwrite``, a killed
    ingest's ``.<name>.partial`` or an incomplete recording folder."""
    if not p.exists() and (p.parent / f".{p.name}.replaced").is_dir():
        return (
            f"an interrupted --overwrite left its earlier recording at .{p.name}.replaced; "
            "rerun the ingest (or import-release) of it to restore or rebuild it"
        )
    partial = p.parent / f".{p.name}.partial"
    if not p.exists() and partial.is_dir():
        return (
            f"its ingest did not finish ({partial} is left by an interrupted or running "
            "build); rerun the ingest or run to complete it"
        )
    return "ingest is incomplete"


def _csv(value: str) -> tuple[str, ...]:
    return tuple(v.strip() for v in value.split(",") if v.strip())


@click.command()
@click.argument("work", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("--out", "-o", required=True, type=click.Path(path_type=Path), help="Dataset folder.")
@click.option("--past", default=C.past, help=f"T1: past frames per clip. Default {C.past}.")
@click.option("--future", default=C.future, help=f"T2: future frames per clip. Default {C.future}.")
@click.option(
    "--step",
    "step_s",
    type=FINITE,
    default=C.step_s,
    help="Seconds between clip frames; each recording takes the nearest whole number of "
    f"frames at its measured rate. Default {C.step_s:g} s (6 frames at 20 fps).",
)
@click.option(
    "--stride",
    "stride_s",
    type=FINITE,
    default=C.stride_s,
    help=f"Seconds between clip starts. Default {C.stride_s:g} s.",
)
@click.option(
    "--step-tolerance",
    type=FINITE,
    default=C.tolerance,
    help="A recording whose rate misses --step or --stride by more than this fraction is "
    f"refused. Default {C.tolerance:g}.",
)
@click.option("--shard-mb", default=S.shard_bytes // (1 << 20), help="Target JPEG MiB per shard.")
@click.option("--val-locations", default="", help="Comma-separated locations for the val split.")
@click.option("--test-locations", default="", help="Comma-separated held-out test locations.")
@click.option(
    "--heldout-fraction",
    type=FINITE,
    default=0.0,
    help="Share of the other locations held out as test, chosen by a seeded hash.",
)
@click.option("--seed", type=NON_NEGATIVE_INT, default=0, help="Seed of the held-out choice.")
@click.option(
    "--allow-unblurred",
    is_flag=True,
    help="Accept frames without a blur record (recorded in meta/info.json).",
)
@overwrite_option()
@click.option("--quiet", is_flag=True, help="No progress bars.")
@user_errors
@writes("out")
def segment(
    work,
    out,
    past,
    future,
    step_s,
    stride_s,
    step_tolerance,
    shard_mb,
    val_locations,
    test_locations,
    heldout_fraction,
    seed,
    allow_unblurred,
    overwrite,
    quiet,
):
    """Cut clips from ingested (and blurred) recordings into Parquet shards in OUT."""
    check_output(out, DATASET, overwrite, inputs=work)
    cfg = SegmentConfig(
        clip=ClipConfig(past, future, step_s, stride_s, step_tolerance),
        split=SplitConfig(_csv(val_locations), _csv(test_locations), heldout_fraction, seed),
        shard_bytes=shard_mb << 20,
        allow_unblurred=allow_unblurred,
        row_group_frames=max(S.row_group_frames, past + future),
    )
    cfg.check()
    left: list[tuple[str, str]] = []  # a bad recording is named, the others carry on
    try:
        summary = build_dataset(
            resolve_recordings(work), out, cfg, not quiet, overwrite, left_out=left
        )
    finally:
        for _, why in left:
            click.echo(f"error: {why}; left out of the dataset", err=True)
    for why in summary.unreadable:
        click.echo(f"warning: {why}; its clips are dropped (frame_unreadable)", err=True)
    clips = ", ".join(f"{k} {v}" for k, v in sorted(summary.clips.items()))
    dropped = ", ".join(f"{k} {v}" for k, v in sorted(summary.drops.items()) if v) or "none"
    click.echo(
        f"segmented {summary.recordings} recordings: clips {clips}; "
        f"{summary.frames_stored} frames stored in {summary.shards} shards "
        f"({summary.bytes / 1e6:.1f} MB); dropped: {dropped} -> {summary.path}"
    )
    if left:  # the dataset holds the others; the exit status says it is not all of WORK
        names = ", ".join(name for name, _ in left)
        click.echo(f"left out of the dataset ({len(left)}, see above): {names}", err=True)
        sys.exit(1)


def dataset_summary(root: Path) -> dict:
    """What ``and-build info`` shows, from meta/ alone (its fields checked: one line names
    the first damaged one); the shards are not opened (``validate`` checks them)."""
    from and_dataset.shards.meta import info_problems
    from and_dataset.shards.reader import AndDataset

    ds = AndDataset(root)
    if problems := info_problems(ds.info, frame_count_clips=True):
        raise InputError(problems[0], ds.root / "meta" / "info.json")
    files = ds.files
    recordings = ds.recordings
    by_location: dict[str, dict[str, int]] = {}
    for r in recordings.values():
        per = by_location.setdefault(r["split"], {})
        per[r["location"]] = per.get(r["location"], 0) + r["clips"]
    return {
        "path": str(root),
        "schema_version": ds.info["schema_version"],
        "clip": {k: ds.info["clip"][k] for k in (*CLIP_KEYS, *LEGACY_KEYS) if k in ds.info["clip"]},
        "fps": {name: r.get("fps") for name, r in sorted(recordings.items())},
        "step_frames": {name: r.get("step_frames") for name, r in sorted(recordings.items())},
        "clips_by_location": by_location,
        "image": ds.info["image"],
        "recordings": ds.info["counts"]["recordings"],
        "clips": ds.info["counts"]["clips"],
        "frames_stored": ds.info["counts"]["frames_stored"],
        "dropped": ds.info["counts"]["dropped"],
        "shards": len(ds.shards),
        "bytes": sum(f["bytes"] for f in files),
        "depth_frames": int((ds.info.get("depth") or {}).get("frames", 0)),
        # recordings per pose source (None: built before the source was recorded)
        "poses": dict(Counter(r.get("poses") for r in recordings.values())),
        "privacy": {
            **{
                k: ds.info["privacy"][k]
                for k in ("allow_unblurred", "blurred_frames", "unblurred_frames")
            },
            # datasets built before the classes were counted have no boxes_by_label
            "boxes_by_label": ds.info["privacy"].get("boxes_by_label"),
        },
    }


@click.command()
@dataset_input()
@click.option("--json", "as_json", is_flag=True, help="Print JSON for machines.")
@quiet_option()
@user_errors
def info(dataset, as_json, quiet):
    """Summarise a dataset: clips per split, frames, bytes, parameters.

    Reads meta/ only: the shards are not opened or checked; `and-build validate` checks
    them. A listed file that is missing or of another size is a warning."""
    if as_json:
        click.echo(json.dumps(dataset_summary(dataset), indent=2, sort_keys=True))
        return
    print_info(dataset)


def mixed_rates(summary: dict) -> str | None:
    """A warning when the recordings have different frame rates (0.1 fps apart), else None."""
    groups: dict[float, list[str]] = {}
    for name, fps in summary["fps"].items():
        if fps is not None:
            groups.setdefault(round(fps, 1), []).append(name)
    if len(groups) < 2:
        return None
    parts = []
    for fps, names in sorted(groups.items()):
        step = summary["step_frames"][names[0]]
        parts.append(
            f"{len(names)} at {fps:g} fps (step {step} frames, {step / fps:.3f} s)"
            if step
            else f"{len(names)} at {fps:g} fps"
        )
    return "warning: the dataset mixes frame rates: " + ", ".join(parts)


# said where a recording's poses are the glasses' own (docs/gen2.md)
ON_DEVICE_NOTE = "; Col_stt and the PCD input need MPS's poses and points"


def _on_device(source: str | None) -> bool:
    return bool(source) and source.startswith("on-device")


def _clip_text(c: dict) -> str:
    if "step_s" not in c:  # built before clip timing was in seconds
        return (
            f"past {c['past']}, future {c['future']}, dilation {c.get('dilation')} frames, "
            f"stride {c.get('stride')} frames"
        )
    stride = f"stride {c['stride_s']:g} s, " if "stride_s" in c else ""
    return (
        f"past {c['past']}, future {c['future']}, step {c['step_s']:g} s, {stride}"
        f"span {c['span_s']:g} s"
    )


def _boxes_text(by_label: dict | None) -> str:
    """Blurred boxes per class, faces and plates always named (0 when none)."""
    if by_label is None:
        return "not counted (dataset built before boxes were counted by class)"
    counts = {"face": 0, "license_plate": 0, **by_label}
    return ", ".join(f"{k} {v}" for k, v in counts.items())


def print_info(dataset: Path) -> None:
    """The human-readable summary table of ``and-build info``."""
    s = dataset_summary(dataset)
    c = s["clip"]
    rates: dict[float, int] = {}
    for v in s["fps"].values():
        if v is not None:
            rates[round(v, 1)] = rates.get(round(v, 1), 0) + 1
    rows = [
        ("dataset", s["path"]),
        ("schema", s["schema_version"]),
        ("clip", _clip_text(c)),
        ("image", f"{s['image']['width']}x{s['image']['height']} {s['image']['encoding']}"),
        ("recordings", str(s["recordings"])),
        (
            "frame rate",
            ", ".join(f"{r:g} fps ({n} rec.)" for r, n in sorted(rates.items())) or "unknown",
        ),
    ]
    for split, n in sorted(s["clips"].items()):
        per = s["clips_by_location"].get(split, {})
        where = ", ".join(f"{loc or '(no location)'} {k}" for loc, k in sorted(per.items()))
        rows.append((f"clips {split}", f"{n} ({where})" if where else str(n)))
    poses = ", ".join(f"{k or 'not recorded'} {n}" for k, n in sorted(s["poses"].items(), key=str))
    rows += [
        ("poses", poses + (ON_DEVICE_NOTE if any(_on_device(k) for k in s["poses"]) else "")),
        ("frames stored", str(s["frames_stored"])),
        (
            "depth",
            f"{s['depth_frames']} frames (frames.depth_png: 16-bit PNG, mm)"
            if s["depth_frames"]
            else "none",
        ),
        ("shards", str(s["shards"])),
        ("bytes", f"{s['bytes']:,}"),
        ("dropped", ", ".join(f"{k} {v}" for k, v in s["dropped"].items() if v) or "none"),
        (
            "blurred frames",
            ", ".join(f"{k} {v}" for k, v in s["privacy"]["blurred_frames"].items()) or "none",
        ),
        ("blurred boxes", _boxes_text(s["privacy"]["boxes_by_label"])),
        (
            "unblurred frames",
            f"{s['privacy']['unblurred_frames']}"
            + (" (built with --allow-unblurred)" if s["privacy"]["allow_unblurred"] else ""),
        ),
    ]
    width = max(len(k) for k, _ in rows)
    for k, v in rows:
        click.echo(f"{k:<{width}}  {v}")
    for warning in (mixed_rates(s), changed_files(dataset)):
        if warning:
            click.echo(warning, err=True)


def changed_files(dataset: Path) -> str | None:
    """A warning when files meta/shards.json lists are missing or of another size (one
    stat each; a local dataset only), else None: ``info`` opens no shard, ``validate``
    checks them."""
    from and_dataset.shards.reader import AndDataset

    ds = AndDataset(dataset)
    if ds.remote is not None:
        return None
    changed = []
    for e in ds.files:
        try:
            size = (ds.root / e["file"]).stat().st_size
        except OSError as exc:
            changed.append(f"{e['file']}: {exc.strerror}")
            continue
        if size != e["bytes"]:
            changed.append(f"{e['file']} is {size} bytes, meta/shards.json lists {e['bytes']}")
    if not changed:
        return None
    return (
        f"warning: {len(changed)} of the {len(ds.files)} files meta/shards.json lists are "
        f"missing or changed (first: {changed[0]}); `and-build validate` checks them"
    )


@click.command()
@dataset_input()
@click.option(
    "--deep",
    is_flag=True,
    help="Also decode every stored frame and check it against its blur record (slower). "
    "Default: off.",
)
@quiet_option()
@user_errors
def validate(dataset, deep, quiet):
    """Check every checksum, schema, frame reference, privacy record and pose; non-zero exit
    on problems."""
    from and_dataset.shards.validate import validate_dataset

    report = validate_dataset(dataset, deep=deep)
    if report.ok:
        click.echo(f"ok: {dataset} ({', '.join(f'{k} {v}' for k, v in report.checked.items())})")
        return
    click.echo(
        f"invalid: {dataset}: {plural(len(report.problems), 'problem')} in the "
        f"{report.failed_class} check",
        err=True,
    )
    for p in report.problems:
        click.echo(f"  {p}", err=True)
    sys.exit(1)


EXPORT_FORMATS = ["embed-frames", "lerobot", "lookout-release", "vint", "hub"]


@click.command()
@dataset_input()
@click.option("--out", "-o", required=True, type=click.Path(path_type=Path), help="Export folder.")
@click.option(
    "--embed-frames",
    is_flag=True,
    help="One row per clip with its T JPEGs embedded (the same as --format embed-frames).",
)
@click.option(
    "--format",
    "fmt",
    type=click.Choice(EXPORT_FORMATS),
    help="embed-frames: one row per clip; lerobot: a LeRobot v3 dataset (docs/lerobot.md); "
    "lookout-release: the released dataset's session layout; vint: GNM/ViNT/NoMaD "
    "trajectory folders (docs/release.md); hub: a Hugging Face dataset repository, the "
    "shards as they are with a dataset card and croissant.json (docs/hub.md). Needs "
    "--embed-frames instead when left out.",
)
@click.option(
    "--license",
    "license_id",
    help="--format hub: the dataset's licence, a Hugging Face licence id (e.g. cc-by-nc-4.0) "
    "for the card and croissant.json.  [default: unknown]",
)
@click.option(
    "--allow-unblurred",
    is_flag=True,
    help="--format lerobot, lookout-release, vint: export a dataset built with "
    "--allow-unblurred (frames without a blur record; recorded in the export, and "
    "import-release logs them as unblurred). embed-frames and hub keep the dataset's "
    "privacy record and need no flag.",
)
@overwrite_option()
@click.option("--quiet", is_flag=True, help="No progress bars.")
@user_errors
@writes("out")
def export(dataset, out, embed_frames, fmt, license_id, allow_unblurred, overwrite, quiet):
    """Write self-contained one-row-per-clip shards, a LeRobot v3 dataset, the release's
    session layout, ViNT trajectory folders or a Hugging Face dataset repository."""
    if fmt is None and not embed_frames:
        raise click.UsageError(f"give --embed-frames or --format {{{','.join(EXPORT_FORMATS)}}}")
    if embed_frames and fmt not in (None, "embed-frames"):
        raise click.UsageError(f"--embed-frames and --format {fmt} are two formats; give one")
    if license_id is not None and fmt != "hub":
        raise click.UsageError("--license is for --format hub (the dataset card)")
    if allow_unblurred and fmt not in ("lerobot", "lookout-release", "vint"):
        raise click.UsageError(
            "--allow-unblurred is for --format lerobot, lookout-release and vint (embed-frames "
            "and hub keep the dataset's privacy record)"
        )
    if fmt == "hub":
        from and_dataset.interop.hub import LICENSE_ID, export_hub

        license_id = "unknown" if license_id is None else license_id
        if not LICENSE_ID.fullmatch(license_id):
            raise click.UsageError(
                f"--license {license_id!r} is not a licence id (lower case, e.g. cc-by-4.0)"
            )
        check_output(out, EXPORT, overwrite, inputs=[dataset])
        info = export_hub(
            dataset, out, license_id=license_id, progress=not quiet, overwrite=overwrite
        )
        click.echo(
            f"exported {plural(info['clips'], 'clip')}, {plural(info['files'], 'data file')} "
            f"(hub: README.md, croissant.json) -> {out}"
        )
        return
    if fmt in ("lookout-release", "vint"):
        from and_dataset.interop.release_export import export_release, export_vint

        check_output(out, EXPORT, overwrite, inputs=[dataset])
        if fmt == "vint":
            info = export_vint(dataset, out, not quiet, overwrite, allow_unblurred)
            click.echo(
                f"exported {plural(info['trajectories'], 'trajectory', 'trajectories')} "
                f"(vint) -> {out}"
            )
        else:
            info = export_release(dataset, out, not quiet, overwrite, allow_unblurred)
            click.echo(
                f"exported {plural(info['sessions'], 'session')}, "
                f"{plural(info['frames'], 'frame')} (lookout-release) -> {out}"
            )
        return
    if fmt == "lerobot":
        from and_dataset.interop.lerobot import LEROBOT, export_lerobot

        check_output(out, LEROBOT, overwrite, inputs=[dataset])
        info = export_lerobot(dataset, out, not quiet, overwrite, allow_unblurred)
        click.echo(
            f"exported {plural(info['total_episodes'], 'episode')}, "
            f"{plural(info['total_frames'], 'frame')} at "
            f"{info['fps']:.4g} fps (LeRobot {info['codebase_version']}) -> {out}"
        )
        return
    from and_dataset.shards.export import export_embedded

    check_output(out, EXPORT, overwrite, inputs=[dataset])
    written = export_embedded(dataset, out, progress=not quiet, overwrite=overwrite)
    click.echo(f"exported {plural(len(written), 'shard')} -> {out}")
