"""LookOut model: shapes of every backbone and variant, frozen backbones, bad inputs."""

from __future__ import annotations

import pytest
import torch

from and_dataset.lookout.model.config import ConfigError, ModelConfig
from and_dataset.lookout.model.network import LookOut, build_model

S, T1, T2, B = 56, 3, 4, 2
SMALL = dict(
    image_size=S,
    feature_size=4,
    T1=T1,
    T2=T2,
    grid_zyx=(16, 8, 16),
    voxel_m=(0.5, 0.3, 0.5),
    grid_min_m=(-2.0, -1.7, -4.0),
    bev_dim=8,
    head_dim=32,
    cnn_dim=8,
    vit_dim=24,
    vit_layers=2,
    vit_heads=2,
)


def small_cfg(**kw) -> ModelConfig:
    return ModelConfig(**{**SMALL, **kw})


def batch(n_points: int = 50) -> dict:
    g = torch.Generator().manual_seed(0)
    K = torch.tensor([[40.0, 0, 27.5], [0, 40.0, 27.5], [0, 0, 1]])
    return {
        "images": torch.randn(B, T1, 3, S, S, generator=g),
        "K": K.expand(B, T1, 3, 3).clone(),
        "past_poses": torch.eye(4).expand(B, T1, 4, 4).clone(),
        "goal": torch.randn(B, 3, generator=g),
        "points": torch.randn(B, n_points, 3, generator=g),
        "points_mask": torch.ones(B, n_points, dtype=torch.bool),
    }


CASES = [
    dict(backbone="rgb"),
    dict(backbone="cnn", freeze_backbone=False),
    dict(backbone="dinov2", backbone_path="random", vit_patch=14),
    dict(backbone="rgb", variant="2d-only"),
    dict(backbone="rgb", variant="3d-conv", occupancy=True),
    dict(backbone="cnn", goal=True, occupancy=True),
    dict(backbone="none", occupancy=True, variant="3d-conv"),
]


@pytest.mark.parametrize("kw", CASES, ids=lambda kw: "-".join(str(v) for v in kw.values()))
def test_output_shape_and_valid_rotations(kw):
    model = build_model(small_cfg(**kw))
    out = model(batch())
    assert out.shape == (B, T2, 9)
    c1, c2 = out[..., 3:6], out[..., 6:9]
    torch.testing.assert_close(c1.norm(dim=-1), torch.ones(B, T2))
    torch.testing.assert_close((c1 * c2).sum(-1), torch.zeros(B, T2), atol=1e-5, rtol=0)


def test_feature_shapes_and_precomputed_feats_give_the_same_output():
    model = build_model(small_cfg(backbone="dinov2", backbone_path="random")).eval()
    b = batch()
    feats = model.encode_frames(b["images"])
    assert feats.shape == (B, T1, 24, 4, 4)
    assert model.backbone.feature_hw == (4, 4) and model.backbone.out_channels == 24
    with torch.no_grad():
        direct = model(b)
        cached = model({**{k: v for k, v in b.items() if k != "images"}, "feats": feats})
    torch.testing.assert_close(direct, cached)


def test_frozen_backbone_gets_no_gradient_and_stays_in_eval():
    model = build_model(small_cfg(backbone="cnn", freeze_backbone=True)).train()
    assert not model.backbone.training
    model(batch()).sum().backward()
    assert all(p.grad is None for p in model.backbone.parameters())
    assert model.pose_head.mlp[0].weight.grad is not None


def test_trainable_backbone_gets_gradient():
    model = build_model(small_cfg(backbone="cnn", freeze_backbone=False)).train()
    model(batch()).sum().backward()
    assert all(p.grad is not None for p in model.backbone.parameters())


def test_feature_id_changes_with_weights_and_config():
    a = build_model(small_cfg(backbone="cnn")).backbone
    torch.manual_seed(1)
    b = build_model(small_cfg(backbone="cnn")).backbone
    b.load_state_dict(a.state_dict())
    assert a.feature_id() == b.feature_id()
    with torch.no_grad():
        b.patchify.bias[0] += 1e-3
    assert a.feature_id() != b.feature_id()
    rgb4 = build_model(small_cfg(backbone="rgb")).backbone.feature_id()
    rgb7 = build_model(small_cfg(backbone="rgb", feature_size=7)).backbone.feature_id()
    assert rgb4 != rgb7


