"""``bench/results.py`` on its tiny size: seeds, rows not in this build, the oracle and the gap
shares, resume, the committed copy and the page rendered from it."""

from __future__ import annotations

import importlib.util
import json
import os
import runpy
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from and_dataset.core.atomic import foreign_file
from and_dataset.core.errors import InputError, OutputError

ROOT = Path(__file__).resolve().parents[1]


def _bench():
    spec = importlib.util.spec_from_file_location("bench_results", ROOT / "bench" / "results.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["bench_results"] = mod  # dataclasses look their module up there
    spec.loader.exec_module(mod)
    return mod


# A stand-in for `and-train eval --methods oracle`, registered in this process and, through
# sitecustomize, in every and-train process the bench starts: the ground truth's rotations
# and the midpoint of its and Const_Vel's positions, so its L1_trans is half Const_Vel's.
STAND_IN = """
from and_dataset.lookout.evaluate import baselines
from and_dataset.lookout.evaluate import evaluation as ev


@ev.register_predictor("oracle")
def _oracle(evalset, arg, options):
    def fn(c):
        cv = baselines.const_vel(c.past, c.t_past_ns, c.t_future_ns)
        out = c.future.copy()
        out[:, :3, 3] = (c.future[:, :3, 3] + cv[:, :3, 3]) / 2
        return out

    return ev.FunctionPredictor("oracle", fn)
"""


def _stand_in_oracle(tmp_path, monkeypatch) -> None:
    from and_dataset.lookout.evaluate import evaluation

    folder = tmp_path / "stand_in"
    folder.mkdir(exist_ok=True)
    (folder / "sitecustomize.py").write_text(STAND_IN)
    path = os.pathsep.join(p for p in (str(folder), os.environ.get("PYTHONPATH", "")) if p)
    monkeypatch.setenv("PYTHONPATH", path)
    monkeypatch.setitem(evaluation.PREDICTORS, "oracle", None)  # undone after the test
    runpy.run_path(str(folder / "sitecustomize.py"))


@pytest.mark.slow
def test_tiny_bench_seeds_resume_publish_and_docs(tmp_path, monkeypatch):
    bench = _bench()
    _stand_in_oracle(tmp_path, monkeypatch)
    assert bench.oracle_registered()
    # A variant whose model option this build lacks (every real one is in the build now).
    known = bench.runs
    unbuilt = bench.Run("Future input", 2, ("model.future_input=true",), needs=("future_input",))
    monkeypatch.setattr(bench, "runs", lambda: {**known(), "future_input": unbuilt})
    out, pub, md = tmp_path / "res", tmp_path / "published", tmp_path / "results.md"
    names = "lookout,egocast,depth_only,future_input"
    argv = ["--out", str(out), "--size", "tiny", "--runs", names, "--results", str(pub)]
    argv += ["--docs", str(md)]
    res = bench.main(argv)
    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True)
    assert res["commit"] == head.stdout.strip()  # the commit the numbers were made from
    rows = res["rows"]
    # Each seed's numbers are its own evaluation's, and the row is their mean and spread.
    look = rows["lookout"]
    assert look["seeds"] == [0, 1] and look["n"] == 2
    per_seed = [
        json.loads((out / "eval" / f"lookout_s{s}" / "results.json").read_text())["methods"]
        for s in (0, 1)
    ]
    vals = [next(iter(m.values()))["L1_trans"] for m in per_seed]
    assert look["L1_trans"]["values"] == vals
    assert look["L1_trans"]["mean"] == pytest.approx(np.mean(vals))
    assert look["L1_trans"]["std"] == pytest.approx(np.std(vals, ddof=1))
    assert vals[0] != vals[1]  # two seeds, two models
    base = json.loads((out / "eval" / "baselines" / "results.json").read_text())
    gt, cv = base["methods"]["gt"], base["methods"]["const_vel"]
    assert rows["gt"]["Col_dyn_avg"]["mean"] == gt["Col_dyn_avg"] is not None
    # A* plans on the model's X / Z voxel (the evaluation's marker holds its command).
    command = json.loads((out / "done" / "eval" / "baselines.json").read_text())["command"]
    assert "--astar-cell 0.25" in command
    # Depth only trains on the dataset's stored depth; a variant this build's model lacks
    # is reported, not trained.
    assert rows["depth_only"]["n"] == 2 and "missing" not in rows["depth_only"]
    assert rows["future_input"]["missing"] == "not available in this build (no model.future_input)"
    assert not (out / "runs" / "future_input_s0").exists()
    # EgoCast reads LookOut's own synthetic-pretrained features (like for like).
    model = {
        n: tomllib.loads((pub / "fits" / f"{n}_s0" / "config.toml").read_text())
        for n in ("egocast", "lookout")
    }
    assert model["egocast"]["model"]["backbone"] == "synthetic-pretrained"
    for key in ("backbone", "backbone_path"):
        assert model["egocast"]["model"][key] == model["lookout"]["model"][key]
    assert model["egocast"]["train"]["features"] == model["lookout"]["train"]["features"]
    assert rows["egocast"]["n"] == 2 and rows["egocast"]["L1_trans"]["values"] != vals
    # The oracle row is the registered method's: half Const_Vel's L1_trans, no rotation error.
    oracle = rows["oracle"]
    assert oracle["label"] == "Oracle (re-simulated)" and not oracle["learned"]
    assert oracle["L1_trans"]["mean"] == pytest.approx(cv["L1_trans"] / 2, rel=1e-12)
    assert oracle["L1_rot"]["mean"] == pytest.approx(0.0, abs=1e-9)
    # Every learned row's share of the gap Const_Vel -> Oracle, per seed.
    share = look["gap_share"]["L1_trans"]
    assert share["values"] == pytest.approx([2 * (1 - v / cv["L1_trans"]) for v in vals])
    rot = [next(iter(m.values()))["L1_rot"] for m in per_seed]
    assert look["gap_share"]["L1_rot"]["values"] == pytest.approx(
        [(cv["L1_rot"] - v) / (cv["L1_rot"] - oracle["L1_rot"]["mean"]) for v in rot]
    )
    # The committed copy: results.json and each fit's small files, nothing else.
    files = sorted(str(p.relative_to(pub)) for p in pub.rglob("*") if p.is_file())
    fits = [f"{n}_s{s}" for n in ("depth_only", "egocast", "lookout") for s in (0, 1)]
    each = ("config.toml", "eval.json", "eval.run.json", "fit.json", "metrics.csv")
    want = ["eval/baselines.json", "eval/baselines.run.json", "eval/oracle.json"]
    want += ["eval/oracle.run.json", "eval/line_goal.json", "eval/line_goal.run.json"]
    want += ["results.json"]
    assert files == sorted(want + [f"fits/{k}/{f}" for k in fits for f in each])
    assert foreign_file(pub, bench.report.PUBLISHED) is None
    (pub / "fits" / "NOTES.md").write_text("the user's notes")  # replaced only without it
    with pytest.raises(OutputError, match="holds fits/NOTES.md, which this toolkit did not"):
        bench.report.publish(out, pub, res)
    (pub / "fits" / "NOTES.md").unlink()
    assert max(p.stat().st_size for p in pub.rglob("*") if p.is_file()) < 64_000
    assert json.loads((pub / "results.json").read_text()) == res
    published = json.loads((pub / "fits" / "lookout_s1" / "eval.json").read_text())
    assert next(iter(published["methods"].values()))["L1_trans"] == vals[1]
    # The page is rendered from the committed copy alone, and again the same, byte for byte.
    text = md.read_text()
    assert text == bench.report.render_markdown(bench.report.load_published(pub))
    again_md = tmp_path / "again.md"
    bench.main(["--render", "--results", str(pub), "--docs", str(again_md), "--size", "tiny"])
    assert again_md.read_bytes() == md.read_bytes()
    assert "not available in this build" in text
    assert "| Oracle (re-simulated) | " in text
    assert f"| LookOut | {share['mean']:.2f} ± {share['std']:.2f} | " in text
    # A copy whose numbers are not its files' is refused, naming the file.
    bad = tmp_path / "bad"
    shutil.copytree(pub, bad)
    edited = bad / "fits" / "lookout_s1" / "eval.json"
    doc = json.loads(edited.read_text())
    next(iter(doc["methods"].values()))["L1_trans"] += 0.01
    edited.write_text(json.dumps(doc))
    with pytest.raises(InputError, match="row 'LookOut' has L1_trans") as err:
        bench.report.load_published(bad)
    assert err.value.path == edited
    # Each fit's marker names the commit it ran at; a page rendered at another commit names
    # the fits' commit and its own apart.
    marker = json.loads((out / "done" / "lookout_s0.json").read_text())
    assert marker["commit"] == res["commit"]
    assert res["run_commits"] == [{"commit": res["commit"], "dirty": res["dirty"]}]
    assert f"are all from commit `{res['commit'][:12]}`" in text
    later = bench.report.render_markdown({**res, "commit": "f" * 40, "dirty": False})
    assert f"ran at commit `{res['commit'][:12]}`" in later
    assert "`results.json` was written at commit `ffffffffffff`" in later
    assert f"{look['L1_trans']['mean']:.2f} ± {look['L1_trans']['std']:.2f}" in text
    # Resume: finished fits and evaluations are skipped; a lost one is redone alone.
    marks = {p.name: p.stat().st_mtime_ns for p in (out / "done").iterdir()}
    (out / "done" / "lookout_s1.json").unlink()
    shutil.rmtree(out / "eval" / "lookout_s1")
    again = bench.main([*argv, "--jobs", "2"])  # two fits side by side: the same numbers
    after = {p.name: p.stat().st_mtime_ns for p in (out / "done").iterdir()}
    assert after["lookout_s0.json"] == marks["lookout_s0.json"]
    assert after["lookout_s1.json"] != marks["lookout_s1.json"]
    # The cut-off fit continued from its checkpoint: the same model as before.
    assert again["rows"]["lookout"]["L1_trans"]["values"] == vals
    # A report of a bench cut off mid-way: no fit, each row with the seeds it has.
    shutil.copy(out / "done" / "lookout_s1.json", out / "done" / "lookout_s1.json.bak")
    (out / "done" / "lookout_s1.json").unlink()
    part = bench.main([*argv, "--report"])
    assert part["rows"]["lookout"]["seeds"] == [0] and not part["complete"]
    assert part["rows"]["lookout"]["L1_trans"]["values"] == vals[:1]
    assert not (out / "done" / "lookout_s1.json").exists()  # nothing was trained
    text = md.read_text()
    assert "| LookOut (seeds 0 of 0, 1) | " in text and "A bench not finished" in text

    # --fits-from: another bench of the same size evaluates those fits, fits nothing, and
    # keeps each fit's commit; it names where the fit came from.
    shutil.copy(out / "done" / "lookout_s1.json.bak", out / "done" / "lookout_s1.json")
    reused = tmp_path / "reused"
    res2 = bench.main(
        ["--out", str(reused), "--size", "tiny", "--runs", "lookout", "--fits-from", str(out)]
        + ["--results", str(tmp_path / "pub2")]
    )
    assert res2["rows"]["lookout"]["L1_trans"]["values"] == vals
    for s in (0, 1):
        link = reused / "runs" / f"lookout_s{s}"
        assert link.is_symlink() and link.resolve() == (out / "runs" / f"lookout_s{s}").resolve()
        mark = json.loads((reused / "done" / f"lookout_s{s}.json").read_text())
        assert mark["reused_from"] == str(link.resolve()) and mark["commit"] == marker["commit"]
    # ... and refuses an earlier bench whose training data is not the one built here.
    other = tmp_path / "other"
    shutil.copytree(out / "data" / "dataset", other / "data" / "dataset")
    shutil.copytree(out / "done", other / "done")
    recs = json.loads((other / "data" / "dataset" / "meta" / "recordings.json").read_text())
    train = next(n for n, r in recs.items() if r["split"] == "train")
    with open(other / "data" / "dataset" / "points" / f"{train}.parquet", "ab") as f:
        f.write(b"\0")
    again_out = tmp_path / "again"
    with pytest.raises(bench.AndError, match="not row for row the one built here"):
        bench.main(
            ["--out", str(again_out), "--size", "tiny", "--runs", "lookout"]
            + ["--fits-from", str(other), "--results", str(tmp_path / "pub3")]
        )
    assert not (again_out / "runs").exists()  # nothing fitted or linked


