"""Hostile and careless outputs: ``--overwrite`` on a user's own file, two writers on one
output at once, links planted where a command writes, and interrupted replacements.

Each case asserts the one-line message, the exit code, and that no file outside the
output changed (every file under the test's folder hashed before and after).
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing as mp
import os
import shutil
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import torch
from click.testing import CliRunner
from race_child import run_in_child as _run_in_child
from test_release_import import N, make_session

from and_cli.build import main as build_main
from and_cli.train import main as train_main
from and_dataset.blur.records import read_blur_records
from and_dataset.core.atomic import DATASET, EXPORT, INGESTED, building, mark_container
from and_dataset.core.errors import OutputError
from and_dataset.core.file_outputs import owns_file, record_path, writing_file
from and_dataset.core.locks import lock_path
from and_dataset.ingest.ingested import is_complete, read_ingested
from and_dataset.lookout.train.runs import Metrics, RunFolder, create, save_checkpoint
from and_dataset.shards.validate import validate_dataset
from conftest import TINY


def tree(root: Path, skip: Path | None = None) -> dict[str, str]:
    """sha256 (or link target) of every file under ``root`` except under ``skip``."""
    out = {}
    for dirpath, dirs, files in os.walk(root):
        here = Path(dirpath)
        if skip is not None and (here == skip or skip in here.parents):
            continue
        for name in files + [d for d in dirs if (here / d).is_symlink()]:
            p = here / name
            if skip is not None and p == skip:
                continue
            if p.is_symlink():
                out[str(p)] = "-> " + os.readlink(p)
            else:
                out[str(p)] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def one_error(r, *parts: str) -> str:
    """The result's one ``error:`` line, holding every one of ``parts``."""
    text = r.stderr if r.stderr_bytes is not None else r.output
    assert r.exit_code == 1, (r.exit_code, r.output, text)
    lines = [ln for ln in text.splitlines() if ln.strip()]
    errors = [ln for ln in lines if ln.startswith("error: ")]
    assert len(errors) == 1 and "Traceback" not in text, text
    for part in parts:
        assert part in errors[0], errors[0]
    return errors[0]


def build(*args):
    return CliRunner().invoke(build_main, [str(a) for a in args])


def train(*args):
    return CliRunner().invoke(train_main, [str(a) for a in args])


# -- 1. --overwrite replaces only what the command wrote ----------------------------------


@pytest.fixture(scope="module")
def photo(tmp_path_factory) -> Path:
    """A small photo (no face in it: the blurred copy is the photo, byte for byte)."""
    from PIL import Image

    path = tmp_path_factory.mktemp("photo") / "face.jpg"
    rng = np.random.default_rng(1)
    Image.fromarray(rng.integers(0, 255, (64, 64, 3), np.uint8)).save(path, quality=90)
    return path


def test_blur_image_overwrite_keeps_a_users_photo(photo, tmp_path):
    mine = tmp_path / "myout" / "photo.jpg"
    mine.parent.mkdir()
    mine.write_bytes(b"my own photo")
    before = tree(tmp_path)
    r = build("blur", "--image", photo, "--out", mine, "--overwrite", "--no-progress")
    one_error(r, str(mine), "was not written by this command", "not replaced")
    assert tree(tmp_path) == before
    # Its own output is replaced: written once, then again with --overwrite.
    ours = tmp_path / "ours" / "photo.jpg"
    assert build("blur", "--image", photo, "--out", ours, "--no-progress").exit_code == 0
    assert ours.read_bytes() == photo.read_bytes() and record_path(ours).is_file()
    r = build("blur", "--image", photo, "--out", ours, "--overwrite", "--no-progress")
    assert r.exit_code == 0, r.output
    # ... but not once a user has changed it.
    ours.write_bytes(ours.read_bytes() + b"edited")
    before = tree(tmp_path)
    r = build("blur", "--image", photo, "--out", ours, "--overwrite", "--no-progress")
    one_error(r, str(ours), "was not written by this command (or was changed since)")
    assert tree(tmp_path) == before


