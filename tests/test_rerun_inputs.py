"""A rerun keeps a complete recording only when it was built from the same files; the
choices a later stage refuses (a split, a location, two kinds of input in one manifest
entry, a file of the wrong kind) are refused where they are given."""

from __future__ import annotations

import gzip
import hashlib
import json
import os
import shutil
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner
from PIL import Image
from test_release_import import make_session

from and_cli.build import main
from and_dataset.core.errors import InputError
from and_dataset.sources.manifest import read_manifest

FRAME = "rgb_data/undistorted_aa/3_undistorted_32_16.png"
BAD_LOCATIONS = ["/abs", "../x", "a/../b", "new\nline", "x" * 201]


def _cli(*args):
    r = CliRunner().invoke(main, [*map(str, args), "--quiet"])
    return r.exit_code, r.stdout, r.stderr


def _sha(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _source_sha(work: Path, index: int) -> str:
    t = pq.read_table(work / "frames.parquet", columns=["frame_index", "source_sha256"])
    return t.column("source_sha256")[t.column("frame_index").to_pylist().index(index)].as_py()


def _repaint(png: Path) -> None:
    """The same frame with other pixels, as a fixed release would ship it."""
    img = np.asarray(Image.open(png))
    Image.fromarray(np.ascontiguousarray(img[::-1])).save(png)


def test_import_rerun_from_changed_files_is_refused_until_overwrite(tmp_path):
    make_session(tmp_path / "a", "Plaza_jan10")
    make_session(tmp_path / "a", "Gates_jan11")
    shutil.copytree(tmp_path / "a", tmp_path / "b")
    work = tmp_path / "work"
    assert _cli("import-release", tmp_path / "a", "--out", work)[0] == 0
    kept = _source_sha(work / "Plaza_jan10", 3)
    assert kept == _sha(tmp_path / "a" / "Plaza_jan10" / FRAME)

    # The same files, or the same bytes at another root (a copy): skipped.
    for root in ("a", "b"):
        code, out, _ = _cli("import-release", tmp_path / root, "--out", work)
        assert code == 0 and out.count("skipped") == 2, out
    # Another root whose frame has other pixels: refused, naming that frame.
    _repaint(tmp_path / "b" / "Plaza_jan10" / FRAME)
    code, out, err = _cli("import-release", tmp_path / "b", "--out", work)
    assert code == 1 and "already imported from other files" in err, err
    assert f"({tmp_path / 'b' / 'Plaza_jan10' / FRAME} changed)" in err
    assert "skipped   Gates_jan11" in out

    # A frame downloaded again in place: refused by its hash, the other session skipped.
    _repaint(tmp_path / "a" / "Plaza_jan10" / FRAME)
    code, out, err = _cli("import-release", tmp_path / "a", "--out", work)
    lines = err.strip().splitlines()
    assert code == 1 and len(lines) == 1, err
    assert lines[0] == (
        f"error: {work / 'Plaza_jan10'}: already imported from other files "
        f"({tmp_path / 'a' / 'Plaza_jan10' / FRAME} changed); use --overwrite to rebuild it"
    )
    assert "skipped   Gates_jan11" in out
    assert _source_sha(work / "Plaza_jan10", 3) == kept  # nothing changed on a refusal

    code, _, err = _cli("import-release", tmp_path / "a", "--out", work, "--overwrite")
    assert code == 0, err
    assert _source_sha(work / "Plaza_jan10", 3) == _sha(tmp_path / "a" / "Plaza_jan10" / FRAME)
    assert _cli("import-release", tmp_path / "a", "--out", work)[0] == 0


def test_import_rerun_with_a_small_file_changed_in_place_is_refused(tmp_path):
    s = make_session(tmp_path / "a")
    work = tmp_path / "work"
    assert _cli("import-release", s, "--out", work)[0] == 0
    xyz = np.load(s / "xyz_world.npy")
    np.save(s / "xyz_world.npy", xyz + 1.0)  # the same size, other points
    code, _, err = _cli("import-release", s, "--out", work)
    assert code == 1 and f"({s / 'xyz_world.npy'} changed)" in err, err


@pytest.mark.parametrize(
    "rel, damage, problem",
    [
        ("frames/000003.jpg", Path.unlink, "is missing"),
        ("depth/000005.png", lambda p: p.write_bytes(b""), "is empty"),
    ],
)
def test_import_rerun_of_a_session_with_a_stored_file_gone_is_refused(
    tmp_path, rel, damage, problem
):
    s = make_session(tmp_path / "a")
    work = tmp_path / "work"
    assert _cli("import-release", s, "--out", work)[0] == 0
    damage(work / s.name / rel)
    code, out, err = _cli("import-release", s, "--out", work)
    assert code == 1 and "skipped" not in out, out
    assert err.strip() == (
        f"error: {work / s.name}: already imported, but {rel} {problem}; "
        "use --overwrite to rebuild it"
    )
    assert _cli("import-release", s, "--out", work, "--overwrite")[0] == 0
    assert (work / s.name / rel).stat().st_size > 0  # rebuilt
    code, out, _ = _cli("import-release", s, "--out", work)
    assert code == 0 and "skipped" in out


@pytest.fixture(scope="module")
def synth_rec(tmp_path_factory) -> Path:
    from and_dataset.synthetic import SynthOptions, synthesize

    tmp = tmp_path_factory.mktemp("synth")
    return synthesize(
        tmp / "rec", SynthOptions(seed=1, duration_s=2.0, image_size=32), progress=False
    ).path


INGEST = ("--width", "32", "--height", "32", "--focal", "15")


def _ingested_twice(tmp_path, synth_rec):
    """Two copies of the recording (``a/``, ``b/``), the first ingested into ``work`` and
    its rerun skipped."""
    rec = shutil.copytree(synth_rec, tmp_path / "a" / synth_rec.name)
    other = shutil.copytree(synth_rec, tmp_path / "b" / synth_rec.name)
    work = tmp_path / "work"
    assert _cli("ingest", "--folder", rec, "--out", work, *INGEST)[0] == 0
    code, out, _ = _cli("ingest", "--folder", rec, "--out", work, *INGEST)
    assert code == 0 and "skipped" in out
    return rec, other, work


def test_ingest_rerun_from_changed_files_is_refused_until_overwrite(tmp_path, synth_rec):
    rec, other, work = _ingested_twice(tmp_path, synth_rec)
    code, out, _ = _cli("ingest", "--folder", other, "--out", work, *INGEST)
    assert code == 0 and "skipped" in out  # the same bytes elsewhere: the same inputs

    traj = rec / "mps" / "slam" / "closed_loop_trajectory.csv"
    data = bytearray(traj.read_bytes())
    at = data.rindex(b"1")
    data[at : at + 1] = b"2"  # the same size, one digit of one pose other
    traj.write_bytes(bytes(data))
    code, _, err = _cli("ingest", "--folder", rec, "--out", work, *INGEST)
    assert code == 1 and err.strip() == (
        f"error: {work / rec.name}: already ingested from other files ({traj.resolve()} "
        "changed); use --overwrite to rebuild it"
    )
    manifest = json.loads((work / rec.name / "manifest.json").read_text())
    assert manifest["inputs"]["trajectory"]["sha256"] != _sha(traj)  # the old one kept
    assert _cli("ingest", "--folder", rec, "--out", work, *INGEST, "--overwrite")[0] == 0
    manifest = json.loads((work / rec.name / "manifest.json").read_text())
    assert manifest["inputs"]["trajectory"]["sha256"] == _sha(traj)


def test_ingest_rerun_of_a_recording_with_a_frame_gone_is_refused(tmp_path, synth_rec):
    rec, _, work = _ingested_twice(tmp_path, synth_rec)
    frame = pq.read_table(work / rec.name / "frames.parquet").column("file")[1].as_py()
    (work / rec.name / frame).unlink()
    code, out, err = _cli("ingest", "--folder", rec, "--out", work, *INGEST)
    assert code == 1 and "skipped" not in out, out
    assert err.strip() == (
        f"error: {work / rec.name}: already ingested, but {frame} is missing; "
        "use --overwrite to rebuild it"
    )
    assert _cli("ingest", "--folder", rec, "--out", work, *INGEST, "--overwrite")[0] == 0
    assert (work / rec.name / frame).stat().st_size > 0


def test_ingest_rerun_of_a_frame_list_naming_a_nul_byte_is_one_line(tmp_path, synth_rec):
    """A hand-edited frames.parquet whose file name holds a NUL byte: before, a traceback
    (``ValueError: embedded null byte``) from the stat of the listed file."""
    rec, _, work = _ingested_twice(tmp_path, synth_rec)
    table = pq.read_table(work / rec.name / "frames.parquet")
    names = table.column("file").to_pylist()
    names[1] = "frames/\x00.jpg"
    i = table.schema.get_field_index("file")
    pq.write_table(table.set_column(i, "file", pa.array(names)), work / rec.name / "frames.parquet")
    code, out, err = _cli("ingest", "--folder", rec, "--out", work, *INGEST)
    assert code == 1 and "Traceback" not in err, err
    assert err.strip() == (
        f"error: {work / rec.name}: already ingested, but frames/\\x00.jpg cannot be read (its "
        "name holds a NUL byte); use --overwrite to rebuild it"
    )
    code, out, err = _cli("segment", work, "--out", tmp_path / "ds")
    assert "Traceback" not in err and "\x00" not in err, err  # refused, escaped
    assert "frames/\\x00.jpg' is not relative to the dataset folder" in err, err


@pytest.mark.parametrize("option", ["--folder", "--manifest"])
def test_a_second_folder_or_manifest_is_refused_not_taken_instead(tmp_path, synth_rec, option):
    a = shutil.copytree(synth_rec, tmp_path / "a" / "walkA")
    b = shutil.copytree(synth_rec, tmp_path / "b" / "walkB")
    if option == "--manifest":
        for rec in (a, b):
            (rec.parent / "m.toml").write_text(
                f'[[recording]]\nfolder = "{rec.name}"\nlocation = "x"\n'
            )
        a, b = a.parent / "m.toml", b.parent / "m.toml"
    work = tmp_path / "work"
    r = CliRunner().invoke(main, ["ingest", option, str(a), option, str(b), "--out", str(work)])
    assert r.exit_code == 2, r.output
    assert (
        f"Error: {option} given 2 times; ingest takes one recording (VRS MPS or --folder DIR) "
        "or one --manifest FILE: list several recordings in a manifest"
    ) in r.stderr
    assert not work.exists()  # neither recording ingested, not only the last one


def test_a_large_input_is_compared_by_path_and_size(tmp_path, synth_rec, monkeypatch):
    import and_dataset.ingest.rerun as rerun

    monkeypatch.setattr(rerun, "HASH_ON_RERUN", 0)  # every input "too large to hash again"
    rec, other, work = _ingested_twice(tmp_path, synth_rec)
    code, _, err = _cli("ingest", "--folder", other, "--out", work, *INGEST)
    assert code == 1 and "already ingested from other files" in err, err
    assert str(other.resolve()) in err
    points = rec / "mps" / "slam" / "semidense_points.csv.gz"
    packed = points.read_bytes()
    points.write_bytes(gzip.compress(gzip.decompress(packed), compresslevel=1))
    assert points.stat().st_size != len(packed)  # the same points, another size
    code, _, err = _cli("ingest", "--folder", rec, "--out", work, *INGEST)
    assert code == 1 and f"({points.resolve()} changed)" in err, err


def test_a_manifest_entry_with_vrs_and_folder_is_refused(tmp_path, synth_rec):
    m = tmp_path / "m.toml"
    m.write_text(f'[[recording]]\nvrs = "x.vrs"\nfolder = "{synth_rec}"\nlocation = "a"\n')
    with pytest.raises(InputError, match="entry 1: give vrs and mps, or folder, not both"):
        read_manifest(m)
    c = tmp_path / "m.csv"
    c.write_text(f"vrs,mps,folder,location\n,mps,{synth_rec},a\n")
    with pytest.raises(InputError, match="entry 1: give vrs and mps, or folder, not both"):
        read_manifest(c)
    for command in (["check", "--manifest", m, "--no-health"], ["ingest", "--manifest", m]):
        out = ["--out", tmp_path / "w"] if command[0] == "ingest" else []
        code, _, err = _cli(*command, *out)
        assert code == 1 and "not both" in err, err
    assert not (tmp_path / "w").exists()


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("session,location,splt\nPlaza_jan10,x,test\n", "unknown column splt"),
        ("session,location,split\nPlaza_jan10,x,bogus\n", "entry 1: split must be one of"),
        ("session,location\nPlaza_jan10,../x\n", "entry 1: location '../x' is not a location"),
        ('[[session]]\nname = "Plaza_jan10"\nlocation = "x"\nsplt = "test"\n', "unknown key splt"),
        ('[[session]]\nname = "Plaza_jan10"\nlocation = "x"\nsplit = "no"\n', "split must be"),
        ("session = 3\n", "[[session]] tables expected"),
    ],
)
def test_session_manifest_refuses_what_it_would_ignore_or_segment_refuse(tmp_path, text, message):
    make_session(tmp_path / "r")
    m = tmp_path / ("m.toml" if "[" in text or "=" in text else "m.csv")
    m.write_text(text)
    code, _, err = _cli("import-release", tmp_path / "r", "--out", tmp_path / "w", "--manifest", m)
    assert code == 1 and message in err, err
    assert not (tmp_path / "w" / "Plaza_jan10").exists()


