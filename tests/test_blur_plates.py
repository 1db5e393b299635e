"""Licence plates (``--plates``): platedet's model on the real plate photo and real Aria
frames, the decode against platedet's own postprocessing and a plain numpy one.

The plate photo is EgoBlur's Gen2 demo asset (fixtures README); the Aria fixture frames
show rooms without plates, so they are the plate-free frames.
"""

from __future__ import annotations

import importlib.util
import json

import cv2
import numpy as np
import pytest
from click.testing import CliRunner
from test_blur import NoBf16Core
from test_blur import iou as box_iou

from and_cli.blur_cmd import blur
from and_dataset.blur.detector import FACE, LICENSE_PLATE
from and_dataset.blur.plates import (
    LICENCE,
    MISSING,
    PlateSpec,
    decode,
    decode_levels,
    default_plate_model,
    letterbox,
)
from and_dataset.blur.records import read_blur_records, summary_path

pytest.importorskip(
    "platedet", reason="platedet is not installed (pip install --no-deps platedet==0.0.2)"
)

# The plate's box in the photo as platedet 0.0.2's own code finds it (onnxruntime, its
# postprocessing, integer pixels), score 0.7705.
PLATE_BOX = (1404, 1103, 1477, 1198)


@pytest.fixture(scope="module")
def plate_photo(fixtures_dir) -> np.ndarray:
    path = fixtures_dir / "faces" / "licence_plate.png"
    if not path.is_file():
        pytest.skip(f"fixture {path} is absent")
    return cv2.imread(str(path))


@pytest.fixture(scope="module")
def plates():
    return PlateSpec().build()


def run_cli(command, args):
    result = CliRunner().invoke(command, [str(a) for a in args])
    return result.exit_code, result.output


def sharpness(bgr: np.ndarray, box) -> float:
    """Variance of the Laplacian over the inner half of ``box`` (half its width and height)."""
    x1, y1, x2, y2 = box
    w, h = x2 - x1, y2 - y1
    grey = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)
    inner = grey[int(y1 + h / 4) : int(y2 - h / 4), int(x1 + w / 4) : int(x2 - w / 4)]
    return float(cv2.Laplacian(inner, cv2.CV_64F).var())


def numpy_decode(head: np.ndarray, conf: float, iou: float) -> tuple[np.ndarray, np.ndarray]:
    """An independent YOLOv8 decode: per-class greedy NMS written out in numpy."""
    nc = head.shape[0] - 4
    boxes_out, scores_out = [], []
    for c in range(nc):
        score = head[4 + c]
        best = head[4 : 4 + nc].argmax(axis=0) == c
        idx = np.flatnonzero((score > conf) & best)
        cx, cy, w, h = head[:4, idx]
        b = np.stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], 1)
        s = score[idx]
        order = list(np.argsort(-s, kind="stable"))
        while order:
            i = order.pop(0)
            boxes_out.append(b[i])
            scores_out.append(s[i])
            rest = np.array(order, int)
            if not len(rest):
                break
            ix1 = np.maximum(b[i, 0], b[rest, 0])
            iy1 = np.maximum(b[i, 1], b[rest, 1])
            ix2 = np.minimum(b[i, 2], b[rest, 2])
            iy2 = np.minimum(b[i, 3], b[rest, 3])
            inter = np.clip(ix2 - ix1, 0, None) * np.clip(iy2 - iy1, 0, None)
            area = lambda x: (x[..., 2] - x[..., 0]) * (x[..., 3] - x[..., 1])  # noqa: E731
            ious = inter / (area(b[i]) + area(b[rest]) - inter)
            order = [j for j, o in zip(order, ious, strict=True) if o <= iou]
    return np.array(boxes_out).reshape(-1, 4), np.array(scores_out)