def test_goal_and_points_are_required_when_configured():
    b = batch()
    with pytest.raises(ValueError, match="goal"):
        build_model(small_cfg(backbone="rgb", goal=True))(
            {k: v for k, v in b.items() if k != "goal"}
        )
    with pytest.raises(ValueError, match="points"):
        build_model(small_cfg(backbone="rgb", occupancy=True))(
            {k: v for k, v in b.items() if k != "points"}
        )


def test_config_errors_are_one_line_and_name_the_field():
    with pytest.raises(ConfigError, match="model.backbone_path"):
        ModelConfig()
    with pytest.raises(ConfigError, match="model.variant"):
        ModelConfig(backbone="rgb", variant="bevv")
    with pytest.raises(ConfigError, match="feature_size"):
        ModelConfig(backbone="rgb", image_size=224, feature_size=15)


def test_paper_defaults():
    cfg = ModelConfig(backbone_path="random")
    assert (cfg.image_size, cfg.T1, cfg.T2, cfg.grid_zyx) == (224, 8, 8, (96, 32, 96))
    assert (cfg.voxel_m[0], cfg.voxel_m[2]) == (0.10, 0.10)  # the paper's 10 cm across
    # Up: from the ground below eyes 1.95 m up to 45 cm above the eye (awnings; the largest
    # Col_stt threshold is 35 cm), in the paper's 32 layers (docs/model.md).
    y0 = cfg.grid_min_m[1]
    assert y0 == -1.95 and y0 + cfg.grid_zyx[1] * cfg.voxel_m[1] == pytest.approx(0.45)
    assert isinstance(build_model(small_cfg(backbone="rgb")), LookOut)


def test_lists_from_toml_become_tuples_and_extent_is_reported():
    cfg = ModelConfig(backbone="rgb", grid_zyx=[8, 4, 8], voxel_m=[0.5, 0.25, 0.5])
    assert cfg.grid_zyx == (8, 4, 8) and cfg.voxel_m == (0.5, 0.25, 0.5)
    assert cfg.extent_m == (4.0, 1.0, 4.0)
    assert hash(cfg) == hash(
        ModelConfig(backbone="rgb", grid_zyx=(8, 4, 8), voxel_m=(0.5, 0.25, 0.5))
    )


def test_pcd_only_model_sees_the_points_and_not_the_images():
    model = build_model(small_cfg(backbone="none", occupancy=True)).eval()
    b = batch()
    with torch.no_grad():
        out = model(b)
        other_images = model({**b, "images": torch.randn_like(b["images"])})
        other_points = model({**b, "points": b["points"] * 0.5})
    torch.testing.assert_close(out, other_images)
    assert (out - other_points).abs().max() > 1e-4
    with pytest.raises(ConfigError, match="occupancy"):
        ModelConfig(backbone="none")


def test_rgb_backbone_is_the_frame_averaged_over_each_cell():
    backbone = build_model(small_cfg(backbone="rgb")).backbone  # 56 px, 4 x 4 cells of 14 px
    images = torch.randn(2, 3, S, S, generator=torch.Generator().manual_seed(3))
    want = images.numpy().reshape(2, 3, 4, 14, 4, 14).mean(axis=(3, 5))
    torch.testing.assert_close(backbone.encode(images), torch.from_numpy(want))
    with pytest.raises(ValueError, match="56, 56"):
        backbone.encode(torch.zeros(1, 3, 64, 64))


def _level_camera_R() -> torch.Tensor:
    """canon_R_camera of an upright camera looking horizontally, through the canonical-frame
    code (camera X right, Y down, Z forward; world Z up, looking along world Y)."""
    import numpy as np

    from and_dataset.geometry.canonical import world_T_canon
    from and_dataset.geometry.se3 import inverse

    world_T_cam = np.eye(4)
    world_T_cam[:3, :3] = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])  # columns x, y, z
    canon_T_world = inverse(world_T_canon(world_T_cam, np.array([0.0, 0.0, -9.81])))
    return torch.tensor((canon_T_world @ world_T_cam)[:3, :3], dtype=torch.float32)


