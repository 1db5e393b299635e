"""``and-train people``: depth + person masks made with (tiny, random-init) transformers
models, written in the depth-mask layout that ``and-train eval --people`` reads."""

from __future__ import annotations

import hashlib
import json

import cv2
import numpy as np
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner

from and_cli.train import main
from and_dataset.core.errors import InputError, OutputError
from and_dataset.core.kinds import PEOPLE
from and_dataset.lookout.evaluate.people import DepthMaskPeople
from and_dataset.lookout.evaluate.people_models import TransformersPeople, annotate_people
from and_dataset.shards.reader import AndDataset
from conftest import assert_overwrite_keeps_users_files

torch = pytest.importorskip("torch")
transformers = pytest.importorskip("transformers")


def _depth_anything(folder, metric: bool = True):
    from transformers import (
        DepthAnythingConfig,
        DepthAnythingForDepthEstimation,
        Dinov2Config,
        DPTImageProcessor,
    )

    torch.manual_seed(0)
    backbone = Dinov2Config(
        image_size=28,
        patch_size=14,
        hidden_size=16,
        num_hidden_layers=2,
        num_attention_heads=2,
        intermediate_size=32,
        out_features=["stage1", "stage2"],
        reshape_hidden_states=False,
    )
    cfg = DepthAnythingConfig(
        backbone_config=backbone,
        reassemble_hidden_size=16,
        neck_hidden_sizes=[8, 16],
        reassemble_factors=[1, 1],
        fusion_hidden_size=8,
        head_hidden_size=8,
        depth_estimation_type="metric" if metric else "relative",
        max_depth=20,
    )
    DepthAnythingForDepthEstimation(cfg).save_pretrained(folder)
    size = {"height": 28, "width": 28}
    DPTImageProcessor(size=size, keep_aspect_ratio=False, ensure_multiple_of=14).save_pretrained(
        folder
    )
    return folder


def _mask2former(folder):
    from transformers import (
        Mask2FormerConfig,
        Mask2FormerForUniversalSegmentation,
        Mask2FormerImageProcessor,
        SwinConfig,
    )

    torch.manual_seed(0)
    swin = SwinConfig(
        image_size=32,
        patch_size=4,
        embed_dim=8,
        depths=[1, 1, 1, 1],
        num_heads=[1, 1, 1, 1],
        window_size=2,
        out_features=["stage1", "stage2", "stage3", "stage4"],
    )
    cfg = Mask2FormerConfig(
        backbone_config=swin,
        hidden_dim=32,
        mask_feature_size=32,
        feature_size=32,
        encoder_feedforward_dim=32,
        dim_feedforward=32,
        encoder_layers=1,
        decoder_layers=2,
        num_attention_heads=2,
        num_queries=4,
        common_stride=4,
        id2label={0: "wall", 1: "person"},
        label2id={"wall": 0, "person": 1},
    )
    Mask2FormerForUniversalSegmentation(cfg).save_pretrained(folder)
    Mask2FormerImageProcessor(size={"height": 32, "width": 32}).save_pretrained(folder)
    return folder


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    root = tmp_path_factory.mktemp("people_models")
    return _depth_anything(root / "depth"), _mask2former(root / "seg")


def _frames(ds_path) -> list[dict]:
    """Every stored frame's id, size, K and pose, read straight from the shards' parquet
    (a frame stored in two shards once)."""
    rows, seen = [], set()
    for f in sorted((ds_path / "shards").rglob("*.parquet")):
        meta = pq.read_metadata(f).schema.names
        if "jpeg" not in meta:
            continue
        cols = ["recording_id", "frame_index", "width", "height", "K", "world_T_camera"]
        for r in pq.read_table(f, columns=cols).to_pylist():
            if (r["recording_id"], r["frame_index"]) in seen:
                continue
            seen.add((r["recording_id"], r["frame_index"]))
            r["K"] = np.array(r["K"], float).reshape(3, 3)
            r["world_T_camera"] = np.array(r["world_T_camera"], float).reshape(4, 4)
            rows.append(r)
    return rows


def _run(*args):
    return CliRunner().invoke(main, ["people", *map(str, args)])