def test_plate_found_as_platedet_itself_finds_it(plate_photo, plates):
    from platedet import Platedet

    ref = Platedet().inference(plate_photo[:, :, ::-1].copy(), 0.25, 0.45, ["boxes"])
    assert ref["boxes"]["boxes"].tolist() == [list(PLATE_BOX)]
    # auto: bf16 where OpenVINO says the CPU has it, else float32 (as CenterFace)
    from and_dataset.blur.centerface import openvino_core

    has_bf16 = "BF16" in openvino_core().get_property("CPU", "OPTIMIZATION_CAPABILITIES")
    auto = PlateSpec().build().describe()["runtime"]
    assert auto.endswith("cpu bf16" if has_bf16 else "cpu f32")
    # a square crop: platedet's 640 x 640 letterbox is then ours too
    square = np.ascontiguousarray(plate_photo[:, 320:2240])
    ref_sq = Platedet().inference(square[:, :, ::-1].copy(), 0.25, 0.45, ["boxes"])["boxes"]
    assert ref_sq["boxes"].tolist() == [[1085, 1105, 1158, 1198]]  # at 1/3, not 1/4
    for runtime in ("openvino", "onnxruntime"):
        precision = "f32" if runtime == "openvino" else "auto"
        detector = PlateSpec(runtime=runtime, precision=precision, scales=(1.0,)).build()
        (det,) = detector.detect([square])
        assert det.labels == (LICENSE_PLATE,)
        # platedet truncates to integers; the float16 graph in two runtimes: 0.1 px
        assert np.abs(det.boxes[0] - ref_sq["boxes"][0]).max() < 1.0, runtime
        assert abs(det.scores[0] - ref_sq["confidences"][0]) < 2e-3, runtime
        # the whole 4:3 photo goes in as 640 x 480, not letterboxed to 640 x 640: the box
        # moves 1.6 px at 2560 px (0.4 px of the input), IoU 0.97 with platedet's
        (det,) = detector.detect([plate_photo])
        assert det.labels == (LICENSE_PLATE,)
        assert box_iou(det.boxes[0], PLATE_BOX) > 0.95, runtime
        assert abs(det.scores[0] - ref["boxes"]["confidences"][0]) < 0.01, runtime
    if has_bf16:  # the convolutions in bf16, the decode in float32: measured 0.46 px, 0.002
        f32 = PlateSpec(precision="f32", scales=(1.0,)).build().detect([plate_photo])[0]
        bf16 = PlateSpec(precision="bf16", scales=(1.0,)).build().detect([plate_photo])[0]
        assert len(bf16) == 1 and np.abs(bf16.boxes - f32.boxes).max() < 1.0
        assert abs(bf16.scores[0] - f32.scores[0]) < 0.01


def test_plate_precision_settings_are_checked():
    from and_dataset.core.errors import InputError

    with pytest.raises(InputError, match="plate precision must be one of"):
        PlateSpec(precision="f16").build()
    with pytest.raises(InputError, match="plate precision bf16 needs runtime openvino"):
        PlateSpec(precision="bf16", runtime="onnxruntime").build()


def test_plates_refuse_bf16_where_the_cpu_has_none(monkeypatch):
    import and_dataset.blur.centerface as centerface
    from and_dataset.core.errors import InputError

    core = centerface.openvino_core()
    monkeypatch.setattr(centerface, "openvino_core", lambda: NoBf16Core(core))
    with pytest.raises(InputError, match="precision bf16 needs a CPU with bf16 units"):
        PlateSpec(precision="bf16").build()
    assert PlateSpec().build().describe()["runtime"].endswith("cpu f32")


def test_box_maps_decode_as_the_export_itself_decodes(plate_photo, plates):
    """The cut graph's three maps, decoded here, against the export's own decode (its
    whole graph, anchors baked in for 640 x 640) on the same input."""
    import onnxruntime

    blob, _, _ = letterbox(cv2.resize(plate_photo, (640, 640), interpolation=cv2.INTER_AREA))
    assert blob.shape == (1, 3, 640, 640)
    whole = onnxruntime.InferenceSession(
        str(default_plate_model()), providers=["CPUExecutionProvider"]
    )
    export = whole.run(None, {"images": blob})[0][0].astype(np.float32)
    assert export.shape == (4 + 1 + 32, 8400)
    for runtime in ("openvino", "onnxruntime"):
        precision = "f32" if runtime == "openvino" else "auto"
        levels = PlateSpec(runtime=runtime, precision=precision).build()._forward(blob)
        assert [m.shape for m in levels] == [(1, 65, 80, 80), (1, 65, 40, 40), (1, 65, 20, 20)]
        head = decode_levels(levels, (640, 640))
        # the export decodes in float16, whose step is 0.5 px from 512 to 1024 px; measured
        # 0.29 px and 3e-4 in score
        assert np.abs(head[:4] - export[:4]).max() < 0.5, runtime
        assert np.abs(head[4] - export[4]).max() < 1e-3, runtime
        assert head[4].max() > 0.7  # the plate is in it


