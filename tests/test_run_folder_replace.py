"""A run folder replaced (``--overwrite``, or a restart of a run stopped before its first
checkpoint) loses only fit's own files; a link as ``--out`` is never followed; a damaged
or missing ``metrics.csv`` on ``--resume`` is one line, or made anew."""

from __future__ import annotations

import os

import pytest
import test_hostile_train
from test_hostile_outputs import one_error, tree
from test_hostile_train import sets, train

from and_dataset.lookout.train.runs import read_metrics
from conftest import TINY

FOUR = sets(["train.steps=4", "train.checkpoint_every=2"])
# a run of 4 steps stopped after 2, and a private copy of it for each test
stopped_run, run_copy = test_hostile_train.stopped_run, test_hostile_train.run_copy


def _unstarted(run):
    for p in (run / "checkpoints").iterdir():
        p.unlink()  # as after a kill before the first checkpoint


@pytest.mark.parametrize("how", ["overwrite", "unstarted"])
@pytest.mark.parametrize(
    "planted",
    ["tensorboard/NOTES.txt", "tensorboard/baseline/events.out.tfevents.1", "checkpoints/a.pt"],
)
def test_a_file_of_yours_in_a_replaced_run_is_named_and_kept(train_dataset, run_copy, how, planted):
    if how == "unstarted":
        _unstarted(run_copy)
    (run_copy / planted).parent.mkdir(parents=True, exist_ok=True)
    (run_copy / planted).write_text("the user's")
    before = tree(run_copy)
    extra = ["--overwrite"] if how == "overwrite" else []
    r = train("fit", train_dataset, "--out", run_copy, "--quiet", *FOUR, *extra)
    one_error(r, f"holds {planted}, which this toolkit did not write; nothing was replaced")
    assert tree(run_copy) == before


@pytest.mark.parametrize("name", ["config.toml", "metrics.csv", "curves.png"])
def test_a_folder_at_a_run_files_name_is_named_and_kept(train_dataset, run_copy, name):
    (run_copy / name).unlink()
    (run_copy / name).mkdir()
    (run_copy / name / "mine.txt").write_text("the user's")
    r = train("fit", train_dataset, "--out", run_copy, "--quiet", *FOUR, "--overwrite")
    one_error(r, f"holds a folder {name}, which this toolkit did not write")
    assert (run_copy / name / "mine.txt").read_text() == "the user's"


def test_a_replaced_run_loses_only_fits_files(train_dataset, run_copy):
    pytest.importorskip("torch.utils.tensorboard")
    old_events = {p.name for p in (run_copy / "tensorboard").iterdir()}
    assert old_events
    (run_copy / "README.txt").write_text("mine")  # beside the run's files: kept
    r = train("fit", train_dataset, "--out", run_copy, "--quiet", *FOUR, "--overwrite")
    assert r.exit_code == 0, r.output
    assert (run_copy / "README.txt").read_text() == "mine"
    assert not old_events & {p.name for p in (run_copy / "tensorboard").iterdir()}


def test_fit_and_cache_features_refuse_a_symlink_out(train_dataset, tmp_path):
    real = tmp_path / "real"
    real.mkdir()
    (tmp_path / "link").symlink_to(real)
    r = train("fit", train_dataset, "--out", tmp_path / "link", "--quiet", *FOUR)
    one_error(r, "link: is a symlink; not followed: choose another --out")
    cnn = ["--backbone", "cnn", *[a for s in TINY for a in ("--set", s)]]
    from and_dataset.lookout.model import network

    def no_model(cfg):  # the link is refused before the backbone is built
        raise AssertionError("the backbone was built")

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(network, "build_model", no_model)
        r = train("cache-features", train_dataset, "--out", tmp_path / "link", "--quiet", *cnn)
    one_error(r, "link: is a symlink; not followed: choose another --out")
    assert list(real.iterdir()) == []
    for command in (
        ["eval", train_dataset, "--split", "val", "--methods", "const_vel"],
        ["viz", train_dataset, "--split", "val", "--method", "const_vel", "--allow-unblurred"],
    ):
        r = train(*command, "--out", tmp_path / "link", "--quiet")
        one_error(r, "link: is a symlink; not followed: choose another --out")
    assert list(real.iterdir()) == []


@pytest.mark.parametrize(
    ("damage", "said"),
    [
        (lambda m: m.write_text(m.read_text() + "garbage line\n"), "line 4 is not a metrics row"),
        (lambda m: m.write_text("step,loss\n2,1.0\n"), "line 1 is not a metrics row (the header"),
        (lambda m: m.write_text(m.read_text() + "2,train,x\n"), "line 4 is not a metrics row"),
    ],
)
def test_a_damaged_metrics_csv_on_resume_is_one_line(train_dataset, run_copy, damage, said):
    assert len((run_copy / "metrics.csv").read_text().splitlines()) == 3  # header, 2 rows
    damage(run_copy / "metrics.csv")
    before = tree(run_copy)
    r = train("fit", train_dataset, "--out", run_copy, "--resume", "--quiet")
    one_error(r, "metrics.csv: " + said, "restore the file the run wrote, or delete it")
    assert tree(run_copy) == before


def test_a_metrics_csv_link_is_not_followed_on_resume(train_dataset, run_copy, tmp_path):
    mine = tmp_path / "mine.csv"
    mine.write_text("step,name\nx,y\n")
    (run_copy / "metrics.csv").unlink()
    (run_copy / "metrics.csv").symlink_to(mine)
    r = train("fit", train_dataset, "--out", run_copy, "--resume", "--quiet")
    one_error(r, "metrics.csv: is a symlink where the run's metrics belong; not followed")
    assert mine.read_text() == "step,name\nx,y\n"


def test_a_missing_metrics_csv_is_made_anew_on_resume(train_dataset, run_copy):
    os.unlink(run_copy / "metrics.csv")
    r = train("fit", train_dataset, "--out", run_copy, "--resume", "--quiet")
    assert r.exit_code == 0, r.output
    assert "metrics.csv: was missing; made anew, without the rows up to step 2" in r.output
    assert [row["step"] for row in read_metrics(run_copy / "metrics.csv")] == [3, 4]
