"""``bench/error_breakdown.py``: each clip's class from its ground-truth future against
Const_Vel's, and each row's error per class from the prediction files an evaluation wrote."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from and_dataset.core.errors import InputError

ROOT = Path(__file__).resolve().parents[1]
T2 = 8


def _module():
    sys.path.insert(0, str(ROOT / "bench"))
    spec = importlib.util.spec_from_file_location(
        "error_breakdown", ROOT / "bench" / "error_breakdown.py"
    )
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def walk(xz: np.ndarray) -> np.ndarray:
    """Level poses (T2, 4, 4) at canonical ground positions (T2, 2): X, Z; Y 0."""
    T = np.repeat(np.eye(4)[None], len(xz), axis=0)
    T[:, 0, 3], T[:, 2, 3] = xz[:, 0], xz[:, 1]
    return T


STEP = np.arange(1, T2 + 1)[:, None] * np.array([0.0, 0.4])  # 1.33 m/s ahead at 0.3 s steps


def futures() -> tuple[np.ndarray, np.ndarray]:
    """Four clips (ground truth, Const_Vel) of known class."""
    turn = STEP.copy()
    turn[4:] = turn[3] + np.arange(1, 5)[:, None] * np.array([0.4, 0.0])  # a right angle
    stop = np.minimum(STEP, np.array([0.0, 1.2]))  # stops after 1.2 m of 3.2
    still = np.zeros_like(STEP) + [0.0, 0.01]
    gt = [STEP, turn, stop, STEP]
    cv = [STEP * 1.02, STEP, STEP, still]
    return np.stack([walk(g) for g in gt]), np.stack([walk(c) for c in cv])


def test_clips_fall_in_the_class_their_future_shows():
    mod = _module()
    gt, cv = futures()
    assert list(mod.classify(gt, cv)) == ["steady", "turn", "slow/stop", "start"]


def write(path: Path, ids: list[str], poses: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    flat = pa.array(poses.reshape(len(ids), -1).tolist(), pa.list_(pa.float64(), T2 * 16))
    pq.write_table(pa.table({"clip_id": ids, "poses": flat}), path)


def test_each_row_is_its_error_per_class_over_its_seeds(tmp_path):
    mod = _module()
    gt, cv = futures()
    ids = ["a", "b", "c", "d"]
    base = tmp_path / "baselines" / "predictions"
    write(base / "gt.parquet", ids, gt)
    write(base / "const_vel.parquet", ids, cv)
    shifted = []
    for seed, dx in ((0, 0.1), (1, 0.3)):  # every step off by dx in X: L1_trans dx per clip
        pred = gt.copy()
        pred[:, :, 0, 3] += dx
        write(tmp_path / f"lookout_s{seed}" / "predictions" / f"lookout_s{seed}.parquet", ids, pred)
        shifted.append(dx)
    res = mod.breakdown(tmp_path)
    assert res["clips"] == {"steady": 1, "turn": 1, "slow/stop": 1, "start": 1}
    look = res["rows"]["lookout"]
    assert look["label"] == "LookOut" and look["seeds"] == 2
    for c in ("all", "steady", "turn", "slow/stop", "start"):
        assert look[c]["L1_trans"][0] == pytest.approx(np.mean(shifted), abs=1e-12)
        assert look[c]["L1_trans"][1] == pytest.approx(np.std(shifted, ddof=1), abs=1e-12)
        assert look[c]["L1_rot"] == [0.0, 0.0]
    # Const_Vel's own row: the turn clip's L1 is the distance summed in X and Z per step.
    turn = np.abs(cv[1, :, :3, 3] - gt[1, :, :3, 3]).sum(-1).mean()
    assert res["rows"]["const_vel"]["turn"]["L1_trans"][0] == pytest.approx(turn, abs=1e-12)
    # Predictions of other clips than the ground truth's are refused, naming the file.
    bad = tmp_path / "lookout_s1" / "predictions" / "lookout_s1.parquet"
    write(bad, ["a", "b", "d", "c"], gt)
    with pytest.raises(InputError, match="not the ground truth's") as err:
        mod.breakdown(tmp_path)
    assert err.value.path == bad
