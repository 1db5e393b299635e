"""Exports of hostile or damaged datasets: unblurred frames stay marked as unblurred
through every export (or the export is refused), a damaged frame or meta count stops the
export with one line naming the shard and the frame, and the hub card's names cannot turn
into globs, YAML or markdown."""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner
from test_release_import import make_session

from and_cli.build import main
from and_dataset.blur.records import read_blur_records
from and_dataset.shards.reader import AndDataset

DAMAGED = (
    "the file was changed or damaged after the build "
    "(and-build validate --deep lists every damaged file)"
)
UNBLURRED = (
    "{n} frames have no blur record (the dataset was built with --allow-unblurred); blur the "
    "recordings and segment again, or to export your own data pass --allow-unblurred"
)
FORMATS = ["lerobot", "lookout-release", "vint"]


def run(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def refused(r, line: str, out: Path) -> None:
    """One error line, exit 1, nothing at ``out``."""
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert r.exit_code == 1 and lines == [f"error: {line}"], r.output
    assert not out.exists() and not list(out.parent.glob(f".{out.name}*"))


@pytest.fixture(scope="module")
def walk(tmp_path_factory) -> Path:
    """Two synthetic walks, ``recA`` (train, location ``Plaza, "north"``) and ``rec[B]``
    (test, location ``Gate|x``), 64 px, segmented with --allow-unblurred (2 + 2 frames)."""
    from and_dataset.synthetic import SynthOptions, synthesize

    tmp = tmp_path_factory.mktemp("walk")
    for seed, name, location, split in ((1, "recA", 'Plaza, "north"', "train"),
                                        (2, "rec[B]", "Gate|x", "test")):  # fmt: skip
        opts = SynthOptions(seed=seed, duration_s=4.0, image_size=64, frame_stride=6)
        synthesize(tmp / "recs", opts, name=name, progress=False)
        r = run("ingest", "--folder", tmp / "recs" / name, "--out", tmp / "work", "--location",
                location, "--split", split, "--width", "64", "--height", "64", "--focal", "24",
                "--quiet")  # fmt: skip
        assert r.exit_code == 0, r.output
    r = run("segment", tmp / "work", "--out", tmp / "ds", "--past", "2", "--future", "2",
            "--allow-unblurred", "--quiet")  # fmt: skip
    assert r.exit_code == 0, r.output
    return tmp / "ds"


@pytest.fixture(scope="module")
def blurred(tmp_path_factory) -> Path:
    """A release session imported (each frame's blur record: blurred upstream) and
    segmented: a dataset whose frames all have blur records, with depth."""
    tmp = tmp_path_factory.mktemp("blurred")
    make_session(tmp / "release")
    r = run("import-release", tmp / "release", "--out", tmp / "work", "--quiet")
    assert r.exit_code == 0, r.output
    r = run("segment", tmp / "work", "--out", tmp / "ds", "--past", "2", "--future", "2",
            "--step", "0.1", "--stride", "0.1", "--quiet")  # fmt: skip
    assert r.exit_code == 0, r.output
    return tmp / "ds"


def copy(ds: Path, to: Path) -> Path:
    shutil.copytree(ds, to)
    return to


def rehash(ds: Path) -> None:
    """meta/shards.json made to agree with the files as they are now (bytes, sha256, rows)."""
    path = ds / "meta" / "shards.json"
    entries = json.loads(path.read_text())
    for e in entries:
        f = ds / e["file"]
        e["bytes"], e["rows"] = f.stat().st_size, pq.read_metadata(f).num_rows
        e["sha256"] = hashlib.sha256(f.read_bytes()).hexdigest()
    path.write_text(json.dumps(entries))


def damage(ds: Path, column: str, row: int, change) -> str:
    """Rewrite shard 0's frames table with ``change(bytes)`` applied to one cell (the
    schema metadata kept), meta/shards.json re-hashed; returns the frame's name."""
    path = ds / "shards" / "00000.frames.parquet"
    pf = pq.ParquetFile(path)
    t = pf.read()
    values = t[column].to_pylist()
    values[row] = change(values[row])
    i = t.schema.get_field_index(column)
    t = t.set_column(i, t.schema.field(column), pa.array(values, pa.binary()))
    group = pf.metadata.row_group(0).num_rows
    t = t.replace_schema_metadata(pf.schema_arrow.metadata)
    pq.write_table(t, path, compression="zstd", row_group_size=group)
    rehash(ds)
    return f"{path}: {t['recording_id'][row].as_py()} frame {t['frame_index'][row].as_py()}"


def edit_json(path: Path, change) -> None:
    obj = json.loads(path.read_text())
    change(obj)
    path.write_text(json.dumps(obj))


# --- unblurred frames ------------------------------------------------------------------


def test_unblurred_dataset_is_refused_unless_allowed(walk, tmp_path):
    n = AndDataset(walk).info["privacy"]["unblurred_frames"]
    assert n > 0
    for fmt in FORMATS:
        out = tmp_path / fmt
        r = run("export", walk, "--format", fmt, "--out", out, "--quiet")
        refused(r, f"{walk}: {UNBLURRED.format(n=n)}", out)
    r = run("export", walk, "--format", "hub", "--allow-unblurred", "--out", tmp_path / "h")
    assert r.exit_code == 2 and "--allow-unblurred is for --format lerobot" in r.output


def test_allowed_exports_record_the_privacy_state(walk, tmp_path):
    info = AndDataset(walk).info
    for fmt in FORMATS:
        r = run("export", walk, "--format", fmt, "--out", tmp_path / fmt, "--allow-unblurred",
                "--quiet")  # fmt: skip
        assert r.exit_code == 0, r.output
    for fmt in ("lookout-release", "vint"):
        marker = json.loads((tmp_path / fmt / "export.json").read_text())
        assert marker["privacy"] == info["privacy"] and marker["source"] == "ds"
    lerobot = json.loads((tmp_path / "lerobot" / "meta" / "info.json").read_text())
    assert lerobot["and"]["privacy"] == info["privacy"] and lerobot["and"]["source"] == "ds"
    r = run("export", walk, "--embed-frames", "--out", tmp_path / "embed", "--quiet")
    assert r.exit_code == 0, r.output
    embedded = json.loads((tmp_path / "embed" / "info.json").read_text())
    assert embedded["source"] == "ds" and embedded["privacy"] == info["privacy"]
    # no exported metadata names a local folder
    for meta in [*tmp_path.glob("*/export.json"), *tmp_path.glob("*/info.json"),
                 tmp_path / "lerobot" / "meta" / "info.json"]:  # fmt: skip
        assert str(walk.parent) not in meta.read_text(), meta


def test_release_round_trip_keeps_unblurred_frames_unblurred(walk, tmp_path):
    rel = tmp_path / "rel"
    r = run("export", walk, "--format", "lookout-release", "--out", rel, "--allow-unblurred")
    assert r.exit_code == 0, r.output
    listed = json.loads((rel / "recA" / "and_unblurred.json").read_text())["unblurred_frames"]
    r = run("import-release", rel, "--out", tmp_path / "work", "--manifest",
            rel / "sessions.csv", "--quiet")  # fmt: skip
    assert r.exit_code == 0, r.output
    assert "frames had no blur record in the AND dataset" in r.output
    assert not read_blur_records(tmp_path / "work" / "recA")  # no frame logged as blurred
    assert len(listed) == len(list((tmp_path / "work" / "recA" / "frames").glob("*.jpg")))
    clip = ["--past", "2", "--future", "2", "--quiet"]
    r = run("segment", tmp_path / "work", "--out", tmp_path / "ds2", *clip)
    assert r.exit_code == 1 and "dropped: unblurred" in r.output, r.output
    r = run("segment", tmp_path / "work", "--out", tmp_path / "ds2", *clip, "--allow-unblurred")
    assert r.exit_code == 0, r.output
    again, source = AndDataset(tmp_path / "ds2").info, AndDataset(walk).info
    assert again["privacy"]["blurred_frames"] == {}
    assert again["privacy"]["unblurred_frames"] == source["privacy"]["unblurred_frames"]


# --- damaged frames --------------------------------------------------------------------


def test_embed_frames_refuses_rows_that_are_not_the_clips_frames(synthetic_dataset, tmp_path):
    ds = copy(synthetic_dataset, tmp_path / "ds")
    a, b = ds / "shards" / "00000.frames.parquet", ds / "shards" / "00001.frames.parquet"
    a.rename(tmp_path / "t")
    b.rename(a)
    (tmp_path / "t").rename(b)
    rehash(ds)  # the manifest agrees with the swapped files: only the rows give it away
    clips = pq.read_table(ds / "shards" / "00000.clips.parquet")
    rid, fi = clips["recording_id"][0].as_py(), clips["frame_indices"][0].as_py()[0]
    held = pq.read_table(a, columns=["frame_index", "t_ns"])
    row = clips["frame_rows"][0].as_py()[0]
    out = tmp_path / "embed"
    r = run("export", ds, "--embed-frames", "--out", out, "--quiet")
    refused(
        r,
        f"{a}: {rid} frame {fi}: frame row {row} holds {rid} frame "
        f"{held['frame_index'][row].as_py()} (t_ns {held['t_ns'][row].as_py()}), not the "
        f"clip's frame (t_ns {clips['t_ns'][0].as_py()[0]}): {DAMAGED}",
        out,
    )


def test_exports_refuse_a_jpeg_its_blur_record_does_not_name(blurred, tmp_path):
    ds = copy(blurred, tmp_path / "ds")
    frame = damage(ds, "jpeg", 3, lambda b: b[:200] + bytes(200) + b[400:])
    assert AndDataset(ds).info["privacy"]["unblurred_frames"] == 0
    for fmt in ["embed-frames", *FORMATS, "hub"]:  # hub too: it copies the shards whole
        out = tmp_path / fmt
        r = run("export", ds, "--format", fmt, "--out", out, "--quiet")
        refused(r, f"{frame}: JPEG is not the one its blur record names: {DAMAGED}", out)


def test_exports_name_a_damaged_meta_field_in_one_line(walk, tmp_path):
    ds = copy(walk, tmp_path / "ds")
    edit_json(ds / "meta" / "recordings.json", lambda r: r["recA"].pop("clips"))
    for fmt in ["embed-frames", *FORMATS, "hub"]:
        out = tmp_path / fmt
        flag = [] if fmt in ("embed-frames", "hub") else ["--allow-unblurred"]
        r = run("export", ds, "--format", fmt, "--out", out, "--quiet", *flag)
        lines = [ln for ln in r.output.splitlines() if ln.strip()]
        assert r.exit_code == 1 and len(lines) == 1, r.output
        assert lines[0].startswith(f"error: {ds / 'meta' / 'recordings.json'}: "), lines
        assert not out.exists()


def test_undecodable_jpeg_names_its_shard_and_frame(walk, tmp_path):
    ds = copy(walk, tmp_path / "ds")
    frame = damage(ds, "jpeg", 4, lambda b: b[: len(b) // 2])
    for fmt in ["embed-frames", *FORMATS]:
        out = tmp_path / fmt
        flag = [] if fmt == "embed-frames" else ["--allow-unblurred"]
        r = run("export", ds, "--format", fmt, "--out", out, "--quiet", *flag)
        refused(r, f"{frame}: JPEG cannot be decoded (image file is truncated)", out)


def test_undecodable_depth_names_its_frame_without_libpng_noise(walk, tmp_path, capfd):
    ds = copy(walk, tmp_path / "ds")
    frame = damage(ds, "depth_png", 5, lambda b: b[:60] + bytes([b[60] ^ 0xFF]) + b[61:])
    capfd.readouterr()
    out = tmp_path / "rel"
    r = run("export", ds, "--format", "lookout-release", "--out", out, "--quiet",
            "--allow-unblurred")  # fmt: skip
    reason = "libpng error: IDAT: invalid literal/lengths set"  # libpng's words, in the line
    refused(r, f"{frame}: depth PNG cannot be decoded ({reason})", out)
    native = capfd.readouterr()
    assert "libpng" not in native.err + native.out, native.err


# --- meta counts -----------------------------------------------------------------------


def test_meta_counts_are_checked_against_the_clips_tables(walk, tmp_path):
    held = AndDataset(walk).recordings["recA"]["clips"]
    ds = copy(walk, tmp_path / "recs")
    edit_json(ds / "meta/recordings.json", lambda r: r["recA"].update(clips=999))
    problem = f"meta/recordings.json: recA: 999 clips, the clips tables hold {held}"
    r = run("validate", ds)
    assert r.exit_code == 1 and f"  {problem}" in r.output.splitlines(), r.output
    for fmt in ["hub", "embed-frames", *FORMATS]:
        out = tmp_path / fmt
        r = run("export", ds, "--format", fmt, "--out", out, "--quiet",
                *([] if fmt in ("hub", "embed-frames") else ["--allow-unblurred"]))  # fmt: skip
        refused(r, f"{ds}/{problem}; run and-build validate", out)

    ds = copy(walk, tmp_path / "info")
    edit_json(ds / "meta/info.json", lambda i: i["counts"]["clips"].update(train=999))
    r = run("validate", ds)
    assert r.exit_code == 1 and "meta/info.json: counts.clips is {'test': " in r.output
    assert "'train': 999}, the clips tables hold" in r.output

    ds = copy(walk, tmp_path / "rows")
    edit_json(ds / "meta/shards.json", lambda s: s[1].update(rows=999))
    out = tmp_path / "vint"
    r = run("export", ds, "--format", "vint", "--out", out, "--allow-unblurred", "--quiet")
    file = json.loads((ds / "meta/shards.json").read_text())[1]["file"]
    rows = pq.read_metadata(ds / file).num_rows
    refused(r, f"{ds / file}: {rows} rows, manifest says 999; run and-build validate", out)


# --- the hub card ----------------------------------------------------------------------


def test_hub_card_escapes_recording_ids_and_locations(walk, tmp_path):
    datasets = pytest.importorskip("datasets")
    out = tmp_path / "hub"
    r = run("export", walk, "--format", "hub", "--out", out, "--quiet")
    assert r.exit_code == 0, r.output
    card = (out / "README.md").read_text()
    assert '    - "points/rec[[]B[]].parquet"' in card.splitlines()
    assert "| test | " in card and "Gate\\|x |" in card  # one cell, not two
    n = AndDataset(walk).info["privacy"]["unblurred_frames"]
    assert f"**{n} of the stored frames were not blurred**" in card
    assert "are blurred in every stored frame" not in card
    points = datasets.load_dataset(str(out), "points", cache_dir=str(tmp_path / "cache"))
    assert points["test"].num_rows == len(AndDataset(walk).points("rec[B]"))
    assert points["train"].num_rows == len(AndDataset(walk).points("recA"))
