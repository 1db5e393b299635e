"""`and-build check` passes only what the next stage reads: every VRS record (blur-vrs),
every listed frame file, the point cloud through ingest's reader; names printed escaped."""

from __future__ import annotations

import gzip
import shutil

import pytest
from click.testing import CliRunner

from and_cli.build import main
from and_dataset.core.errors import AndError
from and_dataset.ingest.check import CheckConfig, check_entry
from and_dataset.sources.manifest import RecordingEntry
from and_dataset.synthetic import SynthOptions, synthesize
from conftest import ARIA, VRS_FILES, _require, ingest_small, write_retimed_mps

POINTS = "mps/slam/semidense_points.csv.gz"


@pytest.fixture(scope="module")
def walk(tmp_path_factory):
    """A synthetic frame-folder recording (rgb/ + mps/), 40 frames of 32 px."""
    out = tmp_path_factory.mktemp("walk")
    opts = SynthOptions(seed=3, duration_s=2.0, image_size=32)
    return synthesize(out, opts, name="walk", progress=False).path


def _copy(walk, tmp_path, name="rec"):
    return shutil.copytree(walk, tmp_path / name)


def _findings(report):
    return {f.check: f for f in report.findings}


def _ingest_refusal(entry) -> str:
    """What ingest's own reading of the entry refuses, the check's oracle."""
    with pytest.raises(AndError) as exc:
        entry.open()
    return str(exc.value)


def _flipped(tmp_path, name="flip_mid.vrs"):
    """The Gen1 fixture with 2000 bytes in its middle inverted (the reviewer's file):
    blur-vrs refuses it, 2 records of streams 1202-2 and 231-1 unreadable, first #461."""
    data = bytearray(_require(VRS_FILES["aea"]).read_bytes())
    mid = len(data) // 2
    data[mid : mid + 2000] = bytes(b ^ 0xFF for b in data[mid : mid + 2000])
    path = tmp_path / name
    path.write_bytes(bytes(data))
    return path


def test_a_vrs_with_unreadable_records_fails_as_blur_vrs_counts_them(tmp_path, capfd):
    vrs = _flipped(tmp_path)
    r = CliRunner().invoke(main, ["check", str(vrs)])
    assert r.exit_code == 1, r.output
    row = next(ln for ln in r.stdout.splitlines() if ln.strip().startswith("vrs records"))
    assert "FAIL" in row
    assert "2 record(s) of stream(s) 1202-2, 231-1 cannot be read, the file is damaged" in row
    assert "(first: record #461 of 785, stream 1202-2 data at 86.578773 s)" in row
    assert "FAIL (left out by run)" in r.stdout
    # VRS's own log lines of the damaged records are caught, not printed above the table
    captured = capfd.readouterr()
    assert "RecordFileReader" not in captured.out + captured.err + r.output


@pytest.mark.parametrize(
    "vrs",
    [VRS_FILES["aea"], VRS_FILES["timecode"], ARIA / "gen2" / "gen2_unit.vrs"],
    ids=["aea", "timecode", "gen2"],
)
def test_every_record_of_the_fixtures_reads(vrs):
    report = check_entry(RecordingEntry("x", "", None, vrs=_require(vrs)), None)
    f = _findings(report)["vrs records"]
    assert f.result == "ok" and f.detail.endswith("records, every one readable"), f.detail


def _rewrite_points(rec, edit):
    path = rec / POINTS
    lines = gzip.decompress(path.read_bytes()).decode().splitlines()
    header = lines[0].split(",")
    rows = [ln.split(",") for ln in lines[1:]]
    edit(header, rows)
    text = "\n".join([lines[0], *(",".join(r) for r in rows)]) + "\n"
    path.write_bytes(gzip.compress(text.encode()))


