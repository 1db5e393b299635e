"""Licence-plate detector (optional extra ``plates``): platedet's YOLOv8s-seg ONNX model,
run with OpenVINO or onnxruntime, decoded here (no Ultralytics).

The weights are the ONNX file shipped in the ``platedet`` wheel (0.0.2), an Ultralytics
YOLOv8s-seg export trained mostly on Brazilian plates; its metadata says AGPL-3.0, so a
dataset blurred with it names that licence in its blur log. The export is float16 with a
fixed (1, 3, 640, 640) input: RGB scaled to [0, 1], the image letterboxed (scaled to fit,
centred, padded with grey 114) as Ultralytics does.

Only the part of the graph that finds boxes is run: the network up to the detection
head's three per-level maps (strides 8, 16, 32; per cell 4 x 16 box-side distributions
and ``nc`` class logits, nc = 1, ``plate``). The mask branch (its prototypes and the 32
mask coefficients per candidate, a quarter of the network's work) is cut away, since a
box is what gets blurred. The export's own decode has its 8400 anchors of a 640 x 640
input baked in as constants; decoding the maps here (``decode_levels``: the softmax
expectation of each side, as Ultralytics' DFL does, then the anchors of the input's own
size) lets the input be any multiple of 32. So an image is letterboxed to the smallest
such size that holds it (Ultralytics' "rect" inference), and the half-size pass of a 512 px
frame runs on 320 x 320 instead of 320 px of picture in 640 x 640 of grey: a quarter of
the work (docs/performance.md, "Licence plates").
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np

from and_dataset.blur.centerface import PRECISIONS
from and_dataset.blur.detector import (
    LICENSE_PLATE,
    Detections,
    as_bgr,
    clip_boxes,
    nms,
    packaged_file,
)
from and_dataset.core.errors import InputError
from and_dataset.core.provenance import sha256_file

INPUT_SIZE = 640  # the export's square input: an image's longer side at scale 1
REG_MAX = 16  # bins of each box side's distribution (Ultralytics' DFL)
STRIDE = 32  # the coarsest level's stride: every input side is a multiple of it
PAD_VALUE = 114  # Ultralytics' letterbox grey
RUNTIMES = ("openvino", "onnxruntime")
LICENCE = "AGPL-3.0 (platedet 0.0.2: Ultralytics YOLOv8s-seg, per the model's metadata)"
MISSING = (
    "--plates needs the licence-plate model of the 'platedet' package (AGPL-3.0): "
    "pip install 'and-toolkit[plates]' (or pip install --no-deps platedet==0.0.2)"
)


def default_plate_model() -> Path:
    """``platedet.onnx`` inside the installed ``platedet`` package (not imported)."""
    return packaged_file("platedet", "artifacts/platedet.onnx", MISSING)


@dataclass(frozen=True)
class PlateSpec:
    """What it takes to build the plate detector (picklable, for worker processes)."""

    model: Path | None = None  # None: the model shipped in platedet
    # 0.25 is Ultralytics' default; it finds the fixture plate (0.77) and nothing on the
    # face-free fixture frames (docs/performance.md, "Licence plates")
    score_threshold: float = 0.25
    nms_iou: float = 0.45
    threads: int = 0
    runtime: str = "openvino"  # or "onnxruntime"
    # OpenVINO: auto (bf16 where the CPU has it), f32 or bf16; onnxruntime runs float16 as
    # exported (auto or f32)
    precision: str = "auto"
    # Passes per image, each the letterbox of the image at this fraction of the fitting
    # size: the model misses plates over ~100 px of its input (a car a metre away), which
    # the half-size pass finds (docs/performance.md, "Licence plates"); boxes of all
    # passes go through one NMS.
    scales: tuple[float, ...] = (1.0, 0.5)

    def build(self) -> PlateDetector:
        return PlateDetector(self)


def letterbox(bgr: np.ndarray, scale: float = 1.0) -> tuple[np.ndarray, float, tuple[float, float]]:
    """The (1, 3, H, W) float16 RGB input in [0, 1]: the image scaled to fit 640 x 640
    (times ``scale``), centred in the smallest H x W of multiples of 32 that holds it;
    the scale and the (x, y) padding."""
    height, width = bgr.shape[:2]
    r = min(INPUT_SIZE / height, INPUT_SIZE / width) * scale
    new_w, new_h = max(1, int(round(width * r))), max(1, int(round(height * r)))
    in_w, in_h = -(-new_w // STRIDE) * STRIDE, -(-new_h // STRIDE) * STRIDE
    pad_w, pad_h = (in_w - new_w) / 2, (in_h - new_h) / 2
    resized = cv2.resize(bgr, (new_w, new_h), interpolation=cv2.INTER_LINEAR)
    top, bottom = int(round(pad_h - 0.1)), int(round(pad_h + 0.1))
    left, right = int(round(pad_w - 0.1)), int(round(pad_w + 0.1))
    padded = cv2.copyMakeBorder(
        resized, top, bottom, left, right, cv2.BORDER_CONSTANT, value=(PAD_VALUE,) * 3
    )
    blob = padded[:, :, ::-1].transpose(2, 0, 1)[None].astype(np.float32) / 255.0
    return np.ascontiguousarray(blob.astype(np.float16)), r, (pad_w, pad_h)


def decode_levels(levels: Sequence[np.ndarray], input_hw: tuple[int, int]) -> np.ndarray:
    """The (4 + nc, N) head (box centre and size in input pixels, class scores) from the
    per-level maps, each (1, 4 * 16 + nc, h, w): for each side the expectation of its
    16-bin softmax (left, top, right, bottom, in cells) from the cell's centre, times the
    level's stride. Cells in row-major order, finest level first, as the export orders
    its 8400."""
    heads = []
    for level in levels:
        x = np.asarray(level, np.float32)[0]
        channels, h, w = x.shape
        stride = input_hw[0] / h
        logits = x[: 4 * REG_MAX].reshape(4, REG_MAX, h * w)
        p = np.exp(logits - logits.max(axis=1, keepdims=True))
        sides = (p * np.arange(REG_MAX, dtype=np.float32)[:, None]).sum(axis=1) / p.sum(axis=1)
        gy, gx = np.mgrid[0:h, 0:w].reshape(2, -1).astype(np.float32) + 0.5
        x1, y1, x2, y2 = gx - sides[0], gy - sides[1], gx + sides[2], gy + sides[3]
        box = np.stack([(x1 + x2) / 2, (y1 + y2) / 2, x2 - x1, y2 - y1]) * stride
        scores = 1.0 / (1.0 + np.exp(-x[4 * REG_MAX :].reshape(channels - 4 * REG_MAX, h * w)))
        heads.append(np.concatenate([box, scores]))
    return np.concatenate(heads, axis=1)


def decode(
    head: np.ndarray, score_threshold: float, nms_iou: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Boxes (x1, y1, x2, y2, input pixels), scores and class ids from one (4 + nc, N)
    YOLOv8 head, after class-aware greedy NMS."""
    head = np.asarray(head, np.float32)
    nc = head.shape[0] - 4
    if nc < 1:
        raise ValueError(f"a YOLOv8 head has 4 + nc rows, got {head.shape[0]}")
    class_scores = head[4 : 4 + nc]  # (nc, N)
    classes = class_scores.argmax(axis=0)
    scores = class_scores.max(axis=0)
    keep = np.flatnonzero(scores > score_threshold)
    if len(keep) == 0:
        return np.zeros((0, 4), np.float32), np.zeros(0, np.float32), np.zeros(0, np.int64)
    cx, cy, w, h = head[0:4, keep]
    boxes = np.stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], axis=1)
    scores, classes = scores[keep], classes[keep]
    # class-aware: boxes of different classes never suppress each other (each class is
    # shifted far away from the others, as Ultralytics' NMS does)
    shifted = boxes + (classes[:, None] * 4.0 * INPUT_SIZE)
    xywh = np.concatenate([shifted[:, :2], shifted[:, 2:] - shifted[:, :2]], axis=1)
    kept = cv2.dnn.NMSBoxes(xywh.tolist(), scores.tolist(), score_threshold, nms_iou)
    kept = np.asarray(kept, np.int64).reshape(-1)
    kept = kept[np.argsort(-scores[kept], kind="stable")]
    return boxes[kept], scores[kept], classes[kept]


