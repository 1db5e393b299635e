"""Executors: per-item failures reported, the rest run; `run --executor ray` (each
recording's frames in ranges of Ray tasks) gives the same dataset and ingested bytes as
the local executor, and a range that fails fails its recording only."""

from __future__ import annotations

import re
import shutil
import sys

import pytest
from click.testing import CliRunner
from test_crash_safety import dataset_bytes
from test_frame_ranges import recording_bytes

from and_cli.build import main
from and_dataset.blur.records import read_blur_records
from and_dataset.core.errors import InputError
from and_dataset.core.executors import RAY_MISSING, LocalExecutor, RayExecutor, make_executor
from and_dataset.shards.reader import AndDataset
from and_dataset.synthetic import SynthOptions, synthesize


def _half(x: int) -> int:
    if x == 3:
        raise InputError("three is not allowed", f"item{x}")
    return x // 2


def _bug(x: int) -> int:
    raise ValueError("a bug, not a user error")


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    root = tmp_path_factory.mktemp("site")
    for seed in (1, 2):
        opts = SynthOptions(seed=seed, duration_s=7.0, image_size=128, frame_stride=6)
        synthesize(root / "recs", opts, name=f"walk{seed}", progress=False)
    (root / "m.toml").write_text(
        '[[recording]]\nfolder = "recs/walk1"\nlocation = "plaza"\n\n'
        '[[recording]]\nfolder = "recs/missing"\nlocation = "plaza"\n\n'
        '[[recording]]\nfolder = "recs/walk2"\nlocation = "station"\n'
    )
    return root


def _run(site, name: str, *extra: str):
    args = ["run", "--manifest", str(site / "m.toml"), "--work", str(site / f"{name}_work")]
    args += ["--out", str(site / f"{name}_ds"), "--test-locations", "station", "--quiet"]
    # --no-check: the missing recording then fails inside the executor's ingest task
    return CliRunner().invoke(main, [*args, "--frame-workers", "1", "--no-check", *extra])


def _check_failure_reported(r) -> None:
    assert r.exit_code == 1, r.output
    assert "missing: " in r.stderr and "recording folder not found" in r.stderr
    assert "left out of the dataset (1, see above): missing" in r.stderr
    assert "blurred   walk1" in r.stdout and "blurred   walk2" in r.stdout


def test_local_executor_keeps_order_and_reports_each_failure():
    with LocalExecutor() as ex:
        out = ex.map(_half, [2, 3, 8])
    assert [o.value for o in out] == [1, None, 4]
    assert [o.error for o in out] == [None, "item3: three is not allowed", None]
    with pytest.raises(ValueError, match="a bug"), LocalExecutor() as ex:
        ex.map(_bug, [1])


