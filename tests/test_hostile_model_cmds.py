"""Hostile inputs to the model commands: ``and-train people`` model folders, ``predict``'s
goal, threads and device, ``pretrain-backbone`` and config sizes, ``eval``'s oracle
samples, ``and-build viz`` of evaluations and its ``--overwrite``, camera.json pinholes
and the deployment API's arguments: each a one-line error naming the file or argument,
nothing written; and a viz of an evaluation shows the clips it predicted."""

from __future__ import annotations

import dataclasses
import json
import shutil

import numpy as np
import pyarrow.parquet as pq
import pytest
import torch
from click.testing import CliRunner
from test_people_models import _depth_anything, _mask2former

from and_cli.build import main as build_main
from and_cli.train import main as train_main
from and_dataset.core.errors import AndError, InputError
from and_dataset.ingest.ingested import read_ingested
from and_dataset.lookout.deploy.predictor import LookOutPredictor, frames_from_ingested
from and_dataset.lookout.train.config import load
from and_dataset.lookout.train.fit import fit
from conftest import TINY

pytest.importorskip("transformers")


def _one_error(res, *parts: str, code: int = 1) -> str:
    """The command's output: exactly one line, containing every part."""
    lines = res.output.strip().splitlines()
    assert res.exit_code == code and len(lines) == 1, res.output
    for part in parts:
        assert part in lines[0], lines[0]
    return lines[0]


def _train(*args):
    return CliRunner().invoke(train_main, [str(a) for a in args])


def _build(*args):
    return CliRunner().invoke(build_main, [str(a) for a in args])


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    root = tmp_path_factory.mktemp("hostile_people_models")
    return _depth_anything(root / "depth"), _mask2former(root / "seg")


@pytest.fixture(scope="module")
def tiny_run(train_dataset, tmp_path_factory):
    train, model = load(None, TINY + ["train.steps=1", "train.val_split=''"])
    out = tmp_path_factory.mktemp("hostile_predict") / "run"
    fit(train_dataset, train, model, out, progress=False, say=lambda *_: None)
    return out


def _people(dataset, seg, out, *more):
    return _train("people", dataset, "--seg-model", seg, "--out", out, "--allow-unblurred", *more)


def _edit_json(path, **changes):
    data = json.loads(path.read_text())
    data.update(changes)
    path.write_text(json.dumps(data))


def test_people_refuses_weights_that_do_not_fill_the_model(synthetic_dataset, models, tmp_path):
    depth, seg = models
    out = tmp_path / "people"
    wrong = shutil.copytree(seg, tmp_path / "seg_wrong")  # Depth Anything weights, Mask2Former
    shutil.copy(depth / "model.safetensors", wrong / "model.safetensors")
    res = _people(synthetic_dataset, wrong, out, "--quiet")
    _one_error(res, f"{wrong}: model weights do not fit its config.json", "missing from the")
    garbage = shutil.copytree(seg, tmp_path / "seg_garbage")
    (garbage / "model.safetensors").write_bytes(np.random.default_rng(0).bytes(5000))
    _one_error(_people(synthetic_dataset, garbage, out), f"{garbage}: model weights are not")
    cut = shutil.copytree(seg, tmp_path / "seg_cut")
    (cut / "model.safetensors").write_bytes((seg / "model.safetensors").read_bytes()[:3000])
    _one_error(_people(synthetic_dataset, cut, out), f"{cut}: model weights are not loadable")
    huge = shutil.copytree(seg, tmp_path / "seg_huge")
    _edit_json(huge / "config.json", hidden_dim=10**9)
    _one_error(_people(synthetic_dataset, huge, out), f"{huge}: model weights are not loadable")
    labels = shutil.copytree(seg, tmp_path / "seg_labels")
    _edit_json(labels / "config.json", id2label={"0": "wall", "1": "person", "2": "tree"})
    _one_error(_people(synthetic_dataset, labels, out), "weights of another shape")
    assert not out.exists()


