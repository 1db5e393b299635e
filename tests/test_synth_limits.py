"""Limits of ``synth`` and ``demo`` checked before any work (processes, scene sizes, names,
points, the demo's walk), and a rerun that finds its recording damaged."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner
from test_release_import import make_session

from and_cli.build import main as and_build
from and_dataset.clips.segment import ClipConfig
from and_dataset.core.checks import name_problem
from and_dataset.core.errors import OutputError
from and_dataset.core.replaced import is_marked
from and_dataset.synthetic import SynthOptions, frames, presets, replace, synthesize
from and_dataset.synthetic.world import build_world
from conftest import deadline

TINY = ["--duration", "1", "--size", "32", "--quiet"]  # 20 frames: 3 chunks of 8


def _synth(out: Path, *args: str):
    return CliRunner().invoke(and_build, ["synth", "--out", str(out), *TINY, *args])


def test_render_starts_no_more_processes_than_chunks_of_frames(tmp_path, monkeypatch):
    started = []
    real = frames.ProcessPoolExecutor

    def pool(max_workers, **kw):
        started.append(max_workers)
        return real(max_workers, **kw)

    monkeypatch.setattr(frames, "ProcessPoolExecutor", pool)
    opts = SynthOptions(duration_s=1.0, image_size=32)
    result = synthesize(tmp_path, opts, workers=40, progress=False)
    assert started == [3]  # 20 frames, 8 a chunk
    assert len(list((result.path / "rgb").glob("*.jpg"))) == 20


@pytest.mark.parametrize(
    "cli, args",
    [
        ("and-build", ["synth", "--workers"]),
        ("and-build", ["demo", "--workers"]),
        ("and-train", ["demo", "--threads"]),
    ],  # and-train demo: render processes too
)
def test_process_counts_have_a_maximum(tmp_path, cli, args):
    from and_cli.train import main as and_train

    main = and_build if cli == "and-build" else and_train
    # An option checked after it fails too: without the maximum no work starts either.
    later = ["--steps", "0"] if cli == "and-train" else ["--seed", "-1"]
    res = CliRunner().invoke(main, [*args, "257", *later, "--out", str(tmp_path / "x")])
    assert res.exit_code == 2 and "1<=x<=256" in res.output, res.output
    assert not (tmp_path / "x").exists()


@pytest.mark.parametrize(
    "option, message",
    [
        ("--length 1e9", "length_m must be in [20, 2000] m"),
        ("--crowd 1e6", "crowd_per_100m2 must be in [0, 100]"),
        ("--planters 1e6", "planters_per_100m must be in [0, 100]"),
        ("--overhangs 1e6", "overhangs_per_100m must be in [0, 100]"),
        ("--lane-walkers 1e6", "lane_walkers_per_100m must be in [0, 100]"),
        ("--crowd 50 --length 1000", "would hold 4000 people"),
    ],
)
def test_scene_sizes_have_a_maximum_checked_before_any_work(tmp_path, option, message):
    t = time.perf_counter()
    with deadline(30):
        res = _synth(tmp_path / "s", *option.split())
    assert res.exit_code == 1 and message in res.output, res.output
    assert len(res.output.strip().splitlines()) == 1
    assert time.perf_counter() - t < 10 and not (tmp_path / "s" / "synth_seed0").exists()


def test_presets_and_their_longest_streets_stay_inside_the_maxima():
    for name in presets.PRESETS:
        opts = presets.with_preset(SynthOptions(), name)
        replace(opts, scene__length_m=2000.0)  # the sight street at 2 km: 2480 people


def test_names_are_at_most_200_utf8_bytes_and_valid_utf8():
    assert name_problem("é" * 100) is None  # 200 bytes
    assert "202 bytes" in name_problem("é" * 101)  # 101 characters, 202 bytes
    assert "not valid UTF-8" in name_problem(os.fsdecode(b"bad\xff"))


@pytest.mark.parametrize("name", ["x" * 300, os.fsdecode(b"bad\xff"), ""])
def test_synth_refuses_a_long_undecodable_or_empty_name_in_one_line(tmp_path, name):
    assert _synth(tmp_path).exit_code == 0  # OUT already holds a recording
    res = _synth(tmp_path, "--name", name)
    assert res.exit_code == 1 and "bad recording name" in res.output, res.output
    assert len(res.output.strip().splitlines()) == 1 and "Traceback" not in res.output
    assert sorted(p.name for p in tmp_path.iterdir() if not p.name.startswith(".")) == [
        "synth_seed0"
    ]


@pytest.mark.parametrize("name", ["x" * 250, os.fsdecode(b"Bad\xff_jan1")])
def test_import_release_names_a_session_whose_name_cannot_name_a_recording(tmp_path, name):
    make_session(tmp_path / "release", name=name)
    make_session(tmp_path / "release", name="Oval_feb3")
    res = CliRunner().invoke(
        and_build, ["import-release", str(tmp_path / "release"), "--out", str(tmp_path / "w")]
    )
    assert res.exit_code == 1
    assert "session name" in res.output and "unexpected" not in res.output, res.output
    assert (tmp_path / "w" / "Oval_feb3").is_dir()


def test_is_marked_turns_a_name_too_long_into_a_named_error(tmp_path):
    with pytest.raises(OutputError, match="cannot look into it"):
        is_marked(tmp_path / ("x" * 300))


def test_a_newline_in_the_name_is_refused_on_one_line(tmp_path):
    """Progress lines of later stages print the name as it is: it could forge lines."""
    res = _synth(tmp_path, "--name", "a\nb")
    assert res.exit_code != 0 and res.output.splitlines() == [res.output.strip()], res.output
    assert "a\\nb" in res.output and "holds a control or invisible character" in res.output
    assert list(tmp_path.iterdir()) == []


def test_demo_refuses_a_walk_too_short_for_one_clip_before_any_work(tmp_path):
    from and_dataset.run.demo import min_duration_s

    clip = ClipConfig()
    shortest = min_duration_s(clip)
    # Independently: the clip's 16 frames 0.3 s apart are stream frames 0..90 of 20 fps.
    for d, holds in ((shortest, True), (shortest - 0.01, False)):
        world = build_world(SynthOptions(duration_s=d, image_size=32, frame_stride=6))
        assert (int(world.frame_index[-1]) >= (clip.length - 1) * 6) is holds
    t = time.perf_counter()
    res = CliRunner().invoke(and_build, ["demo", "--out", str(tmp_path / "d"), "--duration", "4.5"])
    assert res.exit_code == 1 and "give at least 4.55 s" in res.output, res.output
    assert time.perf_counter() - t < 5 and not (tmp_path / "d").exists()


def test_points_per_second_above_one_a_pixel_is_refused(tmp_path):
    res = _synth(tmp_path, "--points-per-s", "1e12")
    assert res.exit_code == 1 and "at most 20480 at this size" in res.output, res.output
    assert not (tmp_path / "synth_seed0").exists()
    assert _synth(tmp_path, "--points-per-s", "20480").exit_code == 0  # the maximum itself


def test_frames_that_draw_fewer_points_than_asked_are_told(tmp_path):
    res = _synth(tmp_path, "--points-per-s", "15000")  # 750 a frame of a 32x32 fisheye
    assert res.exit_code == 0 and "note: 20 of 20 frames show fewer pixels" in res.output
    gt = tmp_path / "synth_seed0" / "ground_truth"
    inliers = pq.read_table(gt / "points.parquet").to_pandas()["outlier"].eq(False).sum()
    assert inliers < 0.5 * 15000  # what the note says: far fewer than asked
    assert json.loads((gt / "scene.json").read_text())["counts"]["frames_short_of_points"] == 20
    again = _synth(tmp_path, "--points-per-s", "15000")
    assert "skipped" in again.output and "note: 20 of 20" in again.output


def test_a_rerun_refuses_a_recording_whose_frame_was_deleted_or_emptied(tmp_path):
    rec = tmp_path / "synth_seed0"
    assert _synth(tmp_path).exit_code == 0
    (rec / "rgb" / "000006.jpg").unlink()
    res = _synth(tmp_path)
    assert res.exit_code == 1 and "rgb/000006.jpg is missing; use --overwrite" in res.output
    assert _synth(tmp_path, "--overwrite").exit_code == 0
    assert (rec / "rgb" / "000006.jpg").stat().st_size > 0
    (rec / "rgb" / "depth" / "000003.png").write_bytes(b"")
    res = _synth(tmp_path)
    assert res.exit_code == 1 and "rgb/depth/000003.png is empty" in res.output
    for f in (rec / "rgb" / "depth").iterdir():  # no depth at all: the documented choice
        f.unlink()
    (rec / "rgb" / "depth").rmdir()
    assert "skipped" in _synth(tmp_path).output