def test_blur_vrs_overwrite_keeps_a_users_output_and_log(aea_vrs, tmp_path):
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("my notes\n")
    (mine / "data.csv").write_text("a,b\n1,2\n")
    before = tree(tmp_path)
    r = build("blur-vrs", aea_vrs, mine / "notes.txt", "--overwrite", "--no-progress")
    one_error(r, str(mine / "notes.txt"), "was not written by this command", "OUTPUT")
    assert tree(tmp_path) == before
    out = tmp_path / "out.vrs"
    r = build("blur-vrs", aea_vrs, out, "--log", mine / "data.csv", "--overwrite", "--no-progress")
    one_error(r, str(mine / "data.csv"), "was not written by this command", "--log")
    assert tree(tmp_path) == before and not out.exists()
    # Its own VRS and log: replaced with --overwrite.
    log = tmp_path / "log.jsonl"
    assert build("blur-vrs", aea_vrs, out, "--log", log, "--no-progress").exit_code == 0
    first = out.stat().st_ino
    r = build("blur-vrs", aea_vrs, out, "--log", log, "--overwrite", "--no-progress")
    assert r.exit_code == 0, r.output
    assert out.stat().st_ino != first and owns_file(out) and owns_file(log)  # a new file
    assert len(log.read_text().splitlines()) == 9  # a header, then the 8 RGB frames
    assert not [p for p in tmp_path.iterdir() if p.name.endswith((".tmp", ".lock", ".partial"))]


def test_predict_overwrite_keeps_a_users_csv(tmp_path):
    mine = tmp_path / "mine" / "data.csv"
    mine.parent.mkdir()
    mine.write_text("t_ns,x\n1,2\n")
    (tmp_path / "run").mkdir()
    make_session(tmp_path / "release")
    work = tmp_path / "work"
    assert build("import-release", tmp_path / "release", "--out", work, "--quiet").exit_code == 0
    before = tree(tmp_path)
    r = train("predict", tmp_path / "run", work / "Plaza_jan10", "--out", mine, "--overwrite")
    one_error(r, str(mine), "was not written by this command", "not replaced")
    assert tree(tmp_path) == before


def test_writing_file_replaces_its_own_file_only(tmp_path):
    out = tmp_path / "f.csv"
    with writing_file(out) as tmp:
        tmp.write_text("ours\n")
    assert out.read_text() == "ours\n"
    with writing_file(out, overwrite=True) as tmp:
        tmp.write_text("ours again\n")
    assert out.read_text() == "ours again\n"
    shutil.copy(out, tmp_path / "copy.csv")  # the same bytes, but no record of ours
    with pytest.raises(OutputError, match="was not written by this command"):
        with writing_file(tmp_path / "copy.csv", overwrite=True):
            pass
    with pytest.raises(OutputError, match="exists; use --overwrite"):
        with writing_file(out):
            pass


def test_a_changed_location_is_refused_naming_both(tmp_path):
    make_session(tmp_path / "release")
    work = tmp_path / "work"
    r = build("import-release", tmp_path / "release", "--out", work, "--quiet")
    assert r.exit_code == 0, r.output
    r = build(
        "import-release", tmp_path / "release", "--out", work, "--location", "Campus", "--quiet"
    )
    line = one_error(r, "already imported", "location 'Plaza' -> 'Campus'", "--overwrite")
    assert "skipped" not in r.output, line
    assert read_ingested(work / "Plaza_jan10").manifest["location"] == "Plaza"
    r = build(
        "import-release",
        tmp_path / "release",
        "--out",
        work,
        "--location",
        "Campus",
        "--overwrite",
        "--quiet",
    )
    assert r.exit_code == 0, r.output
    assert read_ingested(work / "Plaza_jan10").manifest["location"] == "Campus"


# -- 2. one writer at a time, and never another's .partial --------------------------------

HOLD_BUILD = """
import sys
from pathlib import Path
from and_dataset.core.atomic import DATASET, EXPORT, INGESTED, building, mark_container
with building(Path(sys.argv[1]), INGESTED) as tmp:
    (tmp / "frame.jpg").write_bytes(b"half")
    print("building", flush=True)
    sys.stdin.read()
"""