class PlateDetector:
    """platedet's YOLOv8s-seg behind the ``Detector`` interface (one image per pass)."""

    name = "platedet"

    def __init__(self, spec: PlateSpec):
        if not 0.0 <= spec.score_threshold <= 1.0:
            raise InputError(f"plate score threshold must be in [0, 1], got {spec.score_threshold}")
        if not 0.0 < spec.nms_iou <= 1.0:
            raise InputError(f"plate NMS IoU threshold must be in (0, 1], got {spec.nms_iou}")
        if not spec.scales or not all(0.1 <= x <= 1.0 for x in spec.scales):
            raise InputError(f"plate scales must be in [0.1, 1], got {spec.scales}")
        if spec.runtime not in RUNTIMES:
            raise InputError(f"plate runtime must be one of {RUNTIMES}, got {spec.runtime!r}")
        if spec.precision not in PRECISIONS:
            raise InputError(f"plate precision must be one of {PRECISIONS}, got {spec.precision!r}")
        if spec.precision == "bf16" and spec.runtime != "openvino":
            raise InputError("plate precision bf16 needs runtime openvino")
        self.spec = spec
        self.model_path = Path(spec.model) if spec.model is not None else default_plate_model()
        if not self.model_path.is_file():
            raise InputError("plate model file not found", self.model_path)
        self.model_sha256 = sha256_file(self.model_path)
        if spec.runtime == "openvino":
            self._forward, self.runtime_version = _openvino_forward(
                self.model_path, spec.threads, spec.precision
            )
        else:
            self._forward, self.runtime_version = _ort_forward(self.model_path, spec.threads)

    def describe(self) -> dict:
        return {
            "backend": self.name,
            "models": {LICENSE_PLATE: {"path": str(self.model_path), "sha256": self.model_sha256}},
            "thresholds": {LICENSE_PLATE: self.spec.score_threshold, "nms_iou": self.spec.nms_iou},
            "working_size": INPUT_SIZE,
            "scales": list(self.spec.scales),
            "runtime": self.runtime_version,
            "licences": {LICENSE_PLATE: LICENCE},
        }

    def raw_head(
        self, image: np.ndarray, scale: float = 1.0
    ) -> tuple[np.ndarray, float, tuple[float, float]]:
        """The (4 + nc, N) head for one image (``decode_levels``), with its letterbox."""
        blob, r, pad = letterbox(as_bgr(image), scale)
        return decode_levels(self._forward(blob), blob.shape[2:]), r, pad

    def detect(self, images: Sequence[np.ndarray]) -> list[Detections]:
        out = []
        for image in images:
            boxes, scores = [], []
            for scale in self.spec.scales:
                head, r, (pad_w, pad_h) = self.raw_head(image, scale)
                b, s, _ = decode(head, self.spec.score_threshold, self.spec.nms_iou)
                boxes.append((b - np.array([pad_w, pad_h, pad_w, pad_h], np.float32)) / r)
                scores.append(s)
            boxes = clip_boxes(np.concatenate(boxes), *image.shape[:2])
            scores = np.concatenate(scores).astype(np.float32)
            if len(self.spec.scales) > 1:  # one plate seen at two scales: one box
                keep = nms(boxes, scores, self.spec.score_threshold, self.spec.nms_iou)
                boxes, scores = boxes[keep], scores[keep]
            out.append(Detections(boxes, scores, (LICENSE_PLATE,) * len(boxes)))
        return out


