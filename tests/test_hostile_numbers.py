"""Out-of-range numbers (NaN, inf, huge) in the trainer's config and the eval / predict
options, outputs written inside their inputs, and damaged `--people depth-mask:` files:
each is one line naming the option or file, never a traceback or a hang, nothing written."""

from __future__ import annotations

import os
import shutil
import struct
import subprocess
import sys
import threading
import zlib

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from and_cli.train import main
from and_dataset.core.errors import AndError, InputError
from and_dataset.lookout.evaluate.astar import AStarConfig
from and_dataset.lookout.evaluate.evaluation import EvalSet
from and_dataset.lookout.evaluate.people import DepthMaskPeople
from and_dataset.lookout.train.config import load


def _cli(args):
    return CliRunner().invoke(main, [str(a) for a in args])


def _one_line_error(r, *needles):
    assert r.exit_code == 1, r.output
    assert (
        "Traceback" not in r.output and r.exception is None or isinstance(r.exception, SystemExit)
    ), r.output
    lines = r.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), r.output
    for needle in needles:
        assert needle in lines[0], r.output


# --- the trainer's config: NaN / inf / out of range refused by name ---------------------------


@pytest.mark.parametrize(
    ("kv", "message"),
    [
        ("train.lr=inf", "train.lr must be a finite number, got inf"),
        ("train.lr=nan", "train.lr must be a finite number, got nan"),
        ("train.div_factor=nan", "train.div_factor must be a finite number"),
        ("train.final_div_factor=inf", "train.final_div_factor must be a finite number"),
        ("train.weight_decay=nan", "train.weight_decay must be a finite number"),
        ("train.pct_start=nan", "train.pct_start must be a finite number"),
        ("train.grad_clip=nan", "train.grad_clip must be a finite number"),
        ("train.lambda_t=nan", "train.lambda_t must be a finite number"),
        ("train.lambda_r=inf", "train.lambda_r must be a finite number"),
        ("train.lambda_t=-1", "train.lambda_t must be >= 0"),
        ("train.betas=[2, 3]", "train.betas must be 2 numbers in [0, 1), got [2.0, 3.0]"),
        ("train.betas=[0.9, nan]", "train.betas must be 2 numbers in [0, 1)"),
        ("train.betas=[-0.1, 0.9]", "train.betas must be 2 numbers in [0, 1)"),
        ("train.seed=99999999999999999999", "train.seed must be in [0, 2**32 - 1]"),
        ("train.seed=-1", "train.seed must be in [0, 2**32 - 1], got -1"),
        ("model.voxel_m=[nan, 0.1, 0.1]", "model.voxel_m must be 3 positive sizes"),
        ("model.voxel_m=[inf, 0.1, 0.1]", "model.voxel_m must be 3 positive sizes"),
        ("model.grid_min_m=[nan, 0, 0]", "model.grid_min_m must be 3 finite numbers"),
        ("model.min_depth_m=nan", "model.min_depth_m must be > 0 m and finite, got nan"),
        ("model.min_depth_m=0", "model.min_depth_m must be > 0 m and finite"),
        # finite, yet no frame sees a thing: the model would train on the blind guess
        ("model.grid_min_m=[1e30, 0, 0]", "its nearest point is 1e+30 m from the head, at most"),
        ("model.grid_min_m=[-2.4, -1.95, 101]", "nearest point is 101 m from the head"),
        ("model.min_depth_m=1e9", "model.min_depth_m must be at most 100 m"),
    ],
)
def test_config_numbers_out_of_range_are_refused_by_key(kv, message):
    with pytest.raises(AndError) as exc:
        load(None, ["model.backbone=rgb", kv])
    assert message in str(exc.value)


def test_a_grid_near_the_head_and_a_modest_depth_cut_are_accepted():
    """The bounds refuse only the absurd: a grid ahead of and beside the head, within
    100 m, and a depth cut of 100 m, are taken."""
    _, model = load(None, ["model.backbone=rgb", "model.grid_min_m=[60, 0, 50]"])
    assert model.grid_min_m == (60.0, 0.0, 50.0)
    assert load(None, ["model.backbone=rgb", "model.min_depth_m=100"])[1].min_depth_m == 100


