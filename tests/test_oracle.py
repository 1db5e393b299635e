"""The re-simulated oracle (``and-train eval --methods oracle``) and the walker calibration
bench: a replayed walk is the world's walk, a resumed walk is the same walk when its draws
are the same, and the bench's baseline numbers are those of ``and-train eval``."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from and_cli.train import main as train_main
from and_dataset.lookout.evaluate.oracle import median_future
from and_dataset.lookout.train.pipeline import Location, SynthDatasetConfig, build_synthetic_dataset
from and_dataset.synthetic.behaviour import simulate
from and_dataset.synthetic.options import SynthOptions
from and_dataset.synthetic.presets import with_preset
from and_dataset.synthetic.resimulate import Resimulator, options_from_json
from and_dataset.synthetic.world import build_world

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))

import walker_calibration  # noqa: E402


def _opts(seed: int = 3, duration_s: float = 14.0) -> SynthOptions:
    return with_preset(SynthOptions(seed=seed, duration_s=duration_s, image_size=32), "sight")


@pytest.fixture(scope="module")
def resim() -> tuple[Resimulator, object]:
    opts = _opts()
    return Resimulator.from_options(opts), build_world(opts)


def test_replayed_walk_is_the_worlds_walk(resim):
    r, world = resim
    assert np.array_equal(r.log["x"][: len(world.walk.sim_t_s)], world.walk.body_xy[:, 0])
    poses = r.world_T_device(world.walk.t_s)
    assert np.array_equal(poses, world.walk.world_T_device(world.device_T_cpf))


def test_resumed_walk_with_the_same_draws_is_the_same_walk(resim):
    r, _ = resim
    s = r.setup
    duration = float((s.traj_t_ns[-1] - s.t0_ns) * 1e-9)
    for i in (21, 140, 233):
        state = r.states[i]
        rng = np.random.default_rng()
        rng.bit_generator.state = state["rng_state"]
        log = simulate(
            s.scene,
            s.route,
            r.opts.walker,
            s.speed,
            duration,
            rng,
            resume=(state, r.log),
            fresh=False,
        )
        for key, column in r.log.items():
            assert np.array_equal(log[key], column), (i, key)


def test_fresh_draws_change_the_head_not_the_start(resim):
    r, _ = resim
    t_now = 6.0
    t_future = t_now + 0.3 * np.arange(1, 9)
    a = r.futures(t_now, t_future, 8, np.random.default_rng(1))
    b = r.futures(t_now, t_future, 8, np.random.default_rng(1))
    assert np.array_equal(a, b)  # seeded: the oracle row is reproducible
    truth = r.world_T_device(t_future)
    err = np.abs(a[..., :3, 3] - truth[None, :, :3, 3]).sum(-1)  # K, T2
    # the state at t_now is the truth's: 0.3 s on, the futures are within a few cm of it
    assert err[:, 0].max() < 0.03
    # the draws are fresh: the samples' head directions differ later on
    yaw = np.arctan2(a[:, -1, 1, 2], a[:, -1, 0, 2])
    assert np.ptp(yaw) > np.radians(0.5)


def test_median_future_is_numpys_median_and_a_sample_rotation():
    rng = np.random.default_rng(0)
    from scipy.spatial.transform import Rotation

    K, T2 = 7, 3
    f = np.tile(np.eye(4), (K, T2, 1, 1))
    f[..., :3, 3] = rng.normal(size=(K, T2, 3))
    f[..., :3, :3] = (
        Rotation.from_rotvec(rng.normal(scale=0.2, size=(K * T2, 3)))
        .as_matrix()
        .reshape(K, T2, 3, 3)
    )
    med = median_future(f)
    assert np.array_equal(med[:, :3, 3], np.median(f[..., :3, 3], axis=0))
    for t in range(T2):
        assert any(np.array_equal(med[t, :3, :3], f[k, t, :3, :3]) for k in range(K))


def test_options_round_trip_through_json():
    opts = _opts(seed=9)
    assert options_from_json(json.loads(json.dumps(opts.to_json()))) == opts


@pytest.fixture(scope="module")
def small_bench(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("oracle_bench")
    cfg = SynthDatasetConfig(
        locations=(Location(1, 1.7), Location(2, 1.7)),
        duration_s=12.0,
        render_px=32,
        frame_px=32,
        focal_px=9.375,
        length_m=30.0,
        preset="sight",
        n_test=1,
    )
    build_synthetic_dataset(cfg, out, say=lambda *a: None)
    return out


def test_eval_oracle_row_and_calibration_bench_agree_with_eval(small_bench, tmp_path):
    out = tmp_path / "eval"
    argv = ["eval", "--data", str(small_bench / "dataset"), "--split", "test", "--out", str(out)]
    argv += ["--methods", "const_vel,lin_ext,oracle,gt", "--oracle-samples", "4", "--quiet"]
    argv += ["--people", f"synthetic:{small_bench / 'recordings'}"]
    res = CliRunner().invoke(train_main, argv)
    assert res.exit_code == 0, res.output
    assert "| Oracle (re-simulated) |" in res.output
    methods = json.loads((out / "results.json").read_text())["methods"]
    assert methods["oracle"]["L1_trans"] < 0.5 * methods["const_vel"]["L1_trans"]
    # the calibration bench, from the world alone, gives eval's numbers for the same street:
    # poses are stored as float32 (eps 1.2e-7) at up to ~30 m from the origin, and the
    # baselines extrapolate up to 8 steps: 1e-4 bounds the storage's effect
    world = build_world(
        options_from_json(
            json.loads(
                (
                    small_bench / "recordings" / "street_2" / "ground_truth" / "scene.json"
                ).read_text()
            )["options"]
        )
    )
    from and_dataset.clips.segment import ClipConfig

    poses, t_ns = walker_calibration.world_clips(world, ClipConfig())
    errs = walker_calibration.baseline_errors(poses, t_ns, 8)
    assert methods["const_vel"]["clips"] == len(poses)
    for name in ("const_vel", "lin_ext"):
        assert errs[name][0] == pytest.approx(methods[name]["L1_trans"], abs=1e-4)
        assert errs[name][1] == pytest.approx(methods[name]["L1_rot"], abs=1e-4)
    # and its classes of future are bench/error_breakdown.py's, read from eval's predictions
    import error_breakdown

    (tmp_path / "bench_eval").mkdir()
    (tmp_path / "bench_eval" / "baselines").symlink_to(out)
    table = error_breakdown.breakdown(tmp_path / "bench_eval")
    by_class = walker_calibration.class_errors(poses, t_ns, 8)
    assert {k: c["clips"] for k, c in by_class.items() if k != "all"} == {
        k: n for k, n in table["clips"].items() if n
    }
    for cls, c in by_class.items():
        for name in ("const_vel", "lin_ext"):
            row = table["rows"][name][cls]
            assert c["errors"][name][0] == pytest.approx(row["L1_trans"][0], abs=1e-4)
            assert c["errors"][name][1] == pytest.approx(row["L1_rot"][0], abs=1e-4)


def test_oracle_without_synthetic_recordings_is_a_clear_error(small_bench, tmp_path):
    argv = ["eval", "--data", str(small_bench / "dataset"), "--split", "test"]
    argv += ["--out", str(tmp_path / "e"), "--methods", "oracle", "--quiet"]
    res = CliRunner().invoke(train_main, argv)
    assert res.exit_code != 0
    assert "oracle:RECORDINGS_DIR or --people synthetic:RECORDINGS_DIR" in res.output
    assert not (tmp_path / "e").exists()


def test_calibration_bench_names_route_turns_the_cause_of_sharp_turns():
    from and_dataset.clips.segment import ClipConfig
    from and_dataset.synthetic.options import replace

    empty = {
        "scene__lane_walkers_per_100m": 0.0,
        "scene__crowd_per_100m2": 0.0,
        "scene__timed_crossers": 0.0,
        "scene__planters_per_100m": 0.0,
    }
    opts = with_preset(SynthOptions(seed=301, duration_s=60.0, image_size=32), "human-corners")
    world = build_world(replace(opts, **empty))
    poses, t_ns = walker_calibration.world_clips(world, ClipConfig())
    causes = walker_calibration.future_causes(world, t_ns, 8)
    # the heading of travel on the ground plane (canonical X, Z) from the last past step to
    # the end of the future: with nobody about and nothing in the lanes, only the route's
    # corners and U-turns turn the walker by more than 60 degrees
    xz = poses[:, 7:, :, 3][..., [0, 2]]
    a, b = xz[:, 1] - xz[:, 0], xz[:, -1] - xz[:, -2]
    cos = (a * b).sum(1) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1))
    sharp = cos < np.cos(np.radians(60))
    assert sharp.sum() >= 5
    assert set(causes[sharp]) == {"route turn"}
    assert not set(causes) & {"people", "obstacle detour"}