def test_ray_missing_is_one_line_with_the_install(site, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray now raises ImportError
    with pytest.raises(InputError, match="pip install 'and-toolkit\\[ray\\]'"):
        make_executor("ray")
    r = _run(site, "noray", "--executor", "ray")
    assert r.exit_code == 1 and r.stderr.strip() == f"error: {RAY_MISSING}"
    assert not (site / "noray_ds").exists() and not (site / "noray_work").exists()
    r = _run(site, "noray", "--ray-address", "auto")
    assert r.exit_code == 1 and "--ray-address needs --executor ray" in r.stderr


@pytest.fixture(scope="module")
def ray_instance():
    """One local Ray instance of 2 CPUs for this module's Ray tests."""
    try:
        import ray
    except ImportError as exc:
        pytest.skip(f"Ray cannot be imported ({exc}); pip install 'and-toolkit[ray]'")
    # this test module is not importable in Ray's workers: its functions go by value
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    ray.init(address="local", num_cpus=2, include_dashboard=False, configure_logging=False)
    yield ray
    ray.shutdown()


def test_ray_executor_gives_the_local_dataset_bytes(site, ray_instance):
    ray = ray_instance
    local = _run(site, "local")
    _check_failure_reported(local)
    with RayExecutor() as ex:  # uses the running instance, leaves it running
        out = ex.map(_half, [2, 3, 8])
        assert [o.value for o in out] == [1, None, 4]
        assert out[1].error == "item3: three is not allowed"
        with pytest.raises(ValueError, match="a bug"):
            ex.map(_bug, [1])
    assert ray.is_initialized()
    # ranges of 7 kept frames: each walk is 3 ranges or more, on 2 workers
    remote = _run(site, "ray", "--executor", "ray", "--range-frames", "7")
    # the separate blur stage as Ray tasks: every frame checked by the detector
    separate = _run(site, "ray_sep", "--executor", "ray", "--separate-blur")
    _check_failure_reported(remote)
    _check_failure_reported(separate)
    assert re.search(r"blurred   walk1: [1-9]\d* frames checked, 0 already", separate.stdout)
    sep, ref_ds = AndDataset(site / "ray_sep_ds"), AndDataset(site / "local_ds")
    assert sep.info["privacy"]["unblurred_frames"] == 0
    assert sep.info["counts"]["clips"] == ref_ds.info["counts"]["clips"]
    ours, ref = dataset_bytes(site / "ray_ds"), dataset_bytes(site / "local_ds")
    assert sorted(ours) == sorted(ref) and any(k.endswith(".parquet") for k in ours)
    assert [k for k in ours if ours[k] != ref[k]] == []
    for name in ("walk1", "walk2"):  # the ingested recordings, fused blur log included
        ours = recording_bytes(site / "ray_work" / name)
        ref = recording_bytes(site / "local_work" / name)
        assert sorted(ours) == sorted(ref) and "blur/log.jsonl" in ours
        assert len([k for k in ours if k.startswith("frames/")]) > 2 * 7
        assert [k for k in ours if ours[k] != ref[k]] == []


def test_a_failing_range_on_ray_fails_its_recording_only(site, ray_instance, tmp_path):
    bad = shutil.copytree(site / "recs" / "walk2", tmp_path / "walk3")
    corrupt = sorted((bad / "rgb").glob("*.jpg"))[10]
    corrupt.write_bytes(corrupt.read_bytes()[:200])  # truncated: cannot be decoded
    (tmp_path / "m.toml").write_text(
        "".join(
            f'[[recording]]\nfolder = "{folder}"\nlocation = "{where}"\n\n'
            for folder, where in [
                (site / "recs" / "walk1", "plaza"),
                (bad, "park"),
                (site / "recs" / "walk2", "station"),
            ]
        )
    )
    r = _run(tmp_path, "bad", "--executor", "ray", "--range-frames", "7")
    assert r.exit_code == 1, r.output
    errors = [line for line in r.stderr.splitlines() if line.startswith("error: ")]
    assert len(errors) == 1 and errors[0].startswith("error: walk3 frames ")
    assert f"{corrupt}: frame image cannot be decoded" in errors[0]
    assert "left out of the dataset (1, see above): walk3" in r.stderr
    work = tmp_path / "bad_work"  # nothing of walk3, not even its build folder
    assert sorted(p.name for p in work.iterdir()) == [".and-work.json", "walk1", "walk2"]
    ours = dataset_bytes(tmp_path / "bad_ds")
    assert ours == dataset_bytes(site / "local_ds")  # the two others, as without walk3


@pytest.mark.parametrize("blur", ["--fused-blur", "--separate-blur"])
def test_run_blurs_at_the_face_threshold_given(site, blur):
    """``run --face-threshold`` reaches the detector in both blur paths: every blur record of
    every recording says the threshold it ran at, and the lower threshold boxes at least
    as many faces as the default (a lower score threshold only adds boxes)."""
    name = f"thr{blur.strip('-')[:5]}"
    r = _run(site, name, blur, "--face-threshold", "0.05")
    assert r.exit_code == 1 and "left out of the dataset (1, see above): missing" in r.stderr
    default = _run(site, f"{name}_default", blur)
    assert default.exit_code == 1
    for walk in ("walk1", "walk2"):
        low = read_blur_records(site / f"{name}_work" / walk)
        high = read_blur_records(site / f"{name}_default_work" / walk)
        assert low and {rec.thresholds["face"] for rec in low.values()} == {0.05}
        assert {rec.thresholds["face"] for rec in high.values()} == {0.2}
        assert sorted(low) == sorted(high)
        assert all(low[i].n_boxes >= high[i].n_boxes for i in low)


@pytest.mark.parametrize("blur", ["--fused-blur", "--separate-blur"])
def test_run_no_zoom_check_reaches_the_detector(site, blur):
    """``run --no-zoom-check``: the blur summary of every recording names a detector
    without the zoom check, in both blur paths."""
    import json

    from and_dataset.blur.records import summary_path

    name = f"nozoom{blur.strip('-')[:5]}"
    r = _run(site, name, blur, "--no-zoom-check")
    assert r.exit_code == 1 and "left out of the dataset (1, see above): missing" in r.stderr
    for walk in ("walk1", "walk2"):
        detector = json.loads(summary_path(site / f"{name}_work" / walk).read_text())
        assert detector["this_run"]["detector"]["zoom_check"] is None


@pytest.mark.parametrize("blur", ["--fused-blur", "--separate-blur"])
def test_run_precision_reaches_the_detector(site, blur):
    """``run --precision f32``: the blur summary of every recording names a float32
    detector, in both blur paths (the same boxes on every CPU)."""
    import json

    from and_dataset.blur.records import summary_path

    name = f"f32{blur.strip('-')[:5]}"
    r = _run(site, name, blur, "--precision", "f32")
    assert r.exit_code == 1 and "left out of the dataset (1, see above): missing" in r.stderr
    for walk in ("walk1", "walk2"):
        summary = json.loads(summary_path(site / f"{name}_work" / walk).read_text())
        assert summary["this_run"]["detector"]["runtime"].endswith(" cpu f32")