def test_docs_results_md_is_the_committed_bench_rendered_again():
    """docs/results.md, byte for byte, is bench/results/ rendered again."""
    bench = _bench()
    docs = (ROOT / "docs" / "results.md").read_bytes()
    pub = ROOT / "bench" / "results"
    if not (pub / "results.json").is_file():
        # until the bench is regenerated, the page must say where its tables come from
        head = " ".join(docs.decode().split("\n## ")[0].split())
        assert "not yet reproducible from committed JSON" in head
        assert "`5ce99e3" in head
        pytest.skip(
            "bench/results/results.json is not committed yet: docs/results.md's tables are "
            "from the run at 5ce99e3, whose results.json was not kept"
        )
    assert docs == bench.report.render_markdown(bench.report.load_published(pub)).encode()


def row(label: str, l1: float, std: float) -> dict:
    """A bench row with only its L1_trans mean and spread."""
    return {"label": label, "L1_trans": {"mean": l1, "std": std, "values": [l1]}}


def test_an_order_inside_the_seeds_spread_is_not_a_met_target():
    bench = _bench()

    def status(rgb_l1):
        rows = {"lookout": row("LookOut", 0.75, 0.02), "rgb": row("w/o semantic", rgb_l1, 0.02)}
        hits = [t for t in bench.targets(rows) if t["target"].startswith("semantic features")]
        return hits[0]["status"], hits[0]["detail"]

    ok, detail = status(0.78)  # 0.03 ahead, spread 0.04: inside it
    assert ok == "not met" and "inside the seeds' spread" in detail, detail
    assert status(0.80)[0] == "met"  # 0.05 ahead, beyond the spread
    assert status(0.74)[0] == "not met" and "inside" not in status(0.74)[1]  # behind