def test_people_refuses_absurd_preprocessing(synthetic_dataset, models, tmp_path):
    depth, seg = models
    out = tmp_path / "people"
    big = shutil.copytree(seg, tmp_path / "seg_big")
    _edit_json(big / "preprocessor_config.json", size={"height": 100000, "width": 100000})
    _one_error(
        _people(synthetic_dataset, big, out),
        f"{big}: preprocessor_config.json: size.height 100000 is not a whole number of "
        "pixels in 1..4096",
    )
    word = shutil.copytree(depth, tmp_path / "depth_word")
    _edit_json(word / "preprocessor_config.json", size={"height": "x", "width": 28})
    res = _people(synthetic_dataset, seg, out, "--depth-model", word)
    _one_error(res, f"{word}: preprocessor_config.json: size.height 'x' is not a whole number")
    zero = shutil.copytree(depth, tmp_path / "depth_std0")
    _edit_json(zero / "preprocessor_config.json", image_std=[0, 0, 0])
    res = _people(synthetic_dataset, seg, out, "--depth-model", zero)
    _one_error(res, f"{zero}: preprocessor_config.json: image_std [0, 0, 0] is not 3 positive")
    assert not out.exists()


def test_people_refuses_a_depth_model_that_outputs_nan(synthetic_dataset, models, tmp_path):
    from transformers import AutoModelForDepthEstimation

    depth, seg = models
    nan = tmp_path / "depth_nan"
    model = AutoModelForDepthEstimation.from_pretrained(str(depth), local_files_only=True)
    with torch.no_grad():
        for p in model.head.parameters():
            p.fill_(float("nan"))
    model.save_pretrained(nan)
    shutil.copy(depth / "preprocessor_config.json", nan)
    out = tmp_path / "people"
    res = _people(synthetic_dataset, seg, out, "--depth-model", nan, "--quiet")
    _one_error(res, f"{nan}: depth model output for ", "is not finite", "NaN or infinite")
    assert not out.exists()


def test_predict_refuses_a_goal_that_is_no_place(train_dataset, tmp_path):
    work = train_dataset.parent / "work1" / "synth_seed1"
    train, model = load(None, TINY + ["train.steps=1", "train.val_split=''", "model.goal=true"])
    run = tmp_path / "goal_run"
    fit(train_dataset, train, model, run, progress=False, say=lambda *_: None)
    out = tmp_path / "g.csv"
    for goal in ("nan,nan,nan", "inf,0,0", "1e30,0,0"):
        res = _train("predict", run, work, "--out", out, "--quiet", f"--goal={goal}")
        _one_error(res, f"--goal '{goal}': expected x,y,z in metres, finite and within 1e+06 m")
    assert not out.exists()
    pred = LookOutPredictor.from_run(run, step_s=0.15)
    with pytest.raises(AndError, match=r"goal_world \(metres\) must be 3 finite numbers"):
        for frame in frames_from_ingested(read_ingested(work)):
            pred.push(frame, goal_world=[np.nan] * 3)


def test_a_model_giving_nan_is_an_error_not_a_row(train_dataset, tiny_run):
    pred = LookOutPredictor.from_run(tiny_run, step_s=0.15)
    with torch.no_grad():
        for p in pred.model.parameters():
            p.fill_(float("nan"))
    with pytest.raises(AndError, match="the model's prediction for the clip ending at t="):
        list(
            pred.stream(
                frames_from_ingested(read_ingested(train_dataset.parent / "work1" / "synth_seed1"))
            )
        )


