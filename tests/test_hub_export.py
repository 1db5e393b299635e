"""``and-build export --format hub``: the dataset's files as they are, a dataset card whose
YAML configs ``datasets.load_dataset`` reads, and a croissant.json that mlcroissant
validates and reads every record set of; the output rules of every export."""

from __future__ import annotations

import filecmp
import json
import subprocess
import sys

import numpy as np
import pyarrow.parquet as pq
import pytest
import yaml
from click.testing import CliRunner

from and_cli.build import main
from and_dataset.core.atomic import EXPORT
from and_dataset.shards.reader import AndDataset
from conftest import assert_overwrite_keeps_users_files

datasets = pytest.importorskip("datasets")
mlc = pytest.importorskip("mlcroissant")


@pytest.fixture(scope="module")
def hub(train_dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("hub") / "repo"
    args = ["export", str(train_dataset), "--format", "hub", "--out", str(out), "--quiet"]
    r = CliRunner().invoke(main, [*args, "--license", "cc-by-nc-4.0"])
    assert r.exit_code == 0, r.output
    assert r.output.strip() == (
        f"exported 66 clips, 4 data files (hub: README.md, croissant.json) -> {out}"
    )
    return out


def _card(out):
    text = (out / "README.md").read_text()
    assert text.startswith("---\n")
    head, _, body = text[4:].partition("\n---\n")
    return yaml.safe_load(head), body


def _load(out, cfg, tmp_path):
    """``load_dataset("parquet", ...)`` with a config of the card, its paths under ``out``."""
    files = {
        d["split"]: [
            str(out / p) for p in ([d["path"]] if isinstance(d["path"], str) else d["path"])
        ]
        for d in cfg["data_files"]
    }
    kwargs = {"filters": [tuple(f) for f in cfg["filters"]]} if "filters" in cfg else {}
    return datasets.load_dataset(
        "parquet", data_files=files, cache_dir=str(tmp_path / "hf"), **kwargs
    )


def test_the_files_are_the_datasets_own(hub, train_dataset):
    ds = AndDataset(train_dataset)
    for entry in ds.files:
        assert filecmp.cmp(train_dataset / entry["file"], hub / entry["file"], shallow=False)
    for rel in ("meta/info.json", "meta/shards.json", "meta/recordings.json"):
        assert filecmp.cmp(train_dataset / rel, hub / rel, shallow=False)
    again = AndDataset(hub)  # still an AND dataset
    assert again.clips(columns=["clip_id"]).equals(ds.clips(columns=["clip_id"]))
    marker = json.loads((hub / "export.json").read_text())
    assert marker == {
        "format": "and-export", "kind": "hub", "files": 4, "clips": 66,
        "splits": {"train": 33, "val": 33}, "license": "cc-by-nc-4.0",
        "file_patterns": ["meta/info.json", "meta/recordings.json", "meta/stats.json",
                          "meta/shards.json", "schemas/and_shard.v1.json",
                          "shards/<n>.frames.parquet", "shards/<n>.clips.parquet",
                          "points/*.parquet", "README.md",
                          "croissant.json"],
    }  # fmt: skip


def test_the_card_configs_load_through_datasets(hub, train_dataset, tmp_path):
    meta, body = _card(hub)
    assert meta["license"] == "cc-by-nc-4.0" and "robotics" in meta["task_categories"]
    configs = {c["config_name"]: c for c in meta["configs"]}
    assert set(configs) == {"clips", "frames", "points", "clips_train", "clips_val"}
    assert configs["clips"].get("default") is True
    ds = AndDataset(train_dataset)
    clips = ds.clips(columns=["clip_id", "split", "poses_9d"])
    loaded = _load(hub, configs["clips"], tmp_path)["full"]
    assert loaded["clip_id"] == clips["clip_id"].to_pylist()
    np.testing.assert_array_equal(  # float32 poses: the same bits
        np.asarray(loaded["poses_9d"], np.float32), np.asarray(clips["poses_9d"].to_pylist())
    )
    for split in ("train", "val"):
        got = _load(hub, configs[f"clips_{split}"], tmp_path)
        assert list(got) == [split] and set(got[split]["split"]) == {split}
        want = [c for c, s in zip(clips["clip_id"].to_pylist(), clips["split"].to_pylist(),
                                  strict=True) if s == split]  # fmt: skip
        assert got[split]["clip_id"] == want and len(want) == 33
    frames = _load(hub, configs["frames"], tmp_path)["full"]
    assert frames.num_rows == ds.info["counts"]["frames_stored"] == 80
    table = pq.read_table(train_dataset / "shards/00000.frames.parquet", columns=["jpeg"])
    assert frames[5]["jpeg"] == table["jpeg"][5].as_py()
    points = _load(hub, configs["points"], tmp_path)
    recs = ds.recordings
    assert {s: points[s].num_rows for s in points} == {
        s: sum(r["points"] for r in recs.values() if r["split"] == s) for s in ("train", "val")
    }
    # The Hub's own path: the card read from the folder, a filtered config by name.
    val = datasets.load_dataset(str(hub), "clips_val", cache_dir=str(tmp_path / "hub"))
    assert set(val["val"]["split"]) == {"val"} and val["val"].num_rows == 33
    # The card's text: the splits, the licence, the privacy record.
    assert "| train | 33 | 1 | plaza_a |" in body and "| val | 33 | 1 | plaza_b |" in body
    assert "`cc-by-nc-4.0`" in body
    assert "- unblurred frames: 80 (built with --allow-unblurred: not for publication)" in body


def test_croissant_validates_and_reads_every_record_set(hub, train_dataset):
    doc = json.loads((hub / "croissant.json").read_text())
    assert doc["conformsTo"] == "http://mlcommons.org/croissant/1.1"
    assert (
        doc["license"] == "cc-by-nc-4.0"
        and "80 frame(s)" in doc["rai:personalSensitiveInformation"]
    )
    dataset = mlc.Dataset(hub / "croissant.json")  # raises on a validation error
    issues = dataset.metadata.ctx.issues
    assert not issues.errors and not issues.warnings, issues.report()
    ds = AndDataset(train_dataset)
    sha = {e["file"]: e["sha256"] for e in ds.files}
    objects = [d for d in doc["distribution"] if d["@type"] == "cr:FileObject"]
    assert {d["contentUrl"]: d["sha256"] for d in objects} == sha
    names = [rs["@id"] for rs in doc["recordSet"]]
    assert names == ["splits", "clips", "frames", "points"]
    splits = [r["splits/name"] for r in dataset.records("splits")]
    assert splits == ["train", "val"]
    clips = list(dataset.records("clips"))
    table = ds.clips()
    assert [r["clips/clip_id"].decode() for r in clips] == table["clip_id"].to_pylist()
    want = np.asarray(table["canon_T_camera"].to_pylist()).reshape(-1, 8, 4, 4)
    got = np.asarray([np.asarray(r["clips/canon_T_camera"], float) for r in clips])
    np.testing.assert_array_equal(got.reshape(want.shape), want)  # float64: the same bits
    frames = list(dataset.records("frames"))
    assert len(frames) == 80 and frames[0]["frames/jpeg"].size == (64, 64)
    points = list(dataset.records("points"))
    by_rec = {}
    for r in points:
        by_rec[r["points/recording_id"].decode()] = (
            by_rec.get(r["points/recording_id"].decode(), 0) + 1
        )
    assert by_rec == {k: v["points"] for k, v in ds.recordings.items()}


def test_hub_export_keeps_the_output_rules(hub, train_dataset, tmp_path):
    args = ["export", str(train_dataset), "--format", "hub", "--quiet", "--out"]
    r = CliRunner().invoke(main, [*args, str(hub)])
    assert r.exit_code == 1 and "an AND export is already here; use --overwrite" in r.output
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep")
    r = CliRunner().invoke(main, [*args, str(mine)])
    assert r.exit_code == 1 and "exists and is not an AND export" in r.output
    assert [p.name for p in mine.iterdir()] == ["notes.txt"]
    r = CliRunner().invoke(main, [*args, str(tmp_path / "x"), "--license", "CC BY"])
    assert r.exit_code == 2 and "is not a licence id" in r.output
    r = CliRunner().invoke(main, [*args[:2], "--embed-frames", "--out", str(tmp_path / "y"),
                                  "--license", "mit"])  # fmt: skip
    assert r.exit_code == 2 and "--license is for --format hub" in r.output
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()
    # A second writer on the same --out refuses at once, naming the holder.
    out = tmp_path / "held"
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys; from and_dataset.core.locks import hold\n"
         f"with hold({str(out)!r}):\n    print('held', flush=True); sys.stdin.read()"],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert holder.stdout.readline().strip() == "held"
        r = CliRunner().invoke(main, [*args, str(out)])
        assert r.exit_code == 1 and "is writing this --out now" in r.output
        assert not out.exists()
    finally:
        holder.stdin.close()
        holder.wait(timeout=30)
    r = CliRunner().invoke(main, [*args, str(hub), "--overwrite", "--license", "mit"])
    assert r.exit_code == 0 and json.loads((hub / "export.json").read_text())["license"] == "mit"
    rerun = [*args, str(hub), "--overwrite", "--license", "mit"]
    assert_overwrite_keeps_users_files(lambda: CliRunner().invoke(main, rerun), hub, EXPORT)