def test_both_loss_weights_zero_is_refused_and_one_is_fine():
    with pytest.raises(AndError, match="train.lambda_t and train.lambda_r are both 0"):
        load(None, ["model.backbone=rgb", "train.lambda_t=0", "train.lambda_r=0"])
    train, _ = load(None, ["model.backbone=rgb", "train.lambda_r=0", "train.seed=4294967295"])
    assert train.lambda_r == 0 and train.seed == 2**32 - 1


def test_fit_with_an_infinite_lr_is_one_line_and_writes_nothing(synthetic_dataset, tmp_path):
    out = tmp_path / "rx"
    r = _cli(["fit", synthetic_dataset, "--out", out, "--set", "train.lr=inf", "--quiet"])
    _one_line_error(r, "train.lr must be a finite number, got inf")
    assert not out.exists()


# --- eval and predict options: NaN, inf and absurd sizes are usage errors ---------------------


@pytest.fixture()
def dataset(synthetic_dataset, tmp_path):
    """A copy of the synthetic dataset: a test of a missing refusal must not write into the
    shared one."""
    return shutil.copytree(synthetic_dataset, tmp_path / "D")


@pytest.mark.parametrize(
    ("option", "value"),
    [
        ("--astar-cell", "1e-9"),  # a grid of 10^18 cells: 'array is too big' before
        ("--astar-cell", "0.001"),
        ("--astar-cell", "inf"),
        ("--astar-clearance", "nan"),
        ("--astar-clearance", "inf"),
        ("--astar-comfort", "inf"),
        ("--max-speed", "nan"),
        ("--max-speed", "inf"),
    ],
)
def test_eval_refuses_non_finite_and_tiny_astar_numbers(synthetic_dataset, tmp_path, option, value):
    out = tmp_path / "e"
    r = _cli(["eval", synthetic_dataset, "--split", "train", "--methods", "astar_lin_ext"]
             + ["--out", out, "--quiet", option, value])  # fmt: skip
    assert r.exit_code == 2 and f"Invalid value for '{option}'" in r.output, r.output
    assert "Traceback" not in r.output and not out.exists()


def test_eval_max_speed_zero_means_no_limit(dataset, tmp_path):
    """The help's "0: no limit" holds (a plain positive range refused 0)."""
    out = tmp_path / "e"
    r = _cli(["eval", dataset, "--split", "train", "--methods", "gt", "--out", out]
             + ["--quiet", "--max-speed", "0"])  # fmt: skip
    assert r.exit_code == 0, r.output
    assert (out / "results.json").is_file()


def test_eval_refuses_a_runs_voxel_below_the_astar_cell_floor(dataset, tmp_path):
    """A* takes its cell from the run's model.voxel_m; a 1 mm voxel asked for a grid of
    10^7 cells a clip, where --astar-cell 0.001 is a usage error."""
    run = _fake_run(tmp_path)
    config = run / "config.toml"
    config.write_text('[model]\nbackbone = "cnn"\nvoxel_m = [0.001, 0.075, 0.001]\n')
    out = tmp_path / "e"
    args = ["eval", dataset, "--split", "train", "--methods", f"astar_lin_ext,run:{run}"]
    r = _cli([*args, "--out", out, "--quiet"])
    _one_line_error(r, f"{run}: model.voxel_m X/Z 0.001 m is below the A* grid's smallest cell")
    assert not out.exists()
    # A value the run's config cannot hold is named with the run's file.
    config.write_text("[model]\nvoxel_m = [0.1, 0.075, 0.1]\n")  # dinov2 without weights
    r = _cli([*args, "--out", out, "--quiet"])
    _one_line_error(r, f"{config}: model.backbone dinov2 needs model.backbone_path")
    assert not out.exists()
    with pytest.raises(AndError, match="A\\* cell must be >= 0.01 m"):
        AStarConfig(cell_m=0.005)


@pytest.mark.parametrize("value", ["inf", "1e308", "nan", "3601", "0"])
def test_predict_refuses_a_step_that_is_no_time(tmp_path, value):
    out = tmp_path / "p.csv"
    r = _cli(["predict", tmp_path / "run", tmp_path / "rec", "--out", out, "--step-s", value])
    assert r.exit_code == 2 and "Invalid value for '--step-s'" in r.output, r.output
    assert "Traceback" not in r.output and not out.exists()


