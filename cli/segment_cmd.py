"""``and-build segment / info / validate / export``: clips, shards and the dataset manifest."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import click

from and_cli.common import overwrite_option, user_errors
from and_dataset.atomic import DATASET, EXPORT, check_output
from and_dataset.errors import InputError
from and_dataset.ingested import find_recordings
from and_dataset.segment import ClipConfig, SplitConfig
from and_dataset.shards.writer import SegmentConfig, build_dataset

C = ClipConfig()
S = SegmentConfig()


def resolve_recordings(paths: tuple[Path, ...]) -> list[Path]:
    """Recording folders from work folders and/or recording folders; incomplete ones skipped."""
    found, unfinished = [], []
    for path in paths:
        complete, incomplete = find_recordings(path)
        found.extend(complete)
        unfinished.extend(incomplete)
    where = paths[0] if paths else None
    if not found and unfinished:
        names = ", ".join(p.name for p in unfinished)
        raise InputError(f"no complete ingested recording; ingest is incomplete for {names}", where)
    if not found:
        raise InputError("holds no ingested recording (run `and-build ingest` first)", where)
    for p in unfinished:
        click.echo(f"skipping {p}: ingest is incomplete", err=True)
    return found


def _csv(value: str) -> tuple[str, ...]:
    return tuple(v.strip() for v in value.split(",") if v.strip())


@click.command()
@click.argument("work", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("--out", "-o", required=True, type=click.Path(path_type=Path), help="Dataset folder.")
@click.option("--past", default=C.past, help="T1: past frames per clip.")
@click.option("--future", default=C.future, help="T2: future frames per clip.")
@click.option("--dilation", default=C.dilation, help="Recording frames between clip frames.")
@click.option("--stride", default=C.stride, help="Recording frames between clip starts.")
@click.option("--shard-mb", default=S.shard_bytes // (1 << 20), help="Target JPEG MiB per shard.")
@click.option("--val-locations", default="", help="Comma-separated locations for the val split.")
@click.option("--test-locations", default="", help="Comma-separated held-out test locations.")
@click.option(
    "--heldout-fraction",
    default=0.0,
    help="Share of the other locations held out as test, chosen by a seeded hash.",
)
@click.option("--seed", default=0, help="Seed of the held-out choice.")
@click.option(
    "--allow-unblurred",
    is_flag=True,
    help="Accept frames without a blur record (recorded in meta/info.json).",
)
@overwrite_option()
@click.option("--quiet", is_flag=True, help="No progress bars.")
@user_errors
def segment(
    work,
    out,
    past,
    future,
    dilation,
    stride,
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
        clip=ClipConfig(past, future, dilation, stride),
        split=SplitConfig(_csv(val_locations), _csv(test_locations), heldout_fraction, seed),
        shard_bytes=shard_mb << 20,
        allow_unblurred=allow_unblurred,
        row_group_frames=max(S.row_group_frames, past + future),
    )
    cfg.check()
    summary = build_dataset(
        resolve_recordings(work), out, cfg, progress=not quiet, overwrite=overwrite
    )
    clips = ", ".join(f"{k} {v}" for k, v in sorted(summary.clips.items()))
    dropped = ", ".join(f"{k} {v}" for k, v in sorted(summary.drops.items()) if v) or "none"
    click.echo(
        f"segmented {summary.recordings} recordings: clips {clips}; "
        f"{summary.frames_stored} frames stored in {summary.shards} shards "
        f"({summary.bytes / 1e6:.1f} MB); dropped: {dropped} -> {summary.path}"
    )


def dataset_summary(root: Path) -> dict:
    from and_dataset.shards.reader import AndDataset

    ds = AndDataset(root)
    files = ds.files
    return {
        "path": str(root),
        "schema_version": ds.info["schema_version"],
        "clip": {k: ds.info["clip"][k] for k in ("past", "future", "dilation", "stride")},
        "image": ds.info["image"],
        "recordings": ds.info["counts"]["recordings"],
        "clips": ds.info["counts"]["clips"],
        "frames_stored": ds.info["counts"]["frames_stored"],
        "dropped": ds.info["counts"]["dropped"],
        "shards": len(ds.shards),
        "bytes": sum(f["bytes"] for f in files),
        "privacy": {
            k: ds.info["privacy"][k]
            for k in ("allow_unblurred", "blurred_frames", "unblurred_frames")
        },
    }


@click.command()
@click.argument("dataset", type=click.Path(path_type=Path))
@click.option("--json", "as_json", is_flag=True, help="Print JSON for machines.")
@user_errors
def info(dataset, as_json):
    """Summarise a dataset: clips per split, frames, bytes, parameters."""
    if as_json:
        click.echo(json.dumps(dataset_summary(dataset), indent=2, sort_keys=True))
        return
    print_info(dataset)


def print_info(dataset: Path) -> None:
    """The human-readable summary table of ``and-build info``."""
    s = dataset_summary(dataset)
    rows = [
        ("dataset", s["path"]),
        ("schema", s["schema_version"]),
        (
            "clip",
            "past {past}, future {future}, dilation {dilation}, stride {stride}".format(
                **s["clip"]
            ),
        ),
        ("image", f"{s['image']['width']}x{s['image']['height']} {s['image']['encoding']}"),
        ("recordings", str(s["recordings"])),
    ]
    rows += [(f"clips {k}", str(v)) for k, v in sorted(s["clips"].items())]
    rows += [
        ("frames stored", str(s["frames_stored"])),
        ("shards", str(s["shards"])),
        ("bytes", f"{s['bytes']:,}"),
        ("dropped", ", ".join(f"{k} {v}" for k, v in s["dropped"].items() if v) or "none"),
        (
            "blurred frames",
            ", ".join(f"{k} {v}" for k, v in s["privacy"]["blurred_frames"].items()) or "none",
        ),
        (
            "unblurred frames",
            f"{s['privacy']['unblurred_frames']}"
            + (" (built with --allow-unblurred)" if s["privacy"]["allow_unblurred"] else ""),
        ),
    ]
    width = max(len(k) for k, _ in rows)
    for k, v in rows:
        click.echo(f"{k:<{width}}  {v}")


@click.command()
@click.argument("dataset", type=click.Path(path_type=Path))
@user_errors
def validate(dataset):
    """Check every checksum, schema, frame reference and pose; non-zero exit on problems."""
    from and_dataset.shards.validate import validate_dataset

    report = validate_dataset(dataset)
    if report.ok:
        click.echo(f"ok: {dataset} ({', '.join(f'{k} {v}' for k, v in report.checked.items())})")
        return
    click.echo(
        f"invalid: {dataset}: {len(report.problems)} {report.failed_class} problem(s)", err=True
    )
    for p in report.problems:
        click.echo(f"  {p}", err=True)
    sys.exit(1)


@click.command()
@click.argument("dataset", type=click.Path(path_type=Path))
@click.option("--out", "-o", required=True, type=click.Path(path_type=Path), help="Export folder.")
@click.option(
    "--embed-frames",
    is_flag=True,
    help="One row per clip with its T JPEGs embedded (the same as --format embed-frames).",
)
@click.option(
    "--format",
    "fmt",
    type=click.Choice(["embed-frames", "lerobot"]),
    help="embed-frames: one row per clip; lerobot: a LeRobot v3 dataset (docs/lerobot.md). "
    "Needs --embed-frames instead when left out.",
)
@overwrite_option()
@click.option("--quiet", is_flag=True, help="No progress bars.")
@user_errors
def export(dataset, out, embed_frames, fmt, overwrite, quiet):
    """Write self-contained one-row-per-clip shards, or a LeRobot v3 dataset."""
    if fmt is None and not embed_frames:
        raise click.UsageError("give --embed-frames or --format {embed-frames,lerobot}")
    if embed_frames and fmt not in (None, "embed-frames"):
        raise click.UsageError(f"--embed-frames and --format {fmt} are two formats; give one")
    if fmt == "lerobot":
        from and_dataset.interop.lerobot import LEROBOT, export_lerobot

        check_output(out, LEROBOT, overwrite, inputs=[dataset])
        info = export_lerobot(dataset, out, progress=not quiet, overwrite=overwrite)
        click.echo(
            f"exported {info['total_episodes']} episodes, {info['total_frames']} frames at "
            f"{info['fps']:.4g} fps (LeRobot {info['codebase_version']}) -> {out}"
        )
        return
    from and_dataset.shards.export import export_embedded

    check_output(out, EXPORT, overwrite, inputs=[dataset])
    written = export_embedded(dataset, out, progress=not quiet, overwrite=overwrite)
    click.echo(f"exported {len(written)} shards -> {out}")
