"""Training configuration: TOML files, --set overrides, --help, one-line errors."""

from __future__ import annotations

import dataclasses

import pytest
from click.testing import CliRunner

from and_cli.train import main
from and_dataset.lookout.model.config import ModelConfig
from and_dataset.lookout.train.config import (
    ConfigError,
    TrainConfig,
    field_docs,
    load,
    to_toml,
)


def test_toml_and_sets_resolve_with_types(tmp_path):
    cfg = tmp_path / "run.toml"
    cfg.write_text('[train]\nsteps = 20\nlr = 1e-3\n[model]\nbackbone = "cnn"\nT1 = 4\n')
    train, model = load(cfg, ["train.steps=30", "model.grid_zyx=[8, 4, 8]", "train.amp=false"])
    assert train.steps == 30 and train.lr == 1e-3 and train.amp is False
    assert model.backbone == "cnn" and model.T1 == 4 and model.grid_zyx == (8, 4, 8)
    assert train.batch_size == 4 and train.weight_decay == 0.05 and train.pct_start == 0.05
    # Ints are accepted for floats; a bare word is a string.
    train, model = load(None, ["train.lr=1", "model.backbone=rgb", "model.voxel_m=[1, 1, 1]"])
    assert train.lr == 1.0 and isinstance(train.lr, float) and model.backbone == "rgb"
    assert model.voxel_m == (1.0, 1.0, 1.0)


def test_resolved_config_round_trips(tmp_path):
    train, model = load(None, ["model.backbone=cnn", "train.features=/x/y", "train.steps=7"])
    path = tmp_path / "config.toml"
    path.write_text(to_toml(train, model))
    assert load(path) == (train, model)
    dino = dataclasses.replace(model, backbone="dinov2", backbone_path="random")
    path.write_text(to_toml(train, dino))
    assert load(path)[1] == dino
    none_path = dataclasses.replace(model, backbone_path=None)
    path.write_text(to_toml(train, none_path))
    assert load(path)[1].backbone_path is None


@pytest.mark.parametrize(
    "sets, message",
    [
        (["train.stepz=3"], "unknown key train.stepz; known train keys: steps, batch_size, lr,"),
        (["model.widht=3"], "unknown key model.widht; known model keys: backbone,"),
        (["optim.lr=3"], "unknown section 'optim'; known: train, model"),
        (["train.steps=abc"], "train.steps: 'abc' is not an int"),
        (["train.steps=2.5"], "train.steps: 2.5 is not an int"),
        (["model.grid_zyx=[8, 8]"], "model.grid_zyx: expected 3 values, got 2"),
        (["train.steps"], "expected section.key=value"),
        (["train.pct_start=1.5"], "train.pct_start must be in (0, 1)"),
        (["train.rot_loss=literal"], "train.rot_loss must be transpose or paper-literal"),
        (["train.device=gpu"], "train.device must be cpu, cuda or cuda:N, got 'gpu'"),
        (["train.workers=many"], "train.workers must be an int >= 0 or \"auto\", got 'many'"),
        (["train.workers=-1"], "train.workers must be >= 0, got -1"),
    ],
)
def test_bad_keys_and_values_are_one_line_errors(sets, message):
    with pytest.raises(ConfigError) as err:
        load(None, sets)
    assert message in str(err.value) and "\n" not in str(err.value)


def test_unknown_section_in_a_file(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text("[optim]\nlr = 1\n")
    with pytest.raises(ConfigError, match=r"bad.toml: unknown section \[optim\]"):
        load(path)
    path.write_text("[train\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load(path)
    path.write_text("[train]\nstepz = 3\n")  # the file is named, not taken for a --set
    with pytest.raises(ConfigError, match=r"bad.toml: unknown key train.stepz; known train"):
        load(path, ["train.steps=3"])
    path.write_text("[model]\nwidht = 3\n")
    with pytest.raises(ConfigError, match=r"bad.toml: unknown key model.widht; known model"):
        load(path)
    with pytest.raises(ConfigError, match=r"^--set 'train.stepz=3': unknown key train.stepz"):
        load(None, ["train.stepz=3"])
    path.write_text("train = 3\n")  # a key where a known section belongs: said as such
    with pytest.raises(ConfigError, match=r"train = \.\.\. is a value where the section \[train\]"):
        load(path)


def test_help_lists_every_key_with_its_comment():
    r = CliRunner().invoke(main, ["fit", "--help"])
    assert r.exit_code == 0
    text = " ".join(r.output.split())
    for cls, section in ((TrainConfig, "train"), (ModelConfig, "model")):
        docs = field_docs(cls)
        for f in dataclasses.fields(cls):
            assert f"{section}.{f.name} (" in text
            assert " ".join(docs[f.name].split()) in text
    assert "train.batch_size (int, default 4)" in text
    assert "train.weight_decay (float, default 0.05)" in text
    top = CliRunner().invoke(main, ["--help"]).output
    assert "fit" in top and "cache-features" in top


def test_cli_config_error_is_one_line(train_dataset, tmp_path):
    args = ["fit", "--data", str(train_dataset), "--out", str(tmp_path / "run")]
    r = CliRunner().invoke(main, [*args, "--set", "train.x=1"])
    assert r.exit_code == 1
    assert r.stderr.startswith("error: --set 'train.x=1': unknown key train.x; known train keys:")
    assert r.stderr.count("\n") == 1 and not (tmp_path / "run").exists()


def test_fit_names_a_missing_dataset_before_config_problems(tmp_path):
    """The default backbone needs a weights path; a missing --data is still said first."""
    out = tmp_path / "run"
    r = CliRunner().invoke(main, ["fit", "--data", str(tmp_path / "nowhere"), "--out", str(out)])
    assert r.exit_code == 1
    assert r.output.strip().splitlines() == [
        f"error: {tmp_path / 'nowhere'}: dataset folder not found"
    ]
    assert not out.exists()


def test_auto_workers_leave_a_rank_its_two_cores():
    """``train.workers = "auto"`` (the default): 0 on 2 cores (measured there: 0, 1 and 2
    workers give the same steps/s within their spread, bench/train_workers.py), the cores
    beyond two per rank, at most 4; an explicit count is kept."""
    from and_dataset.lookout.train.config import auto_workers

    assert [auto_workers(1, c) for c in (1, 2, 3, 4, 6, 16, 64)] == [0, 0, 1, 2, 4, 4, 4]
    assert auto_workers(4, 16) == 2 and auto_workers(8, 16) == 0
    train, _ = load(None, ["model.backbone_path=random"])
    assert train.workers == "auto" and train.loader_workers(1) == auto_workers(1)
    train, _ = load(None, ["train.workers=3", "model.backbone_path=random"])
    assert train.workers == 3 and train.loader_workers(8) == 3