def test_half_size_pass_runs_on_its_own_size(plate_photo, plates):
    """A 512 px frame's two passes: 640 x 640, then 320 x 320 (no grey around it). A plate
    120 px wide (a car a metre away) is found by the half-size pass alone."""
    frame = np.zeros((512, 512, 3), np.uint8)
    assert letterbox(frame)[0].shape == (1, 3, 640, 640)
    assert letterbox(frame, 0.5)[0].shape == (1, 3, 320, 320)
    scale = 120 / (PLATE_BOX[2] - PLATE_BOX[0])
    big = cv2.resize(plate_photo, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    x0, y0 = int(PLATE_BOX[0] * scale) - 200, int(PLATE_BOX[1] * scale) - 200
    window = np.ascontiguousarray(big[y0 : y0 + 512, x0 : x0 + 512])
    plate = np.array(PLATE_BOX) * scale - [x0, y0, x0, y0]
    assert PlateSpec(scales=(1.0,)).build().detect([window])[0].labels == ()
    (det,) = plates.detect([window])
    assert len(det) == 1 and box_iou(det.boxes[0], plate) > 0.7


def test_a_model_without_a_yolov8_head_is_refused(tmp_path):
    from and_dataset.blur.centerface import default_model_path
    from and_dataset.core.errors import InputError

    for runtime in ("openvino", "onnxruntime"):
        with pytest.raises(InputError, match="not a YOLOv8 export"):
            PlateSpec(model=default_model_path(), runtime=runtime).build()


def test_decode_against_a_plain_numpy_decode(plate_photo, plates):
    """Down to score 0.01 the head has many overlapping candidates: NMS decides."""
    head, _, _ = plates.raw_head(plate_photo)
    assert head.shape == (4 + 1, 80 * 60 + 40 * 30 + 20 * 15)  # the photo in 640 x 480
    for conf, iou in ((0.01, 0.45), (0.05, 0.7), (0.25, 0.45)):
        boxes, scores, classes = decode(head, conf, iou)
        ref_boxes, ref_scores = numpy_decode(head, conf, iou)
        assert len(boxes) == len(ref_boxes) >= 1, conf
        order = np.argsort(-ref_scores, kind="stable")
        np.testing.assert_allclose(boxes, ref_boxes[order], atol=1e-3)
        np.testing.assert_allclose(scores, ref_scores[order], atol=1e-6)
        assert (classes == 0).all()


def test_decode_is_class_aware():
    """Two classes' boxes at the same place both survive; the same class' are suppressed."""
    head = np.zeros((4 + 2, 3), np.float32)
    head[:4] = np.array([[100, 100, 40, 20], [101, 100, 40, 20], [300, 300, 40, 20]]).T
    head[4] = [0.9, 0.0, 0.8]  # class 0
    head[5] = [0.0, 0.7, 0.0]  # class 1, on top of the first box
    boxes, scores, classes = decode(head, 0.25, 0.45)
    assert classes.tolist() == [0, 0, 1] and scores.tolist() == pytest.approx([0.9, 0.8, 0.7])
    head[5] = 0.0
    head[4] = [0.9, 0.7, 0.8]  # now the same class: the second is suppressed
    boxes, scores, classes = decode(head, 0.25, 0.45)
    assert scores.tolist() == pytest.approx([0.9, 0.8])


def test_blur_plates_blurs_the_plate_and_nothing_else(plate_photo, tmp_path, plates):
    src = tmp_path / "street.png"
    cv2.imwrite(str(src), plate_photo)
    out = tmp_path / "blurred.png"
    code, text = run_cli(blur, ["--image", src, "--out", out, "--plates"])
    assert code == 0 and "1 boxes" in text, text
    blurred = cv2.imread(str(out))
    # measured: 213 -> 1.5 (139x: the characters gone); require a 50x drop
    assert sharpness(blurred, PLATE_BOX) < sharpness(plate_photo, PLATE_BOX) / 50
    # outside the grown box (box scale 1.3) the PNG is the photo, pixel for pixel
    (found,) = plates.detect([plate_photo])[0].boxes
    assert box_iou(found, PLATE_BOX) > 0.95
    x1, y1, x2, y2 = found
    cx, cy, hw, hh = (x1 + x2) / 2, (y1 + y2) / 2, (x2 - x1) * 0.65 + 1, (y2 - y1) * 0.65 + 1
    outside = np.ones(plate_photo.shape[:2], bool)
    outside[int(cy - hh) : int(cy + hh) + 1, int(cx - hw) : int(cx + hw) + 1] = False
    diff = np.abs(blurred.astype(int) - plate_photo.astype(int))[outside]
    assert diff.max() <= 0.5
    assert PlateSpec().build().detect([blurred])[0].labels == ()  # no plate left


def test_frames_without_plates_stay_byte_identical(aria_frames_for_plates, tmp_path, plates):
    images = tmp_path / "rooms"
    images.mkdir()
    for i, frame in enumerate(aria_frames_for_plates):
        cv2.imwrite(str(images / f"{i}.jpg"), frame, [cv2.IMWRITE_JPEG_QUALITY, 90])
    assert all(len(d) == 0 for d in plates.detect(aria_frames_for_plates))
    code, text = run_cli(blur, ["--image", images, "--out", tmp_path / "out", "--plates"])
    assert code == 0 and text.count(": 0 boxes") == len(aria_frames_for_plates), text
    for i in range(len(aria_frames_for_plates)):
        assert (tmp_path / "out" / f"{i}.jpg").read_bytes() == (images / f"{i}.jpg").read_bytes()


@pytest.fixture(scope="module")
def aria_frames_for_plates(aea_vrs):
    """Undistorted 512 x 512 upright frames of the aea fixture (rooms, no plates), BGR."""
    from projectaria_tools.core import calibration, data_provider
    from projectaria_tools.core.stream_id import StreamId

    provider = data_provider.create_vrs_data_provider(str(aea_vrs))
    src = provider.get_device_calibration().get_camera_calib("camera-rgb")
    pinhole = calibration.get_linear_camera_calibration(
        512, 512, 243.0, "camera-rgb", src.get_transform_device_camera()
    )
    out = []
    for i in (0, 4, 7):
        rgb = provider.get_image_data_by_index(StreamId("214-1"), i)[0].to_numpy_array()
        und = calibration.distort_by_calibration(rgb, pinhole, src)
        out.append(cv2.cvtColor(np.rot90(und, k=3), cv2.COLOR_RGB2BGR))
    return out


def test_blur_work_logs_plates_with_their_licence(plate_photo, aria_frames_for_plates, tmp_path):
    from test_blur import write_ingested

    street = cv2.resize(plate_photo, (1280, 960), interpolation=cv2.INTER_AREA)
    rec = write_ingested(tmp_path / "work", "car_park", [street, aria_frames_for_plates[0]])
    room_before = (rec / "frames" / "000006.jpg").read_bytes()
    code, text = run_cli(blur, [rec, "--plates", "--no-progress"])
    # the plate, and (the zoom check's second look at a 0.07 candidate) one 18 px face box
    # on a shrub in the background, far from the plate: blur where no face is, not a miss
    assert code == 0 and "1 frames with detections, 2 boxes" in text, text
    records = read_blur_records(rec)
    assert records[0].backend == "centerface+platedet"
    labels = [b["label"] for b in records[0].boxes]
    assert sorted(labels) == sorted([FACE, LICENSE_PLATE])
    (face,) = [b["xyxy"] for b in records[0].boxes if b["label"] == FACE]
    assert face[2] - face[0] < 30 and face[2] < 200  # the left background
    assert set(records[0].models) == {FACE, LICENSE_PLATE}
    assert records[0].raw["licences"] == {LICENSE_PLATE: LICENCE}
    assert records[6].boxes == [] and records[6].raw["licences"] == {LICENSE_PLATE: LICENCE}
    assert (rec / "frames" / "000006.jpg").read_bytes() == room_before
    summary = json.loads(summary_path(rec).read_text())
    assert summary["boxes_by_label"] == {FACE: 1, LICENSE_PLATE: 1}
    assert summary["this_run"]["detector"]["licences"] == {LICENSE_PLATE: LICENCE}
    assert "AGPL-3.0" in CliRunner().invoke(blur, ["--help"]).output


def test_missing_extra_says_how_to_get_it(monkeypatch, tmp_path, plate_photo):
    from and_cli.build import main

    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda name, *a: None if name == "platedet" else real(name)
    )
    cv2.imwrite(str(tmp_path / "a.png"), plate_photo[:64, :64])
    runs = [
        ["blur", "--image", tmp_path / "a.png", "--out", tmp_path / "b.png", "--plates"],
        ["ingest", "--folder", tmp_path, "--out", tmp_path / "w", "--blur", "--plates"],
        ["run", "--manifest", tmp_path / "m.csv", "--work", tmp_path / "w", "--out", tmp_path / "d"]
        + ["--plates"],
    ]
    (tmp_path / "m.csv").write_text("name,vrs,mps,location\n")
    for args in runs:
        result = CliRunner().invoke(main, [str(a) for a in args])
        assert result.exit_code != 0, args
        assert result.output == f"error: {MISSING}\n", (args, result.output)
    assert not (tmp_path / "b.png").exists()
    assert "pip install 'and-toolkit[plates]'" in MISSING and "AGPL-3.0" in MISSING


