"""Deployment API: a stream of frames gives the loader's sample and the evaluator's output;
controller commands on hand-made walks; ``and-train predict`` over a recording."""

from __future__ import annotations

import csv

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from and_cli.train import main
from and_dataset.core.errors import AndError
from and_dataset.ingest.ingested import read_ingested
from and_dataset.loader import ClipDataset, SampleConfig
from and_dataset.lookout.deploy.commands import velocity_commands
from and_dataset.lookout.deploy.predictor import (
    Frame,
    LookOutPredictor,
    clip_step_s,
    frames_from_ingested,
)
from and_dataset.lookout.model.network import build_model
from and_dataset.lookout.train.config import load
from and_dataset.lookout.train.fit import fit
from conftest import TINY

# The tiny model in float32 (eps 1.19e-7) on other kernels (batch size, threads, the
# evaluator's batches): every sum is added in another order, which moves it by up to K eps
# of its terms' magnitudes (Higham's gamma_K); the tiny model's longest sum is K = 2048
# (GroupNorm over 8 channels of 16 x 16). So outputs agree within 2048 eps of the
# compared array's largest magnitude (at least 1: the rotation entries). Measured on an
# AMD EPYC: 5.7e-6 relative (48 eps) between batch 1 and batch 8.
F32_REORDER = 2048 * float(np.finfo(np.float32).eps)


def _assert_reordered(got, want, scale: float | None = None) -> None:
    want = np.asarray(want, float)
    scale = max(1.0, float(np.abs(want).max())) if scale is None else scale
    np.testing.assert_allclose(got, want, rtol=0, atol=F32_REORDER * scale)


@pytest.fixture(scope="module")
def tiny_run(train_dataset, tmp_path_factory):
    train, model = load(None, TINY + ["train.steps=2", "train.val_split=''"])
    out = tmp_path_factory.mktemp("predict") / "run"
    fit(train_dataset, train, model, out, progress=False, say=lambda *_: None)
    return out


def _stream_until(pred: LookOutPredictor, ing, t_end_ns: int, jpeg: bool, push=False) -> None:
    for frame in frames_from_ingested(ing, jpeg=jpeg):
        if frame.t_ns > t_end_ns:
            break
        pred.push(frame) if push else pred.add(frame)


