"""Bad input: one clear line naming the file, non-zero exit, nothing that looks complete."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from click.testing import CliRunner

from and_cli.build import main
from and_dataset.core.atomic import WORK_MARKER
from and_dataset.ingest.ingested import is_complete
from conftest import write_retimed_mps


def run(*args):
    result = CliRunner().invoke(main, ["ingest", "--quiet", *map(str, args)])
    return result.exit_code, result.stdout, result.stderr


def assert_one_line_error(code, stderr, *needles):
    assert code == 1, stderr
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, stderr
    assert lines[0].startswith("error: ")
    for needle in needles:
        assert needle in lines[0], lines[0]


def assert_nothing_complete(out: Path):
    if out.exists():
        assert not any(is_complete(p) for p in out.iterdir()), list(out.iterdir())
        assert not any(p.name.endswith(".partial") for p in out.iterdir())


@pytest.fixture()
def mps_dir(tmp_path, aea_vrs):
    return write_retimed_mps(aea_vrs, tmp_path / "mps")[0]


def test_missing_vrs(tmp_path, mps_dir):
    code, _, err = run(tmp_path / "nope.vrs", mps_dir, "--out", tmp_path / "work")
    assert_one_line_error(code, err, "nope.vrs", "not found")
    assert_nothing_complete(tmp_path / "work")


def test_truncated_vrs(tmp_path, aea_vrs, mps_dir):
    cut = tmp_path / "cut.vrs"
    cut.write_bytes(aea_vrs.read_bytes()[:1_000_000])
    code, _, err = run(cut, mps_dir, "--out", tmp_path / "work")
    assert_one_line_error(code, err, "cut.vrs", "truncated")
    assert_nothing_complete(tmp_path / "work")


def test_garbage_vrs(tmp_path, mps_dir):
    bad = tmp_path / "bad.vrs"
    bad.write_bytes(b"not a vrs file at all")
    code, _, err = run(bad, mps_dir, "--out", tmp_path / "work")
    assert_one_line_error(code, err, "bad.vrs", "not a readable VRS")


def test_vrs_without_rgb_stream(tmp_path, aea_vrs, mps_dir, monkeypatch):
    """No VRS writer is available here to drop a stream from a fixture, so the check is
    exercised by asking for a stream id the fixture does not hold."""
    from and_dataset.sources import vrs_mps

    monkeypatch.setattr(vrs_mps, "RGB_STREAM", "214-9")
    code, _, err = run(aea_vrs, mps_dir, "--out", tmp_path / "work")
    assert_one_line_error(code, err, "aea_recording.vrs", "no RGB stream 214-9", "1201-1")


def test_missing_trajectory(tmp_path, aea_vrs, mps_dir):
    (mps_dir / "slam" / "closed_loop_trajectory.csv").unlink()
    code, _, err = run(aea_vrs, mps_dir, "--out", tmp_path / "work")
    assert_one_line_error(code, err, str(mps_dir), "closed_loop_trajectory.csv")


def test_missing_points(tmp_path, aea_vrs, mps_dir):
    (mps_dir / "slam" / "global_points.csv.gz").unlink()
    code, _, err = run(aea_vrs, mps_dir, "--out", tmp_path / "work")
    assert_one_line_error(code, err, str(mps_dir), "semidense_points.csv.gz")


def test_trajectory_not_overlapping(tmp_path, aea_vrs):
    mps_dir, _ = write_retimed_mps(aea_vrs, tmp_path / "mps", lead_s=100.0)
    code, _, err = run(aea_vrs, mps_dir, "--out", tmp_path / "work")
    assert_one_line_error(code, err, "closed_loop_trajectory.csv", "does not overlap")
    assert_nothing_complete(tmp_path / "work")


def test_nan_rows(tmp_path, aea_vrs, mps_dir):
    csv_path = mps_dir / "slam" / "closed_loop_trajectory.csv"
    lines = csv_path.read_text().splitlines()
    cells = lines[40].split(",")
    cells[3] = "nan"
    lines[40] = ",".join(cells)
    csv_path.write_text("\n".join(lines) + "\n")
    code, _, err = run(aea_vrs, mps_dir, "--out", tmp_path / "work")
    assert_one_line_error(code, err, "closed_loop_trajectory.csv", "tx_world_device")


def test_unwritable_output(tmp_path, aea_vrs, mps_dir):
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    code, _, err = run(aea_vrs, mps_dir, "--out", blocker / "work")
    assert_one_line_error(code, err, "a_file", "is a file, not a folder")


def test_failure_mid_ingest_leaves_nothing(tmp_path, aea_vrs, mps_dir, monkeypatch):
    from and_dataset.core.errors import InputError
    from and_dataset.sources import vrs_mps

    real = vrs_mps.VrsFrames.decode

    def flaky(self, index, **decoding):
        if index == 6:  # the second frame the default --every 0.3 (s) keeps at 20 fps
            raise InputError(f"RGB frame {index} cannot be decoded", self.path)
        return real(self, index, **decoding)

    monkeypatch.setattr(vrs_mps.VrsFrames, "decode", flaky)
    code, _, err = run(aea_vrs, mps_dir, "--out", tmp_path / "work")
    assert_one_line_error(code, err, "frame 6")
    # Nothing but the marker that makes it a work folder.
    assert [p.name for p in (tmp_path / "work").iterdir()] == [WORK_MARKER]


def both_fixtures(tmp_path, aea_vrs):
    """The two fixture VRS files, each with its re-timed MPS folder."""
    timecode = next(p for p in aea_vrs.parent.glob("timecode*.vrs"))
    mps_a, _ = write_retimed_mps(aea_vrs, tmp_path / "mps_a")
    mps_t, _ = write_retimed_mps(timecode, tmp_path / "mps_t")
    return timecode, mps_a, mps_t


def test_manifest_run_carries_on_and_summarises(tmp_path, aea_vrs):
    timecode, mps_a, _ = both_fixtures(tmp_path, aea_vrs)
    manifest = tmp_path / "recordings.toml"
    manifest.write_text(
        f'[[recording]]\nvrs = "{aea_vrs}"\nmps = "{mps_a}"\nlocation = "home"\n\n'
        f'[[recording]]\nvrs = "missing.vrs"\nmps = "{mps_a}"\nlocation = "home"\n\n'
        f'[[recording]]\nvrs = "{timecode}"\nmps = "mps_t"\nlocation = "office"\nsplit = "val"\n'
    )
    code, out, err = run("--manifest", manifest, "--out", tmp_path / "work")
    assert code == 1
    assert "missing.vrs: VRS file not found" in err
    assert "summary: 2 of 3 recordings" in out and "failed: missing" in out
    assert err.count("VRS file not found") == 1
    assert is_complete(tmp_path / "work" / "aea_recording")
    assert is_complete(tmp_path / "work" / "timecode_calib")
    assert not (tmp_path / "work" / "missing").exists()

    # A rerun skips the complete ones and redoes an incomplete one.
    victim = tmp_path / "work" / "timecode_calib"
    manifest_json = json.loads((victim / "manifest.json").read_text())
    (victim / "manifest.json").write_text(json.dumps({**manifest_json, "complete": False}))
    code, out, _ = run("--manifest", manifest, "--out", tmp_path / "work")
    assert "skipped   aea_recording" in out
    assert "ingested  timecode_calib" in out
    assert is_complete(victim)


def test_csv_manifest(tmp_path, aea_vrs):
    mps_a, _ = write_retimed_mps(aea_vrs, tmp_path / "mps_a")
    manifest = tmp_path / "recordings.csv"
    manifest.write_text(f"vrs,mps,location,split,name\n{aea_vrs},{mps_a},home,train,walk1\n")
    code, out, err = run("--manifest", manifest, "--out", tmp_path / "work", "--every", "0.2")
    assert code == 0, err
    from and_dataset import read_ingested

    rec = read_ingested(tmp_path / "work" / "walk1")
    assert rec.manifest["location"] == "home" and rec.manifest["split"] == "train"
    assert rec.frame_index.tolist() == [0, 4]


def test_rerun_with_other_parameters_is_refused(tmp_path, aea_vrs, mps_dir):
    assert run(aea_vrs, mps_dir, "--out", tmp_path / "w")[0] == 0
    code, _, err = run(aea_vrs, mps_dir, "--out", tmp_path / "w", "--every", "0.1")
    assert_one_line_error(code, err, "other parameters", "every_s 0.3 -> 0.1", "--overwrite")
    assert run(aea_vrs, mps_dir, "--out", tmp_path / "w", "--every", "0.1", "--overwrite")[0] == 0
    shutil.rmtree(tmp_path / "w")


def test_manifest_run_with_two_workers(tmp_path, aea_vrs):
    timecode, mps_a, mps_t = both_fixtures(tmp_path, aea_vrs)
    manifest = tmp_path / "recordings.csv"
    manifest.write_text(
        f"vrs,mps,location\n{aea_vrs},{mps_a},home\n{timecode},{mps_t},office\n"
        f"{tmp_path / 'gone.vrs'},{mps_a},home\n"
    )
    code, out, err = run("--manifest", manifest, "--out", tmp_path / "work", "--workers", "2")
    assert code == 1 and "gone.vrs: VRS file not found" in err
    assert "summary: 2 of 3 recordings" in out, err
    assert is_complete(tmp_path / "work" / "aea_recording")
    assert is_complete(tmp_path / "work" / "timecode_calib")
