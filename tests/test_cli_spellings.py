"""One spelling for the same thing in every command: the dataset as an argument or as
``--data``, ``-o`` for ``--out``, and numbers out of range refused as the command line is
read, before any work starts."""

from __future__ import annotations

import time

import click
import pytest
from click.testing import CliRunner

from and_cli.build import main as and_build
from and_cli.train import main as and_train

GROUPS = {"and-build": and_build, "and-train": and_train}
COMMANDS = [(prog, name) for prog, group in GROUPS.items() for name in group.commands]
# every command whose input is one AND dataset
READS_A_DATASET = [
    ("and-build", "info"),
    ("and-build", "validate"),
    ("and-build", "export"),
    ("and-train", "fit"),
    ("and-train", "eval"),
    ("and-train", "viz"),
    ("and-train", "cache-features"),
    ("and-train", "people"),
]


def _opts(command: click.Command) -> set[str]:
    return {o for p in command.params for o in getattr(p, "opts", [])}


@pytest.mark.parametrize(("prog", "name"), READS_A_DATASET)
def test_the_dataset_is_an_argument_or_data(prog, name):
    command = GROUPS[prog].commands[name]
    arguments = [p for p in command.params if isinstance(p, click.Argument)]
    assert "DATASET" in [p.human_readable_name for p in arguments], f"{prog} {name}"
    assert "--data" in _opts(command), f"{prog} {name}"


@pytest.mark.parametrize(("prog", "name"), COMMANDS, ids=[f"{p} {n}" for p, n in COMMANDS])
def test_out_has_the_short_name(prog, name):
    opts = _opts(GROUPS[prog].commands[name])
    if "--out" in opts:
        option = next(p for p in GROUPS[prog].commands[name].params if "--out" in p.opts)
        assert "-o" in option.opts, f"{prog} {name} --out has no -o"


def test_info_reads_the_dataset_either_way(synthetic_dataset):
    one = CliRunner().invoke(and_build, ["info", str(synthetic_dataset)])
    two = CliRunner().invoke(and_build, ["info", "--data", str(synthetic_dataset)])
    assert one.exit_code == two.exit_code == 0, one.output + two.output
    first = one.output.splitlines()[0].split()
    assert one.output == two.output and first == ["dataset", str(synthetic_dataset)]
    three = CliRunner().invoke(and_build, ["validate", "--data", str(synthetic_dataset)])
    assert three.exit_code == 0 and three.output.startswith(f"ok: {synthetic_dataset} ")


def test_eval_takes_the_dataset_as_an_argument(train_dataset, tmp_path):
    """The old spelling (--data) and the new one (DATASET) give the same results file."""
    outs = []
    for i, spelling in enumerate((["--data", str(train_dataset)], [str(train_dataset)])):
        out = tmp_path / f"eval{i}"
        args = ["eval", *spelling, "--split", "val", "--methods", "const_vel", "-o", str(out)]
        r = CliRunner().invoke(and_train, [*args, "--quiet"])
        assert r.exit_code == 0, r.output
        outs.append((out / "results.csv").read_text())
    assert outs[0] == outs[1] and "const_vel" in outs[0].lower()


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["info"], "give the dataset: DATASET or --data DATASET"),
        (["info", "a", "--data", "b"], "two datasets given (a and --data b); give one"),
    ],
)
def test_no_dataset_or_two_is_a_usage_error(args, needle):
    r = CliRunner().invoke(and_build, args)
    assert r.exit_code == 2 and needle in r.output, r.output


def _numeric_options() -> list[tuple[str, str, str]]:
    found = []
    for prog, name in COMMANDS:
        for p in GROUPS[prog].commands[name].params:
            if isinstance(p, click.Option) and isinstance(
                p.type, (click.types.IntParamType, click.types.FloatParamType)
            ):
                found.append((prog, name, p.opts[0]))
    return found


NUMERIC = _numeric_options()


