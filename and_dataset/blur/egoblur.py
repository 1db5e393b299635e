"""EgoBlur face and licence-plate detectors (Raina et al. 2023), TorchScript, user-supplied.

The weights are not downloadable at run time; the user passes the files. Two model
contracts are accepted, both taking one (3, H, W) uint8 **BGR** tensor:

* a module whose ``forward(image)`` returns ``(boxes, labels, scores, dims)`` (EgoBlur
  Gen1 export, and traced Gen2 exports) or ``(boxes, labels, _, scores, _)``;
* a detectron2 scripted module (EgoBlur Gen2 export) with
  ``inference([{"image": image}], do_postprocess=False)`` returning instances whose
  ``get_fields()`` holds ``pred_boxes`` (N, 4), ``scores`` and ``pred_classes``
  (0 = face, 1 = licence plate) in the coordinates of the image it was given.

Boxes are x1, y1, x2, y2 pixels. The protocol of each generation is EgoBlur's own:
Gen1 sees the image as it is, scores > 0.9 and NMS IoU 0.3; Gen2 sees the image resized
so its longer side is 1200 px, RGB-camera thresholds 0.67416 (face) / 0.74475 (plate),
NMS IoU 0.5. Every value can be overridden.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from and_dataset.blur.detector import FACE, LICENSE_PLATE, Detections, as_bgr, clip_boxes, nms
from and_dataset.core.errors import InputError
from and_dataset.core.provenance import sha256_file

CLASS_ID = {FACE: 0, LICENSE_PLATE: 1}  # pred_classes of the Gen2 detectron2 export

GENERATION_DEFAULTS = {
    1: {"thresholds": {FACE: 0.9, LICENSE_PLATE: 0.9}, "nms_iou": 0.3, "resize_longest": 0},
    2: {
        "thresholds": {FACE: 0.67416, LICENSE_PLATE: 0.74475},
        "nms_iou": 0.5,
        "resize_longest": 1200,
    },
}


@dataclass(frozen=True)
class EgoBlurSpec:
    """What it takes to build the EgoBlur detector (picklable, for worker processes)."""

    face_model: Path | None = None
    lp_model: Path | None = None
    generation: int = 1  # 1 or 2: picks EgoBlur's thresholds and resize protocol
    face_threshold: float | None = None  # None: the generation's default
    lp_threshold: float | None = None
    nms_iou: float | None = None
    resize_longest: int | None = None  # longer side the model sees; 0: as is; None: default
    device: str = "cpu"
    threads: int = 0  # torch intra-op threads; 0 leaves torch's default

    def build(self) -> EgoBlur:
        return EgoBlur(self)


@dataclass(frozen=True)
class _Gen2:
    """A Gen2 scripted model wrapped so that it returns ``get_fields()`` tensors."""

    fields: object


def _import_torch():
    try:
        import torch
    except ImportError as exc:
        raise InputError(
            "the egoblur backend needs PyTorch: pip install torch==2.13.0 (a CPU build)"
        ) from exc
    return torch


def _import_torchvision() -> str | None:
    """Import torchvision, whose import registers the ``torchvision::`` operators that
    EgoBlur's scripted detectors call; what went wrong when it is installed but broken."""
    try:
        import torchvision  # noqa: F401
    except ImportError:
        return None  # not installed: the load names the operators it lacks
    except Exception as exc:  # e.g. "operator torchvision::nms does not exist"
        return f"import torchvision fails here: {str(exc).strip().splitlines()[-1][:120]}"
    return None


def _missing_operators(torch, path: Path) -> list[str]:
    """``namespace::name`` of the operators the scripted code in ``path`` calls that this
    torch does not know (read from the archive's code, not run)."""
    import re
    import zipfile

    called = set()
    try:
        with zipfile.ZipFile(path) as archive:
            for name in archive.namelist():
                if "/code/" in name and name.endswith(".py"):
                    text = archive.read(name).decode("utf-8", "replace")
                    called |= set(re.findall(r"\bops\.(\w+)\.(\w+)\(", text))
    except (OSError, zipfile.BadZipFile):
        return []
    missing = []
    for namespace, op in sorted(called):
        if not torch._C._jit_get_schemas_for_operator(f"{namespace}::{op}"):
            missing.append(f"{namespace}::{op}")
    return missing