@pytest.mark.parametrize("location", BAD_LOCATIONS)
def test_locations_validate_refuses_are_refused_where_given(tmp_path, synth_rec, location):
    make_session(tmp_path / "r")
    code, _, err = _cli(
        "import-release", tmp_path / "r", "--out", tmp_path / "w", "--location", location
    )
    assert code == 2 and "not a location name" in err, err
    code, _, err = _cli(
        "ingest", "--folder", synth_rec, "--out", tmp_path / "w", "--location", location, *INGEST
    )
    assert code == 2 and "not a location name" in err, err
    m = tmp_path / "m.toml"
    m.write_text(
        f"[[recording]]\nfolder = {json.dumps(str(synth_rec))}\nlocation = {json.dumps(location)}\n"
    )
    code, _, err = _cli("ingest", "--manifest", m, "--out", tmp_path / "w", *INGEST)
    assert code == 1 and "entry 1: location" in err and "not a location name" in err, err
    assert not (tmp_path / "w").exists()


def test_split_is_one_of_train_val_test(tmp_path):
    make_session(tmp_path / "r")
    code, _, err = _cli(
        "import-release", tmp_path / "r", "--out", tmp_path / "w", "--split", "bogus"
    )
    assert code == 2 and "'bogus' is not one of 'train', 'val', 'test'" in err, err
    assert not (tmp_path / "w").exists()


