"""The EgoCast-style baseline: its shapes, that it learns, and that eval runs it."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from and_cli.train import main
from and_dataset.core.errors import AndError
from and_dataset.lookout.model.config import ModelConfig
from and_dataset.lookout.model.egocast import EgoCast
from and_dataset.lookout.model.losses import rotation_6d_to_matrix
from and_dataset.lookout.model.network import build_model
from and_dataset.lookout.train.config import load
from and_dataset.lookout.train.data import open_split
from and_dataset.lookout.train.fit import fit
from conftest import TINY

SMALL = [*TINY, "model.kind=egocast", "model.egocast_dim=32", "model.egocast_heads=4"]


def _batch(train_dataset, model_cfg, train_cfg, n=3):
    clips = open_split(train_dataset, "train", model_cfg, train_cfg)
    samples = [clips[i] for i in range(n)]
    keys = [k for k, v in samples[0].items() if isinstance(v, torch.Tensor)]
    return {k: torch.stack([s[k] for s in samples]) for k in keys}


def test_default_sizes_follow_the_paper_baseline():
    model = build_model(ModelConfig(kind="egocast", backbone="rgb"))
    assert isinstance(model, EgoCast)
    assert model.embed.in_features == 9 and model.embed.out_features == 256
    layers = model.encoder.layers
    assert len(layers) == 3 and all(lay.self_attn.num_heads == 8 for lay in layers)
    with pytest.raises(AndError, match="egocast takes no point cloud"):
        ModelConfig(kind="egocast", backbone="rgb", occupancy=True)


def test_shapes_and_the_untrained_model_stands_still(train_dataset):
    """(B, T2, 9) with orthonormal rotations; before training every future pose is the
    last past pose; every past frame enters (changing only the first one changes the
    output), not only the last."""
    train, cfg = load(None, SMALL)
    torch.manual_seed(0)
    model = build_model(cfg).eval()
    batch = _batch(train_dataset, cfg, train)
    with torch.no_grad():
        out = model(batch)
    assert out.shape == (3, cfg.T2, 9)
    R = rotation_6d_to_matrix(out[..., 3:]).double()
    assert torch.allclose(R.transpose(-1, -2) @ R, torch.eye(3, dtype=R.dtype), atol=1e-5)
    last = batch["past_poses"][:, -1:]
    assert torch.allclose(out[..., :3], last[..., :3, 3].expand(-1, cfg.T2, -1), atol=0.05)
    assert torch.allclose(R.float(), last[..., :3, :3].expand(-1, cfg.T2, -1, -1), atol=0.05)
    first = batch["images"].clone()
    first[:, 0] = first[:, 0].roll(1, dims=0)  # another clip's first frame, the rest kept
    with torch.no_grad():
        changed = (model(dict(batch, images=first)) - out).abs().amax(dim=(1, 2))
        assert bool((changed > 1e-5).all()), changed  # float noise: < 1e-6
        feats = model.encode_frames(batch["images"])
        assert torch.allclose(model({**batch, "feats": feats, "images": None}), out, atol=1e-6)


def test_the_head_turns_the_last_pose_by_a_rotation_vector(train_dataset):
    """The head's rotation outputs are a rotation vector applied to the last past rotation
    (scipy's ``from_rotvec`` as the reference): an output of norm 1 is a 1 rad turn at
    every step, and outputs of up to 3 rad never flip the camera (a 6-D residual of norm 1
    against the last pose's columns could give a half turn)."""
    from scipy.spatial.transform import Rotation

    train, cfg = load(None, SMALL)
    torch.manual_seed(0)
    model = build_model(cfg).eval()
    batch = _batch(train_dataset, cfg, train)
    rng = np.random.default_rng(0)
    w = rng.normal(size=(cfg.T2, 3))
    w *= np.linspace(0.1, 3.0, cfg.T2)[:, None] / np.linalg.norm(w, axis=1, keepdims=True)
    t = rng.normal(size=(cfg.T2, 3))
    with torch.no_grad():
        model.head[-1].weight.zero_()
        model.head[-1].bias.copy_(torch.from_numpy(np.concatenate([t, w], 1).ravel()))
        out = model(batch).double().numpy()
    last = batch["past_poses"][:, -1].double().numpy()
    expected = last[:, None, :3, :3] @ Rotation.from_rotvec(w).as_matrix()[None]
    R = rotation_6d_to_matrix(torch.from_numpy(out[..., 3:])).numpy()
    assert np.abs(R - expected).max() < 1e-5  # float32 rotations
    assert np.abs(out[..., :3] - (last[:, None, :3, 3] + t[None])).max() < 1e-5


def test_it_learns_a_few_clips(train_dataset, tmp_path):
    """Four clips: the mean training loss of the last 10 of 120 steps is under half of the
    first step's (the stand-still prediction's)."""
    train, cfg = load(None, SMALL + ["train.subset=4", "train.steps=120", "train.lr=2e-3",
                                     "train.val_split=''", "train.log_every=1"])  # fmt: skip
    result = fit(train_dataset, train, cfg, tmp_path / "run", progress=False, say=lambda *_: None)
    losses = np.array([loss for _, loss in result.train])
    print("egocast losses every 20 steps:", np.round(losses[::20], 4).tolist())
    assert len(losses) == 120 and losses[-10:].mean() < 0.5 * losses[0]


def test_fit_model_egocast_then_eval(train_dataset, tmp_path):
    run = tmp_path / "egocast"
    sets = [s for s in SMALL if s != "model.kind=egocast"]
    sets += ["train.steps=4", "train.log_every=2", "train.val_split=''"]
    args = ["fit", "--model", "egocast", "--data", str(train_dataset), "--out", str(run)]
    r = CliRunner().invoke(main, args + ["--quiet"] + [a for s in sets for a in ("--set", s)])
    assert r.exit_code == 0, r.output
    assert 'kind = "egocast"' in (run / "config.toml").read_text()
    out = tmp_path / "ev"
    args = ["eval", "--data", str(train_dataset), "--split", "val", "--out", str(out)]
    r = CliRunner().invoke(main, args + ["--quiet", "--methods", f"lin_ext,run:{run}"])
    assert r.exit_code == 0, r.output
    res = json.loads((out / "results.json").read_text())
    assert res["methods"]["egocast"]["clips"] == res["methods"]["lin_ext"]["clips"] > 0
    assert np.isfinite(res["methods"]["egocast"]["L1_trans"])
