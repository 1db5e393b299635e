"""Clip timing in seconds: recordings at 20, 30 and 10 fps give the same 4.5 s clips
(steps of 6, 9 and 3 frames); a 15 fps recording cannot make 0.3 s steps and is refused."""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from and_cli.build import main
from and_dataset import read_ingested
from and_dataset.clips.segment import ClipConfig
from and_dataset.core.errors import InputError
from and_dataset.ingest.recording import IngestConfig, ingest_recording
from and_dataset.shards.reader import AndDataset, fixed_to_numpy
from and_dataset.shards.writer import SegmentConfig, build_dataset
from and_dataset.sources.folder import open_synthetic_recording
from and_dataset.sources.timing import measure_fps, step_frames
from and_dataset.synthetic import SynthOptions, synthesize

SMALL = dict(width=64, height=64, focal=19.0)
SIZE = ["--width", "64", "--height", "64", "--focal", "19"]


@pytest.fixture(scope="module")
def recordings(tmp_path_factory):
    """5.2 s rendered at every frame of a 20, 30, 10 and 15 fps stream (64 px)."""
    tmp = tmp_path_factory.mktemp("rates")
    out = {}
    for fps in (20, 30, 10, 15):
        opts = SynthOptions(seed=4, duration_s=5.2, image_size=64, fps=float(fps))
        out[fps] = synthesize(tmp / f"r{fps}", opts, name=f"walk{fps}", progress=False).path
    return out


@pytest.mark.parametrize("fps, step", [(20, 6), (30, 9), (10, 3)])
def test_every_rate_gives_4_5_s_clips(recordings, tmp_path, fps, step):
    rec = open_synthetic_recording(recordings[fps])
    n = len(rec.frames)
    assert n == int(5.2 * fps)
    # Ingest keeps only the frames of the 0.3 s step, chosen from the measured rate.
    res = ingest_recording(rec, tmp_path / "work", IngestConfig(every_s=0.3, **SMALL), False)
    ing = read_ingested(res.path)
    assert ing.frame_index.tolist() == list(range(0, n, step))
    summary = build_dataset(
        [res.path], tmp_path / "ds", SegmentConfig(allow_unblurred=True), progress=False
    )
    starts = list(range(0, n - 15 * step, step))  # a clip spans 15 steps + 1 frames
    assert summary.clips == {"train": len(starts)} and len(starts) >= 2
    ds = AndDataset(tmp_path / "ds")
    clips = ds.clips()
    idx = fixed_to_numpy(clips["frame_indices"], (16,))
    assert idx.tolist() == [[s + k * step for k in range(16)] for s in starts]
    # The times come from the recording itself (frames.csv), not from the step.
    t = fixed_to_numpy(clips["t_ns"], (16,))
    np.testing.assert_allclose(np.diff(t, axis=1) / 1e9, 0.3, atol=1e-6)
    np.testing.assert_allclose((t[:, -1] - t[:, 0]) / 1e9, 4.5, atol=1e-6)
    meta = ds.recordings[f"walk{fps}"]
    assert meta["fps"] == pytest.approx(fps, rel=1e-6)
    assert meta["step_frames"] == step == meta["stride_frames"]


def test_15_fps_cannot_make_a_0_3_s_step(recordings, tmp_path):
    rec = open_synthetic_recording(recordings[15])
    with pytest.raises(InputError, match=r"frame rate 15\.00 fps cannot make a frame step"):
        ingest_recording(rec, tmp_path / "thin", IngestConfig(every_s=0.3, **SMALL), False)
    assert not (tmp_path / "thin" / "walk15").exists()
    # Every frame can be ingested, but segment refuses the recording, naming it and its rate.
    res = ingest_recording(rec, tmp_path / "work", IngestConfig(**SMALL), progress=False)
    args = ["segment", str(res.path), "--out", str(tmp_path / "ds"), "--allow-unblurred"]
    r = CliRunner().invoke(main, [*args, "--quiet"])
    assert r.exit_code == 1 and r.stderr.count("\n") == 1
    assert r.stderr == (
        f"error: {res.path}: frame rate 15.00 fps cannot make a clip step of 0.3 s within "
        "10% (4 frames take 0.267 s or 5 frames take 0.333 s)\n"
    )
    assert not (tmp_path / "ds").exists()
    # A step it can make: 0.2 s = 3 frames.
    cfg = SegmentConfig(clip=ClipConfig(step_s=0.2, stride_s=0.2), allow_unblurred=True)
    s = build_dataset([res.path], tmp_path / "ds2", cfg, progress=False)
    assert s.clips["train"] >= 1


