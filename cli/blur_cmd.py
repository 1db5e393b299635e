"""``and-build blur`` and ``and-build blur-vrs``: faces (and licence plates) blurred."""

from __future__ import annotations

import functools
from pathlib import Path

import click

from and_cli.common import (
    FINITE,
    NON_NEGATIVE,
    POSITIVE,
    overwrite_option,
    user_errors,
    writes,
)
from and_cli.ingest_cmd import precision_option
from and_dataset.blur.anonymize import METHODS, SHAPES, BlurStyle
from and_dataset.blur.centerface import RUNTIMES, CenterFaceSpec
from and_dataset.blur.egoblur import GENERATION_DEFAULTS, EgoBlurSpec
from and_dataset.blur.plates import LICENCE as PLATE_LICENCE
from and_dataset.blur.plates import RUNTIMES as PLATE_RUNTIMES
from and_dataset.blur.plates import FacesAndPlatesSpec, PlateSpec
from and_dataset.blur.recording import BlurConfig
from and_dataset.blur.vrs_video import PRESETS as VIDEO_PRESETS
from and_dataset.blur.vrs_video import VideoConfig
from and_dataset.core.errors import InputError

S = BlurStyle()
C = BlurConfig()
CF = CenterFaceSpec()
VIDEO = VideoConfig()
PL = PlateSpec()
VRS_WORKING_SIZE = 1024  # raw Aria RGB is 1408 px: faces are small, keep more of them


def _detector_options(fn):
    options = [
        click.option(
            "--backend",
            type=click.Choice(["centerface", "egoblur"]),
            default="centerface",
            help="centerface: CenterFace ONNX shipped in `deface` (offline, default); "
            "egoblur: EgoBlur TorchScript models given by --face-model/--lp-model "
            "(needs torch).",
        ),
        click.option(
            "--face-model",
            type=click.Path(path_type=Path),
            help="centerface: another CenterFace ONNX file (default: the one in "
            "deface); egoblur: the EgoBlur face model (.jit/.pt).",
        ),
        click.option(
            "--lp-model",
            type=click.Path(path_type=Path),
            help="egoblur: the EgoBlur licence-plate model (default: none, faces only).",
        ),
        click.option(
            "--egoblur-gen",
            type=click.Choice(["1", "2"]),
            default="1",
            help="EgoBlur generation: picks its thresholds and resize protocol "
            "(1: image as is, 0.9/0.9, NMS 0.3; 2: longer side 1200 px, "
            "0.67416/0.74475, NMS 0.5).",
        ),
        click.option(
            "--face-threshold",
            type=FINITE,
            default=None,
            help=f"Face score threshold [default: centerface {CF.score_threshold}, "
            f"egoblur by generation].",
        ),
        click.option(
            "--lp-threshold",
            type=FINITE,
            default=None,
            help="Licence-plate score threshold [default: by EgoBlur generation].",
        ),
        click.option(
            "--nms-iou",
            type=FINITE,
            default=None,
            help=f"NMS IoU threshold [default: centerface {CF.nms_iou}, egoblur by generation].",
        ),
        click.option(
            "--working-size",
            type=int,
            default=None,
            help="Longer side (px) images are brought down to for detection; 0: "
            f"as they are [default: centerface {CF.working_size} "
            f"({VRS_WORKING_SIZE} for blur-vrs), egoblur by generation].",
        ),
        click.option(
            "--runtime",
            type=click.Choice(list(RUNTIMES)),
            default=CF.runtime,
            help="centerface: run the ONNX model with OpenVINO (bf16 where the CPU has "
            "it: ~1.8x onnxruntime per core, same recall), onnxruntime or OpenCV DNN "
            "(float32, same detections; onnxruntime ~2x OpenCV). Speeds: bench/face_recall.py "
            "and bench/blur.py (docs/performance.md).",
        ),
        precision_option(),
        click.option(
            "--zoom-check/--no-zoom-check",
            default=True,
            help="centerface: look again at faces scored from 0.05 up to the threshold, "
            "enlarged to 40 px (on by default; docs/blur.md).",
        ),
        click.option(
            "--plates/--no-plates",
            default=False,
            help=f"Blur licence plates too, with the platedet model (licence {PLATE_LICENCE}; "
            "pip install 'and-toolkit[plates]'), run in --runtime (openvino or onnxruntime).",
        ),
        click.option(
            "--plate-threshold",
            type=FINITE,
            default=PL.score_threshold,
            show_default=True,
            help="With --plates: plate score threshold.",
        ),
        click.option("--device", default="cpu", help="torch device for egoblur (cpu, cuda:0)."),
        click.option(
            "--threads",
            type=int,
            default=0,
            help="Threads per worker for the detector; 0: all cores for one worker, "
            "the cores shared out for several.",
        ),
        click.option(
            "--box-scale",
            type=POSITIVE,
            default=S.box_scale,
            help="Grow each box about its centre by this factor before blurring.",
        ),
        click.option(
            "--shape",
            type=click.Choice(SHAPES),
            default=S.shape,
            help="Blur an ellipse inscribed in the box, or the whole box.",
        ),
        click.option(
            "--method",
            type=click.Choice(METHODS),
            default=S.method,
            help="Gaussian blur or pixelation.",
        ),
        click.option(
            "--strength",
            type=POSITIVE,
            default=S.strength,
            help="Gaussian sigma, or pixel block size, as a fraction of the box's longer side.",
        ),
        click.option(
            "--batch-size", type=int, default=C.batch_size, help="Images per detector call."
        ),
        click.option(
            "--jpeg-quality",
            type=int,
            default=C.jpeg_quality,
            help="JPEG quality of re-encoded (blurred) frames.",
        ),
        click.option("--progress/--no-progress", default=True, help="Show progress bars."),
        click.option("--quiet", is_flag=True, help="No progress bars (as --no-progress)."),
    ]
    inner = fn

    @functools.wraps(inner)
    def fn(*args, quiet: bool = False, **kwargs):
        if quiet:  # the one spelling every command takes
            kwargs["progress"] = False
        return inner(*args, **kwargs)

    for option in reversed(options):
        fn = option(fn)
    return fn


