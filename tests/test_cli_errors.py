"""Every command, given broken options or inputs: one line `error: ...` and exit 1 (exit 2
for click usage errors), never a traceback, checked before any work starts."""

from __future__ import annotations

import shutil

import pytest
from click.testing import CliRunner

from and_cli.build import main
from and_dataset.ingest.recording import IngestConfig, ingest_recording
from and_dataset.shards.writer import SegmentConfig, build_dataset
from and_dataset.sources.folder import open_synthetic_recording
from and_dataset.synthetic import SynthOptions, synthesize


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    """recs/walk (synthetic), work/walk (ingested, location plaza), ds (a dataset), and a
    few broken inputs."""
    tmp = tmp_path_factory.mktemp("errors")
    rec = synthesize(
        tmp / "recs",
        SynthOptions(seed=4, duration_s=7.0, image_size=64, frame_stride=6),
        name="walk",
        progress=False,
    ).path
    ingest_recording(
        open_synthetic_recording(rec, location="plaza"),
        tmp / "work",
        IngestConfig(width=64, height=64, focal=20.0),
        progress=False,
    )
    build_dataset(
        [tmp / "work" / "walk"], tmp / "ds", SegmentConfig(allow_unblurred=True), progress=False
    )
    (tmp / "empty").mkdir()
    (tmp / "m_columns.csv").write_text("folder,location,sity\nrecs/walk,plaza,x\n")
    (tmp / "m_keys.toml").write_text(
        '[[recording]]\nfolder = "recs/walk"\nlocation = "plaza"\nlocaton = "x"\n'
    )
    (tmp / "m_ok.toml").write_text('[[recording]]\nfolder = "recs/walk"\nlocation = "plaza"\n')
    (tmp / "m_bad.toml").write_text("[[recording]\nfolder = ")
    (tmp / "m_ext.txt").write_text("folder,location\n")
    (tmp / "short").mkdir()
    shutil.copytree(tmp / "work" / "walk", tmp / "short" / "walk")
    return tmp


