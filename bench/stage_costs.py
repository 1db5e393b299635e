"""What one frame costs in each stage of ``and-build run``, at ingest's default camera, on
one core: Gen1 (the aea fixture's 1408 px JPEG frames) and Gen2 (the fixture's 2016x1512
H.265 frames, and the same frames scaled to the 2560x1920 of the Gen2 recording profiles
and encoded again with libx265: the stream's content is the fixture's, its bitstream is
libx265's, not the glasses').

Stages, each timed on its own in a loop over the frames, in CPU seconds of this process
(one thread: OpenCV, OpenVINO and onnxruntime are held to one, as one frame worker of a
two-worker build on two cores is):

- decode: the RGB frame as ingest gets it (``--decoder auto``: Gen1 raw JPEG through
  libjpeg-turbo at the scale ingest chooses for the output camera; Gen2 projectaria-tools'
  H.265 decoder, whole stream in order, per frame). Gen1 also at the other DCT scales.
- undistort: ``UndistortMap.apply`` to the upright pinhole (ingest's ``--rounding floor``).
- detect: CenterFace at working size 512, each of ``--detectors`` (named as
  ``bench/face_recall.py`` names them: ``runtime[-precision][:MODEL]``).
- encode: the JPEG ingest stores (quality 90) and its sha256, twice as a fused blur does
  when a face is found (once before for the log, once blurred); here once.
- blur: the Gaussian ellipse on one 60 px box (only frames with faces pay it).

    python bench/stage_costs.py [--repeat 20] [--detectors openvino,openvino-f32:int8.onnx]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
FIXTURES = Path(os.environ.get("AND_FIXTURES", ROOT.parent / "shared" / "fixtures"))
GEN1 = FIXTURES / "aria" / "gen1" / "aea_recording.vrs"
GEN2 = FIXTURES / "aria" / "gen2" / "gen2_unit.vrs"

sys.path.insert(0, str(ROOT / "bench"))
from face_recall import label_of, spec_of  # noqa: E402

from and_dataset.blur.anonymize import BlurStyle, anonymize  # noqa: E402
from and_dataset.core.provenance import sha256_bytes  # noqa: E402
from and_dataset.geometry.camera import Fisheye624, UndistortMap  # noqa: E402
from and_dataset.ingest.recording import IngestConfig, upright_camera  # noqa: E402
from and_dataset.sources.jpeg import plan_decode  # noqa: E402
from and_dataset.sources.vrs_mps import VrsFrames  # noqa: E402


def cpu_ms_per(fn, items, repeat: int) -> float:
    """CPU ms per call of ``fn`` over ``items``, ``repeat`` passes, after a warm-up pass over
    them all (OpenVINO compiles the network once per input size: a zoom check crop of a
    size not met before would count its compile)."""
    for item in items:
        fn(item)
    start = time.process_time()
    for _ in range(repeat):
        for item in items:
            fn(item)
    return 1000 * (time.process_time() - start) / (repeat * len(items))


def upright(frames, calib, decoder: str):
    """Ingest's decode plan and undistortion for ``frames`` at its default camera: the
    upright turn and pinhole ingest chooses (``upright_camera``), the DCT scale it picks
    for ``decoder`` (H.265 streams: "projectaria", full size)."""
    cam = upright_camera(calib, frames.device_T_cpf, IngestConfig())
    decode, decoded = plan_decode(calib, cam.sensor_target, decoder, 0)
    undistort = UndistortMap(
        Fisheye624.from_calibration(decoded), cam.sensor_target, cam.turn_cw_deg
    )
    return decode, undistort


def gen2_at(size: tuple[int, int], tmp: Path) -> Path | None:
    """The Gen2 fixture's RGB frames scaled to ``size`` and encoded with libx265 as a raw
    H.265 stream (None if PyAV cannot encode HEVC here)."""
    import av

    frames = VrsFrames(GEN2)
    path = tmp / f"gen2_{size[0]}x{size[1]}.hevc"
    try:
        with av.open(str(path), "w", format="hevc") as out:
            stream = out.add_stream("libx265", rate=10)
            stream.width, stream.height, stream.pix_fmt = size[0], size[1], "yuv420p"
            stream.options = {"crf": "12", "preset": "veryfast", "x265-params": "log-level=0"}
            for i in frames.indices:
                rgb = cv2.resize(frames.decode(int(i)), size, interpolation=cv2.INTER_CUBIC)
                for packet in stream.encode(av.VideoFrame.from_ndarray(rgb, format="rgb24")):
                    out.mux(packet)
            for packet in stream.encode():
                out.mux(packet)
    except (av.FFmpegError, ValueError) as exc:
        print(f"  (no libx265 here: {exc}; the {size[0]}x{size[1]} row is left out)")
        return None
    return path


def hevc_decode_ms(path: Path, repeat: int) -> tuple[float, list[np.ndarray]]:
    """CPU ms per frame of decoding a raw H.265 stream to RGB (PyAV, one thread)."""
    import av

    images: list[np.ndarray] = []
    start = time.process_time()
    n = 0
    for _ in range(repeat):
        with av.open(str(path)) as src:
            src.streams.video[0].thread_count = 1
            for frame in src.decode(video=0):
                rgb = frame.to_ndarray(format="rgb24")
                n += 1
                if len(images) < 8:
                    images.append(rgb)
    return 1000 * (time.process_time() - start) / n, images


def rows_for(name, images, undistort, decode_rows, detectors, repeat) -> list[tuple]:
    """(source, stage, CPU ms per frame) for one source's undistort .. blur stages;
    ``detectors``: label -> built detector."""
    out = [(name, stage, ms) for stage, ms in decode_rows]
    out.append((name, "undistort", cpu_ms_per(undistort.apply, images, repeat)))
    upright = [undistort.apply(im) for im in images]
    for label, det in detectors.items():
        ms = cpu_ms_per(lambda im, d=det: d.detect([im]), upright, repeat)
        out.append((name, f"detect: {label}", ms))

    def encode(im):
        ok, data = cv2.imencode(".jpg", im, [cv2.IMWRITE_JPEG_QUALITY, 90])
        return sha256_bytes(data.tobytes())

    out.append((name, "encode q90 + sha256", cpu_ms_per(encode, upright, repeat)))
    box = np.array([[220.0, 220.0, 280.0, 280.0]])
    style = BlurStyle()
    out.append(
        (
            name,
            "blur one 60 px box",
            cpu_ms_per(lambda im: anonymize(im, box, style), upright, repeat),
        )
    )
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=20, help="passes over each source's frames")
    ap.add_argument("--detectors", default="openvino", help="runtime[-precision][:MODEL],...")
    a = ap.parse_args()
    cv2.setNumThreads(1)
    built = {d: spec_of(d).build() for d in a.detectors.split(",") if d}  # compiled once
    detectors = {label_of(d, det): det for d, det in built.items()}
    os.environ["OMP_NUM_THREADS"] = "1"
    rows: list[tuple] = []

    gen1 = VrsFrames(GEN1)
    auto, undistort1 = upright(gen1, gen1.calibration, "jpeg")
    decode_rows = []
    for scale in (1, 2, 4):
        ms = cpu_ms_per(
            lambda i, s=scale: gen1.decode(int(i), scale=s, decoder="jpeg"), gen1.indices, a.repeat
        )
        label = f"decode jpeg, scale {scale}" + (
            " (ingest's choice)" if scale == auto.scale else ""
        )
        decode_rows.append((label, ms))
    ms = cpu_ms_per(lambda i: gen1.decode(int(i)), gen1.indices, a.repeat)
    decode_rows.append(("decode projectaria-tools", ms))
    images = [auto.frame(gen1, i) for i in gen1.indices]
    rows += rows_for("Gen1 1408x1408 JPEG", images, undistort1, decode_rows, detectors, a.repeat)

    gen2 = VrsFrames(GEN2)
    calib2 = gen2.calibration

    def whole_stream(_):
        for i in gen2.indices:
            gen2.decode(int(i))

    ms = cpu_ms_per(whole_stream, [0], a.repeat) / len(gen2.indices)
    images = [gen2.decode(int(i)) for i in gen2.indices]
    gen2_rows = [("Gen2 2016x1512 H.265", images, calib2, "decode projectaria-tools", ms)]
    with tempfile.TemporaryDirectory() as tmp:
        big = gen2_at((2560, 1920), Path(tmp))
        if big is not None:
            ms, images = hevc_decode_ms(big, a.repeat)
            k = 2560 / calib2.get_image_size()[0]
            calib_big = calib2.rescale(np.array([2560, 1920]), k)
            gen2_rows.append(
                ("Gen2 2560x1920 H.265 (libx265)", images, calib_big, "decode PyAV", ms)
            )
    for label, images, calib, decoder, ms in gen2_rows:
        undistort = upright(gen2, calib, "projectaria")[1]
        rows += rows_for(label, images, undistort, [(decoder, ms)], detectors, a.repeat)

    cam = IngestConfig()
    print(
        f"\nCPU ms per frame, one thread, output {cam.width}x{cam.height} f{cam.focal:g}, "
        f"{a.repeat} passes"
    )
    print("| source | stage | CPU ms / frame |")
    print("| --- | --- | ---: |")
    for source, stage, ms in rows:
        print(f"| {source} | {stage} | {ms:.1f} |")


if __name__ == "__main__":
    main()
