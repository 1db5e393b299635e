"""The ``synthetic-pretrained`` backbone: a small CNN pretrained on synthetic street frames to
predict what the renderer knows exactly (per-pixel class and depth), then frozen.

It is a CPU stand-in for the paper's DINOv2 features, for machines where no DINOv2 weights
can be had: semantic and geometric features learned from labels, not from real images.
DINOv2 stays the default and the path for real data.

    encoder   stride-2 stem, a residual conv, a patchify conv to ``dim`` channels on the
              feature grid, four dilated residual convs (1, 2, 4, 1) for context, GroupNorm
    heads     (pretraining only) a per-cell MLP to every pixel of its patch: class logits
              and log depth (pixel shuffle), so the feature map itself must hold both

The weights file (``and-train pretrain-backbone``) is a plain dict read with
``torch.load(weights_only=True)``: ``format``, ``version``, ``arch``, ``encoder`` and
``heads`` state dicts, and ``pretraining`` (data, steps, seed, times, held-out metrics).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import torch
from torch import Tensor, nn

from and_dataset.core.errors import InputError, OutputError
from and_dataset.core.file_outputs import check_file_output, writing_file
from and_dataset.core.safe_files import open_temp
from and_dataset.lookout.model.backbone_base import Backbone, check_images

FORMAT = "and-synthetic-backbone"
VERSION = 1
STAND_IN = "synthetic-pretrained CNN: a CPU stand-in for DINOv2, not the paper's features"
BUILD_HINT = "build one with `and-train pretrain-backbone --out PATH`"
MAX_DEPTH_M = 40.0  # depth targets are clipped here (far facades); sky has none
# The largest encoder sizes (model.image_size's maximum; channels whose weights fit memory)
ARCH_MAXIMA = {"image_size": 4096, "feature_size": 1024, "dim": 4096, "stem_dim": 4096}


@dataclass(frozen=True)
class Arch:
    """The encoder's sizes: frames of ``image_size`` px to a ``feature_size`` grid of ``dim``."""

    image_size: int = 64
    feature_size: int = 16
    dim: int = 32
    stem_dim: int = 16
    classes: tuple[str, ...] = ("sky", "ground", "facade", "obstacle", "person")

    def __post_init__(self) -> None:
        if isinstance(self.classes, list):
            object.__setattr__(self, "classes", tuple(self.classes))
        if min(self.image_size, self.feature_size, self.dim, self.stem_dim) < 1:
            raise ValueError("image_size, feature_size, dim and stem_dim must be positive")
        for name, top in ARCH_MAXIMA.items():
            if getattr(self, name) > top:
                raise ValueError(f"{name} must be at most {top}, got {getattr(self, name)}")
        p = self.image_size // self.feature_size
        if self.image_size % self.feature_size or p % 2:
            raise ValueError(
                f"image_size / feature_size must be an even whole number, got "
                f"{self.image_size} / {self.feature_size}"
            )

    @property
    def patch(self) -> int:
        return self.image_size // self.feature_size


def _block(c: int, dilation: int = 1) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(c, c, 3, padding=dilation, dilation=dilation), nn.GroupNorm(1, c), nn.GELU()
    )


class Encoder(nn.Module):
    """(N, 3, S, S) ImageNet-normalised -> (N, dim, g, g)."""

    def __init__(self, arch: Arch):
        super().__init__()
        s, d = arch.stem_dim, arch.dim
        self.stem = nn.Sequential(
            nn.Conv2d(3, s, 3, stride=2, padding=1), nn.GroupNorm(1, s), nn.GELU()
        )
        self.block = _block(s)
        half = arch.patch // 2
        self.patchify = nn.Sequential(
            nn.Conv2d(s, d, half, stride=half), nn.GroupNorm(1, d), nn.GELU()
        )
        self.context = nn.ModuleList([_block(d, k) for k in (1, 2, 4, 1)])
        self.norm = nn.GroupNorm(1, d)

    def forward(self, x: Tensor) -> Tensor:
        x = self.stem(x)
        x = x + self.block(x)
        x = self.patchify(x)
        for block in self.context:
            x = x + block(x)
        return self.norm(x)


