"""Hostile recording inputs read by ingest: a VRS with a damaged RGB record, MPS values
that are finite but no place on Earth, FIFOs in a frame folder or an MPS folder, and a
malformed online calibration. Each is one `error:` line naming the file (and the frame or
line), exit 1, no hang; in a batch the other recordings go on."""

from __future__ import annotations

import csv
import gzip
import io
import os
import shutil
from dataclasses import replace
from pathlib import Path

import pytest
from click.testing import CliRunner

from and_cli.build import main
from and_dataset.core.errors import InputError
from and_dataset.ingest.ingested import is_complete
from and_dataset.ingest.pointcloud import PointFilterConfig, filter_points
from and_dataset.sources import mps as mps_io
from and_dataset.sources.folder import FolderFrames
from and_dataset.sources.vrs_mps import VrsFrames
from conftest import deadline, write_retimed_mps

SMALL = ["--every", "0", "--width", "64", "--height", "64", "--quiet"]


def build(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def one_error(r, *parts: str) -> str:
    """The run failed with exactly one line, an ``error:`` holding ``parts``."""
    assert r.exit_code == 1, (r.exit_code, r.output, r.stderr, r.exception)
    assert not isinstance(r.exception, Exception) or isinstance(r.exception, SystemExit), (
        r.exception
    )
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), r.stderr
    for part in parts:
        assert part in lines[0], (part, lines[0])
    return lines[0]


@pytest.fixture(scope="module")
def mps_aea(aea_vrs, tmp_path_factory) -> Path:
    """The MPS sample re-timed to the aea fixture VRS (read-only: tests copy it)."""
    folder, _ = write_retimed_mps(aea_vrs, tmp_path_factory.mktemp("mps") / "mps")
    return folder


@pytest.fixture(scope="module")
def zeroed_vrs(aea_vrs, tmp_path_factory) -> Path:
    """The aea fixture with 200 kB in its middle zeroed (same size): RGB record 4 of 8
    cannot be read, the file still opens."""
    data = bytearray(aea_vrs.read_bytes())
    n = len(data) // 2
    data[n : n + 200_000] = bytes(200_000)
    path = tmp_path_factory.mktemp("zeroed") / "zero.vrs"
    path.write_bytes(data)
    return path


# -- a VRS whose RGB record is damaged ----------------------------------------------------


def test_a_damaged_rgb_record_is_one_line_naming_the_frame(zeroed_vrs, mps_aea, tmp_path):
    frames = VrsFrames(zeroed_vrs)
    assert len(frames) == 8
    assert frames.raw_jpeg(3).size > 0 and frames.raw_jpeg(5).size > 0
    with pytest.raises(InputError, match=r"zero\.vrs: RGB frame 4 cannot be decoded$"):
        frames.raw_jpeg(4)
    r = build("ingest", zeroed_vrs, mps_aea, "--out", tmp_path / "w", "--decoder", "jpeg", *SMALL)
    one_error(r, "zero.vrs: RGB frame 4 cannot be decoded")


def test_a_damaged_vrs_leaves_the_other_recordings_of_a_batch(
    zeroed_vrs, aea_vrs, mps_aea, tmp_path
):
    m = tmp_path / "m.toml"
    m.write_text(
        f'[[recording]]\nvrs = "{zeroed_vrs}"\nmps = "{mps_aea}"\nlocation = "b"\n'
        f'[[recording]]\nvrs = "{aea_vrs}"\nmps = "{mps_aea}"\nlocation = "a"\n'
    )
    work = tmp_path / "w"
    r = build("ingest", "--manifest", m, "--out", work, *SMALL)
    assert r.exit_code == 1 and "Traceback" not in r.output + r.stderr, r.exception
    [line] = [ln for ln in r.stderr.splitlines() if ln.startswith("error: ")]
    assert "zero.vrs: RGB frame 4 cannot be decoded" in line, line
    assert is_complete(work / "aea_recording"), r.output
    assert not (work / "zero").exists()


# -- finite MPS values no walk reaches ----------------------------------------------------


def _edit_csv(path: Path, column: str, value: str, rows: list[int]) -> None:
    """Set ``column`` of data rows ``rows`` (0: the row after the header) to ``value``."""
    gz = path.suffix == ".gz"
    text = gzip.decompress(path.read_bytes()).decode() if gz else path.read_text()
    table = list(csv.reader(io.StringIO(text)))
    col = table[0].index(column)
    for k in rows:
        table[k + 1][col] = value
    out = io.StringIO()
    csv.writer(out, lineterminator="\n").writerows(table)
    path.write_bytes(gzip.compress(out.getvalue().encode()) if gz else out.getvalue().encode())


@pytest.mark.parametrize("value", ["1e30", "1e308", "-2e6"])
def test_a_trajectory_row_far_from_the_origin_is_refused_by_line(mps_aea, tmp_path, value):
    mps = shutil.copytree(mps_aea, tmp_path / "mps")
    path = mps / "slam" / "closed_loop_trajectory.csv"
    _edit_csv(path, "tx_world_device", value, [40, 900])
    with pytest.raises(InputError) as caught:
        mps_io.read_trajectory(path)
    assert str(caught.value) == (
        f"{path}: 2 trajectory rows place the device more than 1e+06 m from the world "
        "origin (the first on line 42)"
    )


