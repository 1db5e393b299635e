"""The first hour of a new user (issue 20): each wrong turn as a command line, its exit
code, its one-line message pointing the right way, and nothing of the user's changed."""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import pytest
from click.testing import CliRunner

from and_cli.build import main as build_main
from and_cli.train import main as train_main
from conftest import ARIA, MPS_SAMPLE, TINY

VRS = ARIA / "gen1" / "aea_recording.vrs"
SETS = [a for s in TINY if s != "train.allow_unblurred=true" for a in ("--set", s)]
ALLOW = ["--set", "train.allow_unblurred=true"]


def _tree(folder: Path) -> dict[str, str]:
    """Every file under ``folder`` with the sha256 of its bytes."""
    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


@pytest.fixture(scope="module")
def site(train_dataset, tmp_path_factory):
    """ds (unblurred dataset), work (its work folder), run (a 2-step run), mine (a user's
    folder), crashed (a run folder without checkpoints), bad (ds with a damaged shard)."""
    tmp = tmp_path_factory.mktemp("first_hour")
    r = CliRunner().invoke(
        train_main,
        ["fit", "--data", str(train_dataset), "--out", str(tmp / "run"), "--quiet"]
        + SETS
        + ALLOW
        + ["--set", "train.steps=2", "--set", "train.val_split=''"],
    )
    assert r.exit_code == 0, r.output
    (tmp / "mine").mkdir()
    (tmp / "mine" / "thesis.tex").write_text("precious")
    (tmp / "crashed").mkdir()
    for name in ("run.json", "config.toml", "metrics.csv"):
        shutil.copy(tmp / "run" / name, tmp / "crashed" / name)
    shutil.copytree(train_dataset, tmp / "bad")
    shard = sorted((tmp / "bad" / "shards").glob("*frames*.parquet"))[0]
    data = bytearray(shard.read_bytes())
    data[len(data) // 2] ^= 0xFF
    shard.write_bytes(bytes(data))
    return tmp


# (command line, exit code, the message's text). {new} is a path that does not exist.
CASES = [
    # and-train predict: a dataset or a work folder where one recording is expected
    (
        "predict {run} {ds} --out {new}/p.csv",
        1,
        "is an AND dataset, not an ingested recording; give one recording of the work folder",
    ),
    ("predict {run} {work} --out {new}/p.csv", 1, "is a work folder, not one ingested recording"),
    # ... a folder never ingested: not "rerun ingest"
    (
        "predict {run} {mine} --out {new}/p.csv",
        1,
        "{mine}: is not an ingested recording (no manifest.json); ingest it first",
    ),
    (
        "predict {run} {synth} --out {new}/p.csv",
        1,
        "{synth}: is a synthetic recording, not an ingested one; ingest it first",
    ),
    (
        "predict {run} {rec} --out {new}/p.csv --goal 1,2,3",
        1,
        "--goal given, but the run's model takes no goal",
    ),
    # and-train fit
    ("fit --data {ds} --out {new} {tiny}", 1, "pass --set train.allow_unblurred=true"),
    (
        "fit --data {ds} --out {mine} {tiny} {allow}",
        1,
        "{mine}: exists and is not a run folder of and-train fit (no run.json); nothing was "
        "changed: choose another --out or empty it",
    ),
    (
        "fit --data {ds} --out {mine} {tiny} {allow} --overwrite",
        1,
        "exists and is not a run folder of and-train fit",
    ),
    ("fit --data {ds} --out {mine} --resume", 1, "nothing to resume: not a run folder"),
    ("fit --data {ds} --out {new} --resume", 1, "no such run folder to resume"),
    (
        "fit --data {ds} --out {crashed} --resume",
        1,
        "the run stopped before its first checkpoint (no checkpoints/last.pt)",
    ),
    ("fit --data {ds} --out {run} {tiny} {allow}", 1, "pass --resume to continue it"),
    ("fit --data {ds} --out {new} {tiny} {allow} --set train.steps=10.5", 1, "10.5 is not an int"),
    (
        "fit --data {ds} --out {new} {tiny} {allow} --set train.batch_size=1000",
        1,
        "33 training clips give no batch of 1000 per rank on 1 rank(s); pass a smaller "
        "--set train.batch_size",
    ),
    ("fit --data {bad} --out {new} {tiny} {allow}", 1, "sha256 does not match meta/shards.json"),
    (
        "fit --data {ds} --out {new} {tiny} {allow} --set train.subset=100000 --set train.steps=2",
        1,
        "train.subset 100000 is more than the 33 clips of the 'train' split (0: all of them)",
    ),
    ("cache-features {ds} --backbone rgb", 1, "for your own data pass --allow-unblurred"),
    # and-build: VRS and MPS the wrong way round, or one path twice
    ("ingest {vrs} {vrs} --out {new}", 1, "is a file, not an MPS folder"),
    ("ingest {mps} {vrs} --out {new}", 1, "a file: swapped? give the VRS file first"),
    ("check {mps} {vrs}", 1, "swapped? give the VRS file first, then the MPS folder"),
    # --quiet is taken by blur too (a usage error before)
    ("blur {tmp}/nothing --quiet", 1, "not found"),
    # no progress bar before an error (the ingest bar was printed twice)
    (
        "ingest --folder {tmp}/nothing --out {new} --frame-workers 2",
        1,
        "recording folder not found",
    ),
]


@pytest.mark.parametrize(("line", "code", "needle"), CASES, ids=[c[0][:50] for c in CASES])
def test_a_wrong_turn_points_the_right_way(site, train_dataset, tmp_path, line, code, needle):
    if ("{vrs}" in line or "{mps}" in line) and not (VRS.is_file() and MPS_SAMPLE.is_dir()):
        pytest.skip("the Aria fixtures are absent")
    work = train_dataset.parent / "work1"
    paths = {
        "tmp": site,
        "ds": train_dataset,
        "work": work,
        "rec": next(p for p in work.iterdir() if p.is_dir()),
        "synth": next(p for p in (train_dataset.parent / "rec1").iterdir() if p.is_dir()),
        "run": site / "run",
        "mine": site / "mine",
        "crashed": site / "crashed",
        "bad": site / "bad",
        "new": tmp_path / "new",
        "vrs": VRS,
        "mps": MPS_SAMPLE,
    }
    text = {k: str(v) for k, v in paths.items()}
    lists = {"{tiny}": SETS, "{allow}": ALLOW}
    args = [a for t in line.split() for a in (lists[t] if t in lists else [t.format(**text)])]
    main = build_main if args[0] in build_main.commands else train_main
    before = {k: _tree(paths[k]) for k in ("tmp", "ds", "work")}
    r = CliRunner().invoke(main, args)
    assert isinstance(r.exception, SystemExit), r.exception
    assert r.exit_code == code, r.output
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), r.output
    assert needle.format(**text) in lines[0], lines[0]
    assert {k: _tree(paths[k]) for k in ("tmp", "ds", "work")} == before
    assert not (tmp_path / "new").exists()