def test_an_empty_location_is_refused_not_replaced_by_the_name(tmp_path):
    make_session(tmp_path / "r")
    code, _, err = _cli("import-release", tmp_path / "r", "--out", tmp_path / "w", "--location", "")
    assert code == 2 and "--location is empty; leave it out to take each session's" in err, err
    assert not (tmp_path / "w").exists()


def test_a_session_name_that_would_give_a_bad_location_is_refused(tmp_path):
    """A location comes from the session's name when no manifest gives one; a name that
    would give one validate refuses is itself refused (names are printable)."""
    make_session(tmp_path / "r", "bad\x01_jan10")
    make_session(tmp_path / "r", "Plaza_jan10")
    code, out, err = _cli("import-release", tmp_path / "r", "--out", tmp_path / "w")
    assert code == 1 and "session name 'bad\\x01_jan10' holds a control" in err, err
    assert "imported  Plaza_jan10" in out
    assert not (tmp_path / "w" / "bad\x01_jan10").exists()


def test_segment_leaves_out_a_recording_whose_location_validate_would_refuse(tmp_path):
    make_session(tmp_path / "r", "Plaza_jan10")
    make_session(tmp_path / "r", "Gates_jan11")
    work = tmp_path / "w"
    assert _cli("import-release", tmp_path / "r", "--out", work)[0] == 0
    path = work / "Plaza_jan10" / "manifest.json"
    path.write_text(json.dumps({**json.loads(path.read_text()), "location": "../up"}))
    ds = tmp_path / "ds"
    code, _, err = _cli(
        "segment", work, "--out", ds, "--past", "2", "--future", "2", "--allow-unblurred"
    )
    assert code == 1 and f"{path}: damaged: location '../up' is not a location name" in err, err
    recordings = json.loads((ds / "meta" / "recordings.json").read_text())
    assert set(recordings) == {"Gates_jan11"}
    assert _cli("validate", ds)[0] == 0