def _box_graph(path: Path, onnx):
    """The export cut at its detection head's per-level maps, input sides symbolic: the
    maps are the inputs of the Reshapes that the head's Concat gathers before the Split
    into box distributions and class logits (Ultralytics' Detect and Segment heads)."""
    try:
        model = onnx.load(str(path))
    except Exception as exc:  # onnx raises DecodeError and others for a bad file
        raise InputError("not an ONNX model", path) from exc
    graph = model.graph
    made_by = {out: node for node in graph.node for out in node.output}
    levels = []
    for node in graph.node:
        gather = made_by.get(node.input[0]) if node.op_type == "Split" else None
        if gather is None or gather.op_type != "Concat":
            continue
        reshapes = [made_by.get(name) for name in gather.input]
        if len(reshapes) == 3 and all(r is not None and r.op_type == "Reshape" for r in reshapes):
            levels.append([r.input[0] for r in reshapes])
    weights = {w.name for w in graph.initializer}
    images = [i.name for i in graph.input if i.name not in weights]
    if len(levels) != 1 or len(images) != 1:
        raise InputError("not a YOLOv8 export: its detection head's three levels not found", path)
    from onnx.utils import Extractor

    cut = Extractor(model).extract_model(images, levels[0])
    for value in [*cut.graph.input, *cut.graph.output]:
        dims = value.type.tensor_type.shape.dim
        dims[2].dim_param, dims[3].dim_param = "H", "W"
    return cut


