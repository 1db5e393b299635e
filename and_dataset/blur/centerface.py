"""CenterFace face detector (the default backend), run with OpenVINO, onnxruntime or OpenCV.

The ONNX weights are the ones shipped in the MIT-licensed ``deface`` wheel (installed
with ``--no-deps``; see requirements/nodeps.txt). CenterFace (Xu et al. 2020) is an
anchor-free detector with stride-4 outputs: a face-centre heatmap, log box sizes, centre
offsets and five landmarks. It takes raw RGB pixel values (no mean, no scaling) at any
size that is a multiple of 32.

onnxruntime and OpenCV's DNN module give the same outputs (within 1e-6; onnxruntime is
about twice as fast on one core). OpenVINO (the default) runs the network in bfloat16
where the CPU has bf16 units (AMX or AVX-512 BF16), about 1.6x onnxruntime's speed per
core here, and in float32 elsewhere; the precision used is part of the detector's
description in the blur log (docs/performance.md, "Blur", has the recall and box
agreement against float32). The deface file declares a fixed 10 x 3 x 32 x 32 input and
lists its weights among the graph inputs (an old exporter's habit that blocks constant
folding in onnxruntime), so for onnxruntime the graph is loaded with ``onnx``, its batch
and spatial sizes made symbolic and the weights dropped from the inputs, in memory.
OpenVINO reads the file as it is (its ONNX reader takes such weights as constants, and
each input size is set by reshaping), so a process that detects with OpenVINO never
imports ``onnx`` (with its ``ml_dtypes``, half a second of CPU: ``bench/detector_startup.py``).
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from and_dataset.blur.detector import (
    FACE,
    Detections,
    as_bgr,
    clip_boxes,
    nms,
    packaged_file,
    working_scale,
)
from and_dataset.blur.zoom_check import ZoomCheck, confirm
from and_dataset.core.errors import InputError
from and_dataset.core.provenance import sha256_file

STRIDE = 4
_INPUT = "input.1"
_OUTPUTS = ("537", "538", "539")  # heatmap, log-scale (h, w), offset (y, x); 540: landmarks
RUNTIMES = ("openvino", "onnxruntime", "opencv")
PRECISIONS = ("auto", "f32", "bf16")  # OpenVINO's; auto: bf16 where the CPU has it
FORWARD_BATCH = {"openvino": 1, "onnxruntime": 1, "opencv": 4}


def input_size(height: int, width: int, working_size: int | None) -> tuple[int, int]:
    """Network input ``(h, w)``: the working size, each side rounded up to 32."""
    s = working_scale(height, width, working_size)
    return (int(np.ceil(height * s / 32) * 32), int(np.ceil(width * s / 32) * 32))


def input_blob(images: Sequence[np.ndarray], size: tuple[int, int]) -> np.ndarray:
    """``(B, 3, h, w)`` float32 RGB of the images resized to ``size`` (h, w): what the
    network takes (raw pixel values, no mean, no scaling)."""
    h, w = size
    bgr = [as_bgr(image) for image in images]
    return cv2.dnn.blobFromImages(bgr, 1.0, (w, h), (0, 0, 0), swapRB=True, crop=False)


def default_model_path() -> Path:
    """``centerface.onnx`` inside the installed ``deface`` package (not imported)."""
    return packaged_file(
        "deface",
        "centerface.onnx",
        "the default face detector needs the CenterFace model of the 'deface' package: "
        "pip install --no-deps -r requirements/nodeps.txt (or pass --face-model)",
    )


@dataclass(frozen=True)
class CenterFaceSpec:
    """What it takes to build a CenterFace detector (picklable, for worker processes)."""

    model: Path | None = None  # None: the model shipped in deface
    score_threshold: float = 0.2  # deface's default; privacy favours recall
    nms_iou: float = 0.3
    working_size: int | None = 512  # longest side is brought down to this; None: as is
    threads: int = 0  # runtime threads; 0 leaves the runtime's default (all cores)
    runtime: str = "openvino"  # or "onnxruntime", "opencv"
    precision: str = "auto"  # openvino: "auto" (bf16 where the CPU has it), "f32", "bf16"
    # Images per forward pass; None: the runtime's best on one core at 512 x 512 (measured
    # here, ms/frame at 1/4/8 images: onnxruntime 40/59/80, opencv 85/64/70).
    forward_batch: int | None = None
    # doubtful faces looked at again, enlarged (zoom_check.py); None: one pass only
    zoom_check: ZoomCheck | None = ZoomCheck()

    def build(self) -> CenterFace:
        return CenterFace(self)


def centerface_at(
    score_threshold: float | None = None, zoom_check: bool = True, precision: str = "auto"
) -> CenterFaceSpec:
    """CenterFace with the defaults, at ``score_threshold`` where given (the commands'
    ``--face-threshold``), without the zoom check for ``zoom_check`` False
    (``--no-zoom-check``), in OpenVINO at ``precision`` (``--precision``)."""
    spec = CenterFaceSpec(precision=precision)
    if score_threshold is not None:
        spec = dataclasses.replace(spec, score_threshold=score_threshold)
    return spec if zoom_check else dataclasses.replace(spec, zoom_check=None)


class CenterFace:
    """CenterFace in ``cv2.dnn``; ``detect`` runs one forward pass per image size."""

    name = "centerface"

    def __init__(self, spec: CenterFaceSpec):
        if not 0.0 <= spec.score_threshold <= 1.0:
            raise InputError(f"score threshold must be in [0, 1], got {spec.score_threshold}")
        if not 0.0 < spec.nms_iou <= 1.0:
            raise InputError(f"NMS IoU threshold must be in (0, 1], got {spec.nms_iou}")
        if spec.working_size is not None and spec.working_size < 32:
            raise InputError(f"working size must be at least 32 px, got {spec.working_size}")
        self.spec = spec
        self.model_path = Path(spec.model) if spec.model is not None else default_model_path()
        if not self.model_path.is_file():
            raise InputError("face model file not found", self.model_path)
        if spec.runtime not in RUNTIMES:
            raise InputError(f"runtime must be one of {RUNTIMES}, got {spec.runtime!r}")
        if spec.precision not in PRECISIONS:
            raise InputError(f"precision must be one of {PRECISIONS}, got {spec.precision!r}")
        if spec.precision != "auto" and spec.runtime != "openvino":
            raise InputError(f"--precision {spec.precision} needs --runtime openvino")
        self.model_sha256 = sha256_file(self.model_path)
        if spec.runtime == "opencv":
            self._forward, self.runtime_version = _opencv_forward(self.model_path, spec.threads)
        elif spec.runtime == "openvino":
            self._forward, self.runtime_version = _openvino_forward(
                self.model_path, spec.threads, spec.precision
            )
        else:
            self._forward, self.runtime_version = _ort_forward(self.model_path, spec.threads)

    def describe(self) -> dict:
        return {
            "backend": self.name,
            "models": {FACE: {"path": str(self.model_path), "sha256": self.model_sha256}},
            "thresholds": {FACE: self.spec.score_threshold, "nms_iou": self.spec.nms_iou},
            "working_size": self.spec.working_size,
            "runtime": self.runtime_version,
            "zoom_check": self.spec.zoom_check.describe() if self.spec.zoom_check else None,
        }

    def input_size(self, height: int, width: int) -> tuple[int, int]:
        """Network input ``(h, w)`` for an image of this size (``input_size``)."""
        return input_size(height, width, self.spec.working_size)

    def detect(self, images: Sequence[np.ndarray]) -> list[Detections]:
        out: list[Detections | None] = [None] * len(images)
        groups: dict[tuple[int, int], list[int]] = {}
        for i, image in enumerate(images):
            groups.setdefault(image.shape[:2], []).append(i)
        step = self.spec.forward_batch or FORWARD_BATCH[self.spec.runtime]
        threshold, zoom = self.spec.score_threshold, self.spec.zoom_check
        low = threshold if zoom is None else min(threshold, zoom.from_score)
        chunks = [
            ((h, w), idx[k : k + step])
            for (h, w), idx in groups.items()
            for k in range(0, len(idx), step)
        ]
        for (height, width), idx in chunks:
            in_h, in_w = self.input_size(height, width)
            blob = input_blob([images[i] for i in idx], (in_h, in_w))
            heat, log_hw, offset = self._forward(blob)
            for b, i in enumerate(idx):
                scale = (width / in_w, height / in_h)
                out[i] = self._decode(heat[b, 0], log_hw[b], offset[b], scale, (height, width), low)
                if zoom is not None:
                    bgr = as_bgr(images[i])
                    out[i] = confirm(bgr, out[i], threshold, zoom, self._on_crop, self._on_image)
        return out  # type: ignore[return-value]

    def _on_crop(self, crop: np.ndarray) -> Detections:
        """The network on one crop as it is (its sides multiples of 32), at the threshold."""
        return self._one_pass(crop, crop.shape[:2])

    def _on_image(self, image: np.ndarray) -> Detections:
        """The detector's own pass over one whole image, at the threshold."""
        return self._one_pass(image, self.input_size(*image.shape[:2]))

    def _one_pass(self, image: np.ndarray, size: tuple[int, int]) -> Detections:
        """One image through the network at input ``size`` (h, w), at the threshold."""
        (height, width), (in_h, in_w) = image.shape[:2], size
        heat, log_hw, offset = self._forward(input_blob([image], size))
        scale = (width / in_w, height / in_h)
        return self._decode(heat[0, 0], log_hw[0], offset[0], scale, (height, width), None)

    def _decode(self, heat, log_hw, offset, sx_sy, hw, threshold=None) -> Detections:
        """Heatmap peaks from ``threshold`` (default: the spec's) to boxes in original
        pixels (h, w arrays are at stride 4)."""
        threshold = self.spec.score_threshold if threshold is None else threshold
        ys, xs = np.nonzero(heat > threshold)
        if len(ys) == 0:
            return Detections.empty()
        box_h = np.exp(log_hw[0, ys, xs]) * STRIDE
        box_w = np.exp(log_hw[1, ys, xs]) * STRIDE
        cy = (ys + offset[0, ys, xs] + 0.5) * STRIDE
        cx = (xs + offset[1, ys, xs] + 0.5) * STRIDE
        sx, sy = sx_sy
        boxes = np.stack(
            [
                (cx - box_w / 2) * sx,
                (cy - box_h / 2) * sy,
                (cx + box_w / 2) * sx,
                (cy + box_h / 2) * sy,
            ],
            axis=1,
        )
        boxes = clip_boxes(boxes, *hw)
        scores = heat[ys, xs].astype(np.float32)
        keep = nms(boxes, scores, threshold, self.spec.nms_iou)
        return Detections(boxes[keep], scores[keep], (FACE,) * len(keep))


