"""Hostile inputs to `import-release`, `blur-vrs` and `blur`: absurd but finite numbers in a
release session, a hidden session folder, a damaged record in a VRS and files named like
blur's temporaries that blur did not write."""

from __future__ import annotations

import csv
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from test_release_import import R_WORLD_UPRIGHT, make_session

from and_cli.build import main
from and_dataset.ingest.ingested import read_ingested

SESSION = "Plaza_jan10"


def _run(*args) -> tuple[int, str]:
    result = CliRunner().invoke(main, [str(a) for a in args])
    return result.exit_code, result.output


def _errors(text: str) -> list[str]:
    return [line for line in text.splitlines() if line.startswith("error:")]


def _edit_trajectory(session: Path, column: int, value, rows: slice = slice(None)) -> None:
    """Column ``column`` of the trajectory CSV's data ``rows`` set to ``value(old)``."""
    path = session / "slam" / "closed_loop_trajectory.csv"
    with path.open(newline="") as fh:
        table = list(csv.reader(fh))
    for row in table[1:][rows]:
        row[column] = value(row[column])
    with path.open("w", newline="") as fh:
        csv.writer(fh).writerows(table)


def _set_translation(path: Path, t) -> None:
    T = np.load(path) if path.is_file() else np.eye(4)
    T[:3, 3] = t
    np.save(path, T)


def _cpf_far(s: Path) -> str:
    _set_translation(s / "rgb_data" / "device_T_cpf.npy", [1e300, 0, 0])
    return f"{s}/rgb_data/device_T_cpf.npy: translation (1e+300, 0, 0) m lies beyond 1e+06 m"


def _extrinsic_far(s: Path) -> str:
    _set_translation(s / "rgb_data" / "device_T_rgbcam.npy", [0, 1e300, 0])
    return f"{s}/rgb_data/device_T_rgbcam.npy: translation (0, 1e+300, 0) m lies beyond 1e+06 m"


def _point_far(s: Path) -> str:
    xyz = np.load(s / "xyz_world.npy")
    xyz[5, 2] = 1e39  # finite as float64, inf as the float32 points.parquet holds
    np.save(s / "xyz_world.npy", xyz)
    return f"{s}/xyz_world.npy: 1 points lie more than 1e+06 m from the world origin (first: row 5)"


def _poses_far(s: Path) -> str:
    """Each within 1e6 m, together beyond: the walk 900 km out, the camera 900 km ahead."""
    _edit_trajectory(s, 3, lambda tx: repr(float(tx) + 9e5))
    ahead = R_WORLD_UPRIGHT.T @ [9e5, 0, 0]  # camera +Z: world +X, the walk's direction
    _set_translation(s / "rgb_data" / "device_T_rgbcam.npy", ahead)
    return (
        f"{s}/rgb_data/device_T_rgbcam.npy: 12 frame poses (trajectory @ device_T_rgbcam) "
        "lie more than 1e+06 m from the world origin"
    )


@pytest.mark.parametrize("spoil", [_cpf_far, _extrinsic_far, _point_far, _poses_far])
def test_import_release_refuses_absurd_finite_values(tmp_path, spoil):
    s = make_session(tmp_path / "release")
    expected = spoil(s)
    code, text = _run("import-release", tmp_path / "release", "--out", tmp_path / "w", "--quiet")
    assert code == 1, text
    assert _errors(text) == [f"error: {expected}"]
    assert not (tmp_path / "w" / SESSION).exists()


@pytest.mark.parametrize(
    ("column", "value", "words"),
    [(3, "1e300", "1 trajectory rows"), (18, "-1e300", "140 trajectory rows hold a gravity")],
)
def test_import_release_refuses_a_trajectory_far_out(tmp_path, column, value, words):
    """tx 1e300 in one row, gravity_z -1e300 in every row: refused by the trajectory's reader
    (sources/mps.py) as ingest refuses them, naming the file."""
    s = make_session(tmp_path / "release")
    _edit_trajectory(s, column, lambda _: value, slice(0, 1) if column == 3 else slice(None))
    code, text = _run("import-release", s, "--out", tmp_path / "w", "--quiet")
    assert code == 1, text
    (error,) = _errors(text)
    assert error.startswith(f"error: {s}/slam/closed_loop_trajectory.csv: {words}"), error
    assert not (tmp_path / "w" / SESSION).exists()


