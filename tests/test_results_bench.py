"""``bench/results.py`` on its tiny size: seeds, rows not in this build, resume, the writer."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


def _bench():
    spec = importlib.util.spec_from_file_location("bench_results", ROOT / "bench" / "results.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["bench_results"] = mod  # dataclasses look their module up there
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.slow
def test_tiny_bench_seeds_resume_and_docs(tmp_path, monkeypatch):
    bench = _bench()
    # A variant whose model option this build lacks (every real one is in the build now).
    known = bench.runs
    unbuilt = bench.Run("Future input", 2, ("model.future_input=true",), needs=("future_input",))
    monkeypatch.setattr(bench, "runs", lambda: {**known(), "future_input": unbuilt})
    out, md = tmp_path / "res", tmp_path / "results.md"
    names = "lookout,depth_only,future_input"
    argv = ["--out", str(out), "--size", "tiny", "--runs", names, "--docs", str(md)]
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
    gt = json.loads((out / "eval" / "baselines" / "results.json").read_text())["methods"]["gt"]
    assert rows["gt"]["Col_dyn_avg"]["mean"] == gt["Col_dyn_avg"] is not None
    # Depth only trains on the dataset's stored depth; a variant this build's model lacks
    # is reported, not trained.
    assert rows["depth_only"]["n"] == 2 and "missing" not in rows["depth_only"]
    assert rows["future_input"]["missing"] == "not available in this build (no model.future_input)"
    assert not (out / "runs" / "future_input_s0").exists()
    # The writer renders from results.json alone.
    text = md.read_text()
    assert text == bench.render_markdown(json.loads((out / "results.json").read_text()))
    assert res["commit"][:12] in text and "not available in this build" in text
    # Each fit's marker names the commit it ran at; a report at another commit says so.
    marker = json.loads((out / "done" / "lookout_s0.json").read_text())
    assert marker["commit"] == res["commit"] and res["fit_commits"] == [res["commit"]]
    assert "every number below is from commit" in text
    later = {**res, "commit": "f" * 40, "dirty": False}
    assert f"the fits ran at commit `{res['commit'][:12]}`" in bench.render_markdown(later)
    assert f"{look['L1_trans']['mean']:.2f} ± {look['L1_trans']['std']:.2f}" in text
    # Resume: finished fits and evaluations are skipped; a lost one is redone alone.
    marks = {p.name: p.stat().st_mtime_ns for p in (out / "done").iterdir()}
    (out / "done" / "lookout_s1.json").unlink()
    evals = out / "eval" / "lookout_s1"
    for p in sorted(evals.rglob("*"), reverse=True):
        p.unlink() if p.is_file() else p.rmdir()
    evals.rmdir()
    again = bench.main([*argv, "--jobs", "2"])  # two fits side by side: the same numbers
    after = {p.name: p.stat().st_mtime_ns for p in (out / "done").iterdir()}
    assert after["lookout_s0.json"] == marks["lookout_s0.json"]
    assert after["lookout_s1.json"] != marks["lookout_s1.json"]
    # The cut-off fit continued from its checkpoint: the same model as before.
    assert again["rows"]["lookout"]["L1_trans"]["values"] == vals
    # A report of a bench cut off mid-way: no fit, each row with the seeds it has.
    (out / "done" / "lookout_s1.json").unlink()
    part = bench.main([*argv, "--report"])
    assert part["rows"]["lookout"]["seeds"] == [0] and not part["complete"]
    assert part["rows"]["lookout"]["L1_trans"]["values"] == vals[:1]
    assert not (out / "done" / "lookout_s1.json").exists()  # nothing was trained
    text = md.read_text()
    assert "| LookOut (seeds 0 of 0, 1) | " in text and "A report of a bench not finished" in text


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