def test_the_goal_row_is_best_only_beyond_the_spread():
    bench = _bench()

    def goal_target(astar_l1):
        rows = {
            "lookout_goal": row("LookOut+goal", 0.32, 0.01),
            "astar_lin_ext": row("A*+Lin_Ext", astar_l1, 0.0),
            "lookout": row("LookOut", 0.75, 0.02),
        }
        hit = [t for t in bench.targets(rows) if t["target"].startswith("LookOut+goal best")][0]
        return hit["status"], hit["detail"]

    assert goal_target(0.325) == (
        "not met",
        "0.320 ± 0.010; next A*+Lin_Ext 0.325 ± 0.000 (ahead, but inside the seeds' spread)",
    )
    assert goal_target(0.35)[0] == "met"
    assert goal_target(0.30)[0] == "not met"


def test_gap_share_is_zero_at_const_vel_one_at_the_oracle_and_none_without_a_gap():
    bench = _bench()

    def rows(oracle_l1):
        def r(label, values, learned):
            stats = {"mean": float(np.mean(values)), "std": 0.0, "values": values}
            return {"label": label, "learned": learned, "L1_trans": stats, "L1_rot": stats}

        return {
            "const_vel": r("Const_Vel", [1.0], False),
            "oracle": r("Oracle (re-simulated)", [oracle_l1], False),
            "lookout": r("LookOut", [0.8, 0.9], True),
            "egocast": r("EgoCast", [1.0, 0.5], True),
        }

    got = rows(0.5)
    bench.report.gap_shares(got)
    assert got["lookout"]["gap_share"]["L1_trans"]["values"] == pytest.approx([0.4, 0.2])
    assert got["lookout"]["gap_share"]["L1_trans"]["mean"] == pytest.approx(0.3)
    assert got["egocast"]["gap_share"]["L1_rot"]["values"] == pytest.approx([0.0, 1.0])
    assert "gap_share" not in got["oracle"] and "gap_share" not in got["const_vel"]
    flat = rows(1.0)  # the oracle no better than Const_Vel: no gap to share
    bench.report.gap_shares(flat)
    assert flat["lookout"]["gap_share"] == {"L1_trans": None, "L1_rot": None}