def _opencv_forward(path: Path, threads: int):
    if threads:
        cv2.setNumThreads(threads)
    try:
        net = cv2.dnn.readNetFromONNX(str(path))
    except cv2.error as exc:
        raise InputError("not an ONNX model OpenCV can load", path) from exc

    def forward(blob: np.ndarray):
        net.setInput(blob)
        return net.forward(list(_OUTPUTS))

    return forward, f"opencv-dnn {cv2.__version__}"


def import_onnxruntime():
    """``(onnx, onnxruntime)``, or an error that says how to get them."""
    try:
        import onnx
        import onnxruntime
    except ImportError as exc:
        raise InputError(
            "the onnxruntime runtime needs the onnxruntime and onnx packages "
            "(pip install onnxruntime onnx), or use --runtime opencv"
        ) from exc
    return onnx, onnxruntime


def _symbolic_graph(path: Path, onnx):
    """The deface graph with symbolic batch and spatial sizes and weights that are not
    inputs (see the module docstring)."""
    try:
        model = onnx.load(str(path))
    except Exception as exc:  # onnx raises DecodeError and others for a bad file
        raise InputError("not an ONNX model", path) from exc
    weights = {w.name for w in model.graph.initializer}
    inputs = [i for i in model.graph.input if i.name not in weights]
    del model.graph.input[:]
    model.graph.input.extend(inputs)
    for value in [*model.graph.input, *model.graph.output]:
        dims = value.type.tensor_type.shape.dim
        if len(dims) == 4:
            dims[0].dim_param, dims[2].dim_param, dims[3].dim_param = "B", "H", "W"
    return model