# --- eval and predict writing inside their inputs --------------------------------------------


def _fake_run(tmp_path):
    """A folder `predict` and `eval` take for a run (run.json), never loaded here."""
    run = tmp_path / "L0"
    (run / "checkpoints").mkdir(parents=True)
    (run / "run.json").write_text("{}")
    (run / "checkpoints" / "last.pt").write_bytes(b"not looked at")
    return run


def test_eval_out_inside_the_dataset_is_refused(dataset):
    r = _cli(["eval", dataset, "--split", "train", "--methods", "const_vel", "--out"]
             + [dataset / "ev", "--quiet"])  # fmt: skip
    _one_line_error(r, "--out is inside the input", "choose another --out")
    assert not (dataset / "ev").exists()


def test_eval_out_inside_a_run_or_the_people_folder_is_refused(dataset, tmp_path):
    run = _fake_run(tmp_path)
    for methods in (f"const_vel,run:{run}", f"run:{run / 'checkpoints' / 'last.pt'}"):
        for out in (run / "ev", run / "checkpoints" / "ev"):
            r = _cli(["eval", dataset, "--split", "train", "--methods", methods, "--out", out])
            _one_line_error(r, f"--out is inside the input {run}")
            assert not out.exists()
    people = tmp_path / "PP"
    people.mkdir()
    r = _cli(["eval", dataset, "--split", "train", "--methods", "const_vel"]
             + ["--people", f"depth-mask:{people}", "--out", people / "ev"])  # fmt: skip
    _one_line_error(r, f"--out is inside the input {people}")
    assert not (people / "ev").exists()


def test_eval_of_a_file_in_no_run_names_that_not_an_overlap(dataset, tmp_path):
    """A checkpoint copied out of its run (or any other file) is named as in no run,
    whatever --out is: not "--out is inside the input" of the file's grandparent."""
    run = _fake_run(tmp_path)
    (tmp_path / "ck").mkdir()
    loose = shutil.copy(run / "checkpoints" / "last.pt", tmp_path / "ck" / "model.pt")
    for given in (loose, run / "run.json"):
        out = tmp_path / "elsewhere"
        r = _cli(["eval", dataset, "--split", "train", "--methods", f"run:{given}", "--out", out])
        _one_line_error(r, str(given), "is not inside a run folder made by and-train fit")
        assert "--out is inside" not in r.output and not out.exists()


@pytest.fixture()
def recording(synthetic_dataset, tmp_path):
    """A copy of the synthetic dataset's ingested recording."""
    (src,) = [p for p in (synthetic_dataset.parent / "work").iterdir() if p.is_dir()]
    return shutil.copytree(src, tmp_path / "rec")


def test_predict_out_inside_the_recording_or_the_run_is_refused(recording, tmp_path):
    run = _fake_run(tmp_path)
    ckpt = run / "checkpoints" / "last.pt"
    for given, out, inp in (
        (run, recording / "p.csv", recording),
        (run, run / "checkpoints" / "p.csv", run),
        (ckpt, run / "checkpoints" / "p.csv", run),
        (run, run / "p.csv", run),
    ):
        r = _cli(["predict", given, recording, "--out", out, "--quiet", "--step-s", "0.05"])
        _one_line_error(r, f"--out is inside the input {inp}")
        assert not out.exists() and not list(out.parent.glob(f".{out.name}*"))


# --- eval --people depth-mask:DIR with damaged files ------------------------------------------


@pytest.fixture()
def frame(synthetic_dataset):
    """(DepthMaskPeople factory, recording id, frame index, (W, H)) of a future frame."""
    es = EvalSet(synthetic_dataset, "train")
    rid, fi = es.recording_id[0], int(es.frame_indices[0, -1])

    def people(folder):
        (folder / rid).mkdir(parents=True, exist_ok=True)
        return DepthMaskPeople(folder, es.ds)

    pin = DepthMaskPeople(synthetic_dataset, es.ds)._camera(rid, fi)[0]
    return people, rid, fi, (pin.width, pin.height)


