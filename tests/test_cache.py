"""The frozen-backbone feature cache: written beside the dataset, the dataset untouched,
features equal to the backbone's, training losses equal to the uncached path."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from and_cli.train import main
from and_dataset.core.atomic import DATASET, FEATURE_CACHE, foreign_file
from and_dataset.core.errors import AndError
from and_dataset.core.provenance import sha256_file
from and_dataset.loader import ClipDataset, SampleConfig
from and_dataset.lookout.model.network import build_model
from and_dataset.lookout.train.config import load
from and_dataset.lookout.train.data import open_split
from and_dataset.lookout.train.fit import fit
from and_dataset.shards.validate import validate_dataset
from conftest import TINY, assert_overwrite_keeps_users_files, reverse_frames_shard

FROZEN = [s for s in TINY if not s.startswith("model.freeze_backbone")]


def _files(root):
    return {
        str(p.relative_to(root)): sha256_file(p) for p in sorted(root.rglob("*")) if p.is_file()
    }


@pytest.fixture()
def cached(train_dataset, tmp_path):
    """A copy of the dataset with the tiny frozen cnn's features cached (via the CLI)."""
    ds = tmp_path / "dataset"
    shutil.copytree(train_dataset, ds)
    before = _files(ds)
    args = ["cache-features", str(ds), "--backbone", "cnn", "--quiet"]
    r = CliRunner().invoke(main, args + [x for s in FROZEN for x in ("--set", s)])
    assert r.exit_code == 0, r.output
    train, model_cfg = load(None, FROZEN)
    torch.manual_seed(train.seed)
    model = build_model(model_cfg)
    folder = ds / "features" / model.backbone.feature_id()
    assert f"features: {folder}" in r.output
    return ds, folder, model, before


def test_cache_sits_beside_the_dataset_which_stays_valid(cached):
    ds, folder, model, before = cached
    after = _files(ds)
    assert {k: v for k, v in after.items() if not k.startswith("features/")} == before
    assert validate_dataset(ds).ok
    assert foreign_file(ds, DATASET) is None  # segment --overwrite may replace it with the cache
    args = ["cache-features", str(ds), "--backbone", "cnn", "--quiet", "--overwrite"]
    args += [x for s in FROZEN for x in ("--set", s)]
    assert_overwrite_keeps_users_files(
        lambda: CliRunner().invoke(main, args), folder, FEATURE_CACHE
    )
    info = json.loads((folder / "info.json").read_text())
    frames = json.loads((ds / "meta" / "shards.json").read_text())
    stored = sum(e["rows"] for e in frames if e["table"] == "frames")
    feats = np.load(folder / "00000.feats.npy", mmap_mode="r")
    assert feats.dtype == np.float16 and feats.shape == (stored, 8, 8, 8)  # every frame once
    assert info["feature_id"] == model.backbone.feature_id() and info["image_size"] == 32
    assert sorted(p.name for p in folder.iterdir()) == [
        "00000.K.npy",
        "00000.feats.npy",
        "info.json",
    ]


def test_cached_features_are_the_backbones(cached):
    """Against the backbone run on the loader's own frames of one clip of each split."""
    ds, folder, model, _ = cached
    train, model_cfg = load(None, FROZEN)
    for split in ("train", "val"):
        plain = ClipDataset(ds, split, SampleConfig(image_size=32, normalize=True), True)
        fast = open_split(ds, split, model_cfg, train, folder, model.backbone.feature_id())
        for i in (0, len(plain) - 1):
            a, b = plain[i], fast[i]
            with torch.no_grad():
                ref = model.backbone.encode(a["images"])  # T1, C, h, w
            scale = float(ref.abs().max())
            assert scale > 0
            torch.testing.assert_close(b["feats"], ref, rtol=0, atol=1e-3 * scale)
            assert torch.equal(b["K"], a["K"]) and torch.equal(b["past_poses"], a["past_poses"])
            assert torch.equal(b["future_9d"], a["future_9d"])