def test_the_oracle_row_follows_what_and_train_eval_has(monkeypatch):
    """Checked at run time: a registered predictor or a plugin whose module exists."""
    from and_dataset.lookout.evaluate import evaluation

    bench = _bench()
    monkeypatch.delitem(evaluation.PREDICTORS, "oracle", raising=False)
    gone = "and_dataset.lookout.evaluate.no_such_module:make_oracle"
    monkeypatch.setitem(evaluation.PLUGINS, "oracle", gone)
    assert not bench.oracle_registered()
    monkeypatch.delitem(evaluation.PLUGINS, "oracle")
    assert not bench.oracle_registered()
    monkeypatch.setitem(evaluation.PLUGINS, "oracle", "json:loads")  # a module that is there
    assert bench.oracle_registered()
    monkeypatch.delitem(evaluation.PLUGINS, "oracle")
    monkeypatch.setitem(evaluation.PREDICTORS, "oracle", lambda evalset, arg, options: None)
    assert bench.oracle_registered()


def test_the_papers_rows_are_typed_as_its_two_tables_agree():
    """The paper's Table 1 gives Col_*_k, its Table 2 Col_*_avg: LookOut's and GT's averages
    over k = 15, 25, 35 of the typed Table 1 are Table 2's (to its one decimal), and the
    rendered page holds both tables."""
    report = _bench().report
    t1, t2 = dict(report.PAPER_TABLE1), dict(report.PAPER_TABLE2)
    for name in ("LookOut", "GT"):
        vals = t1[name]
        assert t1[name][:2] == t2[name][:2]
        assert round(float(np.mean(vals[2::2])), 1) == t2[name][2]
        assert round(float(np.mean(vals[3::2])), 1) == t2[name][3]
    text = (ROOT / "docs" / "results.md").read_text()
    assert "| A*+Lin_Ext | 0.24 | 1.21 | 98.8 | 82.4 | 100.0 | 76.5 | 100.0 | 61.9 |" in text
    assert "| Depth only | 0.22 | 0.23 | 87.0 | 91.6 |" in text
