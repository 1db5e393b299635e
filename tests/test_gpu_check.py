"""bench/gpu_check.py --tiny on the CPU: every stage runs and the table reports it."""

from __future__ import annotations

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _gpu_check():
    spec = importlib.util.spec_from_file_location("gpu_check", ROOT / "bench" / "gpu_check.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_gpu_check_tiny_runs_every_stage(train_dataset, tmp_path, capsys):
    report = _gpu_check().main(
        ["--tiny", "--data", str(train_dataset), "--out", str(tmp_path / "work")]
    )
    out = capsys.readouterr().out
    ms = report["fit"]["ms"]
    for stage in ("backbone", "unproject", "squeeze", "bev_net", "head", "backward", "step"):
        assert ms[stage] > 0, stage
    assert "backbone" not in report["cache"]["ms"]  # cached features: no backbone call
    assert report["torchrun"]["ok"], report["torchrun"]
    assert report["torchrun"]["backend"] == "gloo" and report["torchrun"]["steps"] == 3
    nv = report["nvdec"]
    assert nv["ok"] and nv["frames"] == 3 and not nv["hw"]  # no GPU here: software decode
    assert "| cache: speed-up (images / cached) |" in out and "| torchrun (gloo" in out