def test_fused_ingest_blurs_plates_and_faces(plate_photo, tmp_path):
    """``ingest --blur --plates`` on a synthetic walk whose first raw frame carries the real
    plate (pasted in sensor orientation at the centre): the plate is blurred in memory,
    every other frame is stored exactly as ``ingest --blur`` (faces only) stores it."""
    from and_cli.build import main
    from and_dataset.synthetic import SynthOptions, synthesize

    opts = SynthOptions(seed=3, duration_s=2.0, image_size=384, frame_stride=6)
    rec_dir = synthesize(tmp_path / "rec", opts, progress=False).path
    first = sorted((rec_dir / "rgb").glob("*.jpg"))[0]
    raw = cv2.imread(str(first))
    x1, y1, x2, y2 = PLATE_BOX
    w, h = x2 - x1, y2 - y1
    # the plate with one plate-size of car around it (without, the model misses it:
    # docs/performance.md, "Licence plates")
    patch = plate_photo[y1 - h : y2 + h, x1 - w : x2 + w]
    patch = np.rot90(cv2.resize(patch, (150, 195), interpolation=cv2.INTER_AREA), k=1)
    cy, cx = raw.shape[0] // 2, raw.shape[1] // 2
    raw[cy - 75 : cy + 75, cx - 97 : cx + 98] = patch
    cv2.imwrite(str(first), raw, [cv2.IMWRITE_JPEG_QUALITY, 95])

    size = ["--width", "384", "--height", "384", "--focal", "150", "--quiet"]
    outs = {}
    for name, extra in (("faces", []), ("plates", ["--plates"])):
        args = ["ingest", "--folder", rec_dir, "--out", tmp_path / name, "--blur", *extra]
        result = CliRunner().invoke(main, [str(a) for a in [*args, *size]])
        assert result.exit_code == 0, result.output
        outs[name] = tmp_path / name / rec_dir.name
    faces, plates_rec = read_blur_records(outs["faces"]), read_blur_records(outs["plates"])
    assert sorted(faces) == sorted(plates_rec)
    first_index = min(plates_rec)
    labels = [b["label"] for b in plates_rec[first_index].boxes]
    assert labels.count(LICENSE_PLATE) == 1, plates_rec[first_index].boxes
    assert all(r.raw["licences"] == {LICENSE_PLATE: LICENCE} for r in plates_rec.values())
    for index, rec in plates_rec.items():
        if index == first_index:
            assert rec.sha256_after != faces[index].sha256_after
            continue
        assert [b["label"] for b in rec.boxes] == [b["label"] for b in faces[index].boxes]
        assert (outs["plates"] / rec.file).read_bytes() == (outs["faces"] / rec.file).read_bytes()