def test_threads_device_and_sizes_have_bounds(train_dataset, tiny_run, tmp_path):
    work = train_dataset.parent / "work1" / "synth_seed1"
    out = tmp_path / "x.csv"
    for threads in ("1000000000", "99999999999999999999"):
        res = _train("predict", tiny_run, work, "--out", out, "--threads", threads)
        assert res.exit_code == 2 and "0<=x<=1024" in res.output, res.output
    res = _train("predict", tiny_run, work, "--out", out, "--device", "foo")
    _one_error(res, "error: device 'foo' is not a torch device (cpu, cuda, cuda:N, mps)")
    res = _train("predict", tiny_run, work, "--out", out, "--device", "meta")
    _one_error(res, "error: device 'meta': use cpu, cuda, cuda:N or mps")
    if not torch.cuda.is_available():
        res = _train("predict", tiny_run, work, "--out", out, "--device", "cuda")
        _one_error(res, "error: device 'cuda': CUDA is not available on this machine")
    assert not out.exists()
    for setting, message in (
        ("train.threads=1000000000", "train.threads must be at most 1024, got 1000000000"),
        ("train.lr=1e300", "train.lr must be at most 10"),
        ("model.head_dim=1000000000", "model.head_dim must be at most 16384"),
        ("model.grid_zyx=[100000,100000,100000]", "model.grid_zyx [100000, 100000, 100000] is"),
    ):
        with pytest.raises(AndError, match=message.replace("[", r"\[").replace("]", r"\]")):
            load(None, TINY + [setting])
    res = _train("eval", train_dataset, "--out", tmp_path / "e", "--methods", "oracle",
                 "--oracle-samples", str(10**18))  # fmt: skip
    assert res.exit_code == 2 and "1<=x<=1024" in res.output, res.output
    res = _train("cache-features", train_dataset, "--out", tmp_path / "f", "--batch", 10**18)
    assert res.exit_code == 2 and "1<=x<=4096" in res.output, res.output
    assert not (tmp_path / "f").exists()


def test_pretrain_backbone_options_have_bounds(tmp_path):
    out = tmp_path / "w.pt"
    base = ["pretrain-backbone", "--out", out, "--quiet", "--frames", "2", "--val-frames", "1",
            "--steps", "1", "--batch", "1", "--frames-per-street", "2"]  # fmt: skip
    for option, value, bound in (
        ("--dim", 10**9, "1<=x<=4096"),
        ("--batch", 10**18, "1<=x<=4096"),
        ("--frames", 10**18, "1<=x<=1048576"),
        ("--seed", 10**21, "0<=x<=4294967295"),
        ("--lr", 1e300, "0<x<=10"),
        ("--steps", 10**18, "1<=x<=100000000"),
        ("--threads", 10**9, "1<=x<=1024"),
    ):
        res = _train(*base, option, value)
        assert res.exit_code == 2 and bound in res.output, (option, res.output)
    res = _train(*base, "--focal", "1e300")
    _one_error(res, "focal 1e+300 px is no camera's at image size 64")
    res = _train(*base[:-4], "--frames", "100000", "--image-size", "4096", "--feature-size", "1024")
    _one_error(res, "rendered pixels; at most 536870912")
    assert not out.exists()
    from and_dataset.synthetic.scene import LAYOUTS

    help_text = " ".join(_train("pretrain-backbone", "--help").output.split())
    assert f"({', '.join(LAYOUTS)}" in help_text


def _camera_copy(train_dataset, tmp_path, fx):
    work = shutil.copytree(train_dataset.parent / "work1" / "synth_seed1", tmp_path / "rec")
    cam = json.loads((work / "camera.json").read_text())
    cam["fx"] = cam["fy"] = cam["K"][0][0] = cam["K"][1][1] = fx
    (work / "camera.json").write_text(json.dumps(cam))
    return work


@pytest.mark.parametrize("fx", [-5.0, 0.0, 1e300])
def test_a_camera_json_with_no_pinhole_is_refused(train_dataset, tiny_run, tmp_path, fx):
    work = _camera_copy(train_dataset, tmp_path, fx)
    out = tmp_path / "k.csv"
    res = _train("predict", tiny_run, work, "--out", out, "--quiet")
    _one_error(res, f"{work / 'camera.json'}: fx, fy, cx, cy (fx {fx:g}", "is not the pinhole")
    assert not out.exists()
    with pytest.raises(InputError, match="is not the pinhole of a 64x64 frame"):
        read_ingested(work)