def test_people_command_writes_the_depth_mask_layout(train_dataset, models, tmp_path):
    depth_dir, seg_dir = models
    out = tmp_path / "people"
    args = [train_dataset, "--depth-model", depth_dir, "--seg-model", seg_dir, "--out", out]
    res = _run(*args, "--split", "val", "--allow-unblurred", "--batch", "32")
    assert res.exit_code == 0, res.output
    ds = AndDataset(train_dataset)
    val = ds.clips("val", ["recording_id", "frame_indices", "split"]).to_pylist()
    used = {(c["recording_id"], int(f)) for c in val for f in c["frame_indices"]}
    frames = [f for f in _frames(train_dataset) if (f["recording_id"], f["frame_index"]) in used]
    assert len(frames) == len(used) > 10 and len({f["recording_id"] for f in frames}) == 1
    meta = json.loads((out / "people.json").read_text())
    assert meta["frames"] == len(frames) and meta["split"] == "val"
    assert len(list(out.rglob("*.depth.npy"))) == len(frames) == len(list(out.rglob("*.mask.png")))
    provider = DepthMaskPeople(out, ds)
    for fr in frames:
        base = out / fr["recording_id"] / f"{fr['frame_index']:06d}"
        depth = np.load(f"{base}.depth.npy")
        mask = cv2.imread(f"{base}.mask.png", cv2.IMREAD_UNCHANGED)
        assert depth.shape == mask.shape == (fr["height"], fr["width"])
        assert np.isfinite(depth).all() and (depth > 0).all()
        assert set(np.unique(mask)) <= {0, 255}
        pts = provider.points(fr["recording_id"], fr["frame_index"], 0)
        assert pts.shape == (int((mask > 0).sum()), 3) and np.isfinite(pts).all()
    for key, folder in (("depth", depth_dir), ("segmentation", seg_dir)):
        files = {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in folder.iterdir()}
        assert meta["models"][key]["sha256"] == files
        assert "model.safetensors" in files
    # the same output again: refused before any model loads without --overwrite
    again = _run(*args, "--split", "val", "--allow-unblurred")
    assert again.exit_code == 1 and "--overwrite" in again.output
    assert (out / "people.json").read_text() == json.dumps(meta, indent=2) + "\n"
    rerun = [*args, "--split", "val", "--allow-unblurred", "--overwrite", "--quiet"]
    assert_overwrite_keeps_users_files(lambda: _run(*rerun), out, PEOPLE)
    quiet = [ln for ln in _run(*rerun).output.splitlines() if ln.strip()]
    assert quiet == [f"{meta['frames']} frames annotated in {out}"]  # no bar, not even loading


class StandIn:
    """A plane ``depth_m`` in front of the camera and a person rectangle (rows 10-19,
    cols 5-29)."""

    def __init__(self, depth_m: float = 3.0):
        self.depth_m = depth_m

    def depth(self, rgbs, Ks):
        return [np.full(im.shape[:2], self.depth_m) for im in rgbs]

    def person_mask(self, rgbs):
        masks = [np.zeros(im.shape[:2], bool) for im in rgbs]
        for m in masks:
            m[10:20, 5:30] = True
        return masks