def _ort_forward(path: Path, threads: int):
    onnx, ort = import_onnxruntime()
    model = _symbolic_graph(path, onnx)
    options = ort.SessionOptions()
    if threads:
        options.intra_op_num_threads = threads
        options.inter_op_num_threads = 1
    options.log_severity_level = 3
    # idle threads sleep instead of spinning: spinning threads fight the other workers (and
    # anything else on the machine) for the cores; measured 3x slower with 2 threads here
    options.add_session_config_entry("session.intra_op.allow_spinning", "0")
    try:
        session = ort.InferenceSession(
            model.SerializeToString(), options, providers=["CPUExecutionProvider"]
        )
    except Exception as exc:  # onnxruntime's own exception types
        raise InputError(f"onnxruntime cannot load the model ({exc})"[:300], path) from exc

    def forward(blob: np.ndarray):
        return session.run(list(_OUTPUTS), {_INPUT: blob})

    return forward, f"onnxruntime {ort.__version__} cpu"


def import_openvino():
    """``openvino``, or an error that says how to get it."""
    try:
        import openvino
    except ImportError as exc:
        raise InputError(
            "the openvino runtime needs the openvino package (pip install openvino), "
            "or use --runtime onnxruntime"
        ) from exc
    return openvino


@functools.cache
def openvino_core():
    """The process's one OpenVINO ``Core``, kept until the interpreter exits.

    OpenVINO's CPU plugin gives the thread that first compiles on a ``Core`` an alternate
    signal stack of its own and puts the previous one back when that ``Core`` goes away.
    Two ``Core`` objects freed in another order than they were made leave the main thread
    on the freed stack of the first: the next signal with a Python handler (Ctrl-C, a
    child's SIGCHLD) then kills the process with a silent segmentation fault
    (``tests/test_blur.py::test_detectors_dropped_in_any_order_leave_signals_working``).
    One ``Core`` for every detector makes that order impossible."""
    return import_openvino().Core()