def test_deploy_api_arguments_are_checked(train_dataset, tiny_run):
    ing = read_ingested(train_dataset.parent / "work1" / "synth_seed1")
    frames = list(frames_from_ingested(ing, jpeg=False))[:6]
    for kw, message in (
        ({"step_s": float("inf")}, "step_s must be finite"),
        ({"step_s": 1e300}, r"step_s must be in \(0, 3600\] s"),
        ({"tolerance_s": float("nan")}, "tolerance_s must be finite"),
        ({"tolerance_s": -1.0}, r"tolerance_s must be in \[0, step_s / 2"),
        ({"gravity_world": (np.nan,) * 3}, "gravity_world must be 3 finite numbers"),
        ({"command_steps": 99}, "command_steps must be a whole number in 1..4"),
    ):
        with pytest.raises(AndError, match=message):
            LookOutPredictor.from_run(tiny_run, **{"step_s": 0.15, **kw})
    f = frames[0]
    for change, message in (
        ({"K": np.full((3, 3), np.nan)}, "K must be the \\(3, 3\\) pinhole of the 64x64 frame"),
        ({"K": np.zeros((3, 3))}, "K must be the \\(3, 3\\) pinhole"),
        ({"K": np.eye(2)}, "K must be the \\(3, 3\\) pinhole"),
        ({"image": np.zeros((0, 0, 3), np.uint8)}, "a frame must be \\(H, W, 3\\) uint8 RGB"),
        ({"t_ns": float("nan")}, "t_ns must be a whole number of ns"),
        ({"t_ns": 2**63 + 5}, "t_ns must be a whole number of ns"),
        ({"gravity_world": np.zeros(2)}, "Frame.gravity_world must be 3 finite numbers"),
        ({"world_T_camera": f.world_T_camera + np.pad(np.full((3, 1), 1e300), ((0, 1), (3, 0)))},
         "world_T_camera must be a finite rigid"),
    ):  # fmt: skip
        pred = LookOutPredictor.from_run(tiny_run, step_s=0.15)
        with pytest.raises(AndError, match=message):
            pred.push(dataclasses.replace(f, **change))


