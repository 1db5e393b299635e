"""The synthetic-pretrained backbone: labels against known geometry, pretraining that
learns and repeats itself, a frozen encoder with the model's interface, its features
through cache-features, and one-line errors for bad weights files."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from and_cli.train import main
from and_dataset.core.errors import InputError
from and_dataset.loader import ClipDataset, SampleConfig
from and_dataset.lookout.model import synthetic_backbone as sb
from and_dataset.lookout.model.network import build_model
from and_dataset.lookout.train import pretrain_backbone as pb
from and_dataset.lookout.train.config import load
from and_dataset.lookout.train.data import open_split
from and_dataset.synthetic import SynthOptions, build_world
from and_dataset.synthetic.labels import (
    FACADE_CLASS,
    GROUND,
    OBSTACLE,
    PERSON,
    SKY,
    render_labelled,
    upright_world_T_cameras,
)
from and_dataset.synthetic.scene import FACADE, KERB, PILLAR, Boxes, Cylinders, Person, Scene
from and_dataset.synthetic.scene import SceneOptions as SO
from conftest import TINY

ARCH = sb.Arch(image_size=32, feature_size=8, dim=8, stem_dim=8)
TINY_PRETRAIN = pb.PretrainConfig(
    frames=8, val_frames=4, frames_per_street=4, steps=40, batch=4, lr=1e-2, supersample=1
)
MODEL = [s for s in TINY if not s.startswith(("model.backbone=", "model.freeze_backbone"))]


def _scene(people=()) -> Scene:
    """A facade wall at x = 10 m (y in [-3, 3], 3 m high), a kerb at x in [4, 4.15]
    (y in [2, 3], 0.3 m high), a pillar at (6, -1.5), on the ground plane; no roads."""
    boxes = Boxes(
        lo=np.array([[10.0, -3.0, 0.0], [4.0, 2.0, 0.0]]),
        hi=np.array([[11.0, 3.0, 3.0], [4.15, 3.0, 0.3]]),
        material=np.array([FACADE, KERB]),
        color=np.full((2, 3), 0.5),
        seed=np.zeros(2, dtype=np.int64),
    )
    cyl = Cylinders(
        xy=np.array([[6.0, -1.5]]),
        radius=np.array([0.2]),
        z0=np.array([0.0]),
        z1=np.array([4.0]),
        material=np.array([PILLAR]),
        color=np.full((1, 3), 0.4),
        seed=np.zeros(1, dtype=np.int64),
    )
    return Scene(
        options=SO(),
        boxes=boxes,
        box_kinds=("building", "kerb"),
        cylinders=cyl,
        cylinder_kinds=("pillar",),
        roads=np.zeros((0, 2)),
        people=tuple(people),
        sun_dir=np.array([0.0, 0.0, 1.0]),
    )


def _level_camera(height: float) -> np.ndarray:
    """At (0, 0, height) looking along world +X: camera X right (-Y), Y down (-Z), Z +X."""
    T = np.eye(4)
    T[:3, :3] = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    T[:3, 3] = (0.0, 0.0, height)
    return T


def _project(T: np.ndarray, p, size: int, focal: float) -> tuple[int, int]:
    c = np.linalg.inv(T) @ np.append(p, 1.0)
    return round(focal * c[0] / c[2] + (size - 1) / 2), round(focal * c[1] / c[2] + (size - 1) / 2)


def test_labels_and_depth_match_the_geometry():
    size, focal, h = 65, 40.0, 1.6  # odd: pixel (32, 32) looks straight ahead
    T = _level_camera(h)
    f = render_labelled(_scene(), T, 0.0, size, focal, supersample=1)
    c = 32
    # Straight ahead: the wall at x = 10 m is 10 m deep (its plane faces the camera).
    assert f.label[c, c] == FACADE_CLASS and abs(f.depth[c, c] - 10.0) < 1e-4
    # A ground pixel k rows below the centre: depth h f / k (similar triangles).
    for k in (8, 15, 30):
        assert f.label[c + k, c + 3] == GROUND
        assert abs(f.depth[c + k, c + 3] - h * focal / k) < 1e-5 * h * focal / k
    # Above the 3 m wall top (1.4 m above the eye at 10 m: 5.6 rows up) there is sky.
    assert f.label[0, c] == SKY and f.depth[0, c] == 0.0
    assert f.label[c - 5, c] == FACADE_CLASS and f.label[c - 7, c] == SKY
    # The pillar (its front 0.2 m before the axis at (6, -1.5)) and the kerb's front face.
    u, v = _project(T, (6.0, -1.5, 1.0), size, focal)
    assert f.label[v, u] == OBSTACLE and abs(f.depth[v, u] - 5.8) < 0.05
    u, v = _project(T, (4.0, 2.5, 0.15), size, focal)
    assert f.label[v, u] == GROUND and abs(f.depth[v, u] - 4.0) < 1e-4
    # A standing person in front of the wall: body and head are "person".
    person = Person(
        person_id=0,
        kind="stander",
        path_xy=np.array([[5.0, 1.0]]),
        speed=0.0,
        pause_s=0.0,
        phase_s=0.0,
        height=1.75,
        radius=0.2,
        facing=np.pi,
        shirt=np.full(3, 0.3),
        trousers=np.full(3, 0.2),
        skin=np.full(3, 0.6),
        hair=np.full(3, 0.1),
    )
    g = render_labelled(_scene([person]), T, 0.0, size, focal, supersample=1)
    for z in (1.0, person.head_z):
        u, v = _project(T, (5.0, 1.0, z), size, focal)
        assert g.label[v, u] == PERSON and 4.7 < g.depth[v, u] < 5.0
    assert (g.label == PERSON).sum() > 20 and (f.label == PERSON).sum() == 0


def test_the_pretraining_camera_is_upright():
    world = build_world(SynthOptions(seed=4, duration_s=2.0, image_size=128, frame_stride=8))
    T = upright_world_T_cameras(world)
    down = T[:, :3, 1] @ np.array([0.0, 0.0, -1.0])  # camera +Y in world against gravity
    assert down.min() > 0.9
    f = render_labelled(world.scene, T[0], float(world.walk_time(world.frame_t_ns[0])), 32, 10.0)
    assert (f.label[-4:] == GROUND).mean() > 0.9  # the bottom rows see the ground


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """A tiny backbone pretrained for 40 steps: (weights path, summary, weights dict)."""
    weights, summary = pb.pretrain(ARCH, TINY_PRETRAIN, progress=False)
    path = sb.save_weights(weights, tmp_path_factory.mktemp("sb") / "backbone.pt")
    return path, summary, weights


def test_pretraining_lowers_the_loss_and_repeats_itself(tiny):
    _, summary, weights = tiny
    first, last = summary["loss_first"], summary["loss_last"]
    assert last["class_ce"] < 0.7 * first["class_ce"]
    assert last["log_depth_l1"] < 0.7 * first["log_depth_l1"]
    again, summary2 = pb.pretrain(ARCH, TINY_PRETRAIN, progress=False)
    for part in ("encoder", "heads"):
        for k, v in again[part].items():
            assert torch.equal(v, weights[part][k]), k
    assert summary2["held_out"] == summary["held_out"]


def _cfg(path, extra=()):
    sets = MODEL + ["model.backbone=synthetic-pretrained", f'model.backbone_path="{path}"']
    return load(None, sets + list(extra))


def test_the_backbone_is_frozen_with_the_models_interface(tiny):
    path, _, weights = tiny
    _, model_cfg = _cfg(path)
    model = build_model(model_cfg)
    bb = model.backbone
    assert bb.out_channels == 8 and bb.feature_hw == (8, 8)
    x = torch.randn(3, 3, 32, 32)
    with torch.no_grad():
        feats = bb.encode(x)
    assert feats.shape == (3, 8, 8, 8)
    enc = sb.Encoder(ARCH)
    enc.load_state_dict(weights["encoder"])
    with torch.no_grad():
        assert torch.equal(feats, enc.eval()(x))  # the file's encoder, nothing else
    assert not any(p.requires_grad for p in bb.parameters())
    model.train()
    assert not bb.training
    before = {k: v.clone() for k, v in bb.state_dict().items()}
    batch = {
        "images": torch.randn(2, 4, 3, 32, 32),
        "K": torch.tensor([[20.0, 0, 15.5], [0, 20.0, 15.5], [0, 0, 1]]).expand(2, 4, 3, 3),
        "past_poses": torch.eye(4).expand(2, 4, 4, 4).clone(),
    }
    opt = torch.optim.SGD([p for p in model.parameters() if p.requires_grad], lr=0.1)
    model(batch).square().mean().backward()
    opt.step()
    assert all(torch.equal(v, before[k]) for k, v in bb.state_dict().items())
    assert "stand-in for DINOv2" in bb.describe()["stand_in"]


def test_cache_features_holds_the_backbones_features(tiny, train_dataset, tmp_path):
    path, _, _ = tiny
    ds = tmp_path / "dataset"
    shutil.copytree(train_dataset, ds)
    frozen = MODEL + ["model.backbone=synthetic-pretrained"]
    args = ["cache-features", str(ds), "--backbone-path", str(path), "--quiet"]
    r = CliRunner().invoke(main, args + [x for s in frozen for x in ("--set", s)])
    assert r.exit_code == 0, r.output
    _, model_cfg = _cfg(path)
    model = build_model(model_cfg)
    folder = ds / "features" / model.backbone.feature_id()
    train, _ = _cfg(path)
    plain = ClipDataset(ds, "train", SampleConfig(image_size=32, normalize=True), True)
    fast = open_split(ds, "train", model_cfg, train, folder, model.backbone.feature_id())
    for i in (0, len(plain) - 1):
        with torch.no_grad():
            ref = model.backbone.encode(plain[i]["images"]).half()
        assert ref.abs().max() > 0
        assert torch.equal(fast[i]["feats"].half(), ref)  # bit for bit, at the cache's fp16


def test_bad_weights_files_give_one_line_errors(tiny, tmp_path, train_dataset):
    path, _, weights = tiny
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"not a torch file at all")
    foreign = tmp_path / "foreign.pt"
    torch.save({"cls_token": torch.zeros(1, 1, 8)}, foreign)
    old = tmp_path / "old.pt"
    torch.save({**weights, "version": 99}, old)
    cases = {
        tmp_path / "missing.pt": "weights not found",
        garbage: "cannot read the backbone weights",
        foreign: "not a synthetic-pretrained backbone file",
        old: "synthetic-pretrained backbone version 99",
    }
    for bad, message in cases.items():
        args = ["cache-features", str(train_dataset), "--backbone", "synthetic-pretrained"]
        args += ["--backbone-path", str(bad), "--out", str(tmp_path / "f"), "--quiet"]
        r = CliRunner().invoke(main, args + [x for s in MODEL for x in ("--set", s)])
        assert r.exit_code == 1, r.output
        lines = r.output.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith(f"error: {bad}: ") and message in lines[0]
    assert not (tmp_path / "f").exists()
    with pytest.raises(InputError, match="pretrained for 32 px frames"):
        build_model(_cfg(path, ["model.image_size=64"])[1])


def test_pretrain_backbone_command_writes_only_its_own_file(tmp_path):
    out = tmp_path / "mine.txt"
    out.write_text("a user's file")
    r = CliRunner().invoke(main, ["pretrain-backbone", "--out", str(out), "--overwrite"])
    assert r.exit_code == 1 and "is not a synthetic-pretrained backbone" in r.output
    assert out.read_text() == "a user's file"
    r = CliRunner().invoke(main, ["pretrain-backbone", "--out", str(out)])
    assert r.exit_code == 1 and "use --overwrite" in r.output


def test_runs_and_tables_say_it_is_a_stand_in(tiny, train_dataset, tmp_path):
    path, _, _ = tiny
    sets = MODEL + ["model.backbone=synthetic-pretrained", f"model.backbone_path={path}"]
    sets += ["train.steps=2", "train.val_split=''"]
    fit = ["fit", "--data", str(train_dataset), "--out", str(tmp_path / "run"), "--quiet"]
    r = CliRunner().invoke(main, fit + [x for s in sets for x in ("--set", s)])
    assert r.exit_code == 0, r.output
    assert f"backbone: {sb.STAND_IN}" in r.output
    assert sb.STAND_IN in (tmp_path / "run" / "run.json").read_text()
    ev = ["eval", "--data", str(train_dataset), "--split", "val", "--quiet"]
    ev += ["--methods", f"const_vel,run:{tmp_path / 'run'}", "--out", str(tmp_path / "ev")]
    r = CliRunner().invoke(main, ev)
    assert r.exit_code == 0, r.output
    assert f"run: {sb.STAND_IN}." in (tmp_path / "ev" / "results.md").read_text()


def test_pretraining_frames_come_from_every_layout_named():
    """``layouts`` street by street in turn: the first street is the straight one of the
    default, the second a junctions street in place of the default's straight one."""
    args = (2, 0, 0, 32, 10.0, 1, 1)  # two streets of one frame each
    plain = pb.render_set(*args, progress=False)
    mixed = pb.render_set(*args, progress=False, layouts=("straight", "junctions"))
    assert np.array_equal(mixed["images"][0], plain["images"][0])
    assert np.array_equal(mixed["labels"][0], plain["labels"][0])
    assert not np.array_equal(mixed["images"][1], plain["images"][1])
    with pytest.raises(ValueError, match="layouts must name some of straight, junctions"):
        pb.PretrainConfig(layouts=("straight", "crescent"))