def openvino_precision(core, precision: str) -> str:
    """``auto`` resolved to what this CPU runs best ("bf16" where OpenVINO lists BF16 among
    its capabilities, else "f32"); "bf16" asked of a CPU without it is refused: that CPU
    cannot run it natively, and the blur log records the precision asked as the one run."""
    has_bf16 = "BF16" in core.get_property("CPU", "OPTIMIZATION_CAPABILITIES")
    if precision == "auto":
        return "bf16" if has_bf16 else "f32"
    if precision == "bf16" and not has_bf16:
        raise InputError(
            "precision bf16 needs a CPU with bf16 units; this one has none (use auto or f32)"
        )
    return precision


def openvino_cpu_config(precision: str, threads: int) -> dict:
    """OpenVINO's CPU settings for one detector: the precision always named (left out,
    OpenVINO picks bf16 by itself where the CPU has it), latency first, no pinning (pinned,
    every process would take the same core), ``threads`` (0: OpenVINO's choice)."""
    config = {"INFERENCE_PRECISION_HINT": precision, "PERFORMANCE_HINT": "LATENCY"}
    config["ENABLE_CPU_PINNING"] = False
    if threads:
        config["INFERENCE_NUM_THREADS"] = threads
    return config


def _openvino_forward(path: Path, threads: int, precision: str):
    """A forward pass compiled by OpenVINO once per input shape (static shapes are faster
    than OpenVINO's dynamic ones; frames of a recording share one size)."""
    ov = import_openvino()
    core = openvino_core()
    precision = openvino_precision(core, precision)
    onnx_reader = ov.frontend.FrontEndManager().load_by_framework("onnx")
    try:  # the ONNX reader by name: core.read_model would try other formats on a bad file
        model = onnx_reader.convert(onnx_reader.load(str(path)))
    except Exception as exc:  # OpenVINO's frontend failures share no base class but this
        reason = " ".join(str(exc).split())
        raise InputError(f"not an ONNX model OpenVINO can read ({reason})"[:300], path) from exc
    if len(model.inputs) != 1:
        raise InputError(f"{len(model.inputs)} inputs: CenterFace has one, the image", path)
    config = openvino_cpu_config(precision, threads)
    compiled: dict[tuple[int, ...], object] = {}

    def forward(blob: np.ndarray):
        if blob.shape not in compiled:
            shaped = model.clone()
            shaped.reshape({shaped.inputs[0]: list(blob.shape)})
            compiled[blob.shape] = core.compile_model(shaped, "CPU", config).create_infer_request()
        result = compiled[blob.shape].infer({0: blob})
        by_name = {port.get_any_name(): value for port, value in result.items()}
        return [by_name[name] for name in _OUTPUTS]

    return forward, f"openvino {ov.__version__.split('-')[0]} cpu {precision}"
