"""CenterFace in int8: static post-training quantization with onnxruntime's tools.

The model is made from the deface CenterFace model and calibration frames that no recall
bench uses: synthetic street walks (seeds ``CALIBRATION_SEEDS``; the recall bench's walks
are seeds 1, 2, ..., the demo's is 0) ingested at the default camera, as the detector
sees them in a build. Weights are int8 per output channel, activations uint8 per tensor
(min-max over the calibration frames), in QDQ form, which OpenVINO runs as int8
convolutions. The graph is the one the float
runtimes run (symbolic sizes, weights not among the inputs; ``_symbolic_graph``), taken
to ONNX opset 13 first (per-channel DequantizeLinear needs it).

    python -m and_dataset.blur.quantize --out centerface_int8.onnx [--seconds 30]

OpenVINO runs the quantized convolutions in int8 whatever ``--precision`` says (it sets
the operations left in float): ``and-build blur --face-model FILE --precision f32``.
Measured against float32 (docs/performance.md, "Blur"): 1.5x faster on a CPU without
bf16 units, but it misses faces float32 finds, so it is not a default.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from collections.abc import Iterable, Sequence
from pathlib import Path

import cv2
import numpy as np

from and_dataset.blur.detector import box_iou
from and_dataset.core.errors import AndError, InputError

CALIBRATION_SEEDS = (901, 902, 903, 904)
OPSET = 13


def street_walks(seeds: Iterable[int], seconds: float, workers: int = 2):
    """For each seed, a synthetic walk rendered and ingested as ``and-build demo`` does
    (every 0.3 s): yields ``(recording folder, ingested folder, IngestedRecording)``, all
    in a temporary folder that lasts until the generator is done."""
    from and_dataset.ingest.ingested import read_ingested
    from and_dataset.ingest.recording import IngestConfig, ingest_recording
    from and_dataset.sources.folder import open_synthetic_recording
    from and_dataset.synthetic import SynthOptions, synthesize

    with tempfile.TemporaryDirectory(prefix="street-walks-") as tmp:
        for seed in seeds:
            opts = SynthOptions(seed=seed, duration_s=seconds, frame_stride=6)
            rec = synthesize(
                Path(tmp) / "rec", opts, name=f"street{seed}", workers=workers, progress=False
            )
            ing = ingest_recording(
                open_synthetic_recording(rec.path, location="synthetic_plaza"),
                Path(tmp) / "work",
                IngestConfig(every_s=0.3),
                progress=False,
            )
            yield rec.path, ing.path, read_ingested(ing.path)


def street_frames(seeds: Iterable[int], seconds: float) -> list[np.ndarray]:
    """The stored frames (BGR) of ``street_walks``."""
    return [
        cv2.cvtColor(stored.image(i), cv2.COLOR_RGB2BGR)
        for _, _, stored in street_walks(seeds, seconds)
        for i in range(len(stored))
    ]


def float_graph(source: Path, keep_float: Sequence[str] = ()):
    """The float graph to quantize: the runtimes' graph at opset 13, every node named
    ``<op>_<output>`` (deface's are unnamed), ``keep_float`` checked against those names."""
    import onnx
    from onnx import version_converter

    from and_dataset.blur.centerface import _symbolic_graph

    if not Path(source).is_file():
        raise InputError("face model file not found", source)
    model = version_converter.convert_version(_symbolic_graph(Path(source), onnx), OPSET)
    for node in model.graph.node:
        node.name = node.name or f"{node.op_type}_{node.output[0]}"
    unknown = sorted(set(keep_float) - {node.name for node in model.graph.node})
    if unknown:
        raise InputError(f"no node {unknown[0]} in the model (nodes are named <op>_<output>)")
    return model


def quantize_centerface(
    source: Path, out: Path, frames: Sequence[np.ndarray], keep_float: Sequence[str] = ()
) -> Path:
    """Write the int8 QDQ CenterFace of ``source`` calibrated on ``frames`` (BGR) to ``out``."""
    import onnx
    from onnxruntime.quantization import (
        CalibrationDataReader,
        CalibrationMethod,
        QuantFormat,
        QuantType,
        quantize_static,
    )

    from and_dataset.blur.centerface import _INPUT, CenterFaceSpec, input_blob, input_size

    if not frames:
        raise ValueError("no calibration frames")
    model = float_graph(source, keep_float)

    class Frames(CalibrationDataReader):
        def __init__(self):
            self.left = iter(frames)

        def get_next(self):
            bgr = next(self.left, None)
            if bgr is None:
                return None
            size = input_size(*bgr.shape[:2], CenterFaceSpec.working_size)
            return {_INPUT: input_blob([bgr], size)}  # as the detector feeds the network

    if os.path.lexists(out):
        raise InputError("already exists (give a new file name)", out)
    with tempfile.TemporaryDirectory(prefix="centerface-quantize-", dir=out.parent) as tmp:
        f32 = Path(tmp) / "centerface_f32.onnx"
        onnx.save(model, str(f32))
        done = Path(tmp) / "centerface_int8.onnx"
        quantize_static(
            str(f32),
            str(done),
            Frames(),
            quant_format=QuantFormat.QDQ,
            per_channel=True,
            activation_type=QuantType.QUInt8,
            weight_type=QuantType.QInt8,
            calibrate_method=CalibrationMethod.MinMax,
            nodes_to_exclude=list(keep_float),
        )
        os.link(done, out)  # never replaces a file that appeared meanwhile
    return out


def matching_threshold(int8_model: Path, frames: Sequence[np.ndarray], threshold: float) -> float:
    """The highest score threshold at which the int8 model finds every face the float32
    model finds at ``threshold`` on ``frames`` (IoU >= 0.3), at most ``threshold``."""
    from and_dataset.blur.centerface import CenterFaceSpec

    f32 = CenterFaceSpec(runtime="openvino", precision="f32", threads=1, score_threshold=threshold)
    low = CenterFaceSpec(
        model=int8_model, runtime="openvino", precision="f32", threads=1, score_threshold=0.01
    )
    f32, low = f32.build(), low.build()
    best = threshold
    for bgr in frames:
        ref, got = f32.detect([bgr])[0], low.detect([bgr])[0]
        for box in ref.boxes:
            matched = got.scores[box_iou(box, got.boxes) >= 0.3]
            best = min(best, float(matched.max()) if len(matched) else 0.01)
    return best


def main(argv: list[str] | None = None) -> None:
    from and_dataset.blur.centerface import default_model_path

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--source", type=Path, default=None, help="float CenterFace (deface's)")
    ap.add_argument("--seconds", type=float, default=30.0, help="per calibration walk")
    ap.add_argument(
        "--keep-float",
        default="",
        help="comma-separated nodes left in float, named <op>_<output> (Conv_536: the heatmap)",
    )
    a = ap.parse_args(argv)
    if os.path.lexists(a.out) or not a.out.parent.is_dir():
        what = "already exists" if os.path.lexists(a.out) else "has no such folder"
        ap.error(f"--out {a.out} {what}")
    if not 0 < a.seconds <= 3600:
        ap.error(f"--seconds must be in (0, 3600], got {a.seconds:g}")
    source = a.source or default_model_path()
    keep = [n for n in a.keep_float.split(",") if n]
    try:
        float_graph(source, keep)  # a bad model or node name fails before the walks render
        frames = street_frames(CALIBRATION_SEEDS, a.seconds)
        quantize_centerface(source, a.out, frames, keep)
    except AndError as exc:
        sys.exit(f"error: {exc}")
    print(f"{a.out}: calibrated on {len(frames)} frames of seeds {CALIBRATION_SEEDS}")
    t = matching_threshold(a.out, frames, 0.2)
    print(f"finds every face float32 finds at score 0.2 on those frames from score {t:.3f}")


if __name__ == "__main__":
    main()
