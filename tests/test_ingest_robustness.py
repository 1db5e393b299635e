"""Damaged frame folders and VRS files: one line naming the file, the other recordings of a
batch carry on; a stopped run leaves no build folder that its rerun cannot remove."""

from __future__ import annotations

import json
import shutil
import time
from pathlib import Path

import pytest
from click.testing import CliRunner

from and_cli.build import main
from and_dataset.core.atomic import PARTIAL_MARK
from and_dataset.ingest.ingested import is_complete
from and_dataset.sources.folder import FolderFrames


def build(*args):
    result = CliRunner().invoke(main, [*map(str, args)])
    return result.exit_code, result.stdout, result.stderr


def error_lines(stderr: str) -> list[str]:
    return [ln for ln in stderr.splitlines() if ln.startswith("error: ")]


def assert_one_line_error(code, stderr, *needles):
    assert code == 1, stderr
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), stderr
    assert "Traceback" not in stderr
    for needle in needles:
        assert needle in lines[0], lines[0]


@pytest.fixture(scope="module")
def recs(tmp_path_factory) -> Path:
    """Two synthetic frame folders, long enough for one clip each."""
    from and_dataset.synthetic import SynthOptions, synthesize

    root = tmp_path_factory.mktemp("robust")
    for seed in (1, 2):
        opts = SynthOptions(seed=seed, duration_s=6.0, image_size=64, frame_stride=3)
        synthesize(root, opts, name=f"walk{seed}", progress=False)
    return root


def damaged_copy(recs: Path, tmp_path: Path) -> Path:
    return shutil.copytree(recs / "walk1", tmp_path / "bad")


def manifest(tmp_path: Path, bad: Path, good: Path) -> Path:
    path = tmp_path / "m.toml"
    path.write_text(
        f'[[recording]]\nfolder = "{bad}"\nlocation = "l1"\n'
        f'[[recording]]\nfolder = "{good}"\nlocation = "l2"\n'
    )
    return path


def assert_good_one_ingested(code, stdout, stderr, work: Path, *needles):
    assert code == 1, stderr
    assert "Traceback" not in stderr
    [line] = error_lines(stderr)
    for needle in needles:
        assert needle in line, line
    assert is_complete(work / "walk2"), stdout
    assert sorted(p.name for p in work.iterdir()) == [".and-work.json", "walk2"]


def test_a_zero_byte_frame_is_one_line_naming_it(recs, tmp_path):
    bad = damaged_copy(recs, tmp_path)
    frame = sorted((bad / "rgb").glob("*.jpg"))[2]
    frame.write_bytes(b"")
    code, _, err = build("ingest", "--folder", bad, "--out", tmp_path / "w", "--quiet")
    assert_one_line_error(code, err, frame.name, "cannot be decoded")


@pytest.mark.parametrize("frame_workers", ["1", "2"])
def test_a_zero_byte_frame_fails_its_recording_only(recs, tmp_path, frame_workers):
    bad = damaged_copy(recs, tmp_path)
    frame = sorted((bad / "rgb").glob("*.jpg"))[2]
    frame.write_bytes(b"")
    m, work = manifest(tmp_path, bad, recs / "walk2"), tmp_path / "w"
    args = ["ingest", "--manifest", m, "--out", work, "--every", "0", "--quiet"]
    code, out, err = build(*args, "--frame-workers", frame_workers)
    assert_good_one_ingested(code, out, err, work, frame.name, "cannot be decoded")


def test_run_builds_the_dataset_of_the_good_recording(recs, tmp_path):
    bad = damaged_copy(recs, tmp_path)
    frame = sorted((bad / "rgb").glob("*.jpg"))[2]
    frame.write_bytes(b"")
    m, work, ds = manifest(tmp_path, bad, recs / "walk2"), tmp_path / "w", tmp_path / "ds"
    code, out, err = build("run", "--manifest", m, "--work", work, "--out", ds, "--quiet")
    assert code == 1, err
    assert "Traceback" not in err and frame.name in error_lines(err)[0]
    assert json.loads((ds / "meta" / "info.json").read_text())["format"] == "and-dataset"
    assert is_complete(work / "walk2") and not (work / "bad").exists()


CALIBRATION_DAMAGE = {
    "short-params": (lambda c: c.update(params=c["params"][:5]), "params holds 5 values"),
    "matrix-1x1": (lambda c: c.update(device_T_camera=[[1]]), "device_T_camera must be a rigid"),
    "nan-param": (lambda c: c["params"].__setitem__(3, float("nan")), "not finite numbers"),
    "inf-cpf": (
        lambda c: c["device_T_cpf"][0].__setitem__(3, float("inf")),
        "device_T_cpf holds values that are not finite",
    ),
    "not-rigid": (
        lambda c: c["device_T_camera"][0].__setitem__(0, 2.0),
        "device_T_camera is not a rotation plus translation",
    ),
}