def test_training_from_the_cache_gives_the_uncached_losses(cached, tmp_path):
    ds, folder, _, _ = cached
    sets = FROZEN + ["train.steps=4", "train.log_every=1", "train.val_every=2"]
    train, model_cfg = load(None, sets)
    said = []
    a = fit(ds, train, model_cfg, tmp_path / "cached", progress=False, say=said.append)
    assert a.features == str(folder) and f"features: read from the cache {folder}" in said
    train_off, _ = load(None, sets + ["train.features=off"])
    b = fit(ds, train_off, model_cfg, tmp_path / "plain", progress=False, say=said.append)
    assert b.features == "backbone"
    la, lb = np.array([v for _, v in a.train]), np.array([v for _, v in b.train])
    assert len(la) == 4 and np.allclose(la, lb, rtol=1e-3, atol=0)
    va, vb = [r["loss"] for r in a.val], [r["loss"] for r in b.val]
    assert len(va) == 2 and np.allclose(va, vb, rtol=1e-3, atol=0)


def test_a_stale_or_foreign_cache_is_refused(cached, tmp_path):
    ds, folder, _, _ = cached
    # Another seed: another random-init backbone, another feature id.
    train, model_cfg = load(
        None, FROZEN + ["train.steps=1", f"train.features={folder}", "train.seed=1"]
    )
    with pytest.raises(AndError, match="holds features of backbone"):
        fit(ds, train, model_cfg, tmp_path / "run", progress=False)
    info = json.loads((folder / "info.json").read_text())
    info["frames_sha256"]["shards/00000.frames.parquet"] = "0" * 64
    (folder / "info.json").write_text(json.dumps(info))
    train, model_cfg = load(None, FROZEN + ["train.steps=1"])
    with pytest.raises(AndError, match="computed from another version of the dataset"):
        fit(ds, train, model_cfg, tmp_path / "run", progress=False)
    # The CLI neither rebuilds nor deletes it without --overwrite.
    r = CliRunner().invoke(
        main, ["cache-features", str(ds), "--quiet"] + [x for s in FROZEN for x in ("--set", s)]
    )
    assert r.exit_code == 1 and "another version of the dataset" in r.stderr
    assert (folder / "00000.feats.npy").is_file()


def test_cached_samples_carry_the_point_crop(cached, tmp_path):
    """The occupancy variant from the cache: the loader's own point crop, same losses."""
    ds, folder, model, _ = cached
    sets = FROZEN + [
        "model.occupancy=true",
        "train.points=256",
        "train.steps=2",
        "train.log_every=1",
        "train.val_split=''",
    ]
    train, model_cfg = load(None, sets)
    plain = ClipDataset(ds, "train", SampleConfig(image_size=32, normalize=True, points=256), True)
    fast = open_split(ds, "train", model_cfg, train, folder, model.backbone.feature_id())
    a, b = plain[3], fast[3]
    assert torch.equal(a["points"], b["points"]) and torch.equal(a["points_mask"], b["points_mask"])
    assert int(b["points_mask"].sum()) > 0
    r1 = fit(ds, train, model_cfg, tmp_path / "cached", progress=False, say=lambda *_: None)
    train_off, _ = load(None, sets + ["train.features=off"])
    r2 = fit(ds, train_off, model_cfg, tmp_path / "plain", progress=False, say=lambda *_: None)
    assert r1.features == str(folder) and r2.features == "backbone"
    assert np.allclose([v for _, v in r1.train], [v for _, v in r2.train], rtol=1e-3, atol=0)


def test_cached_clips_refuse_frame_rows_that_are_not_the_clips_frames(cached):
    """Frames shard rows re-ordered (sizes and sha256 re-listed, so a cache rebuilt on it is
    current): a fit from cached features never reads a frame, so the clips' references are
    checked against the frames tables' id columns when the cached clips open."""
    from and_dataset.core.errors import InputError

    ds, folder, model, _ = cached
    shard = ds / "shards" / "00000.frames.parquet"
    reverse_frames_shard(ds)
    args = ["cache-features", str(ds), "--backbone", "cnn", "--quiet", "--overwrite"]
    r = CliRunner().invoke(main, args + [x for s in FROZEN for x in ("--set", s)])
    assert r.exit_code == 0, r.output  # per frame row: the cache itself is current
    train, model_cfg = load(None, FROZEN)
    with pytest.raises(InputError) as err:
        open_split(ds, "train", model_cfg, train, folder, model.backbone.feature_id())
    msg = str(err.value)
    assert msg.startswith(f"{shard}: frame row ") and "but clip" in msg
    assert "the file was changed or damaged after the build" in msg