@pytest.mark.parametrize(("prog", "name", "opt"), NUMERIC, ids=[" ".join(x) for x in NUMERIC])
def test_a_negative_number_is_refused_before_any_work(prog, name, opt, tmp_path):
    """No numeric option takes -1 (sizes, counts, durations, rates, seeds, thresholds):
    each command refuses it at once, with nothing written: most as the command line is
    read (click's range, naming the option), the others by the command's own first check
    (one ``error:`` line)."""
    command = GROUPS[prog].commands[name]
    args = [name, opt, "-1"]
    for p in command.params:  # fill what is required with paths that do not exist
        if isinstance(p, click.Argument) and p.required:
            args += [str(tmp_path / f"missing_{p.name}")] * (1 if p.nargs == 1 else 1)
        elif isinstance(p, click.Option) and p.required and p.opts[0] != opt:
            args += [p.opts[0], str(tmp_path / f"new_{p.name}")]
    t = time.perf_counter()
    r = CliRunner().invoke(GROUPS[prog], args)
    assert time.perf_counter() - t < 30  # no synthesis, training or decoding first
    assert isinstance(r.exception, SystemExit) and r.exit_code in (1, 2), r.output
    if r.exit_code == 2:  # refused as the command line is read: the option is named
        assert opt in r.output, r.output
    else:  # refused by the command's own check: one line
        assert len(r.output.strip().splitlines()) == 1 and r.output.startswith("error: ")
    assert list(tmp_path.iterdir()) == []


def test_the_train_demo_refuses_negative_steps_at_once(tmp_path):
    """Before: refused by the first fit, after the streets had been synthesised."""
    r = CliRunner().invoke(and_train, ["demo", "--out", str(tmp_path / "d"), "--steps", "-1"])
    assert r.exit_code == 2 and "'--steps'" in r.output and "1<=x<=1000000000" in r.output
    assert not (tmp_path / "d").exists()


def test_viz_names_the_flag_that_allows_unblurred_frames(train_dataset, tmp_path):
    """Before: the loader's Python wording, ``pass allow_unblurred=True``."""
    out = tmp_path / "viz"
    args = ["viz", str(train_dataset), "--split", "val", "--method", "const_vel", "-o", str(out)]
    r = CliRunner().invoke(and_train, args)
    assert r.exit_code == 1, r.output
    assert "for your own data pass --allow-unblurred" in r.output
    assert "allow_unblurred=True" not in r.output and not out.exists()


def test_messages_count_in_words(synthetic_dataset, train_dataset, tmp_path):
    """One session is "1 session"; a frozen backbone without a cache says so plainly."""
    out = tmp_path / "release"
    r = CliRunner().invoke(
        and_build,
        ["export", str(synthetic_dataset), "--format", "lookout-release", "-o", str(out),
         "--allow-unblurred"],
    )  # fmt: skip
    assert r.exit_code == 0, r.output
    assert "exported 1 session, " in r.output and "sessions" not in r.output
    r = CliRunner().invoke(and_build, ["export", str(synthetic_dataset), "-o", str(tmp_path / "x")])
    assert r.exit_code == 2
    formats = next(p for p in and_build.commands["export"].params if p.name == "fmt").type.choices
    assert len(formats) >= 4 and f"--format {{{','.join(formats)}}}" in r.output  # all of them
    sets = ["model.backbone=rgb", "model.image_size=32", "model.feature_size=8"]
    sets += ["model.freeze_backbone=true", "model.grid_zyx=[16, 4, 16]", "model.bev_dim=8"]
    sets += ["model.voxel_m=[0.6, 0.5, 0.6]", "model.head_dim=32", "train.steps=1"]
    sets += ["train.allow_unblurred=true", "train.workers=0", "train.threads=1"]
    sets += ["model.T1=4", "model.T2=4"]
    args = ["fit", str(train_dataset), "-o", str(tmp_path / "run"), "--quiet"]
    r = CliRunner().invoke(and_train, [*args, *(a for s in sets for a in ("--set", s))])
    assert r.exit_code == 0, r.output
    assert "(no cache is built; `and-train cache-features` makes one)" in r.output
