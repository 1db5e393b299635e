"""The LookOut model configuration: paper defaults (section 3) and knobs for small CPU models."""

from __future__ import annotations

import math
from dataclasses import dataclass

from and_dataset.core.errors import AndError

KINDS = ("lookout", "egocast")
BACKBONES = ("dinov2", "rgb", "cnn", "none", "synthetic-pretrained")
VARIANTS = ("bev", "2d-only", "3d-conv")
SAMPLE_MODES = ("bilinear", "nearest")
GOAL_EMBEDS = ("mlp", "raw")
GOAL_PRIORS = ("none", "line")
# The largest value of each size: far beyond the paper's, and the model's tensors still fit
# a machine's memory (a typo such as 1e9 channels is refused, not allocated).
MAXIMA = {
    "image_size": 4096,
    "T1": 256,
    "T2": 256,
    "feature_size": 1024,
    "cnn_dim": 4096,
    "vit_dim": 4096,
    "vit_layers": 64,
    "vit_heads": 64,
    "vit_patch": 256,
    "bev_dim": 2048,
    "bev_mlp_ratio": 16,
    "head_dim": 16384,
    "goal_dim": 4096,
    "egocast_dim": 4096,
    "egocast_layers": 64,
    "egocast_heads": 64,
}
MAX_GRID_SIDE = 1024  # voxels along one axis of model.grid_zyx
MAX_GRID_VOXELS = 2**21  # voxels in all (the paper's 96 x 32 x 96 is 294,912)
# metres from the head (the canonical origin) beyond which no frame of a walk sees a thing:
# the grid must come this near it, and model.min_depth_m stay below it
MAX_REACH_M = 100.0


class ConfigError(AndError):
    """A model or training configuration value is invalid."""