def test_building_leaves_another_process_partial_alone(tmp_path):
    import subprocess

    final = tmp_path / "work" / "rec"
    proc = subprocess.Popen(
        [sys.executable, "-c", HOLD_BUILD, str(final)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])},
    )
    try:
        assert proc.stdout.readline().strip() == "building"
        partial = final.parent / ".rec.partial"
        with pytest.raises(OutputError, match="is writing this --out now"):
            with building(final, INGESTED):
                pass
        assert (partial / "frame.jpg").read_bytes() == b"half"
    finally:
        proc.stdin.close()
        proc.wait(timeout=60)


def test_an_empty_partial_a_build_killed_before_its_mark_left_is_cleared(tmp_path):
    """A SIGKILL between the build folder's mkdir and its mark leaves it empty; the rerun
    goes on (it refused before: "not a build folder of this toolkit")."""
    final = tmp_path / "rec"
    (tmp_path / ".rec.partial").mkdir()
    with building(final, INGESTED) as tmp:
        (tmp / "manifest.json").write_text('{"format": "and-ingested"}')
    assert (final / "manifest.json").is_file() and not (tmp_path / ".rec.partial").exists()


def test_a_partial_not_marked_as_ours_is_not_removed(tmp_path):
    final = tmp_path / "rec"
    users = tmp_path / ".rec.partial"
    users.mkdir()
    (users / "thesis.tex").write_text("mine")
    with pytest.raises(OutputError, match=r"\.rec\.partial beside it is not a build folder"):
        with building(final, INGESTED):
            pass
    assert (users / "thesis.tex").read_text() == "mine"
    victim = tmp_path / "victim"
    victim.mkdir()
    (victim / "a").write_text("keep")
    shutil.rmtree(users)
    users.symlink_to(victim)
    with pytest.raises(OutputError, match="not a build folder"):
        with building(final, INGESTED):
            pass
    assert (victim / "a").read_text() == "keep"


# The race: writers started together (fork, after a barrier) on one --out, many times.


SEGMENT = ["--past", "2", "--future", "2", "--step", "0.1", "--stride", "0.1"]


def _inputs(base: Path) -> None:
    """The writers' small inputs, made once: two release sessions (32 and 48 px frames), a
    synthetic frame-folder recording, a work folder, its dataset and a folder of images."""
    from PIL import Image

    from and_dataset.synthetic import SynthOptions, synthesize

    if (base / "images").exists():
        return
    make_session(base / "release0", size=32)
    make_session(base / "release1", size=48)
    synthesize(base / "synth", SynthOptions(seed=1, duration_s=1.0, image_size=64), progress=False)
    r = build("import-release", base / "release0", "--out", base / "work", "--quiet")
    assert r.exit_code == 0, r.output
    r = build("segment", base / "work", "--out", base / "dataset", *SEGMENT, "--quiet")
    assert r.exit_code == 0, r.output
    writers = _writers(base, made=True)
    r = build(*writers["ingest"], "--out", base / "ingested", "--quiet")
    assert r.exit_code == 0, r.output
    (base / "images").mkdir()
    rng = np.random.default_rng(2)
    for i in range(3):
        Image.fromarray(rng.integers(0, 255, (48, 48, 3), np.uint8)).save(
            base / "images" / f"{i}.png"
        )


def _writers(base: Path, made: bool = False) -> dict[str, list[str]]:
    if not made:
        _inputs(base)
    rec = str(base / "synth" / "synth_seed1")
    return {
        "import-a": ["import-release", str(base / "release0"), "--threads", "1"],
        "import-b": ["import-release", str(base / "release1"), "--threads", "1"],
        "ingest": ["ingest", "--folder", rec, "--name", "Plaza_jan10", "--location", "Plaza"]
        + ["--width", "40", "--height", "40", "--focal", "20", "--frame-workers", "1"],
        "synth": ["synth", "--duration", "0.3", "--size", "32", "--fps", "10", "--name", "s"],
        "segment": ["segment", str(base / "work"), *SEGMENT],
        "export": ["export", str(base / "dataset"), "--embed-frames"],
        "blur-images": ["blur", "--image", str(base / "images"), "--no-progress"],
    }


