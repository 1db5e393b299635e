"""What every image encoder is (``Backbone``: ``encode`` and the feature cache's
``feature_id``) and a model over one (``OnBackbone``: freezing, clip encoding); the encoders
themselves are in ``backbones`` and ``synthetic_backbone``."""

from __future__ import annotations

import hashlib
import json

import torch
from torch import Tensor, nn

from and_dataset.lookout.model.config import ModelConfig


class Backbone(nn.Module):
    """Base: subclasses set ``out_channels``, ``feature_hw`` and implement ``encode``."""

    out_channels: int
    feature_hw: tuple[int, int]

    def encode(self, images: Tensor) -> Tensor:
        raise NotImplementedError

    def forward(self, images: Tensor) -> Tensor:
        return self.encode(images)

    def describe(self) -> dict:
        """What, besides the weights, determines the features (hashed by ``feature_id``)."""
        return {"class": type(self).__name__, "hw": list(self.feature_hw)}

    def feature_id(self) -> str:
        """sha256 over the backbone's description and weights: the feature cache's key."""
        h = hashlib.sha256(json.dumps(self.describe(), sort_keys=True).encode())
        for name, tensor in sorted(self.state_dict().items()):
            t = tensor.detach().to("cpu").contiguous()
            h.update(f"{name}:{t.dtype}:{tuple(t.shape)}".encode())
            h.update(t.view(torch.uint8).numpy().tobytes() if t.numel() else b"")
        return h.hexdigest()


class OnBackbone(nn.Module):
    """A model over a backbone: freezes it when ``cfg.freeze_backbone`` (kept in eval mode,
    no gradients) and encodes clips of frames with it (the feature cache's entry point)."""

    def __init__(self, cfg: ModelConfig, backbone: Backbone):
        super().__init__()
        self.cfg, self.backbone = cfg, backbone
        if cfg.freeze_backbone:
            backbone.requires_grad_(False)
            backbone.eval()

    def train(self, mode: bool = True) -> OnBackbone:
        super().train(mode)
        if self.cfg.freeze_backbone:
            self.backbone.eval()  # frozen: no dropout / drop-path changes in training
        return self

    def encode_frames(self, images: Tensor) -> Tensor:
        """(B, T, 3, S, S) ImageNet-normalised -> (B, T, C, h, w)."""
        B, T = images.shape[:2]
        with torch.set_grad_enabled(torch.is_grad_enabled() and not self.cfg.freeze_backbone):
            feats = self.backbone.encode(images.flatten(0, 1))
        return feats.view(B, T, *feats.shape[1:])


def check_images(images: Tensor, size: int) -> None:
    if images.ndim != 4 or images.shape[1] != 3 or tuple(images.shape[2:]) != (size, size):
        raise ValueError(f"expected images (N, 3, {size}, {size}), got {tuple(images.shape)}")
