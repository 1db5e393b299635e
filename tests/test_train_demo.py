"""`and-train demo` end to end, reduced (10 s streets, 40 steps per run)."""

from __future__ import annotations

import json

import pytest
from click.testing import CliRunner

from and_cli.train import main
from and_dataset.core.atomic import foreign_file
from and_dataset.lookout.evaluate.report import EVAL_OUTPUT
from and_dataset.lookout.train.demo import LISTED, TRAIN_DEMO
from and_dataset.lookout.train.runs import read_metrics
from and_dataset.shards.reader import AndDataset
from and_dataset.viz.predictions import VIZ


@pytest.mark.slow
def test_train_demo_runs_the_whole_loop(tmp_path):
    out = tmp_path / "demo"
    args = ["demo", "--out", str(out), "--duration", "10", "--steps", "40", "--threads", "1"]
    r = CliRunner().invoke(main, args)
    assert r.exit_code == 0, r.output
    ds = AndDataset(out / "data" / "dataset")
    splits = ds.clips(columns=["split", "location"]).to_pydict()
    assert set(zip(splits["split"], splits["location"], strict=True)) == {
        ("train", "street_1"),
        ("test", "street_2"),
    }
    for run in ("lookout", "egocast"):
        rows = read_metrics(out / "runs" / run / "metrics.csv")
        assert rows[-1]["step"] == 40
    res = json.loads((out / "eval" / "results.json").read_text())
    methods = ["const_vel", "lin_ext", "gt", "astar_lin_ext", "lookout", "egocast"]
    assert sorted(res["methods"]) == sorted(methods)
    n_test = splits["split"].count("test")
    assert all(res["methods"][m]["clips"] == n_test for m in methods)
    assert res["methods"]["gt"]["L1_trans"] == 0.0
    for row in ("| LookOut |", "| EgoCast |", "| Const_Vel |", "| GT |"):
        assert row in r.output
    # pictures of the LookOut predictions (and-train viz), always made
    assert len(list((out / "pictures").rglob("*.png"))) >= 2
    marker = json.loads((out / "train_demo.json").read_text())
    assert [c.split()[1] for c in marker["commands"]][:4] == [
        "cache-features",
        "fit",
        "fit",
        "eval",
    ]
    # A second demo into the same folder needs --overwrite; the first stays.
    r = CliRunner().invoke(main, args)
    assert r.exit_code == 1 and "--overwrite" in r.output
    assert (out / "train_demo.json").is_file()
    # Every file in it is a stage's own; with a file of the user's, --overwrite refuses.
    assert foreign_file(out, TRAIN_DEMO) is None
    (out / "runs" / "lookout" / "notes.txt").write_text("the user's notes")
    r = CliRunner().invoke(main, [*args, "--overwrite"])
    assert r.exit_code == 1 and "holds runs/lookout/notes.txt, which this" in r.output
    assert (out / "train_demo.json").is_file() and foreign_file(out, TRAIN_DEMO) is not None


def test_the_demos_lists_are_the_commands_own():
    assert LISTED == {"eval": EVAL_OUTPUT, "pictures": VIZ}


# The learned rows move with the CPU's float kernels: LookOut's row differed by 0.02 in
# L1_trans and up to 1.4 points in a Col score between an AVX2 and an AVX-512 AMD EPYC
# (the same code and seeds); the training-free rows were identical.
LEARNED = ("LookOut", "EgoCast")
L1_TOL, COL_TOL = 0.05, 3.0


def table_rows(text: str) -> dict[str, list[str]]:
    """The cells of each method row of a printed Table 1, by method."""
    rows = {}
    for line in text.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if line.startswith("| ") and len(cells) == 12 and cells[1][:1].isdigit():
            rows[cells[0]] = cells[1:]
    return rows


@pytest.mark.slow
def test_the_readme_table_is_what_the_full_demo_prints(tmp_path):
    """`and-train demo` at its default sizes (2-3 CPU-minutes): README.md's table is the
    one it prints (the training-free rows exactly, the learned rows within the spread of
    CPU families), and LookOut beats Const_Vel as the README says."""
    from pathlib import Path

    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    begin, end = "<!-- train-demo table: begin -->\n", "\n<!-- train-demo table: end -->"
    table = readme[readme.index(begin) + len(begin) : readme.index(end)]
    r = CliRunner().invoke(main, ["demo", "--out", str(tmp_path / "demo")])
    assert r.exit_code == 0, r.output
    want, got = table_rows(table), table_rows(r.output)
    assert list(got) == list(want) and len(want) == 6, r.output
    for method, cells in want.items():
        if method not in LEARNED:
            assert got[method] == cells, (method, got[method])
            continue
        names = table.splitlines()[0].split("|")[2:-1]
        for name, a, b in zip(names, cells, got[method], strict=True):
            tol = L1_TOL if "L1" in name else 0 if "clips" in name else COL_TOL
            assert abs(float(a) - float(b)) <= tol, (method, name, a, b)
    for line in table.splitlines():
        if line.startswith("A*+Lin_Ext:"):
            assert line in r.output
    res = json.loads((tmp_path / "demo" / "eval" / "results.json").read_text())["methods"]
    assert res["lookout"]["L1_trans"] < res["const_vel"]["L1_trans"]


@pytest.mark.parametrize(
    ("args", "said"),
    [
        (["--duration", "4000"], "4000.0 is not in the range 0<x<=3600.0"),
        (["--duration", "1"], "too short for one training batch"),
        (["--duration", "6.6"], "give at least 6.65 s"),
        (["--steps", "100000000000"], "not in the range 1<=x<=1000000000"),
    ],
)
def test_a_size_the_demo_cannot_finish_is_refused_as_the_command_line_is_read(
    tmp_path, monkeypatch, args, said
):
    """Refused with a usage error before anything is rendered (no traceback, no folder)."""
    import and_dataset.lookout.train.demo as demo

    def no_work(*a, **k):
        raise AssertionError("the demo started working")

    monkeypatch.setattr(demo, "build_synthetic_dataset", no_work)
    out = tmp_path / "demo"
    r = CliRunner().invoke(main, ["demo", "--out", str(out), *args])
    assert r.exit_code == 2 and said in r.output, r.output
    assert r.exception is None or isinstance(r.exception, SystemExit)
    assert not out.exists()


def test_the_shortest_duration_fills_one_batch_of_training_clips(tmp_path):
    """The bound is one clip's span (run.demo's bound) plus a stride per further clip of
    the batch, at the synthetic frame rate (91 + 7 x 6 frames at 20 fps: 6.65 s; the demo
    finishes there); the library refuses below it too."""
    from and_dataset.clips.segment import ClipConfig
    from and_dataset.core.errors import AndError
    from and_dataset.lookout.train.demo import BATCH, DemoSize, min_duration_s, run_train_demo
    from and_dataset.run.demo import min_duration_s as one_clip_s
    from and_dataset.synthetic.options import SynthOptions

    stride_s = round(ClipConfig().stride_s * SynthOptions().fps) / SynthOptions().fps
    assert BATCH == 8 and min_duration_s() == pytest.approx(6.65)
    assert min_duration_s() == pytest.approx(one_clip_s(ClipConfig()) + (BATCH - 1) * stride_s)
    with pytest.raises(AndError, match="too short for one training batch"):
        run_train_demo(tmp_path / "demo", DemoSize(duration_s=min_duration_s() - 0.01))
    assert not (tmp_path / "demo").exists()