def _check_output(out: Path, base: Path, names: set[str]) -> str:
    """What ``out`` is after a race; fails on anything but a complete output of one
    writer, with no build folder or lock left beside it."""
    leftovers = [p.name for p in out.parent.iterdir() if p.name.endswith((".partial", ".lock"))]
    if out.is_dir():
        leftovers += [p.name for p in out.iterdir() if p.name.endswith((".partial", ".lock"))]
    assert not leftovers, leftovers
    if not out.exists():
        return "nothing"
    rec = out / "Plaza_jan10"
    if rec.exists():
        assert is_complete(rec)
        ing = read_ingested(rec)
        size = ing.image(0).shape[0]
        sizes = {ing.image(i).shape[0] for i in range(len(ing))}
        assert sizes == {size}  # every frame from one run, none from the other
        if size == 40:  # the synthetic recording, ingested
            ref = base / "ingested" / "Plaza_jan10"  # the same ingest, run alone
            assert tree(rec / "frames") == {
                k.replace(str(ref), str(rec)): v for k, v in tree(ref / "frames").items()
            }
            return "ingest"
        assert len(ing) == N and size in (32, 48)
        records = read_blur_records(rec)
        assert len(records) == N and all(r.matches(rec) for r in records.values())
        return f"import-{'a' if size == 32 else 'b'}"
    if DATASET.owns(out):
        report = validate_dataset(out, deep=True)
        assert report.ok, report.problems
        return "segment"
    if EXPORT.owns(out):
        marker = json.loads((out / "export.json").read_text())
        files = sorted(p.name for p in out.glob("*.parquet"))
        assert len(files) == marker["shards"] and files
        for f in files:
            assert pq.read_table(out / f).num_rows > 0
        return "export"
    if (out / "s").exists():
        scene = json.loads((out / "s" / "ground_truth" / "scene.json").read_text())
        assert scene.get("complete") is True
        return "synth"
    if (out / ".and-blur.json").exists():
        assert sorted(p.name for p in out.iterdir()) == [
            ".and-blur.json",
            "0.png",
            "1.png",
            "2.png",
        ]
        for i in range(3):
            assert (out / f"{i}.png").read_bytes() == (base / "images" / f"{i}.png").read_bytes()
        return "blur-images"
    assert sorted(p.name for p in out.iterdir()) == [".and-work.json"], list(out.iterdir())
    return "nothing"


def race(
    base: Path, a: str, b: str, rounds: int, overwrite: bool, seconds: float = 1e9
) -> set[str]:
    """Race writers ``a`` and ``b`` on one --out ``rounds`` times (or fewer, once
    ``seconds`` have passed, at least 2); every exit is 0 or a one-line error, and what
    is left is one writer's complete output."""
    ctx = mp.get_context("spawn")
    writers = _writers(base)
    seen = set()
    start = time.monotonic()
    for i in range(rounds):
        if i >= 2 and time.monotonic() - start > seconds:
            break
        out = base / f"out_{a}_{b}_{i}"
        inputs = tree(base, skip=None)
        barrier = ctx.Barrier(2)
        logs = [base / f"log_{a}_{b}_{i}_{k}.txt" for k in range(2)]
        procs = []
        for name, log in zip((a, b), logs, strict=True):
            argv = [*writers[name], "--out", str(out), "--quiet"]
            if overwrite:
                argv.append("--overwrite")
            procs.append(ctx.Process(target=_run_in_child, args=(argv, str(log), barrier)))
        for p in procs:
            p.start()
        for p in procs:
            p.join(timeout=120)
        codes = [p.exitcode for p in procs]
        texts = [log.read_text() for log in logs]
        for code, text in zip(codes, texts, strict=True):
            assert code in (0, 1), (a, b, codes, texts)
            assert "Traceback" not in text, text
            if code == 1:
                assert len([ln for ln in text.splitlines() if ln.startswith("error:")]) >= 1
        seen.add(_check_output(out, base, {a, b}))
        after = tree(base)
        changed = [k for k in inputs if after.get(k) != inputs[k] and not k.startswith(str(out))]
        changed = [k for k in changed if not Path(k).name.startswith("log_")]
        assert not changed, changed
        for log in logs:
            log.unlink()
    return seen


NAMES = ["import-a", "import-b", "ingest", "synth", "segment", "export", "blur-images"]
PAIRS = [(a, b) for i, a in enumerate(NAMES) for b in NAMES[i:]]


@pytest.fixture(scope="module")
def race_base(tmp_path_factory):
    base = tmp_path_factory.mktemp("race")
    _inputs(base)
    return base