def _npy_header(path, shape, descr="<f4", payload=b"0" * 100):
    with open(path, "wb") as f:
        np.lib.format.write_array_header_1_0(
            f, {"descr": descr, "fortran_order": False, "shape": shape}
        )
        f.write(payload)


def _png_header(path, w, h, bit_depth=8, colour=0):
    def chunk(t, d):
        return struct.pack(">I", len(d)) + t + d + struct.pack(">I", zlib.crc32(t + d))

    ihdr = struct.pack(">IIBBBBB", w, h, bit_depth, colour, 0, 0, 0)
    data = chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"0" * 1000)) + chunk(b"IEND", b"")
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + data)


def _points_within(people, rid, fi, seconds=30):
    """``people.points`` in a thread: a read that blocks (a FIFO) fails the test, not hangs it."""
    box = {}

    def go():
        try:
            box["value"] = people.points(rid, fi, 0)
        except Exception as exc:  # noqa: BLE001 - handed to the test
            box["error"] = exc

    t = threading.Thread(target=go, daemon=True)
    t.start()
    t.join(seconds)
    if t.is_alive():
        for fifo in people.folder.rglob("*"):  # let the blocked reader go
            if fifo.is_fifo():
                os.close(os.open(fifo, os.O_WRONLY | os.O_NONBLOCK))
        pytest.fail("reading the people files hung")
    return box


def _refused(people, rid, fi, *needles, path=None):
    box = _points_within(people, rid, fi)
    exc = box.get("error")
    assert isinstance(exc, InputError), box
    assert "\n" not in str(exc)
    for needle in needles:
        assert needle in str(exc), str(exc)
    if path is not None:
        assert str(path) in str(exc)