def _zero_last_layer(model) -> None:
    with torch.no_grad():
        model.pose_head.mlp[-1].weight.zero_()


def _tilted_poses(n: int) -> torch.Tensor:
    """Past cameras pitched and rolled differently per step (canon_T_camera)."""
    from scipy.spatial.transform import Rotation

    level = _level_camera_R().double().numpy()
    rots = Rotation.from_euler("xz", [[0.1 * i, -0.05 * i] for i in range(1, n + 1)])
    P = torch.eye(4).repeat(B, n, 1, 1)
    P[:, :, :3, :3] = torch.tensor(level @ rots.as_matrix(), dtype=torch.float32)
    P[:, :, :3, 3] = torch.linspace(-1.0, 0.0, n)[:, None] * torch.tensor([0.0, 0.0, 1.0])
    return P


def test_rotations_are_canonical_and_start_at_the_level_camera():
    """The head predicts canonical rotations; with its last weights zeroed it outputs its
    bias: zero translation and exactly the level camera, whatever the past cameras' tilt."""
    model = build_model(small_cfg(backbone="rgb"))
    _zero_last_layer(model)
    b = {**batch(), "past_poses": _tilted_poses(T1)}
    out = model(b)
    from and_dataset.lookout.model.losses import rotation_6d_to_matrix

    R = rotation_6d_to_matrix(out[..., 3:])
    torch.testing.assert_close(R, _level_camera_R().expand(B, T2, 3, 3), atol=1e-6, rtol=0)
    torch.testing.assert_close(out[..., :3], torch.zeros(B, T2, 3))


def test_rot_relative_composes_onto_the_last_camera_and_is_refused_in_2d_only():
    model = build_model(small_cfg(backbone="rgb", rot_relative=True))
    _zero_last_layer(model)
    P = _tilted_poses(T1)
    out = model({**batch(), "past_poses": P})
    from and_dataset.lookout.model.losses import rotation_6d_to_matrix

    R = rotation_6d_to_matrix(out[..., 3:])
    torch.testing.assert_close(R, P[:, -1:, :3, :3].expand(B, T2, 3, 3), atol=1e-6, rtol=0)
    with pytest.raises(ConfigError, match="model.rot_relative"):
        small_cfg(backbone="rgb", variant="2d-only", rot_relative=True)


def test_2d_only_sees_no_geometry():
    """2d-only: neither the past poses nor the intrinsics change the prediction."""
    torch.manual_seed(0)
    model = build_model(small_cfg(backbone="rgb", variant="2d-only"))
    b = batch()
    other = {**b, "past_poses": _tilted_poses(T1), "K": b["K"] * 1.3}
    torch.testing.assert_close(model(b), model(other), atol=0, rtol=0)
    torch.manual_seed(0)
    bev = build_model(small_cfg(backbone="rgb"))  # the 3D model does see them
    assert not torch.allclose(bev(b), bev(other))


def test_past_positions_hands_the_head_the_past_positions():
    """``model.past_positions``: on an empty feature volume (zero features unproject to zero
    whatever the poses) the paper's model predicts the same for any past; with the positions
    as numbers it predicts differently for a walk at 1 m/s and one standing still."""
    still = torch.eye(4).expand(B, T1, 4, 4).clone()
    walking = still.clone()
    walking[:, :, 2, 3] = torch.linspace(-(T1 - 1) * 0.3, 0.0, T1)  # 0.3 m a step, forward
    for past_positions in (False, True):
        torch.manual_seed(0)
        model = build_model(small_cfg(backbone="rgb", past_positions=past_positions)).eval()
        feats = torch.zeros(B, T1, model.backbone.out_channels, 4, 4)
        b = {**batch(), "feats": feats}
        with torch.no_grad():
            a, w = model({**b, "past_poses": still}), model({**b, "past_poses": walking})
        assert torch.equal(a, w) is not past_positions
    with pytest.raises(ConfigError, match="model.past_positions is LookOut's"):
        small_cfg(backbone="rgb", kind="egocast", past_positions=True)