@pytest.mark.parametrize(("a", "b"), PAIRS, ids=[f"{a}+{b}" for a, b in PAIRS])
def test_two_writers_on_one_out(race_base, a, b):
    rounds = 6 if {a, b} <= {"import-a", "import-b"} else 2
    race(race_base, a, b, rounds, overwrite=False)


@pytest.mark.slow
@pytest.mark.parametrize(("a", "b"), PAIRS, ids=[f"{a}+{b}" for a, b in PAIRS])
def test_two_writers_on_one_out_many_times(race_base, a, b):
    """AND_RACE_ROUNDS rounds a pair (default 20), bounded to AND_RACE_SECONDS (8)."""
    rounds = int(os.environ.get("AND_RACE_ROUNDS", "20"))
    race(race_base, a, b, rounds, False, float(os.environ.get("AND_RACE_SECONDS", "8")))


def test_two_overwriting_imports_leave_one_whole_recording(race_base):
    """--overwrite in both, on a folder already holding a complete import (the case that
    left 272 of 300 frames missing, or frames of the other run)."""
    seen = set()
    for _ in range(8):  # today's code fails this within 8 rounds
        out = race_base / "over"
        shutil.rmtree(out, ignore_errors=True)
        r = build("import-release", race_base / "release1", "--out", out, "--quiet")
        assert r.exit_code == 0, r.output
        ctx = mp.get_context("spawn")
        barrier = ctx.Barrier(2)
        writers = _writers(race_base)
        procs = [
            ctx.Process(
                target=_run_in_child,
                args=(
                    [*writers[w], "--out", str(out), "--quiet", "--overwrite"],
                    "/dev/null",
                    barrier,
                ),
            )
            for w in ("import-a", "import-b")
        ]
        for p in procs:
            p.start()
        for p in procs:
            p.join(timeout=120)
        assert all(p.exitcode in (0, 1) for p in procs)
        seen.add(_check_output(out, race_base, set()))
    assert seen <= {"import-a", "import-b"}


# -- 3. no write through a planted link --------------------------------------------------


def test_a_symlinked_lock_file_is_refused_and_its_target_kept(tmp_path):
    make_session(tmp_path / "release")
    victim = tmp_path / "victim.txt"
    victim.write_text("precious\n")
    out = tmp_path / "work"
    lock_path(out).symlink_to(victim)
    before = tree(tmp_path)
    r = build("import-release", tmp_path / "release", "--out", out, "--quiet")
    one_error(r, str(lock_path(out)), "is a symlink where the lock of this --out belongs")
    assert tree(tmp_path) == before and not out.exists()
    # The same for a lock beside a recording inside the work folder.
    lock_path(out).unlink()
    mark_container(out, INGESTED)  # a work folder, as import-release leaves one
    lock_path(out / "Plaza_jan10").symlink_to(victim)
    before = tree(tmp_path)
    r = build("import-release", tmp_path / "release", "--out", out, "--quiet")
    one_error(r, "is a symlink where the lock", ".Plaza_jan10.lock")
    assert tree(tmp_path, skip=out) == {k: v for k, v in before.items() if "/work/" not in k}
    assert victim.read_text() == "precious\n" and not (out / "Plaza_jan10").exists()


def test_ingest_write_probe_and_rerun_temp_go_through_no_link(tmp_path):
    from and_dataset.synthetic import SynthOptions, synthesize

    rec = synthesize(
        tmp_path / "s", SynthOptions(seed=1, duration_s=0.5, image_size=64), progress=False
    )
    victim = tmp_path / "victim.txt"
    victim.write_text("precious\n")
    work = tmp_path / "work"
    mark_container(work, INGESTED)
    (work / ".walk.write-test").symlink_to(victim)
    before = tree(tmp_path, skip=work)
    r = build("ingest", "--folder", rec.path, "--name", "walk", "--out", work, "--quiet")
    one_error(r, ".walk.write-test", "is a symlink or not a regular file", "not followed")
    assert tree(tmp_path, skip=work) == before and not (work / "walk").exists()
    (work / ".walk.write-test").unlink()
    r = build("ingest", "--folder", rec.path, "--name", "walk", "--out", work, "--quiet")
    assert r.exit_code == 0, r.output
    out = tmp_path / "view.rrd"
    (tmp_path / ".view.rrd.tmp").symlink_to(victim)
    before = tree(tmp_path, skip=work)
    r = build("viz", work / "walk", "--rerun", out, "--quiet", "--allow-unblurred")
    one_error(r, ".view.rrd.tmp", "is a symlink or not a regular file", "not followed")
    assert tree(tmp_path, skip=work) == before and not out.exists()