def test_every_command_takes_quiet():
    """--quiet on every command of both programs (scripts pass it everywhere)."""
    for group in (build_main, train_main):
        for name, command in group.commands.items():
            names = {o for p in command.params for o in getattr(p, "opts", [])}
            assert "--quiet" in names, f"{group.name} {name}"


def test_a_start_that_crashed_is_replaced(site, train_dataset, tmp_path):
    """A run folder without a checkpoint (a start that crashed or was stopped before its
    first checkpoint) is started anew without --overwrite; a user's file in it stays."""
    folder = tmp_path / "crashed"
    shutil.copytree(site / "crashed", folder)
    (folder / "notes.txt").write_text("mine")
    old_info = json.loads((folder / "run.json").read_text())
    r = CliRunner().invoke(
        train_main,
        ["fit", "--data", str(train_dataset), "--out", str(folder), "--quiet"]
        + SETS
        + ALLOW
        + ["--set", "train.steps=1", "--set", "train.val_split=''"],
    )
    assert r.exit_code == 0, r.output
    assert (folder / "checkpoints" / "last.pt").is_file()
    assert (folder / "notes.txt").read_text() == "mine"
    assert json.loads((folder / "run.json").read_text())["dataset"] == old_info["dataset"]
    steps = [ln.split(",")[0] for ln in (folder / "metrics.csv").read_text().splitlines()[1:]]
    assert steps == ["1"]  # the crashed start's rows are gone, the new run's are there


def test_a_resumed_fit_says_its_step(site, train_dataset, tmp_path):
    folder = tmp_path / "run"
    shutil.copytree(site / "run", folder)
    r = CliRunner().invoke(
        train_main,
        ["fit", "--data", str(train_dataset), "--out", str(folder), "--quiet", "--resume"],
    )
    assert r.exit_code == 0, r.output
    assert f"resuming from step 2 ({folder / 'checkpoints' / 'last.pt'})" in r.output