def test_info_counts_faces_and_plates(aea_vrs, plate_photo, tmp_path):
    """The real ingest of the aea fixture, the plate (with its car around it) pasted into
    one stored frame, ``blur --plates``, a dataset: info counts the plate and no face."""
    from and_cli.build import main
    from and_dataset.clips.segment import ClipConfig
    from and_dataset.ingest.recording import IngestConfig, ingest_recording
    from and_dataset.shards.writer import SegmentConfig, build_dataset
    from and_dataset.sources.vrs_mps import open_vrs_recording
    from conftest import write_retimed_mps

    mps_dir, _ = write_retimed_mps(aea_vrs, tmp_path / "mps")
    rec = open_vrs_recording(aea_vrs, mps_dir, location="bedroom")
    cfg = IngestConfig(width=512, height=512, focal=243.0)
    ingested = ingest_recording(rec, tmp_path / "work", cfg, progress=False).path
    frame_file = sorted((ingested / "frames").glob("*.jpg"))[3]
    frame = cv2.imread(str(frame_file))
    x1, y1, x2, y2 = PLATE_BOX
    w, h = x2 - x1, y2 - y1
    frame[100:385, 150:369] = plate_photo[y1 - h : y2 + h, x1 - w : x2 + w]  # 219 x 285
    cv2.imwrite(str(frame_file), frame, [cv2.IMWRITE_JPEG_QUALITY, 90])
    code, text = run_cli(main, ["blur", tmp_path / "work", "--plates", "--no-progress"])
    assert code == 0 and "1 frames with detections, 1 boxes" in text, text
    clip = ClipConfig(past=2, future=2, step_s=0.05, stride_s=0.05)
    build_dataset([ingested], tmp_path / "ds", SegmentConfig(clip=clip), progress=False)
    info = json.loads((tmp_path / "ds" / "meta" / "info.json").read_text())
    assert info["privacy"]["boxes_by_label"] == {LICENSE_PLATE: 1}
    assert info["privacy"]["blurred_frames"] == {"centerface+platedet": 8}
    code, text = run_cli(main, ["info", tmp_path / "ds"])
    assert code == 0 and "blurred boxes     face 0, license_plate 1" in text, text


