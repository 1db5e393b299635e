"""Image encoders: ``encode(images (N, 3, S, S)) -> feats (N, C, h, w)``, with a feature id.

``dinov2``: patch tokens of DINOv2 ViT-S/14 with registers (16 x 16 x 384 at 224 px);
``rgb``: the normalised frame itself, average-pooled to the feature grid (paper's w/o DINO);
``cnn``: a small convolutional encoder trained from scratch; ``none``: no image features (the
ablation's PCD-only model, which sees the point-cloud occupancy alone);
``synthetic-pretrained``: a CNN pretrained on synthetic per-pixel class and depth, a CPU
stand-in for DINOv2 (``synthetic_backbone.py``).
"""

from __future__ import annotations

from torch import Tensor, nn

from and_dataset.lookout.model.backbone_base import Backbone, check_images
from and_dataset.lookout.model.config import ConfigError, ModelConfig


class RGBBackbone(Backbone):
    """The frame itself, average-pooled to ``size`` x ``size`` cells (no parameters)."""

    def __init__(self, image_size: int, size: int):
        super().__init__()
        self.image_size, self.out_channels, self.feature_hw = image_size, 3, (size, size)

    def encode(self, images: Tensor) -> Tensor:
        check_images(images, self.image_size)
        return nn.functional.avg_pool2d(images, self.image_size // self.feature_hw[0])

    def describe(self) -> dict:
        return {**super().describe(), "image_size": self.image_size}


class NoBackbone(Backbone):
    """No image features: (N, 0, 1, 1) maps, for the point-cloud-only model."""

    def __init__(self, image_size: int):
        super().__init__()
        self.image_size, self.out_channels, self.feature_hw = image_size, 0, (1, 1)

    def encode(self, images: Tensor) -> Tensor:
        check_images(images, self.image_size)
        return images.new_zeros(images.shape[0], 0, 1, 1)


class CNNBackbone(Backbone):
    """Stride-2 stem, a residual conv, then patchify to size x size (a cell per patch)."""

    def __init__(self, image_size: int, size: int, dim: int):
        super().__init__()
        self.image_size, self.out_channels, self.feature_hw = image_size, dim, (size, size)
        half = image_size // size // 2  # the patch on the stride-2 map
        mid = max(dim // 2, 8)
        self.stem = nn.Sequential(
            nn.Conv2d(3, mid, 3, stride=2, padding=1), nn.GroupNorm(1, mid), nn.GELU()
        )
        self.block = nn.Sequential(
            nn.Conv2d(mid, mid, 3, padding=1), nn.GroupNorm(1, mid), nn.GELU()
        )
        self.patchify = nn.Conv2d(mid, dim, half, stride=half)
        self.norm = nn.GroupNorm(1, dim)

    def encode(self, images: Tensor) -> Tensor:
        check_images(images, self.image_size)
        x = self.stem(images)
        x = x + self.block(x)
        return self.norm(self.patchify(x))

    def describe(self) -> dict:
        return {**super().describe(), "image_size": self.image_size, "dim": self.out_channels}


class DinoV2Backbone(Backbone):
    """Patch tokens of a ``Dinov2WithRegistersModel`` (already layer-normed) as a C x h x w map."""

    def __init__(self, model, image_size: int):
        super().__init__()
        cfg = model.config
        patch = cfg.patch_size if isinstance(cfg.patch_size, int) else cfg.patch_size[0]
        if image_size % patch:
            raise ConfigError(f"model.image_size {image_size} is not a multiple of patch {patch}")
        self.model, self.image_size = model, image_size
        self.out_channels = cfg.hidden_size
        self.feature_hw = (image_size // patch, image_size // patch)
        self.num_prefix = 1 + cfg.num_register_tokens  # token order: CLS, registers, patches

    def encode(self, images: Tensor) -> Tensor:
        check_images(images, self.image_size)
        tokens = self.model(pixel_values=images).last_hidden_state  # N, 1 + R + h w, C
        patches = tokens[:, self.num_prefix :]
        h, w = self.feature_hw
        return patches.transpose(1, 2).reshape(images.shape[0], self.out_channels, h, w)

    def describe(self) -> dict:
        return {
            **super().describe(),
            "image_size": self.image_size,
            "config": {k: _jsonable(getattr(self.model.config, k)) for k in _VIT_KEYS},
        }


_VIT_KEYS = (
    "hidden_size",
    "num_hidden_layers",
    "num_attention_heads",
    "mlp_ratio",
    "patch_size",
    "image_size",
    "num_register_tokens",
    "layer_norm_eps",
    "hidden_act",
)


def _jsonable(value):
    return list(value) if isinstance(value, tuple) else value


def build_backbone(cfg: ModelConfig) -> Backbone:
    """The backbone a configuration names (dinov2 / synthetic-pretrained weights from
    ``cfg.backbone_path``)."""
    if cfg.backbone == "rgb":
        return RGBBackbone(cfg.image_size, cfg.feature_size)
    if cfg.backbone == "none":
        return NoBackbone(cfg.image_size)
    if cfg.backbone == "cnn":
        return CNNBackbone(cfg.image_size, cfg.feature_size, cfg.cnn_dim)
    if cfg.backbone == "synthetic-pretrained":
        from and_dataset.lookout.model.synthetic_backbone import load_backbone

        return load_backbone(cfg.backbone_path, cfg.image_size)
    from and_dataset.lookout.model import dinov2

    if cfg.backbone_path == "random":
        model = dinov2.random_dinov2(
            cfg.image_size, cfg.vit_dim, cfg.vit_layers, cfg.vit_heads, cfg.vit_patch
        )
    else:
        model = dinov2.load_dinov2(cfg.backbone_path)
    return DinoV2Backbone(model, cfg.image_size)