def _ort_forward(path: Path, threads: int):
    from and_dataset.blur.centerface import import_onnxruntime

    onnx, ort = import_onnxruntime()
    graph = _box_graph(path, onnx)
    options = ort.SessionOptions()
    if threads:
        options.intra_op_num_threads = threads
        options.inter_op_num_threads = 1
    options.log_severity_level = 3
    options.add_session_config_entry("session.intra_op.allow_spinning", "0")
    try:
        session = ort.InferenceSession(
            graph.SerializeToString(), options, providers=["CPUExecutionProvider"]
        )
    except Exception as exc:  # onnxruntime's own exception types
        raise InputError(f"onnxruntime cannot load the model ({exc})"[:300], path) from exc
    name = session.get_inputs()[0].name

    def forward(blob: np.ndarray):
        return session.run(None, {name: blob})

    return forward, f"onnxruntime {ort.__version__} cpu"


def _openvino_forward(path: Path, threads: int, precision: str):
    """Compiled once per input shape, as CenterFace is (static shapes run faster)."""
    from and_dataset.blur.centerface import (
        import_openvino,
        openvino_core,
        openvino_cpu_config,
        openvino_precision,
    )

    ov = import_openvino()
    try:
        import onnx  # the head is cut from the graph with onnx's extractor
    except ImportError as exc:
        raise InputError("--plates needs the onnx package (pip install onnx)") from exc
    core = openvino_core()  # one per process: see openvino_core
    try:
        model = core.read_model(
            model=_box_graph(path, onnx).SerializeToString(),
            weights=ov.Tensor(np.empty(0, np.uint8)),
        )
    except RuntimeError as exc:
        raise InputError(f"OpenVINO cannot load the model ({exc})"[:300], path) from exc
    # bf16 where the CPU has it (auto), as CenterFace: the decode runs here in float32, and
    # the plate photo's box in bf16 is within 0.5 px of float32's (in the export's own
    # float16 decode, bf16 had moved it 2 px)
    precision = openvino_precision(core, precision)
    config = openvino_cpu_config(precision, threads)
    compiled: dict[tuple[int, ...], object] = {}

    def forward(blob: np.ndarray):
        if blob.shape not in compiled:
            shaped = model.clone()
            shaped.reshape({shaped.inputs[0]: list(blob.shape)})
            compiled[blob.shape] = core.compile_model(shaped, "CPU", config).create_infer_request()
        result = compiled[blob.shape].infer({0: blob})
        return [np.asarray(result[port]) for port in compiled[blob.shape].model_outputs]

    return forward, f"openvino {ov.__version__.split('-')[0]} cpu {precision}"


# -- faces and plates together ------------------------------------------------------------


@dataclass(frozen=True)
class FacesAndPlatesSpec:
    """A face detector and the plate detector, run one after the other on every image."""

    faces: object  # CenterFaceSpec or EgoBlurSpec (without a licence-plate model)
    plates: PlateSpec = PlateSpec()
    threads: int = 0  # given to both; 0: each keeps its own

    def build(self) -> FacesAndPlates:
        return FacesAndPlates(self)


class FacesAndPlates:
    """Both detectors behind one ``Detector``: faces' boxes first, then plates'."""

    def __init__(self, spec: FacesAndPlatesSpec):
        faces, plates = spec.faces, spec.plates
        if spec.threads:
            faces = replace(faces, threads=spec.threads)
            plates = replace(plates, threads=spec.threads)
        self.faces = faces.build()
        self.plates = plates.build()
        self.name = f"{self.faces.name}+{self.plates.name}"

    def describe(self) -> dict:
        f, p = self.faces.describe(), self.plates.describe()
        thresholds = dict(f["thresholds"])
        thresholds[LICENSE_PLATE] = p["thresholds"][LICENSE_PLATE]
        thresholds["plate_nms_iou"] = p["thresholds"]["nms_iou"]
        return {
            **f,
            "backend": self.name,
            "models": {**f["models"], **p["models"]},
            "thresholds": thresholds,
            "plate_working_size": p["working_size"],
            "runtime": f"{f['runtime']}; plates {p['runtime']}",
            "licences": {**f.get("licences", {}), **p["licences"]},
        }

    def detect(self, images: Sequence[np.ndarray]) -> list[Detections]:
        faces = self.faces.detect(images)
        plates = self.plates.detect(images)
        return [Detections.concat([f, p]) for f, p in zip(faces, plates, strict=True)]