def _nan_row(header, rows):
    rows[len(rows) // 2][header.index("py_world")] = "nan"


def _other_graph(header, rows):
    for r in rows:
        r[header.index("graph_uid")] = "another-graph"


@pytest.mark.parametrize("damage", ["garbage", "nan", "other graph"])
def test_a_cloud_ingest_refuses_fails_with_ingests_message(walk, tmp_path, damage):
    rec = _copy(walk, tmp_path)
    if damage == "garbage":
        (rec / POINTS).write_bytes(bytes(range(256)) * 12)
    else:
        _rewrite_points(rec, _nan_row if damage == "nan" else _other_graph)
    entry = RecordingEntry("rec", "x", None, folder=rec)
    report = check_entry(entry)
    f = _findings(report)["point cloud"]
    assert not report.passed and f.result == "FAIL"
    assert f.detail == _ingest_refusal(entry)


def test_run_leaves_the_cloud_to_its_ingest(walk, tmp_path):
    """``run``'s check (``read_points=False``) does not read the cloud its ingest reads
    next: a bad one passes here and is that recording's ingest error instead."""
    rec = _copy(walk, tmp_path)
    (rec / POINTS).write_bytes(bytes(range(256)) * 12)
    report = check_entry(
        RecordingEntry("rec", "x", None, folder=rec), CheckConfig(read_points=False)
    )
    assert report.passed and "point cloud" not in _findings(report)


def test_a_good_cloud_and_frames_pass(walk):
    report = check_entry(RecordingEntry("walk", "x", None, folder=walk))
    f = _findings(report)
    assert report.passed, report.reasons
    points = RecordingEntry("walk", "x", None, folder=walk).open().points  # ingest's read
    assert f["point cloud"].detail.startswith(f"{len(points.xyz_world)} points of graph")
    assert f["frame files"].detail.startswith("40 listed frame files")


def test_missing_empty_and_folder_frames_fail_naming_the_first_and_the_count(walk, tmp_path):
    rec = _copy(walk, tmp_path)
    (rec / "rgb" / "000003.jpg").write_bytes(b"")
    (rec / "rgb" / "000007.jpg").unlink()
    (rec / "rgb" / "000007.jpg").mkdir()
    (rec / "rgb" / "000009.jpg").unlink()
    entry = RecordingEntry("rec", "x", None, folder=rec)
    f = _findings(check_entry(entry))["frame files"]
    assert f.result == "FAIL"
    assert f.detail.startswith(f"{rec / 'rgb'}: frame file(s) missing, empty or not regular")
    assert "3 of the 40 frames frames.csv lists (first: frame 3: 000003.jpg is empty)" in f.detail
    (rec / "rgb" / "000000.jpg").unlink()  # a frame ingest reads: it refuses the folder
    f = _findings(check_entry(entry))["frame files"]
    assert "4 of the 40 frames" in f.detail and "first: frame 0: no 000000.jpg or .png" in f.detail
    with pytest.raises(AndError, match="frame 0 listed but its image file is missing"):
        ingest_small(rec, tmp_path)


def test_names_are_printed_escaped_in_the_header_and_summary(tmp_path):
    vrs = shutil.copy(_require(VRS_FILES["timecode"]), tmp_path / "a\nb\u202e.vrs")
    bad = _flipped(tmp_path, "c\nd.vrs")
    r = CliRunner().invoke(main, ["check", str(vrs), str(bad), "--no-health"])
    assert r.exit_code == 1, r.output
    lines = r.stdout.splitlines()
    assert not any(ln.startswith(("b", "d")) for ln in lines), r.stdout
    assert "\u202e" not in r.stdout
    assert lines[0].startswith("a\\nb\\u202e  (") and "a\\nb\\u202e.vrs" in lines[0]
    assert any(ln.startswith("c\\nd  (") for ln in lines)
    assert lines[-1] == "summary: 1 of 2 recordings pass; failed: c\\nd"


def test_a_folder_manifest_and_a_file_mps_are_named_for_what_they_are(tmp_path):
    r = CliRunner().invoke(main, ["check", "--manifest", str(tmp_path)])
    assert r.exit_code == 1
    assert f"{tmp_path}: is a folder, not a recordings manifest (.toml or .csv)" in r.output
    vrs = _require(VRS_FILES["aea"])
    mps, _ = write_retimed_mps(vrs, tmp_path / "mps")
    (tmp_path / "mps.txt").write_text("x")
    manifest = tmp_path / "m.toml"
    manifest.write_text(f'[[recording]]\nvrs = "{vrs}"\nmps = "mps.txt"\nlocation = "x"\n')
    r = CliRunner().invoke(main, ["check", "--manifest", str(manifest), "--no-health"])
    assert r.exit_code == 1
    assert f"{tmp_path / 'mps.txt'}: is a file, not an MPS folder (slam/, eye_gaze/)" in r.stdout