@pytest.mark.parametrize("damage", sorted(CALIBRATION_DAMAGE))
def test_a_bad_calibration_is_refused_when_read(recs, tmp_path, damage):
    change, needle = CALIBRATION_DAMAGE[damage]
    bad = damaged_copy(recs, tmp_path)
    path = bad / "rgb" / "calibration.json"
    calib = json.loads(path.read_text())
    change(calib)
    path.write_text(json.dumps(calib))  # NaN / Infinity: Python's JSON reads them back
    code, _, err = build("ingest", "--folder", bad, "--out", tmp_path / "w0", "--quiet")
    assert_one_line_error(code, err, "calibration.json", needle)
    code, out, _ = build("check", "--folder", bad)
    assert code == 1 and "calibration.json" in out and needle in out, out
    m, work = manifest(tmp_path, bad, recs / "walk2"), tmp_path / "w"
    code, out, err = build("ingest", "--manifest", m, "--out", work, "--quiet")
    assert_good_one_ingested(code, out, err, work, "calibration.json", needle)


@pytest.mark.parametrize("content", [bytes(range(256)) * 8, b"index,t_ns\n0,1\x00\n"])
def test_a_binary_frame_list_is_one_line(recs, tmp_path, content):
    bad = damaged_copy(recs, tmp_path)
    (bad / "rgb" / "frames.csv").write_bytes(content)
    code, _, err = build("ingest", "--folder", bad, "--out", tmp_path / "w", "--quiet")
    assert_one_line_error(code, err, "frames.csv", "frame list")
    code, out, err = build("check", "--folder", bad)
    assert code == 1 and "Traceback" not in err and "frames.csv: frame list" in out, out + err


@pytest.mark.parametrize("size", [100, 1000, 10_000])
def test_a_vrs_cut_to_its_first_bytes_is_not_readable(aea_vrs, recs, tmp_path, size):
    cut = tmp_path / "cut.vrs"
    cut.write_bytes(aea_vrs.read_bytes()[:size])
    code, _, err = build("ingest", cut, recs / "walk1" / "mps", "--out", tmp_path / "w", "--quiet")
    assert_one_line_error(code, err, "cut.vrs", "not a readable VRS file (")
    code, out, err = build("check", cut)
    assert code == 1 and "Traceback" not in err, err
    assert "cut.vrs: not a readable VRS file (" in out, out


class SlowFrames(FolderFrames):
    """A frame folder whose decode takes 50 ms and logs, per frame, whether the build
    folder it is decoded for was still a build in progress (its partial mark there)."""

    log = ""
    build = ""

    def __getstate__(self) -> dict:
        return {"path": str(self.path), "log": self.log, "build": self.build}

    def __setstate__(self, state: dict) -> None:
        super().__setstate__(state)
        self.log, self.build = state["log"], state["build"]

    def decode(self, index: int, scale: int = 1, decoder: str = "projectaria"):
        time.sleep(0.05)
        alive = (Path(self.build) / PARTIAL_MARK).is_file()
        with open(self.log, "a") as fh:
            fh.write(f"{index} {int(alive)}\n")
        return super().decode(index, scale, decoder)


def test_an_interrupt_stops_the_frame_workers_before_the_build_is_removed(
    recs, tmp_path, monkeypatch
):
    """Ctrl-C during a pooled ingest: no worker decodes or writes a frame once the build
    folder is being removed, so none is left half-removed and the rerun goes through."""
    from and_dataset.core.executors import ProcessExecutor
    from and_dataset.ingest import ranged
    from and_dataset.ingest.recording import IngestConfig
    from and_dataset.sources import folder
    from and_dataset.sources.manifest import RecordingEntry

    work, log = tmp_path / "w", tmp_path / "decoded.log"
    monkeypatch.setattr(SlowFrames, "log", str(log))
    monkeypatch.setattr(SlowFrames, "build", str(work / ".walk1.partial"))
    monkeypatch.setattr(folder, "FolderFrames", SlowFrames)
    entry = RecordingEntry("walk1", "l1", None, folder=recs / "walk1")
    cfg = IngestConfig(width=32, height=32, focal=10.0, every_s=0.0)

    def interrupted(*_args):
        raise KeyboardInterrupt

    with monkeypatch.context() as patch:
        patch.setattr(ranged, "_range_done", interrupted)  # Ctrl-C at the first range done
        with pytest.raises(KeyboardInterrupt), ProcessExecutor(2) as ex:
            ranged.ingest_in_ranges([entry], work, cfg, ex, range_frames=4)
    time.sleep(0.5)  # a worker left running would decode again meanwhile
    decoded = log.read_text().split()
    assert len(decoded) > 2 and decoded[1::2] == ["1"] * (len(decoded) // 2), decoded
    assert sorted(p.name for p in work.iterdir()) == [".and-work.json"]
    monkeypatch.setattr(folder, "FolderFrames", FolderFrames)
    with ProcessExecutor(2) as ex:
        [(_, res, err)] = ranged.ingest_in_ranges([entry], work, cfg, ex, range_frames=4)
    assert err is None and is_complete(res.path)