class EgoBlur:
    """One or two TorchScript EgoBlur models behind the ``Detector`` interface."""

    name = "egoblur"

    def __init__(self, spec: EgoBlurSpec):
        if spec.generation not in GENERATION_DEFAULTS:
            raise InputError(f"EgoBlur generation must be 1 or 2, got {spec.generation}")
        if spec.face_model is None and spec.lp_model is None:
            raise InputError("the egoblur backend needs --face-model and/or --lp-model")
        defaults = GENERATION_DEFAULTS[spec.generation]
        self.spec = spec
        self.thresholds = {
            FACE: defaults["thresholds"][FACE]
            if spec.face_threshold is None
            else spec.face_threshold,
            LICENSE_PLATE: defaults["thresholds"][LICENSE_PLATE]
            if spec.lp_threshold is None
            else spec.lp_threshold,
        }
        self.nms_iou = defaults["nms_iou"] if spec.nms_iou is None else spec.nms_iou
        self.resize_longest = (
            defaults["resize_longest"] if spec.resize_longest is None else spec.resize_longest
        )
        for key, value in {**self.thresholds, "nms_iou": self.nms_iou}.items():
            if not 0.0 <= value <= 1.0:
                raise InputError(f"{key} threshold must be in [0, 1], got {value}")
        paths = {FACE: spec.face_model, LICENSE_PLATE: spec.lp_model}
        self.model_paths = {k: Path(p) for k, p in paths.items() if p is not None}
        for label, path in self.model_paths.items():
            if not path.is_file():
                raise InputError(f"EgoBlur {label} model file not found", path)
        self.torch = _import_torch()
        if spec.threads:
            self.torch.set_num_threads(spec.threads)
        self.device = self.torch.device(spec.device)
        self.models = {label: self._load(path) for label, path in self.model_paths.items()}
        self.model_sha256 = {label: sha256_file(p) for label, p in self.model_paths.items()}

    def _load(self, path: Path):
        broken = _import_torchvision()  # registers torchvision's operators where it works
        try:
            model = self.torch.jit.load(str(path), map_location=self.device)
        except (RuntimeError, ValueError) as exc:
            missing = (
                _missing_operators(self.torch, path) if "Unknown builtin op" in str(exc) else []
            )
            if missing:
                raise InputError(
                    f"the model calls operators this torch ({self.torch.__version__}) does not "
                    f"have: {', '.join(missing)}; they come with torchvision's C++ library: "
                    f"install the torchvision built for torch {self.torch.__version__} (the "
                    "same CPU/CUDA build)" + (f" ({broken})" if broken else ""),
                    path,
                ) from exc
            raise InputError("not a TorchScript model file", path) from exc
        model.eval()
        if hasattr(model, "inference"):  # Gen2 scripted detectron2 export
            from and_dataset.blur.egoblur_fields import wrap_gen2

            try:
                return _Gen2(wrap_gen2(model))
            except RuntimeError as exc:
                raise InputError(
                    "model has an `inference` method but not EgoBlur Gen2's "
                    "inference([{'image': t}], do_postprocess=False) -> get_fields()",
                    path,
                ) from exc
        return model

    def describe(self) -> dict:
        return {
            "backend": self.name,
            "generation": self.spec.generation,
            "models": {
                label: {"path": str(p), "sha256": self.model_sha256[label]}
                for label, p in self.model_paths.items()
            },
            "thresholds": {
                **{k: v for k, v in self.thresholds.items() if k in self.models},
                "nms_iou": self.nms_iou,
            },
            "working_size": self.resize_longest or None,
            "runtime": f"torch {self.torch.__version__} {self.device}",
        }

    def detect(self, images: Sequence[np.ndarray]) -> list[Detections]:
        return [self._detect_one(as_bgr(image)) for image in images]

    def _detect_one(self, bgr: np.ndarray) -> Detections:
        height, width = bgr.shape[:2]
        scale = self.resize_longest / max(height, width) if self.resize_longest else 1.0
        seen = bgr
        if scale != 1.0:
            seen = cv2.resize(
                bgr, (round(width * scale), round(height * scale)), interpolation=cv2.INTER_LINEAR
            )
        # (3, h, w) uint8 BGR, the layout both EgoBlur generations take
        tensor = self.torch.from_numpy(np.ascontiguousarray(seen.transpose(2, 0, 1)))
        tensor = tensor.to(self.device)
        sx, sy = width / seen.shape[1], height / seen.shape[0]
        parts = []
        for label, model in self.models.items():
            boxes, scores = self._run(model, tensor, label)
            if len(boxes):
                boxes = boxes * np.array([sx, sy, sx, sy], np.float32)
            boxes = clip_boxes(boxes, height, width)
            keep = nms(boxes, scores, self.thresholds[label], self.nms_iou)
            parts.append(Detections(boxes[keep], scores[keep], (label,) * len(keep)))
        return Detections.concat(parts)

    def _run(self, model, tensor, label: str) -> tuple[np.ndarray, np.ndarray]:
        """Raw (boxes, scores) of one model for one image, in the tensor's pixels."""
        path = self.model_paths[label]
        with self.torch.no_grad():
            if isinstance(model, _Gen2):
                fields = model.fields(tensor)
                boxes, scores = fields["pred_boxes"], fields["scores"]
                if "pred_classes" in fields:
                    keep = fields["pred_classes"] == CLASS_ID[label]
                    boxes, scores = boxes[keep], scores[keep]
            else:
                out = model(tensor)
                if not isinstance(out, (tuple, list)) or len(out) not in (4, 5):
                    raise InputError(
                        "model output is not (boxes, labels, scores, dims) as EgoBlur's "
                        "TorchScript models return",
                        path,
                    )
                boxes, scores = (out[0], out[2]) if len(out) == 4 else (out[0], out[3])
        boxes = boxes.detach().to("cpu").numpy().astype(np.float32).reshape(-1, 4)
        scores = scores.detach().to("cpu").numpy().astype(np.float32).reshape(-1)
        if len(boxes) != len(scores):
            raise InputError(f"model gave {len(boxes)} boxes but {len(scores)} scores", path)
        return boxes, scores