CASES = [
    # ingest
    ("ingest --folder {recs}/walk --out {new} --jpeg-quality 0", 1, "--jpeg-quality"),
    ("ingest --folder {recs}/walk --out {new} --width 0", 1, "bad output camera"),
    ("ingest --folder {recs}/walk --out {new} --focal -1", 1, "bad output camera"),
    (
        "ingest --folder {recs}/walk --out {new} --width 100 --height 100 --focal 0.05",
        1,
        "focal length side/1000..side*1000 px",
    ),
    (
        "ingest --folder {recs}/walk --out {new} --width 100000 --height 100000",
        1,
        "sides 8..8192 px",
    ),
    ("ingest --folder {recs}/walk --out {new} --max-pose-gap-ms 0", 1, "--max-pose-gap-ms"),
    ("ingest --folder {recs}/walk --out {new} --voxel -1", 1, "--voxel"),
    (
        "ingest --folder {recs}/walk --out {new} --face-threshold 0.1",
        1,
        "--face-threshold needs --blur",
    ),
    ("ingest --folder {recs}/walk --out {new} --blur --face-threshold 1.5", 2, "0<x<=1"),
    ("ingest --folder {recs}/walk --out {new} --precision f32", 1, "--precision needs --blur"),
    ("run --manifest {tmp}/m_ok.toml --work {new} --out {new2} --precision f16", 2, "--precision"),
    (
        "run --manifest {tmp}/m_ok.toml --work {new} --out {new2} --face-threshold 0",
        2,
        "--face-threshold",
    ),
    ("ingest --folder {recs}/walk --out {new} --sor-neighbors -2", 1, "--sor-neighbors"),
    ("ingest --folder {recs}/walk --out {new} --workers 0", 2, "--workers"),
    ("ingest --folder {recs}/walk --out {new} --frame-workers 0", 2, "--frame-workers"),
    ("ingest --folder {tmp}/nothing --out {new}", 1, "not found"),
    ("ingest --folder {recs}/walk", 2, "Missing option '--out'"),
    ("ingest --folder {recs}/walk --manifest {tmp}/m_ok.toml --out {new}", 2, "give either"),
    ("ingest --folder {recs}/walk --out {new} --calibration x", 2, "Invalid value"),
    ("ingest --folder {recs}/walk --out {new} --width abc", 2, "is not a valid integer"),
    ("ingest --folder {recs}/walk --out {new} --split bogus", 2, "'bogus' is not one of 'train'"),
    ("ingest --manifest {tmp}/m_columns.csv --out {new}", 1, "unknown column sity"),
    ("ingest --manifest {tmp}/m_keys.toml --out {new}", 1, "unknown key locaton"),
    ("ingest --manifest {tmp}/m_bad.toml --out {new}", 1, "invalid TOML"),
    ("ingest --manifest {tmp}/m_ext.txt --out {new}", 1, ".toml or .csv"),
    ("ingest --manifest {tmp}/none.toml --out {new}", 1, "manifest not found"),
    # segment
    ("segment {work} --out {new} --past 0", 1, "--past must be at least 1"),
    ("segment {work} --out {new} --future 0", 1, "--future must be at least 1"),
    ("segment {work} --out {new} --shard-mb 0", 1, "--shard-mb"),
    ("segment {work} --out {new} --heldout-fraction 1.5", 1, "--heldout-fraction"),
    ("segment {work} --out {new} --val-locations moon", 1, "unknown location moon (known: plaza)"),
    ("segment {work} --out {new} --test-locations x,plaza", 1, "unknown location x"),
    ("segment {work} --out {new} --val-locations plaza --test-locations plaza", 1, "both"),
    ("segment {ds} --out {new}", 1, "is an AND dataset"),
    ("segment {empty} --out {new}", 1, "no ingested recording"),
    ("segment {tmp}/nothing --out {new}", 1, "work folder not found"),
    (
        "segment {work} --out {new} --past 40 --future 40",
        1,
        "a clip of 80 frames 0.3 s apart needs 23.7 s (475 frames at 20.0 fps)",
    ),
    ("segment {work}", 2, "Missing option '--out'"),
    ("segment {work} --out {new} --step 0", 1, "--step must be positive, got 0"),
    ("segment {work} --out {new} --stride -0.3", 1, "--stride must be positive"),
    ("segment {work} --out {new} --step-tolerance 1.5", 1, "--step-tolerance must be below 1"),
    # work/walk holds every frame its folder lists, 0.3 s apart: 0.15 s steps fall between
    ("segment {work} --out {new} --step 0.15", 1, "dropped: time_gap 16); frames are missing"),
    ("ingest --folder {recs}/walk --out {new} --every -1", 1, "--every must be 0 or a clip"),
    # info, validate, export
    ("info {work}", 1, "not a complete AND dataset"),
    ("validate {tmp}/nothing", 1, "dataset folder not found"),
    ("export {work} --out {new} --embed-frames", 1, "not a complete AND dataset"),
    ("export {ds} --out {new}", 2, "--embed-frames"),
    # run
    (
        "run --manifest {tmp}/m_ok.toml --work {new} --out {new2} --test-locations moon",
        1,
        "unknown location moon (known: plaza)",
    ),
    (
        "run --manifest {tmp}/m_ok.toml --work {new} --out {new2} --blur-workers 0",
        2,
        "--blur-workers",
    ),
    (
        "run --manifest {tmp}/m_ok.toml --work {new} --out {new2} --frame-workers 0",
        2,
        "--frame-workers",
    ),
    ("run --manifest {tmp}/m_columns.csv --work {new} --out {new2}", 1, "unknown column sity"),
    ("run --manifest {tmp}/none.toml --work {new} --out {new2}", 1, "manifest not found"),
    # blur
    ("blur {work} --jpeg-quality 0", 1, "--jpeg-quality"),
    ("blur {work} --batch-size 0", 1, "--batch-size"),
    ("blur {work} --strength 5", 1, "strength"),
    ("blur {work} --box-scale 0.5", 1, "box scale"),
    ("blur {work} --workers 0", 2, "--workers"),
    ("blur {work} --threads -1", 1, "--threads"),
    ("blur {work} --working-size -1", 1, "--working-size"),
    ("blur {work} --face-threshold 2", 1, "--face-threshold"),
    ("blur {work} --nms-iou 0", 1, "--nms-iou"),
    ("blur {tmp}/nothing", 1, "not found"),
    ("blur {ds}", 1, "is an AND dataset"),
    ("blur", 1, "give either WORK"),
    ("blur {work} --backend egoblur", 1, "--face-model"),
    ("blur-vrs {tmp}/none.vrs {new}.vrs", 1, "VRS file not found"),
    # synth, demo
    ("synth --out {new} --size 5000", 1, "image size"),
    ("synth --out {new} --duration 0", 1, "duration"),
    ("synth --out {new} --workers 0", 2, "workers"),
    ("synth --out {new} --antialias 9", 1, "antialias"),
    ("synth --out {new} --name .x", 1, "bad recording name"),
    ("demo --out {new} --duration 0", 2, "--duration"),
    ("demo --out {new} --workers 0", 2, "--workers"),
]


@pytest.mark.parametrize(("line", "code", "needle"), CASES, ids=[c[0][:60] for c in CASES])
def test_broken_input_gives_one_line_and_no_traceback(site, tmp_path, line, code, needle):
    paths = {
        "tmp": site,
        "recs": site / "recs",
        "work": site / "work",
        "ds": site / "ds",
        "empty": site / "empty",
        "new": tmp_path / "new",
        "new2": tmp_path / "new2",
    }
    args = line.format(**{k: str(v) for k, v in paths.items()}).split()
    r = CliRunner().invoke(main, [*args, "--quiet"] if args[0] in QUIET else args)
    assert isinstance(r.exception, SystemExit), r.exception
    assert "Traceback" not in r.output
    assert r.exit_code == code, r.output
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    if code == 1:
        assert len(lines) == 1 and lines[0].startswith("error: "), r.output
        assert needle in lines[0], lines[0]
        assert (
            not (tmp_path / "new").exists()
            or not any((tmp_path / "new").iterdir())
            or (
                args[0] == "ingest"  # the work folder's marker only
            )
        )
        assert not (tmp_path / "new2").exists()
    else:
        assert lines[-1].startswith("Error: ") and needle in r.output, r.output


QUIET = {"ingest", "segment", "export", "run", "synth", "demo"}