def test_a_near_plate_is_found_by_the_half_size_pass(plate_photo):
    """The photo scaled so the plate is 120 px wide in a 512 x 512 window (a car about a
    metre away): the full-size pass misses it (measured score 0.07), the half-size pass
    finds it (0.87)."""
    x1, y1, x2, y2 = PLATE_BOX
    s = 120 / (x2 - x1)
    scaled = cv2.resize(plate_photo, None, fx=s, fy=s, interpolation=cv2.INTER_LINEAR)
    cx, cy = int((x1 + x2) / 2 * s), int((y1 + y2) / 2 * s)
    window = np.ascontiguousarray(scaled[cy - 256 : cy + 256, cx - 256 : cx + 256])
    plate = np.array(PLATE_BOX) * s - np.array([cx - 256, cy - 256] * 2)
    assert len(PlateSpec(scales=(1.0,)).build().detect([window])[0]) == 0
    (det,) = PlateSpec().build().detect([window])
    assert len(det) == 1 and det.scores[0] > 0.5
    x1, y1, x2, y2 = det.boxes[0]
    inter = max(0, min(x2, plate[2]) - max(x1, plate[0])) * max(
        0, min(y2, plate[3]) - max(y1, plate[1])
    )
    union = (x2 - x1) * (y2 - y1) + (plate[2] - plate[0]) * (plate[3] - plate[1]) - inter
    assert inter / union > 0.5