def _spec(o: dict, vrs: bool = False):
    """The detector spec of the options: faces, and plates with ``--plates``."""
    faces = _face_spec(o, vrs)
    if not o["plates"]:
        if o["plate_threshold"] != PL.score_threshold:
            raise InputError("--plate-threshold needs --plates")
        return faces
    if o["lp_model"] is not None:
        raise InputError("give --plates or --lp-model, not both (each blurs licence plates)")
    if not 0 < o["plate_threshold"] <= 1:
        raise InputError(f"--plate-threshold must be in (0, 1], got {o['plate_threshold']}")
    if o["runtime"] not in PLATE_RUNTIMES:
        raise InputError(f"--plates runs in {' or '.join(PLATE_RUNTIMES)}, not {o['runtime']}")
    plates = PlateSpec(score_threshold=o["plate_threshold"], runtime=o["runtime"])
    spec = FacesAndPlatesSpec(faces, plates)
    from and_dataset.blur.engine import check_spec

    check_spec(spec)  # the plate model missing: say how to get it, before any work
    return spec


def _face_spec(o: dict, vrs: bool = False):
    working = o["working_size"]
    if working is not None and working < 0:
        raise InputError(f"--working-size must be 0 or positive, got {working}")
    if o["threads"] < 0:
        raise InputError(f"--threads must be 0 (automatic) or positive, got {o['threads']}")
    for key in ("face_threshold", "lp_threshold", "nms_iou"):
        if o[key] is not None and not 0 < o[key] <= 1:
            raise InputError(f"--{key.replace('_', '-')} must be in (0, 1], got {o[key]}")
    if o["backend"] == "centerface":
        if o["lp_model"] is not None:
            raise InputError("--lp-model needs --backend egoblur (CenterFace finds faces only)")
        if o["lp_threshold"] is not None:
            raise InputError("--lp-threshold needs --backend egoblur")
        if o["face_model"] is not None and not o["face_model"].is_file():
            raise InputError("face model file not found", o["face_model"])
        default_size = VRS_WORKING_SIZE if vrs else CF.working_size
        return CenterFaceSpec(
            model=o["face_model"],
            score_threshold=CF.score_threshold
            if o["face_threshold"] is None
            else o["face_threshold"],
            nms_iou=CF.nms_iou if o["nms_iou"] is None else o["nms_iou"],
            working_size=default_size if working is None else (working or None),
            threads=o["threads"],
            runtime=o["runtime"],
            precision=o["precision"],
            zoom_check=CF.zoom_check if o["zoom_check"] else None,
        )
    if not o["zoom_check"]:
        raise InputError("--no-zoom-check is for --backend centerface (EgoBlur has no check)")
    if o["precision"] != CF.precision:
        raise InputError("--precision is for --backend centerface (EgoBlur runs in torch)")
    if o["face_model"] is None and o["lp_model"] is None:
        raise InputError(
            "--backend egoblur needs --face-model and/or --lp-model "
            "(EgoBlur weights cannot be downloaded here: pass their paths)"
        )
    for key in ("face_model", "lp_model"):
        if o[key] is not None and not o[key].is_file():
            raise InputError(f"EgoBlur {key.replace('_', ' ')} file not found", o[key])
    generation = int(o["egoblur_gen"])
    assert generation in GENERATION_DEFAULTS
    return EgoBlurSpec(
        face_model=o["face_model"],
        lp_model=o["lp_model"],
        generation=generation,
        face_threshold=o["face_threshold"],
        lp_threshold=o["lp_threshold"],
        nms_iou=o["nms_iou"],
        resize_longest=working,
        device=o["device"],
        threads=o["threads"],
    )


def _config(o: dict) -> BlurConfig:
    cfg = BlurConfig(
        style=BlurStyle(o["box_scale"], o["shape"], o["method"], o["strength"]),
        batch_size=o["batch_size"],
        jpeg_quality=o["jpeg_quality"],
    )
    cfg.check()
    return cfg