@pytest.fixture(scope="module")
def val_eval(train_dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("hostile_eval") / "eval"
    res = _train("eval", train_dataset, "--out", out, "--split", "val", "--methods", "const_vel",
                 "--quiet")  # fmt: skip
    assert res.exit_code == 0, res.output
    return out


def test_viz_of_an_evaluation_shows_its_predicted_clips(
    val_eval, train_dataset, synthetic_dataset, tmp_path
):
    pytest.importorskip("rerun")
    out = tmp_path / "ev.rrd"
    # the tests' datasets are built with --allow-unblurred: a .rrd of them says so
    res = _build("viz", val_eval, "--rerun", out, "--clips", "3", "--quiet", "--allow-unblurred")
    assert res.exit_code == 0, res.output
    assert "(3 clips, 24 frames, 3 predicted)" in res.output
    other = ["--dataset", synthetic_dataset, "--allow-unblurred"]
    res = _build("viz", val_eval, "--rerun", tmp_path / "o.rrd", *other)
    _one_error(res, f"{synthetic_dataset}: is not the evaluated dataset: ", "const_vel predicted")


def _damaged_eval(val_eval, tmp_path, name):
    ev = shutil.copytree(val_eval, tmp_path / name)
    return ev, ev / "predictions" / "const_vel.parquet"


def _set_meta(f, key, value):
    t = pq.read_table(f)
    md = dict(t.schema.metadata)
    if value is None:
        md.pop(key)
    else:
        md[key] = value
    pq.write_table(t.replace_schema_metadata(md), f)


def _train_viz(dataset, ev, out):
    args = ["--predictions", ev, "--method", "const_vel", "--split", "val", "--video", "none"]
    return _train("viz", dataset, "--allow-unblurred", "--out", out, *args)


def test_viz_refuses_damaged_evaluations(val_eval, train_dataset, tmp_path):
    pytest.importorskip("rerun")
    out = tmp_path / "x.rrd"
    ev, f = _damaged_eval(val_eval, tmp_path, "garbage")
    (ev / "predictions" / "zz.parquet").write_text("garbage\n")
    _one_error(_build("viz", ev, "--rerun", out), "zz.parquet: not a readable predictions file")
    ev, f = _damaged_eval(val_eval, tmp_path, "list")
    (ev / "results.json").write_text("[1]")
    _one_error(_build("viz", ev, "--rerun", out), "results.json: not an evaluation's results")
    for name, value, message in (
        ("word", b"eight", "not a readable predictions file"),
        ("huge", str(10**18).encode(), "and.T2 is not a future length 1..4096"),
    ):
        ev, f = _damaged_eval(val_eval, tmp_path, name)
        _set_meta(f, b"and.T2", value)
        _one_error(_build("viz", ev, "--rerun", out), f"{f}: ", message)
        res = _train_viz(train_dataset, ev, tmp_path / "v")
        _one_error(res, f"{f}: ", message)
    ev, f = _damaged_eval(val_eval, tmp_path, "nan")
    t = pq.read_table(f)
    poses = t["poses"].combine_chunks()
    nan = type(poses).from_arrays(np.full(len(poses.values), np.nan), poses.type.list_size)
    pq.write_table(t.set_column(t.schema.get_field_index("poses"), "poses", nan), f)
    _one_error(_build("viz", ev, "--rerun", out), f"{f}: predicted poses of clip ", "not finite")
    res = _train_viz(train_dataset, ev, tmp_path / "v")
    _one_error(res, f"{f}: predicted poses of clip ", "not finite")
    assert not out.exists() and not (tmp_path / "v").exists()


def test_viz_overwrite_replaces_only_its_own_view(synthetic_dataset, tmp_path):
    pytest.importorskip("rerun")
    mine = tmp_path / "mine.rrd"
    mine.write_bytes(b"RRF2my own rerun session, precious")
    args = ["viz", synthetic_dataset, "--clips", "1", "--quiet", "--allow-unblurred", "--overwrite"]
    args.append("--rerun")
    _one_error(_build(*args, mine), f"{mine}: exists and was not written by this command")
    assert mine.read_bytes() == b"RRF2my own rerun session, precious"
    target = tmp_path / "target.rrd"
    res = _build(*args, target)  # a view of ours, replaced by the next one
    assert res.exit_code == 0, res.output
    assert _build(*args, target).exit_code == 0 and target.read_bytes()[:4] == b"RRF2"
    ours = target.read_bytes()
    link = tmp_path / "link.rrd"
    link.symlink_to(target.name)
    _one_error(_build(*args, link), f"{link}: is a symlink; not followed")
    assert link.is_symlink() and target.read_bytes() == ours


def test_people_names_a_bad_device_before_reading_a_model(synthetic_dataset, tmp_path):
    """The models need not exist: the device is checked first, and named as the problem."""
    seg = tmp_path / "seg"
    seg.mkdir()
    out = tmp_path / "people"
    res = _people(synthetic_dataset, seg, out, "--device", "foo")
    _one_error(res, "error: device 'foo' is not a torch device (cpu, cuda, cuda:N, mps)")
    assert not out.exists()


def test_a_file_where_a_folder_belongs_is_named_a_file(synthetic_dataset, tmp_path):
    """people --seg-model FILE and cache-features --out FILE: the path is there, it is a
    file (not "does not exist", not "pass --out" when --out was passed); the file stays."""
    mine = tmp_path / "mine.txt"
    mine.write_text("mine")
    out = tmp_path / "people"
    res = _people(synthetic_dataset, mine, out, "--quiet")
    _one_error(res, f"{mine}: is a file, not a Mask2Former segmentation model folder")
    res = _train(
        "cache-features", synthetic_dataset, "--backbone", "rgb", "--out", mine, "--allow-unblurred"
    )
    _one_error(res, f"{mine}: is a file, not a folder for feature caches")
    assert "pass --out" not in res.output and mine.read_text() == "mine" and not out.exists()