@dataclass(frozen=True)
class ModelConfig:
    """Every field is one ``--set model.<field>=value`` / TOML ``[model]`` key."""

    # image encoder: dinov2 (ViT-S/14 + 4 registers) | rgb (w/o DINO) | cnn | none (PCD only) |
    # synthetic-pretrained (a CNN pretrained on synthetic labels: a CPU stand-in for DINOv2)
    backbone: str = "dinov2"
    # dinov2 weights: local official .pth or Hugging Face folder, or "random" (tests, benchmarks);
    # synthetic-pretrained: the file `and-train pretrain-backbone` writes
    backbone_path: str | None = None
    # keep the backbone's weights fixed (run under no_grad, eval mode)
    freeze_backbone: bool = True
    # side S of the square input frames (pixels); the loader resizes to it
    image_size: int = 224
    # observed past frames per clip
    T1: int = 8
    # predicted future poses per clip
    T2: int = 8
    # voxel grid size (Z forward, Y up, X left) in the canonical frame
    grid_zyx: tuple[int, int, int] = (96, 32, 96)
    # voxel size (Z, Y, X) in metres: the paper's 10 cm across; 7.5 cm up (the paper: 6 cm)
    # so that the paper's 32 layers span 2.4 m, from the ground to above the head
    voxel_m: tuple[float, float, float] = (0.10, 0.075, 0.10)
    # canonical coordinate (Z, Y, X) of the grid's minimum corner, metres (head at 0, Y up):
    # Y from -1.95 (the ground for eye heights up to 1.95 m) to +0.45 (awnings and signs
    # up to 45 cm above the eye: the largest Col_stt threshold, 35 cm, and a voxel)
    grid_min_m: tuple[float, float, float] = (-2.4, -1.95, -4.8)
    # feature-map sampling: bilinear (paper) | nearest
    sample_mode: str = "bilinear"
    # grid_sample's align_corners; the normalisation always matches it
    align_corners: bool = False
    # samples with camera depth at or below this (metres) count as behind the camera
    min_depth_m: float = 1e-3
    # feature grid side for rgb / cnn backbones (dinov2: image_size / patch size;
    # synthetic-pretrained: its weights file's)
    feature_size: int = 16
    # channels of the cnn backbone's feature map
    cnn_dim: int = 64
    # dinov2 with backbone_path "random" only: transformer width
    vit_dim: int = 384
    # dinov2 with backbone_path "random" only: transformer layers
    vit_layers: int = 12
    # dinov2 with backbone_path "random" only: attention heads
    vit_heads: int = 6
    # dinov2 with backbone_path "random" only: patch size (pixels)
    vit_patch: int = 14
    # BEV width after the squeeze MLP (paper 384); the BEV net doubles it twice (x4)
    bev_dim: int = 384
    # hidden width of each BEV module's MLP, as a multiple of its channels
    bev_mlp_ratio: int = 2
    # hidden width of the 3-layer output MLP
    head_dim: int = 512
    # concatenate the goal position (canonical, metres) to the output MLP's input (+goal)
    goal: bool = False
    # how the goal enters the final MLP: mlp (embedded, pooled features layer-normed) | raw
    goal_embed: str = "mlp"
    # goal_embed mlp only: width of the goal's embedding
    goal_dim: int = 64
    # what the +goal head's translations are offsets from: none (the head predicts them
    # whole, as the paper) | line (the straight line to the goal at a steady pace)
    goal_prior: str = "none"
    # compose predicted rotations onto the last past camera's (hands the head its pitch/roll)
    rot_relative: bool = False
    # also hand the output MLP the past positions (canonical, metres, embedded to goal_dim
    # channels like the goal); not in the paper, whose model sees its past poses only
    # through the unprojection
    past_positions: bool = False
    # add an occupancy channel voxelised from the clip's point cloud (PCD modality)
    occupancy: bool = False
    # add an occupancy channel unprojected from the past frames' depth maps (Depth modality)
    depth: bool = False
    # bev (paper) | 2d-only (time-pooled 2D features, no unprojection) | 3d-conv (no BEV squeeze)
    variant: str = "bev"
    # lookout (the paper's model) | egocast (past-pose transformer + last-frame feature baseline)
    kind: str = "lookout"
    # egocast only: width of the per-step pose embedding and of the transformer encoder
    egocast_dim: int = 256
    # egocast only: transformer encoder layers
    egocast_layers: int = 3
    # egocast only: attention heads
    egocast_heads: int = 8

    def __post_init__(self) -> None:
        for name in ("grid_zyx", "voxel_m", "grid_min_m"):  # TOML / CLI give lists
            if isinstance(getattr(self, name), list):
                object.__setattr__(self, name, tuple(getattr(self, name)))
        _check_choice("kind", self.kind, KINDS)
        _check_choice("backbone", self.backbone, BACKBONES)
        _check_choice("variant", self.variant, VARIANTS)
        _check_choice("sample_mode", self.sample_mode, SAMPLE_MODES)
        _check_choice("goal_embed", self.goal_embed, GOAL_EMBEDS)
        _check_choice("goal_prior", self.goal_prior, GOAL_PRIORS)
        if self.goal_prior != "none" and not self.goal:
            raise ConfigError(f"model.goal_prior {self.goal_prior} needs model.goal = true")
        if len(self.grid_zyx) != 3 or min(self.grid_zyx) < 1:
            raise ConfigError(f"model.grid_zyx must be 3 positive sizes, got {self.grid_zyx}")
        if max(self.grid_zyx) > MAX_GRID_SIDE or math.prod(self.grid_zyx) > MAX_GRID_VOXELS:
            raise ConfigError(
                f"model.grid_zyx {list(self.grid_zyx)} is too large: at most {MAX_GRID_SIDE} "
                f"voxels a side and {MAX_GRID_VOXELS} in all"
            )
        # finite too: NaN passes every "<= 0" test, and inf makes a grid of NaN
        if len(self.voxel_m) != 3 or not all(v > 0 and math.isfinite(v) for v in self.voxel_m):
            raise ConfigError(f"model.voxel_m must be 3 positive sizes, got {self.voxel_m}")
        if len(self.grid_min_m) != 3 or not all(map(math.isfinite, self.grid_min_m)):
            raise ConfigError(f"model.grid_min_m must be 3 finite numbers, got {self.grid_min_m}")
        if not (self.min_depth_m > 0 and math.isfinite(self.min_depth_m)):
            raise ConfigError(f"model.min_depth_m must be > 0 m and finite, got {self.min_depth_m}")
        if self.kind == "lookout" and self.variant != "2d-only":
            _check_grid(self)
        for name in (
            "image_size",
            "T1",
            "T2",
            "feature_size",
            "cnn_dim",
            "bev_dim",
            "head_dim",
            "goal_dim",
        ):
            if getattr(self, name) < 1:
                raise ConfigError(f"model.{name} must be positive, got {getattr(self, name)}")
        for name, top in MAXIMA.items():
            if getattr(self, name) > top:
                raise ConfigError(f"model.{name} must be at most {top}, got {getattr(self, name)}")
        if self.backbone in ("rgb", "cnn") and self.image_size % self.feature_size:
            raise ConfigError(
                f"model.image_size {self.image_size} is not a multiple of "
                f"model.feature_size {self.feature_size}"
            )
        if self.backbone == "cnn" and (self.image_size // self.feature_size) % 2:
            raise ConfigError(
                "model.backbone cnn needs an even image_size / feature_size "
                f"({self.image_size} / {self.feature_size})"
            )
        if self.backbone == "dinov2" and self.backbone_path is None:
            raise ConfigError(
                "model.backbone dinov2 needs model.backbone_path: an official "
                "dinov2_vits14_reg4_pretrain.pth or a Hugging Face folder (local), or 'random'"
            )
        if self.backbone == "synthetic-pretrained" and self.backbone_path in (None, "random"):
            raise ConfigError(
                "model.backbone synthetic-pretrained needs model.backbone_path: a weights "
                "file that and-train pretrain-backbone --out PATH writes"
            )
        if self.kind == "egocast":
            _check_egocast(self)
        elif self.backbone == "none" and not (self.occupancy or self.depth):
            raise ConfigError(
                "model.backbone none (PCD only / Depth only) needs model.occupancy or model.depth"
            )
        for name in ("occupancy", "depth"):
            if getattr(self, name) and self.variant == "2d-only":
                raise ConfigError(f"model.{name} needs a 3D variant (bev or 3d-conv), not 2d-only")
        if self.rot_relative and self.variant == "2d-only":
            raise ConfigError(
                "model.rot_relative uses the last camera's pose, which 2d-only never sees"
            )
        if self.past_positions and self.kind == "egocast":
            raise ConfigError(
                "model.past_positions is LookOut's: EgoCast reads the past poses anyway"
            )

    @property
    def extent_m(self) -> tuple[float, float, float]:
        """The grid's metric size (Z, Y, X) in metres."""
        return tuple(n * v for n, v in zip(self.grid_zyx, self.voxel_m, strict=True))


def _check_grid(cfg: ModelConfig) -> None:
    """A grid beyond anything a camera sees from the head, or a depth cut that drops every
    sample, is refused: the model would train on no feature at all without a word."""
    spans = [
        (lo, lo + n * v) for lo, n, v in zip(cfg.grid_min_m, cfg.grid_zyx, cfg.voxel_m, strict=True)
    ]
    nearest = math.hypot(*(max(lo, 0.0, -hi) for lo, hi in spans))  # head to the grid
    if nearest > MAX_REACH_M:
        shown = ", ".join(f"{a} [{lo:g}, {hi:g}]" for a, (lo, hi) in zip("ZYX", spans, strict=True))
        raise ConfigError(
            f"the grid (model.grid_min_m + model.grid_zyx x model.voxel_m) spans {shown} m: "
            f"its nearest point is {nearest:.4g} m from the head, at most {MAX_REACH_M:g} m"
        )
    if cfg.min_depth_m > MAX_REACH_M:
        raise ConfigError(
            f"model.min_depth_m must be at most {MAX_REACH_M:g} m (samples nearer than it "
            f"are dropped), got {cfg.min_depth_m:g}"
        )


def _check_egocast(cfg: ModelConfig) -> None:
    for name in ("egocast_dim", "egocast_layers", "egocast_heads"):
        if getattr(cfg, name) < 1:
            raise ConfigError(f"model.{name} must be positive, got {getattr(cfg, name)}")
    if cfg.egocast_dim % cfg.egocast_heads:
        raise ConfigError(
            f"model.egocast_dim {cfg.egocast_dim} is not a multiple of "
            f"model.egocast_heads {cfg.egocast_heads}"
        )
    if cfg.occupancy:
        raise ConfigError("model.kind egocast takes no point cloud: set model.occupancy = false")
    if cfg.depth:
        raise ConfigError("model.kind egocast takes no depth maps: set model.depth = false")


def _check_choice(name: str, value: str, choices: tuple[str, ...]) -> None:
    if value not in choices:
        raise ConfigError(f"model.{name} must be one of {', '.join(choices)}; got {value!r}")