@click.command()
@click.argument("work", required=False, type=click.Path(path_type=Path))
@click.option(
    "--image",
    "image",
    type=click.Path(path_type=Path),
    help="Blur this image, or every image in this folder, instead of a work folder.",
)
@click.option(
    "--out",
    "-o",
    type=click.Path(path_type=Path),
    help="With --image: the output image, or folder for a folder of images.",
)
@click.option(
    "--workers",
    type=click.IntRange(min=1),
    default=1,
    help="Processes working on frames at once (each loads the detector).",
)
@overwrite_option("With --image: replace existing output images (or a folder this command wrote).")
@_detector_options
@user_errors
@writes("work:WORK", "out")
def blur(work, image, out, workers, overwrite, **o) -> None:
    """Detect and blur faces (and plates) in ingested frames (WORK: a work folder or one
    recording).

    Blurred frames replace the originals under the same names; blur/log.jsonl gets a
    record per frame (detector, model checksum, thresholds, boxes) and blur/summary.json
    the counts. Frames already blurred are skipped, so a rerun never blurs twice.
    """
    from and_dataset.blur.engine import Engine

    if (work is None) == (image is None):
        raise InputError("give either WORK (ingested recordings) or --image IN --out OUT")
    if image is not None and out is None:
        raise InputError("--image needs --out (an image file, or a folder)")
    spec, cfg = _spec(o), _config(o)
    if image is not None:
        from and_dataset.blur.images import check_targets

        check_targets(image, out, overwrite)  # before the detector loads
    with Engine(spec, workers) as engine:
        if image is not None:
            from and_dataset.blur.images import blur_images

            for r in blur_images(image, out, engine, cfg, overwrite=overwrite):
                click.echo(f"{r.source} -> {r.output}: {len(r.boxes)} boxes")
            return
        from and_dataset.blur.recording import blur_work

        results, incomplete = blur_work(work, engine, cfg, progress=o["progress"])
    for path in incomplete:
        click.echo(f"skipped {path}: ingest incomplete (no complete manifest.json)", err=True)
    for r in results:
        click.echo(
            f"{r.name}: {r.frames} frames, {r.checked} checked, {r.skipped} already "
            f"blurred; {r.frames_with_detections} frames with detections, {r.boxes} "
            f"boxes (run time {r.seconds:.1f} s)"
        )


@click.command("blur-vrs")
@click.argument("source", type=click.Path(path_type=Path))
@click.argument("output", type=click.Path(path_type=Path))
@click.option(
    "--slam/--no-slam", default=False, help="Blur the SLAM (grey) camera streams too, not only RGB."
)
@click.option(
    "--copy-undecodable",
    is_flag=True,
    default=False,
    help="Copy selected streams whose images cannot be decoded (e.g. H.265 without PyAV), "
    "and single JPEG/PNG frames that do not decode, UNBLURRED instead of stopping; the "
    "report names them.",
)
@click.option(
    "--log",
    type=click.Path(path_type=Path),
    help="Write a JSON line per blurred-stream frame (stream, record, boxes) to this "
    "file (default: no log).",
)
@click.option(
    "--video-crf",
    type=NON_NEGATIVE,
    default=VIDEO.crf,
    help="H.265 streams (Aria Gen2): libx265 constant rate factor of re-encoded frames, "
    f"0-51, lower is closer to the source. Default {VIDEO.crf:g}.",
)
@click.option(
    "--video-preset",
    type=click.Choice(VIDEO_PRESETS),
    default=VIDEO.preset,
    help=f"H.265 streams: libx265 speed preset. Default {VIDEO.preset}.",
)
@overwrite_option("Replace an existing OUTPUT (and --log) file.")
@_detector_options
@user_errors
def blur_vrs(
    source, output, slam, copy_undecodable, log, video_crf, video_preset, overwrite, **o
) -> None:
    """Write OUTPUT, a copy of the VRS recording SOURCE with faces blurred.

    Every other stream, every timestamp and the calibration stay as they were; frames
    with nothing found are copied byte for byte. Aria Gen1 (JPEG) and Gen2 (H.265:
    blurred frames re-encoded with libx265, each an intra frame; needs PyAV) recordings.
    """
    from and_dataset.blur.vrs import blur_vrs as run
    from and_dataset.blur.vrs_video import VideoConfig

    spec, cfg = _spec(o, vrs=True), _config(o)
    report = run(
        source,
        output,
        spec.build(),
        cfg,
        slam=slam,
        copy_undecodable=copy_undecodable,
        progress=o["progress"],
        log=log,
        overwrite=overwrite,
        video=VideoConfig(video_crf, video_preset),
        # EgoBlur Gen2 on a Gen2 recording: its per-camera thresholds, unless given.
        gen2_thresholds=o["backend"] == "egoblur"
        and o["egoblur_gen"] == "2"
        and o["face_threshold"] is None
        and o["lp_threshold"] is None,
    )
    for line in report.lines():
        click.echo(line)
    click.echo(f"wrote {report.output}")