@pytest.mark.parametrize("jpeg", [True, False])
def test_stream_inputs_equal_the_loader_sample(train_dataset, jpeg):
    """Frames pushed one by one up to a clip's last past frame give that clip's K, past
    poses, frame times and images (JPEG bytes: equal; decoded arrays: within resampling)."""
    _, model_cfg = load(None, TINY)
    ds = ClipDataset(train_dataset, "train", SampleConfig(image_size=32), allow_unblurred=True)
    ing = read_ingested(train_dataset.parent / "work1" / "synth_seed1")
    T1 = model_cfg.T1
    step = clip_step_s(train_dataset)
    assert step == pytest.approx(0.15, abs=1e-6)  # 3 frames at 20 fps
    for i in (0, len(ds) // 2, len(ds) - 1):
        sample = ds[i]
        assert sample["recording_id"] == ing.name
        pred = LookOutPredictor(build_model(model_cfg), step_s=step)
        _stream_until(pred, ing, int(sample["t_ns"][T1 - 1]), jpeg)
        x = pred.inputs(normalize=False)
        assert torch.equal(x["t_ns"], sample["t_ns"][:T1])
        # float32 of the same float64 values, composed in another order: a few float32
        # steps at the largest magnitude (K's 32 px: 3.8e-6; poses within 4 m: 4.8e-7)
        torch.testing.assert_close(x["K"], sample["K"], rtol=0, atol=1e-5)
        torch.testing.assert_close(x["past_poses"], sample["past_poses"], rtol=0, atol=1e-5)
        diff = (x["images"].int() - sample["images"].int()).abs()
        if jpeg:
            assert int(diff.max()) == 0
        else:  # full decode + area resize vs the loader's DCT-scaled decode + area resize
            assert float(diff.float().mean()) < 2.0 and int(diff.max()) <= 40


def test_not_ready_until_the_clip_span_is_held(train_dataset):
    _, model_cfg = load(None, TINY)
    ing = read_ingested(train_dataset.parent / "work1" / "synth_seed1")
    pred = LookOutPredictor(build_model(model_cfg), step_s=0.15)
    frames = list(frames_from_ingested(ing))
    for f in frames[: model_cfg.T1 - 1]:
        assert pred.push(f) is None
    assert pred.push(frames[model_cfg.T1 - 1]) is not None
    with pytest.raises(AndError, match="frame times must increase"):
        pred.add(frames[0])
    slow = LookOutPredictor(build_model(model_cfg), step_s=0.3)  # stream at 6.7 Hz: gaps
    for f in frames[::3][: model_cfg.T1 - 1]:
        assert slow.push(f) is None


def _walk(hz: float, n: int, jitter_ns: int = 0):
    """``n`` frames at ``hz`` of a straight walk along world +X (Z up), 16 x 16 px."""
    rng = np.random.default_rng(0)
    K = np.array([[10.0, 0, 7.5], [0, 10.0, 7.5], [0, 0, 1]])
    R = np.array([[0.0, 0, 1], [-1, 0, 0], [0, -1, 0]])  # camera Z along X, Y down
    for i in range(n):
        P = np.eye(4)
        P[:3, :3], P[:3, 3] = R, [1.2 * i / hz, 0.0, 1.6]
        t = int(round(i * 1e9 / hz)) + int(rng.integers(-jitter_ns, jitter_ns + 1))
        yield Frame(t, rng.integers(0, 255, (16, 16, 3), dtype=np.uint8), K, P)


@pytest.mark.parametrize(("hz", "every"), [(20.0, 6), (30.0, 9), (10.0, 3), (15.0, None)])
def test_frames_at_the_clip_step_at_any_rate(hz, every):
    """0.3 s steps: every 6th frame at 20 Hz (5 ms jitter), 9th at 30 Hz, 3rd at 10 Hz;
    none at 15 Hz (4 or 5 frames are 11 % off the step), as the dataset's clip timing."""
    _, model_cfg = load(None, TINY)
    pred = LookOutPredictor(build_model(model_cfg), step_s=0.3)
    frames = list(_walk(hz, 40, jitter_ns=5_000_000 if hz == 20.0 else 0))
    for f in frames:
        pred.add(f)
    x = pred.inputs(normalize=False)
    if every is None:
        assert x is None
        return
    T1 = model_cfg.T1
    want = [frames[len(frames) - 1 - every * k].t_ns for k in range(T1 - 1, -1, -1)]
    assert x["t_ns"].tolist() == want
    # The walk is straight along the heading: past positions on canonical -Z at 1.2 m/s.
    z = x["past_poses"][:, 2, 3].numpy()
    # float32 poses within 3.3 m (one float32 step: 2.4e-7): 1e-5 is 40 of them
    np.testing.assert_allclose(z, -1.2 * every / hz * np.arange(T1 - 1, -1, -1), atol=1e-5)


@pytest.mark.parametrize("push", [False, True])
def test_predictions_equal_the_evaluator_on_the_same_clip(train_dataset, tiny_run, push):
    """The run's model through the stream and through the evaluator's ModelPredictor; with
    ``push`` every frame is predicted on arrival, so each frame's backbone features are
    computed once and reused by later clips."""
    from and_dataset.lookout.deploy.model_predictor import ModelPredictor
    from and_dataset.lookout.deploy.run_predictor import load_run
    from and_dataset.lookout.evaluate.evaluation import EvalSet

    model = load_run(tiny_run).model
    evalset = EvalSet(train_dataset, "train")
    i = len(evalset) // 2
    clip = evalset.clip(i)
    want = ModelPredictor(model, evalset, allow_unblurred=True).predict([clip])[0]
    pred = LookOutPredictor.from_run(tiny_run, step_s=clip_step_s(train_dataset))
    ing = read_ingested(train_dataset.parent / "work1" / "synth_seed1")
    _stream_until(pred, ing, int(clip.t_past_ns[-1]), jpeg=True, push=push)
    got = pred.predict()
    np.testing.assert_array_equal(got.future_t_ns, clip.t_future_ns)
    _assert_reordered(got.canon_T_future, want)
    # world_T_canon is the clip's own (float64 poses, no model): float64 rounding only
    np.testing.assert_allclose(got.world_T_canon, clip.world_T_canon, atol=1e-6)
    _assert_reordered(got.world_T_future, clip.world_T_canon @ want)


def test_batched_stream_equals_one_prediction_per_frame(train_dataset, tiny_run):
    """``stream`` runs the model on several due clips at once: the same predictions, times
    and order as ``push`` frame by frame, and the evaluator's on every clip it shares."""
    from and_dataset.lookout.deploy.model_predictor import ModelPredictor
    from and_dataset.lookout.deploy.run_predictor import load_run
    from and_dataset.lookout.evaluate.evaluation import EvalSet

    step = clip_step_s(train_dataset)
    ing = read_ingested(train_dataset.parent / "work1" / "synth_seed1")
    one = LookOutPredictor.from_run(tiny_run, step_s=step)
    single = [p for f in frames_from_ingested(ing) if (p := one.push(f)) is not None]
    batched = list(
        LookOutPredictor.from_run(tiny_run, step_s=step).stream(
            frames_from_ingested(ing), batch_size=5
        )
    )
    assert len(single) == len(batched) > 10 and len(batched) % 5  # a last, partial batch
    for a, b in zip(single, batched, strict=True):
        assert a.t_ns == b.t_ns
        np.testing.assert_array_equal(a.past_t_ns, b.past_t_ns)
        _assert_reordered(b.canon_T_future, a.canon_T_future)
        # commands: differences of two future poses over the clip step (rates), or angles
        scale = 2 * max(1.0, float(np.abs(a.canon_T_future).max())) / step
        _assert_reordered(
            list(b.commands.as_dict().values()), list(a.commands.as_dict().values()), scale
        )
    evalset = EvalSet(train_dataset, "train")
    mine = [i for i in range(len(evalset)) if evalset.clip(i).recording_id == ing.name]
    clips = [evalset.clip(i) for i in mine]
    want = ModelPredictor(load_run(tiny_run).model, evalset, allow_unblurred=True).predict(clips)
    by_t = {p.t_ns: p for p in batched}
    for clip, w in zip(clips, want, strict=True):
        _assert_reordered(by_t[int(clip.t_past_ns[-1])].canon_T_future, w)
    with pytest.raises(AndError, match="batch_size must be at least 1"):
        next(one.stream([], batch_size=0))


def _pose(x: float, z: float, heading: float, pitch: float = 0.0) -> np.ndarray:
    """Canonical head pose at (x, head height 0, z) looking along heading / pitch."""
    view = np.array(
        [np.sin(heading) * np.cos(pitch), np.sin(pitch), np.cos(heading) * np.cos(pitch)]
    )
    right = np.array([-np.cos(heading), 0.0, np.sin(heading)])  # camera X (canonical X is left)
    down = np.cross(view, right)  # camera Y = Z x X
    T = np.eye(4)
    T[:3, :3] = np.stack([right, down, view], axis=1)
    T[:3, 3] = [x, 0.0, z]
    return T


def test_commands_of_a_straight_walk():
    """1.2 m/s straight ahead, head 10 degrees down: forward 1.2, no sideways, no turn."""
    dt = 0.3 * np.arange(1, 9)
    future = np.stack([_pose(0.0, 1.2 * t, 0.0, np.radians(-10)) for t in dt])
    c = velocity_commands(future, dt)
    assert c.forward_mps == pytest.approx(1.2, abs=1e-9)
    assert c.lateral_mps == pytest.approx(0.0, abs=1e-9)
    assert c.yaw_rate_radps == pytest.approx(0.0, abs=1e-9)
    assert c.head_yaw_rad == pytest.approx(0.0, abs=1e-9)
    assert c.head_pitch_rad == pytest.approx(np.radians(-10), abs=1e-9)


@pytest.mark.parametrize("omega", [0.5, -0.8])
def test_commands_of_a_constant_turn(omega):
    """1.2 m/s on a circle turning at omega rad/s (positive: left): the chord of the first
    step(s) gives forward R sin(w t) / t, lateral R (1 - cos(w t)) / t, yaw rate w."""
    v, dt = 1.2, 0.3 * np.arange(1, 9)
    R = v / omega  # signed radius: centre on the left (+X) for a left turn
    future = np.stack(
        [_pose(R * (1 - np.cos(omega * t)), R * np.sin(omega * t), omega * t) for t in dt]
    )
    for steps in (1, 3):
        t = dt[steps - 1]
        c = velocity_commands(future, dt, steps)
        assert c.yaw_rate_radps == pytest.approx(omega, abs=1e-9)
        assert c.forward_mps == pytest.approx(R * np.sin(omega * t) / t, abs=1e-9)
        assert c.lateral_mps == pytest.approx(R * (1 - np.cos(omega * t)) / t, abs=1e-9)
        assert np.sign(c.lateral_mps) == np.sign(omega)
        assert c.head_yaw_rad == pytest.approx(omega * t, abs=1e-9)
    with pytest.raises(AndError, match="command steps"):
        velocity_commands(future, dt, 9)


def test_predict_cli_writes_one_row_per_ready_frame(train_dataset, tiny_run, tmp_path):
    work = train_dataset.parent / "work1" / "synth_seed1"
    out = tmp_path / "pred.csv"
    args = ["predict", str(tiny_run), str(work), "--out", str(out)]
    r = CliRunner().invoke(main, args)
    assert r.exit_code == 0, r.output
    with out.open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    ing = read_ingested(work)
    t = ing.t_ns[ing.pose_valid]
    T1 = 4
    assert len(rows) == len(t) - (T1 - 1)  # every posed frame from the T1-th on (regular)
    assert [int(r["t_ns"]) for r in rows] == t[T1 - 1 :].tolist()
    first = rows[0]
    for k in ("forward_mps", "lateral_mps", "yaw_rate_radps", "head_yaw_rad", "head_pitch_rad"):
        assert np.isfinite(float(first[k]))
    assert int(first["f1_t_ns"]) - int(first["t_ns"]) == 150_000_000
    r = CliRunner().invoke(main, args)
    assert r.exit_code == 1 and "exists; use --overwrite" in r.output
    one = tmp_path / "one.csv"  # one clip per model call: the same numbers
    r = CliRunner().invoke(main, [*args[:-1], str(one), "--batch", "1", "--threads", "1"])
    assert r.exit_code == 0, r.output
    with one.open(newline="") as fh:
        ones = list(csv.DictReader(fh))
    assert [x["t_ns"] for x in ones] == [x["t_ns"] for x in rows]
    ints = [k for k in rows[0] if k.endswith("t_ns") or k == "frame_index"]
    assert [[x[k] for k in ints] for x in ones] == [[x[k] for k in ints] for x in rows]
    floats = [k for k in rows[0] if k not in ints]
    a = np.array([[float(x[k]) for k in floats] for x in ones])
    b = np.array([[float(x[k]) for k in floats] for x in rows])
    # Batch 1 against batch 8 (F32_REORDER above): each column may move by 2048 eps of its
    # largest value, plus 1e-6 for the two 6-decimal roundings (1e-12: reading them
    # back). Measured: 2.9e-5 on a yaw rate of 5.1 rad/s (5.7e-6, 48 eps) on an AMD EPYC;
    # below 2e-5 on an Intel Xeon. A clip mixed up with another moves by the column's scale.
    tol = 1e-6 + 1e-12 + F32_REORDER * np.abs(b).max(axis=0)
    worst = (np.abs(a - b) / tol).max(axis=0)
    assert (worst <= 1).all(), dict(zip(floats, worst.round(2), strict=True))
    r = CliRunner().invoke(main, [*args[:-1], str(one), "--overwrite", "--batch", "0"])
    assert r.exit_code == 2 and "'--batch': 0 is not in the range 1<=x<=4096" in r.output
    r = CliRunner().invoke(
        main, ["predict", str(tmp_path), str(work), "--out", str(tmp_path / "x.csv")]
    )
    assert r.exit_code == 1 and "not a run folder" in r.output