def _good_mask(w, h):
    mask = np.zeros((h, w), np.uint8)
    mask[h // 2, w // 2] = 255
    return mask


def test_a_huge_declared_npy_depth_is_refused_before_allocating(frame, tmp_path):
    people, rid, fi, (w, h) = frame
    p = people(tmp_path / "P")
    depth = p.folder / rid / f"{fi:06d}.depth.npy"
    _npy_header(depth, (100000, 100000))
    cv2.imwrite(str(p.folder / rid / f"{fi:06d}.mask.png"), _good_mask(w, h))
    _refused(p, rid, fi, f"depth map is 100000x100000, not the stored frame's {w}x{h}", path=depth)
    _npy_header(depth, (h, w))  # the frame's size, but 100 bytes of it
    _refused(p, rid, fi, "not a readable .npy depth map", "holds less data")
    _npy_header(depth, (h, w), descr="|O")
    _refused(p, rid, fi, "not a readable .npy depth map")


def test_a_huge_declared_png_mask_is_refused_before_decoding(frame, tmp_path):
    people, rid, fi, (w, h) = frame
    p = people(tmp_path / "P")
    mask = p.folder / rid / f"{fi:06d}.mask.png"
    _png_header(mask, 100000, 100000)
    _refused(p, rid, fi, f"mask is 100000x100000, not the stored frame's {w}x{h}", path=mask)


@pytest.mark.parametrize("name", ["depth.npy", "mask.png", "mask.npy"])
def test_a_fifo_among_the_people_files_is_refused_not_waited_on(frame, tmp_path, name):
    people, rid, fi, (w, h) = frame
    p = people(tmp_path / "P")
    np.save(p.folder / rid / f"{fi:06d}.depth.npy", np.full((h, w), 2.0, np.float32))
    if name != "mask.npy":
        cv2.imwrite(str(p.folder / rid / f"{fi:06d}.mask.png"), _good_mask(w, h))
    target = p.folder / rid / f"{fi:06d}.{name}"
    target.unlink(missing_ok=True)
    os.mkfifo(target)
    _refused(p, rid, fi, "not a regular file", path=target)


@pytest.mark.parametrize(
    ("shape", "dtype", "needle"),
    [
        ("tiny", np.uint8, "not the stored frame's"),
        ("wide", np.uint8, "not the stored frame's"),
        ("big", np.uint8, "not the stored frame's"),
        ("rgb", np.uint16, "mask must be 8-bit grey or colour without alpha, got uint16 x 3"),
        ("rgba", np.uint8, "mask must be 8-bit grey or colour without alpha, got uint8 x 4"),
        ("grey", np.uint16, "got uint16 x 1 channels"),
    ],
)
def test_a_mask_png_of_the_wrong_size_depth_or_channels_is_refused(
    frame, tmp_path, shape, dtype, needle
):
    people, rid, fi, (w, h) = frame
    p = people(tmp_path / "P")
    size = {"tiny": (2, 2), "wide": (w, h // 2), "big": (4 * w + 4, 4 * h + 4)}.get(shape, (w, h))
    channels = {"rgb": 3, "rgba": 4}.get(shape)
    arr = np.full((size[1], size[0], *([channels] if channels else [])), 255, dtype)
    cv2.imwrite(str(p.folder / rid / f"{fi:06d}.mask.png"), arr)
    _refused(p, rid, fi, needle)


def test_a_float_mask_of_nan_is_refused_and_a_good_half_size_one_read(frame, tmp_path):
    people, rid, fi, (w, h) = frame
    p = people(tmp_path / "P")
    npy = p.folder / rid / f"{fi:06d}.mask.npy"
    np.save(npy, np.full((h, w), np.nan, np.float32))
    _refused(p, rid, fi, "mask holds NaN or infinite values", path=npy)
    np.save(npy, np.zeros((h, w, 4), np.uint8))
    _refused(p, rid, fi, f"mask has shape ({h}, {w}, 4), not (H, W)")
    # A resize of the frame (half its sides) with the dataset's stored depth: read.
    npy.unlink()
    cv2.imwrite(str(p.folder / rid / f"{fi:06d}.mask.png"), _good_mask(w // 2, h // 2))
    box = _points_within(p, rid, fi)
    assert "error" not in box, box
    assert box["value"].shape[1] == 3


def test_eval_with_fifo_people_files_is_one_line_not_a_hang(dataset, tmp_path):
    """The whole command, in a process of its own with a time limit."""
    es = EvalSet(dataset, "train")
    folder = tmp_path / "PX"
    for rid, row in zip(es.recording_id, es.frame_indices[:, es.T1 :], strict=True):
        (folder / rid).mkdir(parents=True, exist_ok=True)
        for fi in row:
            fifo = folder / rid / f"{int(fi):06d}.depth.npy"
            if not fifo.exists():
                os.mkfifo(fifo)
    out = tmp_path / "ev"
    code = "import sys; from and_cli.train import main; sys.argv[0] = 'and-train'; main()"
    args = ["eval", dataset, "--split", "train", "--methods", "gt", "--quiet"]
    args += ["--people", f"depth-mask:{folder}", "--out", out]
    r = subprocess.run(
        [sys.executable, "-c", code, *map(str, args)], capture_output=True, text=True, timeout=300
    )
    assert r.returncode == 1, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "depth map is not a regular file; refused" in lines[0], r.stderr
    assert not out.exists()


def _float_options(group, path):
    """(command, option) of every option of ``group`` that takes a real number."""
    import click

    for name, cmd in group.commands.items():
        if isinstance(cmd, click.Group):
            yield from _float_options(cmd, [*path, name])
            continue
        for p in cmd.params:
            types = p.type.types if isinstance(p.type, click.Tuple) else [p.type]
            if any(isinstance(t, click.FloatRange) or t is click.FLOAT for t in types):
                yield [*path, name], p


def test_every_float_option_refuses_nan_and_infinity_as_it_is_read(tmp_path):
    """click's float and FloatRange let NaN through (it fails no comparison): every real
    number option of both commands is read as a finite one, or refused (exit 2)."""
    from and_cli.build import main as build_main

    seen = 0
    for group in (build_main, main):
        for path, param in _float_options(group, []):
            seen += 1
            for bad in ("nan", "inf", "-inf"):
                with pytest.raises(Exception, match="not a finite number|not in the range") as err:
                    param.type.convert(bad, param, None)
                assert type(err.value).__name__ == "BadParameter", (path, param.name)
    assert seen > 30
    r = CliRunner().invoke(build_main, ["segment", str(tmp_path), "--out", str(tmp_path / "o"),
                                        "--step", "nan"])  # fmt: skip
    assert r.exit_code == 2 and "'nan' is not a finite number" in r.output, r.output
    assert not (tmp_path / "o").exists()