class Heads(nn.Module):
    """Per cell: class logits and log depth of every pixel of the cell's patch."""

    def __init__(self, arch: Arch):
        super().__init__()
        self.k, self.p = len(arch.classes), arch.patch
        self.mlp = nn.Sequential(
            nn.Conv2d(arch.dim, 2 * arch.dim, 1),
            nn.GELU(),
            nn.Conv2d(2 * arch.dim, (self.k + 1) * self.p**2, 1),
        )

    def forward(self, feats: Tensor) -> tuple[Tensor, Tensor]:
        """(N, K, S, S) class logits, (N, S, S) log depth (metres)."""
        out = nn.functional.pixel_shuffle(self.mlp(feats), self.p)
        return out[:, : self.k], out[:, self.k]


class SyntheticPretrainedBackbone(Backbone):
    """The frozen encoder of a weights file (``model.backbone=synthetic-pretrained``)."""

    note = STAND_IN  # said by fit, written into run.json and the evaluation's tables

    def __init__(self, arch: Arch, encoder: Encoder, source: str = ""):
        super().__init__()
        self.arch, self.encoder, self.source = arch, encoder, source
        self.image_size = arch.image_size
        self.out_channels = arch.dim
        self.feature_hw = (arch.feature_size, arch.feature_size)

    def encode(self, images: Tensor) -> Tensor:
        check_images(images, self.image_size)
        return self.encoder(images)

    def describe(self) -> dict:
        arch = {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self.arch).items()}
        return {**super().describe(), "arch": arch, "stand_in": STAND_IN}


# --- weights files ---------------------------------------------------------------------


def load_weights(path: str | Path) -> dict:
    """The checked contents of a weights file (one-line ``InputError`` otherwise)."""
    path = Path(path)
    if path.is_dir():
        raise InputError(
            f"is a folder, not a synthetic-pretrained backbone weights file; {BUILD_HINT}", path
        )
    if not path.is_file():
        raise InputError(f"synthetic-pretrained backbone weights not found; {BUILD_HINT}", path)
    if path.stat().st_size == 0:
        raise InputError(f"the backbone weights file is empty (0 bytes); {BUILD_HINT}", path)
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises several types for unreadable or foreign files
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0][:160]
        raise InputError(f"cannot read the backbone weights ({first}); {BUILD_HINT}", path) from exc
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise InputError(f"not a synthetic-pretrained backbone file; {BUILD_HINT}", path)
    if data.get("version") != VERSION:
        raise InputError(
            f"synthetic-pretrained backbone version {data.get('version')}, this toolkit reads "
            f"{VERSION}; {BUILD_HINT}",
            path,
        )
    return data


def load_backbone(path: str | Path, image_size: int) -> SyntheticPretrainedBackbone:
    """The frozen encoder of ``path``, for frames of ``image_size`` px (the file's own)."""
    data = load_weights(path)
    try:
        arch = Arch(**data["arch"])
        encoder = Encoder(arch)
        encoder.load_state_dict(data["encoder"], strict=True)
    except (KeyError, TypeError, ValueError, RuntimeError) as exc:
        first = str(exc).strip().splitlines()[0][:160]
        raise InputError(
            f"damaged synthetic-pretrained backbone ({first}); {BUILD_HINT}", path
        ) from exc
    if arch.image_size != image_size:
        raise InputError(
            f"pretrained for {arch.image_size} px frames, the model uses model.image_size "
            f"{image_size}; set model.image_size={arch.image_size} or rebuild with "
            f"--image-size {image_size}",
            path,
        )
    return SyntheticPretrainedBackbone(arch, encoder, str(path))


def save_weights(weights: dict, out: Path | str, overwrite: bool = False) -> Path:
    """Write ``weights`` to ``out`` (temporary name, then renamed); an existing file is
    replaced only with ``overwrite`` and only if it is a synthetic-pretrained backbone."""
    out = Path(out)
    check_output(out, overwrite)
    with writing_file(out, overwrite) as tmp:
        try:
            with open_temp(tmp, "wb") as fh:
                torch.save(weights, fh)
        except OSError as exc:
            raise OutputError(f"cannot write the backbone weights ({exc.strerror})", out) from exc
    return out


def check_output(out: Path | str, overwrite: bool) -> None:
    """Refuse early (before minutes of work) an ``--out`` that is a folder, an existing file
    without ``overwrite``, or with it a file this command did not write."""
    out = Path(out)
    if overwrite and out.is_file() and not out.is_symlink():
        try:
            load_weights(out)
        except InputError:
            raise OutputError(
                "exists and is not a synthetic-pretrained backbone; nothing was changed", out
            ) from None
    check_file_output(out, overwrite)  # and one this command wrote, unchanged since
