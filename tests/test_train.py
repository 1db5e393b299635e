"""The trainer on a small synthetic dataset: overfitting, exact resume, the run folder."""

from __future__ import annotations

import csv

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from and_cli.train import main
from and_dataset.core.errors import AndError
from and_dataset.lookout.model.losses import pose_loss
from and_dataset.lookout.train.config import load
from and_dataset.lookout.train.data import open_split
from and_dataset.lookout.train.fit import fit
from and_dataset.lookout.train.runs import read_metrics
from conftest import TINY


def tiny(*sets):
    return load(None, TINY + list(sets))


def test_a_tiny_model_overfits_a_few_clips(train_dataset, tmp_path):
    """Four clips spread over the train split, one batch: the loss falls >= 10x in 200 steps,
    to well below that of the best input-blind guess (the per-coordinate median pose; seeds
    0-2 end at 0.08, 0.16 and 0.07 of it)."""
    train, model = tiny(
        "model.backbone=rgb",
        "train.subset=4",
        "train.steps=200",
        "train.lr=2e-3",
        "train.val_split=''",
        "train.log_every=1",
    )
    result = fit(train_dataset, train, model, tmp_path / "run", progress=False, say=lambda *_: None)
    losses = np.array([loss for _, loss in result.train])
    final = losses[-10:].mean()
    print(
        f"overfit: step 1 {losses[0]:.4f}, steps 191-200 {final:.4f}, every 25:",
        np.round(losses[::25], 4).tolist(),
    )
    assert result.step == 200 and len(losses) == 200
    assert losses[0] / final >= 10.0
    clips = open_split(train_dataset, "train", model, train)
    keep = np.round(np.linspace(0, len(clips) - 1, 4)).astype(int)
    gt = torch.stack([clips[int(i)]["future_9d"] for i in keep])  # 4, T2, 9
    blind, _ = pose_loss(gt.median(dim=0).values.expand_as(gt), gt)
    assert final < 0.25 * float(blind)


def _curve(run):
    rows = read_metrics(run / "metrics.csv", "train") + read_metrics(run / "metrics.csv", "val")
    keys = ("step", "split", "loss", "trans", "rot", "lr", "grad_norm", "clips")
    return sorted((tuple(r[k] for k in keys) for r in rows), key=lambda r: (r[0], r[1]))


def test_resume_continues_exactly(train_dataset, tmp_path):
    """Stopped at 5 (mid-epoch) and at 8 (an epoch's end: 33 clips = 8 batches of 4),
    resumed twice: the same loss curve and weights as a run that never stopped."""
    sets = (
        "train.steps=12",
        "train.log_every=1",
        "train.val_every=4",
        "train.val_batches=2",
        "train.checkpoint_every=100",
        "train.keep_checkpoints=5",
    )
    train, model = tiny(*sets)
    quiet = {"progress": False, "say": lambda *_: None}
    fit(train_dataset, train, model, tmp_path / "a", **quiet)
    b = tmp_path / "b"
    fit(train_dataset, train, model, b, stop_after=5, **quiet)
    assert max(r["step"] for r in read_metrics(b / "metrics.csv")) == 5
    with pytest.raises(AndError, match="pass --resume to continue it"):
        fit(train_dataset, train, model, b, **quiet)
    fit(train_dataset, train, model, b, resume=True, stop_after=8, **quiet)
    fit(train_dataset, train, model, b, resume=True, **quiet)
    curve_a, curve_b = _curve(tmp_path / "a"), _curve(b)
    assert len(curve_a) == 12 + 3 and curve_a == curve_b  # exact, every float
    wa = torch.load(tmp_path / "a" / "checkpoints" / "last.pt", weights_only=False)["model"]
    wb = torch.load(b / "checkpoints" / "last.pt", weights_only=False)["model"]
    assert all(torch.equal(wa[k], wb[k]) for k in wa)
    names = sorted(p.name for p in (b / "checkpoints").glob("*.pt"))
    assert names == ["last.pt", "step_00000005.pt", "step_00000008.pt", "step_00000012.pt"]


