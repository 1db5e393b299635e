"""No command destroys a file it did not make: foreign folders, inputs, `.`, `/` and home
are refused before any work; its own earlier output is replaced only with --overwrite."""

from __future__ import annotations

import json
import os
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from and_cli.build import main
from and_dataset.core.atomic import (
    DATASET,
    DEMO,
    EXPORT,
    OutputKind,
    building,
    in_place,
)
from and_dataset.core.errors import OutputError
from and_dataset.core.replaced import (
    DELETING_MARK,
    PARTIAL_MARK,
    aside_path,
    clear_stopped_build,
    remove_marked,
)
from and_dataset.ingest.recording import IngestConfig, ingest_recording
from and_dataset.interop.release import FRAMES_DIR, K_FILE
from and_dataset.shards.writer import SegmentConfig, build_dataset
from and_dataset.sources.folder import open_synthetic_recording
from and_dataset.synthetic import SynthOptions, synthesize
from conftest import assert_overwrite_keeps_users_files, tree_digest

SYNTH = SynthOptions(seed=5, duration_s=7.0, image_size=96, frame_stride=6)
SMALL = ["--width", "96", "--height", "96", "--focal", "30"]


def foreign(folder: Path) -> Path:
    """A user's folder with a sentinel file in it."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "sentinel.txt").write_text("the user's file")
    return folder


def invoke(*args) -> tuple[int, str]:
    r = CliRunner().invoke(main, [str(a) for a in args])
    assert isinstance(r.exception, SystemExit | None), r.exception
    return r.exit_code, r.output


def assert_refused(code: int, output: str, *needles: str) -> None:
    lines = [ln for ln in output.splitlines() if ln.strip()]
    assert code == 1 and len(lines) == 1 and lines[0].startswith("error: "), output
    assert "Traceback" not in output
    for needle in needles:
        assert needle in lines[0], lines[0]


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """A synthetic recording, its ingest in a work folder, and a dataset (unblurred)."""
    tmp = tmp_path_factory.mktemp("safe")
    rec = synthesize(tmp / "recs", SYNTH, name="walk", progress=False).path
    ingest_recording(
        open_synthetic_recording(rec, location="plaza"),
        tmp / "work",
        IngestConfig(width=96, height=96, focal=30.0, every_s=0.3),
        progress=False,
    )
    build_dataset(
        [tmp / "work" / "walk"], tmp / "ds", SegmentConfig(allow_unblurred=True), progress=False
    )
    return tmp


@pytest.fixture()
def site(built, tmp_path, monkeypatch):
    """A private copy of ``built`` (tests change it), the current folder inside it."""
    import shutil

    for name in ("recs", "work", "ds"):
        shutil.copytree(built / name, tmp_path / name, symlinks=True)
    monkeypatch.chdir(tmp_path)
    return tmp_path


# -- the mechanism -------------------------------------------------------------------


def test_replacing_keeps_the_old_output_until_the_new_one_is_whole(site):
    ds = site / "ds"
    before = tree_digest(ds)
    with pytest.raises(RuntimeError), building(ds, DATASET, overwrite=True) as tmp:
        (tmp / "half").write_text("x")
        raise RuntimeError("killed half way")
    assert tree_digest(ds) == before and not list(site.glob(".ds.*"))
    # A crash between moving the old one aside and renaming the new one in: the next
    # command finds the old one back in place.
    os.rename(ds, site / ".ds.replaced")
    with pytest.raises(OutputError, match="use --overwrite"), building(ds, DATASET):
        pass
    assert tree_digest(ds) == before
    # A user's own folder (or link, or file) of that name is never taken for ours, nor
    # removed: with an output there or without one, with --overwrite or without.
    foreign(site / ".ds.replaced")
    for target, overwrite in ((ds, False), (ds, True), (site / "new", False)):
        if target.name == "new":
            os.rename(site / ".ds.replaced", site / ".new.replaced")
        with pytest.raises(OutputError, match="not an earlier output this toolkit set aside"):
            with building(target, DATASET, overwrite):
                pass
    assert (site / ".new.replaced" / "sentinel.txt").is_file() and tree_digest(ds) == before
    assert not (site / "new").exists()
    os.rename(site / ".new.replaced", site / "mine_aside")
    (site / ".new.replaced").symlink_to(site / "mine_aside", target_is_directory=True)
    with pytest.raises(OutputError, match="not an earlier output"), in_place(site / "new", DEMO):
        pass
    assert (site / "mine_aside" / "sentinel.txt").is_file()


def test_building_in_place_brings_the_old_output_back_on_failure(tmp_path):
    out = tmp_path / "demo"
    out.mkdir()
    (out / "demo.json").write_text('{"format": "and-demo"}')
    (out / "contact_sheet.png").write_bytes(b"old picture")
    before = tree_digest(out)
    with pytest.raises(OutputError, match="use --overwrite"), in_place(out, DEMO):
        pass
    with pytest.raises(RuntimeError), in_place(out, DEMO, overwrite=True) as folder:
        assert folder == out and [p.name for p in out.iterdir()] == [PARTIAL_MARK]  # old aside
        (out / "half.png").write_bytes(b"new")
        raise RuntimeError("stage failed")
    assert tree_digest(out) == before and [p.name for p in tmp_path.iterdir()] == ["demo"]
    with in_place(out, DEMO, overwrite=True):
        (out / "demo.json").write_text('{"format": "and-demo", "seed": 1}')
    assert tree_digest(out) != before and [p.name for p in tmp_path.iterdir()] == ["demo"]


def test_a_kind_is_recognised_only_by_its_own_manifest(site):
    other = OutputKind("a thing", lambda p: False, files=())
    with pytest.raises(OutputError, match="is not a thing"), building(site / "ds", other, True):
        pass
    assert (site / "ds" / "meta" / "info.json").is_file()


# -- per command ---------------------------------------------------------------------


def test_ingest(site):
    rec = site / "recs" / "walk"
    args = ["ingest", "--folder", rec, "--location", "plaza", "--quiet", *SMALL]
    args += ["--frame-workers", "1"]
    mine = foreign(site / "mine")
    code, out = invoke(*args, "--out", mine)
    assert_refused(code, out, "mine", "not empty and holds no ingested recording")
    # OUT/<name> a user's folder, inside a real work folder.
    foreign(site / "work" / "walk2")
    code, out = invoke(*args, "--name", "walk2", "--out", site / "work")
    assert_refused(code, out, "walk2", "is not an ingested recording")
    assert (site / "work" / "walk2" / "sentinel.txt").read_text() == "the user's file"
    # The work folder holding the input (OUT/<name> would be the input itself).
    code, out = invoke(*args, "--name", "walk", "--out", site / "recs")
    assert_refused(code, out, "holds the input")
    code, out = invoke(*args, "--out", ".")
    assert_refused(code, out, "not /, the home folder or the current folder")
    # Its own output: same parameters skip, other parameters need --overwrite.
    before = tree_digest(site / "work" / "walk")
    code, out = invoke(*args, "--out", site / "work")
    assert code == 0 and out.startswith("skipped"), out
    code, out = invoke(*args[:-2], "--frame-workers", "1", "--jpeg-quality", "80", "--out", "work")
    assert_refused(code, out, "other parameters (jpeg_quality 90 -> 80)", "--overwrite")
    assert tree_digest(site / "work" / "walk") == before
    (site / "work" / "walk" / "my_labels.csv").write_text("the user's labels")
    code, out = invoke(*args, "--jpeg-quality", "80", "--out", "work", "--overwrite")
    assert_refused(code, out, "holds my_labels.csv, which this toolkit did not write")
    (site / "work" / "walk" / "my_labels.csv").unlink()
    assert tree_digest(site / "work" / "walk") == before
    code, out = invoke(*args, "--jpeg-quality", "80", "--out", "work", "--overwrite")
    assert code == 0 and out.startswith("ingested"), out
    assert tree_digest(site / "work" / "walk") != before
    assert (site / "work" / "walk2" / "sentinel.txt").is_file()
    assert tree_digest(mine) == {"sentinel.txt": tree_digest(mine)["sentinel.txt"]}


def test_blur_images(site):
    image = site / "photo.jpg"
    cv2.imwrite(str(image), np.full((64, 64, 3), 128, np.uint8))
    original = image.read_bytes()
    code, out = invoke("blur", "--image", image, "--out", image, "--no-progress")
    assert_refused(code, out, "is the input")
    other = site / "other.jpg"
    other.write_bytes(b"mine")
    code, out = invoke("blur", "--image", image, "--out", other, "--no-progress")
    assert_refused(code, out, "exists; use --overwrite")
    assert other.read_bytes() == b"mine" and image.read_bytes() == original
    photos = site / "photos"
    photos.mkdir()
    cv2.imwrite(str(photos / "a.jpg"), np.full((64, 64, 3), 90, np.uint8))
    mine = foreign(site / "mine")
    code, out = invoke("blur", "--image", photos, "--out", mine, "--no-progress")
    assert_refused(code, out, "is not a folder of blurred images")
    code, out = invoke("blur", "--image", photos, "--out", photos / "b", "--no-progress")
    assert_refused(code, out, "is inside the input")
    code, out = invoke("blur", "--image", photos, "--out", site / "blurred", "--no-progress")
    assert code == 0 and (site / "blurred" / "a.jpg").is_file(), out
    code, out = invoke("blur", "--image", photos, "--out", site / "blurred", "--no-progress")
    assert_refused(code, out, "use --overwrite")
    (site / "blurred" / "my_edit.txt").write_text("the user's edit")
    again = ["blur", "--image", photos, "--out", site / "blurred", "--no-progress", "--overwrite"]
    code, out = invoke(*again)
    assert_refused(code, out, "holds my_edit.txt, which this toolkit did not write")
    (site / "blurred" / "my_edit.txt").unlink()
    code, out = invoke(*again)
    assert code == 0, out
    assert (mine / "sentinel.txt").is_file() and image.read_bytes() == original


def test_segment(site):
    work, ds = site / "work", site / "ds"
    kept = {p: tree_digest(p) for p in (work, ds)}
    args = ["segment", work, "--allow-unblurred", "--quiet", "--out"]
    (site / "link").symlink_to(work, target_is_directory=True)
    for out, needle in [
        (work, "is the input"),
        (site / "link", "is the input"),  # a symlink to it
        (site / "link" / "walk", "is inside the input"),
        (work / "walk" / "ds", "is inside the input"),
        (work / "ds", "is inside the input"),
        (site, "not /, the home folder or the current folder"),
        (Path("/"), "not /, the home folder or the current folder"),
        (Path.home(), "not /, the home folder or the current folder"),
        (foreign(site / "mine"), "is not an AND dataset"),
        (ds, "use --overwrite"),
    ]:
        code, output = invoke(*args, out)
        assert_refused(code, output, needle)
    assert {p: tree_digest(p) for p in (work, ds)} == kept
    assert (site / "mine" / "sentinel.txt").is_file()
    # a file of the user's inside the old dataset: --overwrite replaces nothing
    (ds / "NOTES.md").write_text("the user's notes")
    (ds / "mywork").mkdir()
    (ds / "mywork" / "a.py").write_text("print('mine')")
    for extra in ("NOTES.md", "mywork/a.py"):
        code, output = invoke(*args, ds, "--overwrite")
        assert_refused(code, output, f"holds {extra}, which this toolkit did not write")
        assert (ds / extra).is_file() and (ds / "meta" / "info.json").is_file()
        (ds / extra).unlink()
    # a file the old build wrote (a shard this one does not make) goes with the old dataset
    (ds / "shards" / "00099.clips.parquet").write_text("made by the old build")
    code, output = invoke(*args, ds, "--overwrite")
    assert code == 0, output
    assert not (ds / "shards" / "00099.clips.parquet").exists() and not list(site.glob(".ds.*"))


def test_export(site):
    ds = site / "ds"
    kept = tree_digest(ds)
    args = ["export", ds, "--embed-frames", "--quiet", "--out"]
    for out, needle in [
        (ds, "is the input"),
        (ds / "export", "is inside the input"),
        (foreign(site / "mine"), "is not an AND export"),
    ]:
        code, output = invoke(*args, out)
        assert_refused(code, output, needle)
    assert tree_digest(ds) == kept
    code, output = invoke(*args, site / "exp")
    assert code == 0, output
    code, output = invoke(*args, site / "exp")
    assert_refused(code, output, "use --overwrite")
    rerun = [str(a) for a in (*args, site / "exp", "--overwrite")]
    assert_overwrite_keeps_users_files(
        lambda: CliRunner().invoke(main, rerun), site / "exp", EXPORT
    )
    assert (site / "mine" / "sentinel.txt").is_file()
    # one export format replaces another: the old one's marker lists its files
    code, output = invoke("export", ds, "--format", "vint", "--quiet", "--out", site / "exp",
                          "--overwrite", "--allow-unblurred")  # fmt: skip
    assert code == 0 and not list((site / "exp").glob("*.parquet")), output
    # an export whose marker lists none (an older toolkit's) is left to its user
    marker = json.loads((site / "exp" / "export.json").read_text())
    del marker["file_patterns"]
    (site / "exp" / "export.json").write_text(json.dumps(marker))
    before = tree_digest(site / "exp")
    code, output = invoke(*args, site / "exp", "--overwrite")
    assert_refused(code, output, "is an AND export that does not list its files")
    assert tree_digest(site / "exp") == before


def test_run(site):
    manifest = site / "recordings.toml"
    manifest.write_text('[[recording]]\nfolder = "recs/walk"\nlocation = "plaza"\n')
    kept = {p: tree_digest(p) for p in (site / "work", site / "ds", site / "recs")}
    args = ["run", "--manifest", manifest, "--quiet", "--frame-workers", "1"]
    for extra, needle in [
        (["--work", foreign(site / "mine"), "--out", site / "ds2"], "holds no ingested"),
        (["--work", site / "recs", "--out", site / "ds2"], "holds the input"),
        (["--work", site / "work", "--out", site / "work"], "is the input"),
        (["--work", site / "work", "--out", site / "mine"], "is not an AND dataset"),
        (["--work", site / "work", "--out", site / "ds"], "use --overwrite"),
        (["--work", ".", "--out", site / "ds2"], "--work must be a folder of its own"),
    ]:
        code, output = invoke(*args, *extra)
        assert_refused(code, output, needle)
    assert {p: tree_digest(p) for p in kept} == kept
    assert (site / "mine" / "sentinel.txt").is_file()


def test_synth(site):
    args = ["synth", "--duration", "0.5", "--size", "32", "--quiet", "--out"]
    code, output = invoke(*args, foreign(site / "mine"))
    assert_refused(code, output, "holds no synthetic recording")
    foreign(site / "recs" / "synth_seed0")
    code, output = invoke(*args, site / "recs")
    assert_refused(code, output, "synth_seed0", "is not a synthetic recording")
    assert (site / "recs" / "synth_seed0" / "sentinel.txt").is_file()
    before = tree_digest(site / "recs" / "walk")
    code, output = invoke(*args, site / "recs", "--name", "walk")
    assert_refused(code, output, "use --overwrite")
    assert tree_digest(site / "recs" / "walk") == before
    (site / "recs" / "walk" / "rgb" / "notes.txt").write_text("the user's notes")
    code, output = invoke(*args, site / "recs", "--name", "walk", "--overwrite")
    assert_refused(code, output, "holds rgb/notes.txt, which this toolkit did not write")
    assert (site / "recs" / "walk" / "rgb" / "notes.txt").is_file()


def test_demo(site):
    code, output = invoke("demo", "--quiet", "--out", foreign(site / "mine"))
    assert_refused(code, output, "is not an and-build demo output")
    code, output = invoke("demo", "--quiet", "--out", ".")
    assert_refused(code, output, "not /, the home folder or the current folder")
    assert (site / "mine" / "sentinel.txt").is_file()
    # an earlier demo output with a file of the user's in it: --overwrite replaces nothing
    old = site / "old_demo"
    (old / "dataset" / "meta").mkdir(parents=True)
    (old / "demo.json").write_text('{"format": "and-demo"}\n')
    (old / "dataset" / "meta" / "info.json").write_text("{}")
    (old / "work" / "walk" / "frames").mkdir(parents=True)
    (old / "work" / "walk" / "frames" / "000000.jpg").write_bytes(b"jpeg")
    (old / "NOTES.md").write_text("the user's notes")
    before = tree_digest(old)
    with pytest.raises(OutputError, match="holds NOTES.md, which this toolkit did not write"):
        with in_place(old, DEMO, overwrite=True):
            pass
    assert tree_digest(old) == before
    (old / "NOTES.md").unlink()
    with in_place(old, DEMO, overwrite=True) as folder:
        (folder / "demo.json").write_text('{"format": "and-demo"}\n')
    assert tree_digest(old) == {"demo.json": tree_digest(old)["demo.json"]}


# --- crashes part-way through a replacement: what the next run finds -------------------------


def _half_deleted(folder: Path, monkeypatch) -> None:
    """``remove_marked`` of ``folder`` stopped part-way, as a kill -9 does: the process dies
    at its second removal (the folder's own marker file may be gone by then)."""
    import shutil

    calls, real_rmtree, real_unlink = [], shutil.rmtree, Path.unlink

    def dies_second(real):
        def call(path, *a, **kw):
            calls.append(path)
            if len(calls) == 2:
                raise KeyboardInterrupt  # the process dies here
            return real(path, *a, **kw)

        return call

    monkeypatch.setattr(shutil, "rmtree", dies_second(real_rmtree))
    monkeypatch.setattr(Path, "unlink", dies_second(real_unlink))
    with pytest.raises(KeyboardInterrupt):
        remove_marked(folder)
    monkeypatch.undo()


def test_an_old_output_a_crash_left_half_deleted_is_deleted_by_the_next_run(tmp_path, monkeypatch):
    ds = tmp_path / "ds"
    for sub in ("a", "b", "c"):
        (ds / "shards" / sub).mkdir(parents=True)
    (ds / "meta").mkdir()
    (ds / "meta" / "info.json").write_text('{"format": "and-dataset"}')
    old = aside_path(ds)
    os.rename(ds, old)
    (old / "meta" / "info.json").unlink()  # the marker first: no longer DATASET.owns(old)
    _half_deleted(old, monkeypatch)
    assert (old / DELETING_MARK).is_file() and not DATASET.owns(old)
    with building(ds, DATASET) as tmp:  # before: ".ds.replaced ... not an earlier output"
        (tmp / "meta").mkdir()
        (tmp / "meta" / "info.json").write_text('{"format": "and-dataset"}')
    assert not old.exists() and DATASET.owns(ds)


def test_a_half_deleted_aside_is_never_put_back_as_the_output(tmp_path):
    out = tmp_path / "demo"
    old = aside_path(out)  # what a kill during its deletion can leave: the marker still in
    (old / "recordings").mkdir(parents=True)
    (old / "demo.json").write_text('{"format": "and-demo"}')
    (old / DELETING_MARK).touch()
    assert DEMO.owns(old)
    with in_place(out, DEMO) as folder:  # no output at `out`: an intact aside would come back
        (folder / "demo.json").write_text('{"format": "and-demo", "seed": 2}')
    assert not old.exists() and json.loads((out / "demo.json").read_text())["seed"] == 2


def test_a_killed_in_place_build_is_cleared_and_a_users_file_keeps_it(tmp_path):
    out = tmp_path / "demo"
    with pytest.raises(KeyboardInterrupt), in_place(out, DEMO) as folder:
        assert (folder / PARTIAL_MARK).is_file()
        (folder / "contact_sheet.png").write_bytes(b"half")
        clear_stopped_build(out, lambda _: True)  # its own build is not a stopped one
        assert (folder / "contact_sheet.png").is_file()
        raise KeyboardInterrupt
    assert not out.exists()  # an interrupt removes it; a kill -9 leaves it, as here:
    out.mkdir()
    (out / PARTIAL_MARK).touch()
    (out / "contact_sheet.png").write_bytes(b"half")
    with in_place(out, DEMO) as folder:  # before: "exists and is not an and-build demo output"
        (folder / "demo.json").write_text('{"format": "and-demo"}')
    assert sorted(p.name for p in out.iterdir()) == ["demo.json"]
    for f in list(out.iterdir()):
        f.unlink()
    (out / PARTIAL_MARK).touch()
    (out / "notes.txt").write_text("the user's")  # not a file of a demo: not ours to clear
    with pytest.raises(OutputError, match="exists and is not an and-build demo output"):
        with in_place(out, DEMO):
            pass
    assert (out / "notes.txt").read_text() == "the user's"


def test_only_a_temporary_of_an_own_file_counts_as_the_toolkits(tmp_path):
    """``.<own file>.tmp`` (a write a crash stopped) is ours; a user's ``.notes.tmp``, or a
    link at a temporary's name, is not: --overwrite would have deleted it with the output."""
    from and_dataset.core.atomic import foreign_file

    ds = tmp_path / "ds"
    (ds / "meta").mkdir(parents=True)
    (ds / "meta" / "info.json").write_text('{"format": "and-dataset"}')
    (ds / "meta" / ".stats.json.tmp").write_text("half")  # a temporary of meta/stats.json
    assert foreign_file(ds, DATASET) is None
    (ds / ".notes.tmp").write_text("the user's")
    assert foreign_file(ds, DATASET) == ".notes.tmp"
    (ds / ".notes.tmp").unlink()
    (ds / "meta" / ".recordings.json.tmp").symlink_to(tmp_path / "elsewhere")
    assert foreign_file(ds, DATASET) == "meta/.recordings.json.tmp"


# A file of the user's named like one of the output's own, beside it or in a folder of the
# user's: each is refused by --overwrite (before, a pattern's "*" crossed "/" and
# "[0-9]*" took any name starting with a digit, so these were deleted with the output).
LOOK_ALIKES = {
    "embed-frames": ["00000.my_labels.parquet", "2024_notes/x.parquet"],
    "hub": ["shards/00000.my_labels.parquet", "points/old/backup.parquet"],
    "lerobot": ["data/chunk-000/file-000.orig.parquet", "data/chunk-000-backup/file-000.parquet"],
    "vint": ["my_run_2/1.jpg", "walk_0/old/0.jpg"],
    "lookout-release": [
        f"mine/{K_FILE}",  # a folder of the user's beside the session folders
        f"walk/{FRAMES_DIR}/0_mine_undistorted_96_30.png",
    ],
}


@pytest.mark.parametrize("fmt", sorted(LOOK_ALIKES))
def test_overwrite_refuses_look_alikes_of_an_exports_files(site, fmt):
    out = site / "exp"
    args = ["export", site / "ds", "--format", fmt, "--out", out, "--quiet", "--allow-unblurred"]
    if fmt in ("embed-frames", "hub"):
        args.remove("--allow-unblurred")
    code, output = invoke(*args)
    assert code == 0, output
    for rel in LOOK_ALIKES[fmt]:
        planted = out / rel
        planted.parent.mkdir(parents=True, exist_ok=True)
        planted.write_bytes(b"the user's file")
        before = tree_digest(out)
        code, output = invoke(*args, "--overwrite")
        assert_refused(code, output, f"holds {rel}, which this toolkit did not write")
        assert tree_digest(out) == before
        planted.unlink()
    code, output = invoke(*args, "--overwrite")  # its own files only: replaced
    assert code == 0, output


def test_segment_overwrite_refuses_look_alikes_of_a_datasets_files(site):
    ds = site / "ds"
    args = ["segment", site / "work", "--allow-unblurred", "--quiet", "--out", ds, "--overwrite"]
    for rel in ("shards/00000.my_labels.parquet", "meta/notes/mine.json", "points/old/x.parquet"):
        planted = ds / rel
        planted.parent.mkdir(parents=True, exist_ok=True)
        planted.write_bytes(b"the user's file")
        before = tree_digest(ds)
        code, output = invoke(*args)
        assert_refused(code, output, f"holds {rel}, which this toolkit did not write")
        assert tree_digest(ds) == before
        planted.unlink()


def test_own_file_patterns_match_one_folder_level_at_a_time():
    import fnmatch

    from and_dataset.core.own_files import OwnFiles, is_own, literal

    names = ["a.json", "00000.parquet", "x.y", "[a]", "a*b", "", "-", "!x", "é.png"]
    for pattern in ["*.json", "?????.parquet", "[!a]*", "*", "[a-c]*", "[[]a]", "[]x]"]:
        for name in names:  # within one component: as fnmatch
            assert is_own(name, pattern) == fnmatch.fnmatchcase(name, pattern), (name, pattern)
    assert is_own("shards/00012.clips.parquet", "shards/<n>.clips.parquet")
    for rel in (
        "shards/x.clips.parquet",
        "shards/0012a.clips.parquet",
        "old/shards/1.clips.parquet",
    ):
        assert not is_own(rel, "shards/<n>.clips.parquet")
    assert not is_own("notes/a.json", "*.json") and is_own("notes/a.json", "*/*.json")
    for name in ("walk[1]*?", "a<n>b", "plain"):  # a name listed as it is names itself only
        assert is_own(name, literal(name)) and not is_own(name + "x", literal(name))
    assert not is_own("a12b", literal("a<n>b"))
    for bad in ("[z-a]", "[!]", "x[z-a]"):  # a set no name matches, in an edited marker
        assert not is_own("a", bad) and not is_own("x", bad)
    own = OwnFiles([f"{literal(f'walk_{k}')}/<n>.jpg" for k in range(1000)] + ["export.json"])
    assert own.covers("walk_999/12.jpg") and own.covers("export.json")
    assert not own.covers("walk_1000/12.jpg") and not own.covers("walk_9/x.jpg")


def test_a_killed_blurs_temporary_frame_is_the_recordings_own(tmp_path):
    """The blur engine's temporary is ``.<frame file>.<pid>.blurtmp``: a recording a killed
    blur left can be replaced by --overwrite; another hidden file there cannot."""
    from and_dataset.core.atomic import INGESTED, foreign_file

    rec = tmp_path / "rec"
    (rec / "frames").mkdir(parents=True)
    (rec / "manifest.json").write_text("{}")
    (rec / "frames" / "000002.jpg").write_bytes(b"jpeg")
    (rec / "frames" / ".000002.jpg.99999.blurtmp").write_bytes(b"a killed blur's frame")
    assert foreign_file(rec, INGESTED) is None
    (rec / "frames" / ".notes.blurtmp").write_text("mine")
    assert foreign_file(rec, INGESTED) == "frames/.notes.blurtmp"