def test_import_release_takes_a_walk_far_out_within_the_bound(tmp_path):
    s = make_session(tmp_path / "release")
    _edit_trajectory(s, 3, lambda tx: repr(float(tx) + 9e5))
    code, text = _run("import-release", s, "--out", tmp_path / "w", "--quiet")
    assert code == 0, text
    rec = read_ingested(tmp_path / "w" / SESSION)
    assert np.allclose(rec.world_T_camera[:, 0, 3], 9e5 + np.arange(12) * 0.1)


def test_import_release_names_the_hidden_session_it_leaves_out(tmp_path):
    root = tmp_path / "release"
    make_session(root)
    shutil.copytree(root / SESSION, root / f"..{SESSION}")
    code, text = _run("import-release", root, "--out", tmp_path / "w", "--quiet")
    assert code == 0, text
    assert (
        f"note: ..{SESSION}: not imported: its folder name starts with '.' (a hidden folder); "
        "rename it to import it"
    ) in text.splitlines()
    assert (tmp_path / "w" / SESSION).is_dir() and not (tmp_path / "w" / f"..{SESSION}").exists()

    (root / SESSION).rename(root / f".{SESSION}")  # only hidden ones: refused, both named
    code, text = _run("import-release", root, "--out", tmp_path / "w2", "--quiet")
    assert code == 1
    assert _errors(text) == [
        f"error: {root}: no session here (a session folder holds rgb_data/ and slam/); give "
        "the aria_navigation_blurred/ folder or one session folder; left out, as its name "
        f"starts with '.': ..{SESSION}, .{SESSION}"
    ]


def test_blur_vrs_refuses_a_damaged_record_and_writes_nothing(tmp_path, aea_vrs):
    data = bytearray(aea_vrs.read_bytes())
    mid = len(data) // 2
    data[mid : mid + 200_000] = bytes(200_000)  # the 5th RGB frame and IMU, audio around it
    source = tmp_path / "damaged.vrs"
    source.write_bytes(data)
    out = tmp_path / "out.vrs"
    code, text = _run("blur-vrs", source, out, "--quiet", "--log", tmp_path / "log.jsonl")
    assert code == 1, text
    assert _errors(text) == [
        f"error: {source}: 14 record(s) of stream(s) 1202-1, 1202-2, 214-1, 231-1 cannot be "
        "read, the file is damaged (first: record #461, stream 1202-2 data at 86.578773 s); "
        "nothing was written"
    ]
    assert sorted(os.listdir(tmp_path)) == ["damaged.vrs"]  # no output, log or temporary


def test_blur_removes_only_its_own_temporaries(tmp_path):
    from and_dataset.ingest.recording import IngestConfig, ingest_recording
    from and_dataset.sources.folder import open_synthetic_recording
    from and_dataset.synthetic import SynthOptions, synthesize

    rec = synthesize(
        tmp_path / "synth", SynthOptions(seed=3, duration_s=1.0, image_size=64), progress=False
    ).path
    work = tmp_path / "work"
    frames = (
        ingest_recording(
            open_synthetic_recording(rec),
            work,
            IngestConfig(width=48, height=48, focal=15.0),
            False,
        ).path
        / "frames"
    )
    (frames / ".notes.blurtmp").write_text("keep")  # a user's file
    (frames / ".x.blurtmp").mkdir()  # a user's folder
    (frames / ".000003.jpg.5.blurtmp").mkdir()  # a folder with a temporary's name
    (tmp_path / "outside.txt").write_text("outside")
    (frames / ".000001.jpg.77.blurtmp").symlink_to(tmp_path / "outside.txt")
    (frames / ".000002.jpg.99999.blurtmp").write_bytes(b"a killed blur's frame")
    code, text = _run("blur", work, "--quiet")
    assert code == 0, text
    assert (frames / ".notes.blurtmp").read_text() == "keep"
    assert (frames / ".x.blurtmp").is_dir() and (frames / ".000003.jpg.5.blurtmp").is_dir()
    assert (frames / ".000001.jpg.77.blurtmp").is_symlink()
    assert (tmp_path / "outside.txt").read_text() == "outside"
    assert not (frames / ".000002.jpg.99999.blurtmp").exists()