def test_a_trajectory_gravity_past_any_planet_is_refused(mps_aea, tmp_path):
    mps = shutil.copytree(mps_aea, tmp_path / "mps")
    path = mps / "slam" / "closed_loop_trajectory.csv"
    _edit_csv(path, "gravity_z_world", "-1e30", [7])
    with pytest.raises(InputError, match=r"1 trajectory rows hold a gravity of 1000 m/s\^2 or "):
        mps_io.read_trajectory(path)


def test_points_far_from_the_origin_are_refused_before_any_output(aea_vrs, mps_aea, tmp_path):
    mps = shutil.copytree(mps_aea, tmp_path / "mps")
    path = mps / "slam" / "global_points.csv.gz"
    _edit_csv(path, "px_world", "1e308", [5, 6, 7])  # float32: inf
    with pytest.raises(InputError) as caught:
        mps_io.read_points(path)
    assert str(caught.value) == (
        f"{path}: 3 points lie more than 1e+06 m from the world origin (the first on line 7)"
    )
    r = build("ingest", aea_vrs, mps, "--out", tmp_path / "w", *SMALL)
    one_error(r, "global_points.csv.gz: 3 points lie more than 1e+06 m from the world origin")
    assert not (tmp_path / "w").exists()


def test_the_point_filter_refuses_points_float32_cannot_hold(mps_sample):
    """A point cloud from any source (not only the MPS reader): 1e308 would be stored as
    inf in points.parquet."""
    cloud = mps_io.read_points(mps_sample / "trajectory" / "global_points.csv.gz")
    xyz = cloud.xyz_world.copy()
    xyz[10, 2] = 1e308
    with pytest.raises(InputError, match=r"global_points\.csv\.gz: 1 points are not finite or "):
        filter_points(replace(cloud, xyz_world=xyz), PointFilterConfig())


# -- FIFOs where ingest reads a file ------------------------------------------------------


@pytest.fixture(scope="module")
def walk(tmp_path_factory) -> Path:
    """A small synthetic frame folder (rgb/ + mps/)."""
    from and_dataset.synthetic import SynthOptions, synthesize

    root = tmp_path_factory.mktemp("walk")
    opts = SynthOptions(seed=1, duration_s=3.0, image_size=64, frame_stride=3)
    return synthesize(root, opts, name="walk", progress=False).path


def _fifo_at(path: Path) -> Path:
    path.unlink()
    os.mkfifo(path)
    return path


@pytest.mark.parametrize("rel", ["rgb/calibration.json", "rgb/frames.csv"])
def test_a_fifo_in_a_frame_folder_is_refused_without_waiting(walk, tmp_path, rel):
    rec = shutil.copytree(walk, tmp_path / "walk")
    _fifo_at(rec / rel)
    with deadline(30):
        r = build("ingest", "--folder", rec, "--out", tmp_path / "w", "--quiet")
    one_error(r, f"{rel}: is not a regular file (a FIFO); refused")


@pytest.mark.parametrize("kind", ["frame", "depth"])
def test_a_fifo_frame_image_is_refused_without_waiting(walk, tmp_path, kind):
    rec = shutil.copytree(walk, tmp_path / "walk")
    rgb = rec / "rgb"
    fifo = _fifo_at(rgb / "000006.jpg" if kind == "frame" else rgb / "depth" / "000006.png")
    frames = FolderFrames(rgb)
    with deadline(30), pytest.raises(InputError) as caught:
        frames.decode(6) if kind == "frame" else frames.ray_depth(6)
    assert str(caught.value) == f"{fifo}: is not a regular file (a FIFO); refused"
    with deadline(30):
        r = build("ingest", "--folder", rec, "--out", tmp_path / "w", *SMALL)
    one_error(r, f"{fifo}: is not a regular file (a FIFO); refused")


@pytest.mark.parametrize(
    "rel",
    [
        "eye_gaze/generalized_eye_gaze.csv",
        "slam/closed_loop_trajectory.csv",
        "slam/global_points.csv.gz",
    ],
)
def test_a_fifo_in_an_mps_folder_is_refused_by_name(mps_aea, tmp_path, rel):
    """Not "missing" (and eye gaze not silently left out): the FIFO is named."""
    mps = shutil.copytree(mps_aea, tmp_path / "mps")
    _fifo_at(mps / rel)
    with deadline(30), pytest.raises(InputError) as caught:
        mps_io.find_mps_files(mps)
    assert str(caught.value) == f"{mps / rel}: is not a regular file (a FIFO); refused"


# -- a malformed online calibration -------------------------------------------------------


@pytest.mark.parametrize(
    ("text", "reason"),
    [
        ('{"tracking_timestamp_us": 1, "CameraCalibrations": [ {broken\n', "parse_error"),
        ("[]\n", "type_error"),
    ],
)
def test_a_malformed_online_calibration_is_one_line(aea_vrs, mps_aea, tmp_path, text, reason):
    mps = shutil.copytree(mps_aea, tmp_path / "mps")
    path = mps / "slam" / "online_calibration.jsonl"
    path.write_text(text)
    with pytest.raises(InputError, match=rf"^{path}: cannot read online calibration: .*{reason}"):
        mps_io.read_online_rgb_calibrations(path)
    r = build("ingest", aea_vrs, mps, "--out", tmp_path / "w", "--calibration", "online", *SMALL)
    one_error(r, "online_calibration.jsonl: cannot read online calibration: [json.exception.")