def test_run_folder_and_cli(train_dataset, tmp_path):
    run = tmp_path / "run"
    args = ["fit", "--data", str(train_dataset), "--out", str(run), "--quiet"]
    sets = [
        x
        for s in TINY
        + [
            "train.steps=3",
            "train.log_every=1",
            "train.val_every=2",
            "train.checkpoint_every=1",
            "train.keep_checkpoints=1",
        ]
        for x in ("--set", s)
    ]
    r = CliRunner().invoke(main, args + sets)
    assert r.exit_code == 0, r.output
    assert "fit: 3 steps, train loss" in r.output
    assert list((run / "tensorboard").glob("events.out.tfevents.*"))  # the train extra has it
    assert "features: the frozen backbone" not in r.output  # fine-tuned: no cache involved
    train, model = load(run / "config.toml")
    assert (train, model) == tiny(
        "train.steps=3",
        "train.log_every=1",
        "train.val_every=2",
        "train.checkpoint_every=1",
        "train.keep_checkpoints=1",
    )
    with (run / "metrics.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert [(r["step"], r["split"]) for r in rows] == [
        ("1", "train"),
        ("2", "train"),
        ("2", "val"),
        ("3", "train"),
        ("3", "val"),
    ]
    assert int(rows[2]["clips"]) == 33  # the whole val split
    assert sorted(p.name for p in (run / "checkpoints").iterdir()) == [
        "last.pt",
        "step_00000003.pt",
    ]
    # A second fit into the same folder is refused; --overwrite replaces only our files.
    r = CliRunner().invoke(main, args + sets)
    assert r.exit_code == 1 and "pass --resume to continue it or --overwrite" in r.stderr
    (run / "notes.txt").write_text("mine")
    r = CliRunner().invoke(main, args + sets + ["--overwrite"])
    assert r.exit_code == 0 and (run / "notes.txt").read_text() == "mine"
    # A resumed run may not change what the numbers depend on.
    r = CliRunner().invoke(main, args + ["--resume", "--set", "train.lr=1"])
    assert r.exit_code == 1 and "cannot change train.lr" in r.stderr
    # --stop-after, then --resume (changing a bookkeeping key) to the end.
    r = CliRunner().invoke(main, args + sets + ["--overwrite", "--stop-after", "2"])
    assert r.exit_code == 0 and "fit: 2 steps" in r.output
    r = CliRunner().invoke(main, args + ["--resume", "--set", "train.keep_checkpoints=2"])
    assert r.exit_code == 0 and "fit: 3 steps" in r.output, r.output
    steps = [int(r["step"]) for r in csv.DictReader((run / "metrics.csv").open())]
    assert steps == [1, 2, 2, 3, 3]


def test_overwrite_refuses_a_folder_it_did_not_make(train_dataset, tmp_path):
    user = tmp_path / "mine"
    user.mkdir()
    (user / "thesis.tex").write_text("precious")
    train, model = tiny("train.steps=1")
    with pytest.raises(AndError, match="is not a run folder of and-train fit"):
        fit(train_dataset, train, model, user, overwrite=True, progress=False)
    assert sorted(p.name for p in user.iterdir()) == ["thesis.tex"]


def test_missing_val_split_is_said(train_dataset, tmp_path):
    said = []
    train, model = tiny("train.steps=1", "train.val_split=test")
    fit(train_dataset, train, model, tmp_path / "run", progress=False, say=said.append)
    assert "validation: the dataset has no 'test' clips; none is run" in said


def test_clip_length_mismatch_is_refused(train_dataset, tmp_path):
    train, model = tiny("train.steps=1", "model.T1=8", "model.T2=8")
    with pytest.raises(AndError, match="clips have 4 past \\+ 4 future frames, the model takes 8"):
        fit(train_dataset, train, model, tmp_path / "run", progress=False)


def test_a_dataloader_worker_trains_the_same_steps(train_dataset, tmp_path):
    """train.workers=1 (ClipLoader: the worker's batch buffers reused) gives the loss curve
    and weights of train.workers=0, every float."""
    sets = ("train.steps=10", "train.log_every=1", "train.val_every=5", "train.val_batches=2")
    quiet = {"progress": False, "say": lambda *_: None}
    for workers in (0, 1):
        train, model = tiny(*sets, f"train.workers={workers}")
        fit(train_dataset, train, model, tmp_path / str(workers), **quiet)
    assert len(_curve(tmp_path / "0")) == 10 + 2
    assert _curve(tmp_path / "0") == _curve(tmp_path / "1")
    w0 = torch.load(tmp_path / "0" / "checkpoints" / "last.pt", weights_only=False)["model"]
    w1 = torch.load(tmp_path / "1" / "checkpoints" / "last.pt", weights_only=False)["model"]
    assert all(torch.equal(w0[k], w1[k]) for k in w0)
