"""``run:RUN_DIR``: a run trained by ``and-train fit`` evaluated by ``and-train eval``."""

from __future__ import annotations

import json
import re
import shutil

import numpy as np
import pyarrow.parquet as pq
import pytest
import torch
from click.testing import CliRunner

from and_cli.train import main
from and_dataset.loader import ClipDataset, SampleConfig
from and_dataset.lookout.model.network import build_model
from and_dataset.lookout.train.config import load
from conftest import TINY


@pytest.fixture(scope="module")
def trained(train_dataset, tmp_path_factory):
    """A tiny LookOut trained 6 steps on plaza_a by the CLI."""
    run = tmp_path_factory.mktemp("runpred") / "tiny_run"
    sets = [*TINY, "train.steps=6", "train.log_every=3", "train.val_split=''"]
    args = ["fit", "--data", str(train_dataset), "--out", str(run), "--quiet"]
    r = CliRunner().invoke(main, args + [a for s in sets for a in ("--set", s)])
    assert r.exit_code == 0, r.output
    return run


def _eval(data, out, methods):
    args = ["eval", "--data", str(data), "--split", "val", "--out", str(out), "--quiet"]
    return CliRunner().invoke(main, args + ["--methods", methods])


def test_eval_runs_a_trained_run_folder(train_dataset, trained, tmp_path):
    """The run's predictions are its checkpoint's outputs on the val clips (loaded here
    with plain torch), its row sits beside the baselines, and the weights are trained."""
    out = tmp_path / "ev"
    r = _eval(train_dataset, out, f"const_vel,lin_ext,run:{trained}")
    assert r.exit_code == 0, r.output
    assert "tiny_run" in r.output
    res = json.loads((out / "results.json").read_text())
    assert list(res["methods"]) == ["const_vel", "lin_ext", "tiny_run"]
    n = res["methods"]["const_vel"]["clips"]
    assert res["methods"]["tiny_run"]["clips"] == n > 0
    table = pq.read_table(out / "predictions" / "tiny_run.parquet")
    poses = np.array(table["poses"].to_pylist()).reshape(n, 4, 4, 4)

    _, cfg = load(trained / "config.toml")
    state = torch.load(trained / "checkpoints" / "last.pt", weights_only=False)
    assert state["step"] == 6
    model = build_model(cfg)
    fresh = {k: v.clone() for k, v in model.state_dict().items()}
    model.load_state_dict(state["model"])
    moved = [k for k, v in model.state_dict().items() if not torch.equal(v, fresh[k])]
    assert moved, "the checkpoint holds the initial weights"
    ds = ClipDataset(train_dataset, "val", SampleConfig(image_size=32, normalize=True),
                     allow_unblurred=True)  # fmt: skip
    assert table["clip_id"].to_pylist() == ds.index.clip_id
    for i in (0, n - 1):
        s = ds[i]
        with torch.no_grad():
            nine = model.eval()({k: s[k][None] for k in ("images", "K", "past_poses")})[0]
        assert np.allclose(poses[i, :, :3, 3], nine[:, :3].numpy(), atol=1e-5)
        assert np.allclose(poses[i, :, :3, 0], nine[:, 3:6].numpy(), atol=1e-5)
    # A checkpoint file names the run too.
    r = _eval(train_dataset, tmp_path / "ev2", f"run:{trained / 'checkpoints' / 'last.pt'}")
    assert r.exit_code == 0, r.output
    again = pq.read_table(tmp_path / "ev2" / "predictions" / "tiny_run.parquet")
    assert again["poses"].to_pylist() == table["poses"].to_pylist()


def test_a_folder_that_is_not_a_run_is_refused(train_dataset, tmp_path):
    for target, message in (
        (tmp_path / "absent", "no such run folder"),
        (train_dataset, "not a run folder made by and-train fit"),
    ):
        r = _eval(train_dataset, tmp_path / "ev", f"run:{target}")
        assert r.exit_code == 1 and message in r.output, r.output
        assert "Traceback" not in r.output and not (tmp_path / "ev").exists()


def test_a_config_edited_after_training_is_refused_by_eval_and_predict(
    train_dataset, trained, tmp_path
):
    """The weights fit the grid they were trained with: a config.toml changed since (here
    a shifted grid, which still builds a model the weights load into) is named, as by
    ``fit --resume``, and nothing is evaluated or written."""
    edited = tmp_path / "edited"
    shutil.copytree(trained, edited)
    toml = (edited / "config.toml").read_text()
    assert "grid_min_m = [" in toml
    shifted = re.sub(r"grid_min_m = \[[^,]+,", "grid_min_m = [-1.0,", toml)
    assert shifted != toml
    (edited / "config.toml").write_text(shifted)
    said = f"{edited / 'config.toml'}: was changed since the run started"
    recording, csv = train_dataset.parent / "work1" / "synth_seed1", tmp_path / "p.csv"
    for r in (
        _eval(train_dataset, tmp_path / "ev", f"run:{edited}"),
        _eval(train_dataset, tmp_path / "ev", f"run:{edited / 'checkpoints' / 'last.pt'}"),
        CliRunner().invoke(main, ["predict", str(edited), str(recording), "--out", str(csv)]),
    ):
        assert r.exit_code == 1 and said in r.output, r.output
        assert "Traceback" not in r.output
    assert not (tmp_path / "ev").exists() and not csv.exists()
    (edited / "config.toml").write_text(toml)  # restored: used again
    assert _eval(train_dataset, tmp_path / "ev", f"run:{edited}").exit_code == 0