def _fifo(path: Path) -> None:
    path.unlink()
    os.mkfifo(path)


def _folder(path: Path) -> None:
    path.unlink()
    path.mkdir()


def _file_for_folder(path: Path) -> None:
    shutil.rmtree(path)
    path.write_text("")


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="no FIFOs here")
@pytest.mark.parametrize(
    ("rel", "make", "message"),
    [
        ("rgb_data/rgb_info.pkl", _fifo, "rgb_data/rgb_info.pkl is not a regular file (a FIFO)"),
        ("xyz_world.npy", _folder, "xyz_world.npy is not a regular file (a folder)"),
        (
            "slam/closed_loop_trajectory.csv",
            _folder,
            "slam/closed_loop_trajectory.csv is not a regular file (a folder)",
        ),
        ("slam", _file_for_folder, "slam is not a folder (a file)"),
        (
            "rgb_data/undistorted_aa",
            _file_for_folder,
            "rgb_data/undistorted_aa is not a folder (a file)",
        ),
    ],
)
def test_a_layout_path_of_the_wrong_kind_is_named_as_what_it_is(tmp_path, rel, make, message):
    s = make_session(tmp_path / "r")
    make(s / rel)
    code, _, err = _cli("import-release", s, "--out", tmp_path / "w")
    assert code == 1 and err.strip() == f"error: {s}: {message}; refused", err