def test_people_points_lie_3m_along_the_rectangle_rays(synthetic_dataset, tmp_path):
    out = tmp_path / "people"
    (out / "r").mkdir(parents=True)
    with pytest.raises(OutputError, match="is not a people annotation"):
        annotate_people(synthetic_dataset, StandIn(), out, allow_unblurred=True, progress=False)
    (out / "r").rmdir()
    annotate_people(synthetic_dataset, StandIn(), out, allow_unblurred=True, progress=False)
    with pytest.raises(OutputError, match="use --overwrite"):
        annotate_people(synthetic_dataset, StandIn(), out, allow_unblurred=True, progress=False)
    kw = {"allow_unblurred": True, "progress": False, "overwrite": True}
    meta = annotate_people(synthetic_dataset, StandIn(), out, **kw)
    assert meta["frames"] == len(_frames(synthetic_dataset))  # each frame once
    provider = DepthMaskPeople(out, AndDataset(synthetic_dataset))
    v, u = np.mgrid[10:20, 5:30].reshape(2, -1)
    frames = _frames(synthetic_dataset)
    for fr in frames[:: max(1, len(frames) // 9)]:
        pts = provider.points(fr["recording_id"], fr["frame_index"], 0)
        R, t = fr["world_T_camera"][:3, :3], fr["world_T_camera"][:3, 3]
        rays = np.linalg.solve(fr["K"], np.stack([u, v, np.ones_like(u)]).astype(float))  # (3, N)
        expected = (R @ (3.0 * rays / rays[2])).T + t
        np.testing.assert_allclose(pts, expected, atol=1e-9)
        np.testing.assert_allclose((pts - t) @ R[:, 2], 3.0, atol=1e-9)
    # and-train eval reads the annotation: people 3 m ahead of every frame's camera are
    # clear of the ground truth's positions, people 10 cm ahead are not
    near = tmp_path / "near"
    annotate_people(synthetic_dataset, StandIn(0.1), near, allow_unblurred=True, progress=False)
    for folder, score in ((out, 100.0), (near, 0.0)):
        res = CliRunner().invoke(
            main,
            ["eval", "--data", str(synthetic_dataset), "--split", "train", "--methods", "gt"]
            + ["--people", f"depth-mask:{folder}", "--out", str(tmp_path / f"eval_{folder.name}")],
        )
        assert res.exit_code == 0, res.output
        results = json.loads((tmp_path / f"eval_{folder.name}" / "results.json").read_text())
        gt = results["methods"]["gt"]
        assert [gt[f"Col_dyn_{k}"] for k in (15, 25)] == [score, score], gt


def test_wrong_model_folders_are_one_line_errors(synthetic_dataset, models, tmp_path):
    depth_dir, seg_dir = models
    out = tmp_path / "people"
    res = _run(synthetic_dataset, "--depth-model", seg_dir, "--seg-model", seg_dir, "--out", out)
    assert res.exit_code == 1
    assert res.output.strip().splitlines() == [
        f"error: {seg_dir}: is a 'mask2former' model, not a metric depth model "
        "(depth_anything, depth_pro)"
    ]
    res = _run(
        synthetic_dataset, "--depth-model", depth_dir, "--seg-model", depth_dir, "--out", out
    )
    assert res.exit_code == 1 and f"{depth_dir}: is a 'depth_anything' model" in res.output
    assert len(res.output.strip().splitlines()) == 1
    assert not out.exists()
    with pytest.raises(InputError, match="has no class 'pedestrian'"):
        TransformersPeople(depth_dir, seg_dir, person_label="pedestrian")
    relative = _depth_anything(tmp_path / "relative", metric=False)
    with pytest.raises(InputError, match="relative-depth"):
        TransformersPeople(relative, seg_dir)


def _depth_pro(folder):
    from transformers import DepthProConfig, DepthProForDepthEstimation

    torch.manual_seed(0)
    cfg = DepthProConfig(
        patch_size=16,
        fusion_hidden_size=16,
        intermediate_hook_ids=[1, 0],
        intermediate_feature_dims=[10, 8],
        scaled_images_ratios=[0.5, 1.0],
        scaled_images_overlap_ratios=[0.0, 0.2],
        scaled_images_feature_dims=[12, 12],
        image_model_config={
            "model_type": "dinov2",
            "num_hidden_layers": 2,
            "hidden_size": 16,
            "num_attention_heads": 1,
            "patch_size": 4,
        },
        patch_model_config={
            "model_type": "vit",
            "num_hidden_layers": 2,
            "hidden_size": 24,
            "num_attention_heads": 2,
            "patch_size": 6,
        },
        fov_model_config={
            "model_type": "vit",
            "num_hidden_layers": 2,
            "hidden_size": 32,
            "num_attention_heads": 4,
            "patch_size": 8,
        },
    )
    DepthProForDepthEstimation(cfg).save_pretrained(folder)
    # written by hand: DepthProImageProcessor itself needs torchvision, not installed here
    processor = {
        "image_processor_type": "DepthProImageProcessor",
        "size": {"height": 32, "width": 32},
    }
    (folder / "preprocessor_config.json").write_text(json.dumps(processor))
    return folder


def test_depth_pro_depth_is_metric_with_the_frames_focal_length(models, tmp_path):
    people = TransformersPeople(_depth_pro(tmp_path / "dp"), models[1])
    rng = np.random.default_rng(0)
    rgbs = [rng.integers(0, 255, (48, 64, 3), dtype=np.uint8)] * 2
    # fx = W (Depth Pro's canonical camera) and fx = 2 W
    Ks = np.array(
        [[[64.0, 0, 32], [0, 64, 24], [0, 0, 1]], [[128.0, 0, 32], [0, 128, 24], [0, 0, 1]]]
    )
    depths = people.depth(rgbs, Ks)
    assert [d.shape for d in depths] == [(48, 64)] * 2
    assert all(np.isfinite(d).all() and (d > 0).all() for d in depths)
    # the model's canonical inverse depth on DepthProImageProcessor's input (normalised
    # with mean = std = 0.5, then resized): at fx = W, depth is its inverse at frame size
    pixels = (torch.from_numpy(np.stack(rgbs)).permute(0, 3, 1, 2).float() * (1 / 255) - 0.5) / 0.5
    pixels = torch.nn.functional.interpolate(pixels, (32, 32), mode="bilinear")
    with torch.no_grad():
        inv = people.depth_model(pixel_values=pixels).predicted_depth
    inv = torch.nn.functional.interpolate(inv[:1, None], (48, 64), mode="bilinear")[0, 0]
    np.testing.assert_allclose(depths[0], 1 / inv.clamp(1e-4, 1e4).numpy(), rtol=1e-4)
    np.testing.assert_allclose(depths[1] / depths[0], 2.0, rtol=1e-5)  # depth grows with fx
    (tmp_path / "dp" / "preprocessor_config.json").unlink()
    with pytest.raises(InputError, match="has no readable image processor"):
        TransformersPeople(tmp_path / "dp", models[1])