def test_a_fifo_lock_file_does_not_hang(tmp_path):
    out = tmp_path / "ds"
    os.mkfifo(lock_path(out))
    r = build("synth", "--out", out, "--duration", "0.2", "--size", "32", "--quiet")
    one_error(r, "is not a regular file where the lock of this --out belongs")


def test_checkpoints_and_metrics_never_go_through_planted_links(tmp_path):
    run = RunFolder(tmp_path / "run")
    run.checkpoints.mkdir(parents=True)
    run.metrics.write_text("step,split,loss,trans,rot,lr,grad_norm,steps_per_s,clips\n")
    victim = tmp_path / "victim.bin"
    victim.write_bytes(b"precious")
    state = {"step": 1, "w": torch.zeros(3)}
    for name in (".step_00000001.pt.tmp", ".last.pt.tmp"):
        link = run.checkpoints / name
        link.symlink_to(victim)
        before = tree(tmp_path)
        with pytest.raises(OutputError, match="is a symlink or not a regular file"):
            save_checkpoint(run, state, 1, keep=3)
        assert victim.read_bytes() == b"precious"
        assert {k: v for k, v in tree(tmp_path).items() if "checkpoints/step_" not in k} == {
            k: v for k, v in before.items() if "checkpoints/step_" not in k
        }
        link.unlink()
    link = run.path / ".metrics.csv.tmp"
    link.symlink_to(victim)
    with pytest.raises(OutputError, match="is a symlink or not a regular file"):
        Metrics(run.metrics).truncate_after(0)
    assert victim.read_bytes() == b"precious"
    link.unlink()
    run.metrics.unlink()
    run.metrics.symlink_to(victim)  # appended to only when it is a file of the run's
    with pytest.raises(OutputError, match="is a symlink or not a regular file"):
        Metrics(run.metrics).write({"step": 1, "split": "train", "loss": 1.0})
    assert victim.read_bytes() == b"precious"


def test_fit_resume_writes_no_temporary_file_through_a_link(train_dataset, tmp_path):
    run = tmp_path / "run"
    sets = [a for s in TINY + ["train.val_split=''", "train.log_every=1"] for a in ("--set", s)]
    base = ["fit", "--data", train_dataset, "--out", run, "--quiet"]
    r = train(*base, *sets, "--set", "train.steps=3", "--stop-after", "1")
    assert r.exit_code == 0, r.output
    victim = tmp_path / "victim.bin"
    victim.write_bytes(b"precious")
    (run / "checkpoints" / ".step_00000002.pt.tmp").symlink_to(victim)
    (run / ".metrics.csv.tmp").symlink_to(victim)
    (run / ".curves.png.tmp").symlink_to(victim)
    before = tree(tmp_path, skip=run)
    r = train(*base, "--resume", "--stop-after", "2")
    one_error(r, "is a symlink or not a regular file", "not followed")
    assert tree(tmp_path, skip=run) == before and victim.read_bytes() == b"precious"


# -- 9. pruning and interrupted replacements ----------------------------------------------


def test_pruning_keeps_checkpoints_the_trainer_did_not_name(tmp_path):
    run = RunFolder(tmp_path / "run")
    run.checkpoints.mkdir(parents=True)
    mine = run.checkpoints / "step_00000001_keep.pt"
    mine.write_bytes(b"the one I want")
    for step in range(1, 6):
        save_checkpoint(run, {"step": step}, step, keep=2)
    names = sorted(p.name for p in run.checkpoints.iterdir())
    assert names == ["last.pt", "step_00000001_keep.pt", "step_00000004.pt", "step_00000005.pt"]
    assert mine.read_bytes() == b"the one I want"
    assert torch.load(run.last, weights_only=True)["step"] == 5
    with pytest.raises(OutputError, match="holds checkpoints/step_00000001_keep.pt, which"):
        create(run, {"format": "x"}, "", overwrite=True)  # fit --overwrite: refused, yours stay
    assert mine.read_bytes() == b"the one I want"
    mine.unlink()
    create(run, {"format": "x"}, "", overwrite=True)
    assert list(run.checkpoints.iterdir()) == []