@pytest.mark.parametrize("shift_s", [0.1, -0.1])
def test_time_gaps_are_checked_against_the_step(recordings, tmp_path, shift_s):
    """Stored times moved by 0.1 s from stream frame 96 on, as two dropped frames (a 0.4 s
    step) or a clock jump back (0.2 s) would: both are off the 0.3 s step by more than 10 %."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    rec = open_synthetic_recording(recordings[20])
    cfg = IngestConfig(every_s=0.3, **SMALL)
    work = ingest_recording(rec, tmp_path / "work", cfg, progress=False).path
    frames = pq.read_table(work / "frames.parquet")
    t = frames["t_ns"].to_numpy().copy()
    assert frames["frame_index"][16].as_py() == 96
    t[16:] += int(shift_s * 1e9)
    frames = frames.set_column(frames.schema.get_field_index("t_ns"), "t_ns", pa.array(t))
    pq.write_table(frames, work / "frames.parquet")
    s = build_dataset([work], tmp_path / "ds", SegmentConfig(allow_unblurred=True), False)
    # Clips start at 0, 6, 12 (frames 0-90, 6-96, 12-102): the last two span the bad step.
    assert s.clips == {"train": 1} and s.drops == {"time_gap": 2}


def test_step_frames_and_tolerance():
    assert [step_frames(f, 0.3).frames for f in (20, 30, 10, 24, 60)] == [6, 9, 3, 7, 18]
    assert step_frames(24, 0.3).seconds == pytest.approx(7 / 24)  # 2.8 % short
    for fps in (15, 5):  # 4 or 5 frames: 11 % off; 1 or 2 frames: 33 % off
        with pytest.raises(InputError, match=f"{fps}.00 fps cannot make a clip step"):
            step_frames(fps, 0.3)
    assert step_frames(15, 0.3, tolerance=0.12).frames == 4  # round(4.5) = 4: 0.267 s
    t = np.arange(0, 30) * 33_333_333 + 7
    assert measure_fps(t[::3], np.arange(0, 30, 3)) == pytest.approx(30.0, rel=1e-6)
    with pytest.raises(InputError, match="at least 2 frames"):
        measure_fps(t[:1], np.arange(1))


def test_ingest_and_run_share_the_every_default():
    from and_cli.ingest_cmd import ingest
    from and_cli.run_cmd import run

    def default(cmd):
        return next(p.default for p in cmd.params if p.name == "every_s")

    assert default(ingest) == default(run) == ClipConfig().step_s == 0.3
    assert "Default 0.3 s" in CliRunner().invoke(main, ["ingest", "--help"]).stdout
    assert "Default 0.3 s" in CliRunner().invoke(main, ["run", "--help"]).stdout


def test_recordings_json_names_the_rate(recordings, tmp_path):
    res = ingest_recording(
        open_synthetic_recording(recordings[30]), tmp_path / "w", IngestConfig(**SMALL), False
    )
    build_dataset([res.path], tmp_path / "ds", SegmentConfig(allow_unblurred=True), False)
    meta = json.loads((tmp_path / "ds" / "meta" / "recordings.json").read_text())
    assert meta["walk30"]["fps"] == pytest.approx(30.0, rel=1e-6)
    info = json.loads((tmp_path / "ds" / "meta" / "info.json").read_text())
    assert info["clip"]["step_s"] == 0.3 and info["clip"]["span_s"] == pytest.approx(4.5)


@pytest.mark.parametrize("every", ["0.3", "0"])
def test_a_frame_missing_from_the_stream_is_a_time_gap(recordings, tmp_path, every):
    """A folder recording's frames.csv may skip a frame: the clips over it are dropped as
    a gap in time (re-ingesting cannot bring it back), not as a frame ingest left out."""
    import shutil

    src = tmp_path / "walk20"
    shutil.copytree(recordings[20], src)
    csv = src / "rgb" / "frames.csv"
    lines = csv.read_text().splitlines(keepends=True)
    assert lines[31].startswith("30,")  # stream index 30: in every clip (starts 0, 6, 12)
    csv.write_text("".join(lines[:31] + lines[32:]))
    (src / "rgb" / "000030.jpg").unlink()
    work = tmp_path / "work"
    args = ["ingest", "--folder", str(src), "--location", "x", "--out", str(work)]
    r = CliRunner().invoke(main, [*args, "--every", every, "--quiet", *SIZE])
    assert r.exit_code == 0, r.output
    segment = ["segment", str(work), "--allow-unblurred", "--quiet", "--out"]
    r = CliRunner().invoke(main, [*segment, str(tmp_path / "ds")])
    assert (r.exit_code, r.stderr) == (
        1,
        f"error: {work}: no clip survives (dropped: time_gap 3); frames are missing from the "
        "recordings' streams (gaps in time)\n",
    )
    # Clips 0.15 s apart need frames --every 0.3 did not keep: that stays frame_not_ingested.
    r = CliRunner().invoke(main, [*segment, str(tmp_path / "ds2"), "--step", "0.15"])
    if every == "0":
        assert r.exit_code == 0 and "dropped: time_gap 6 ->" in r.output, r.output  # 0-30
    else:
        assert r.exit_code == 1 and "time_gap" not in r.stderr, r.stderr
        assert r.stderr.startswith(f"error: {work}: no clip survives (dropped: frame_not_ingested ")
        assert "frames the clips need were not ingested: ingest with --every" in r.stderr