def test_checkpoints_past_step_10_to_the_8_are_pruned_by_step_and_replaced(tmp_path):
    """``step_{:08d}`` has 9 digits from step 10^8 on: pruning orders by the step (by name,
    step_100000000 sorts before step_99999999 and the newest would go), and --overwrite
    knows them as fit's own."""
    run = RunFolder(tmp_path / "run")
    run.checkpoints.mkdir(parents=True)
    for step in (99_999_998, 99_999_999, 100_000_000):
        save_checkpoint(run, {"step": step}, step, keep=2)
    names = sorted(p.name for p in run.checkpoints.iterdir())
    assert names == ["last.pt", "step_100000000.pt", "step_99999999.pt"]
    create(run, {"format": "x"}, "", overwrite=True)
    assert list(run.checkpoints.iterdir()) == []


def test_an_interrupted_overwrite_is_named_then_restored(tmp_path):
    make_session(tmp_path / "release", name="Plaza_jan10")
    make_session(tmp_path / "release", name="Gates_jan11")
    work = tmp_path / "work"
    assert build("import-release", tmp_path / "release", "--out", work, "--quiet").exit_code == 0
    # An --overwrite stopped after it set the old recording aside, before the new arrived.
    os.rename(work / "Plaza_jan10", work / ".Plaza_jan10.replaced")
    clips = ["--past", "2", "--future", "2", "--step", "0.1", "--stride", "0.1"]
    r = build("segment", work, "--out", tmp_path / "ds", *clips, "--quiet")
    assert r.exit_code == 0, r.output
    assert (
        f"skipping {work / 'Plaza_jan10'}: an interrupted --overwrite left its earlier "
        "recording at .Plaza_jan10.replaced; rerun the ingest (or import-release) of it"
    ) in r.stderr
    # The next import puts it back, whole.
    r = build("import-release", tmp_path / "release", "--out", work, "--quiet")
    assert r.exit_code == 0, r.output
    assert "skipped   Plaza_jan10" in r.output and not (work / ".Plaza_jan10.replaced").exists()
    assert is_complete(work / "Plaza_jan10") and len(read_ingested(work / "Plaza_jan10")) == N


def test_segment_names_the_builds_a_killed_ingest_left(tmp_path):
    """After a killed ingest or run, segment builds from the finished recordings and warns,
    one line each, of the ``.<name>.partial`` builds it leaves out."""
    from and_dataset.core.atomic import PARTIAL_MARK

    for name in ("Plaza_jan10", "Gates_jan11", "Hall_jan12"):
        make_session(tmp_path / "release", name=name)
    work = tmp_path / "work"
    assert build("import-release", tmp_path / "release", "--out", work, "--quiet").exit_code == 0
    # kill -9 before the rename that finishes a build: its folder is still .<name>.partial
    os.rename(work / "Plaza_jan10", work / ".Plaza_jan10.partial")
    (work / ".Plaza_jan10.partial" / PARTIAL_MARK).write_text('{"pid": 1}\n')
    # a killed --overwrite of a complete recording: that recording is used, nothing to say
    shutil.copytree(work / "Gates_jan11", work / ".Gates_jan11.partial")
    (work / ".Gates_jan11.partial" / PARTIAL_MARK).write_text('{"pid": 1}\n')
    (work / ".notes.partial").mkdir()  # not a build of ours (no mark)
    clips = ["--past", "2", "--future", "2", "--step", "0.1", "--stride", "0.1"]
    r = build("segment", work, "--out", tmp_path / "ds", *clips, "--quiet")
    assert r.exit_code == 0, r.output
    assert [ln for ln in r.stderr.splitlines() if ln.startswith("skipping")] == [
        f"skipping {work / 'Plaza_jan10'}: its ingest did not finish "
        f"({work / '.Plaza_jan10.partial'} is left by an interrupted or running build); "
        "rerun the ingest or run to complete it"
    ]
    assert "segmented 2 recordings" in r.output
