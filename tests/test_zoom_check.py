"""The zoom check: CenterFace's doubtful faces looked at again, enlarged. A real face photo
pasted small into real Aria frames (the fixture recording shows no one) is found more
often, never less, and frames without a face get no box."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from test_blur import aria_frames, detector, face_patch, face_photo, iou, paste  # noqa: F401

from and_dataset.blur.centerface import CenterFaceSpec
from and_dataset.blur.detector import Detections
from and_dataset.blur.zoom_check import ZoomCheck, confirm, enlarged
from and_dataset.core.errors import InputError

WIDTHS = (10, 12, 14, 16)  # px: where one pass finds the pasted face rarely (20 px: always)
PLACES = 12  # placements per width, in the three undistorted frames in turn


@pytest.fixture(scope="module")
def once():
    """One pass, float32 (the same boxes on every CPU family; auto is bf16 where it can)."""
    return CenterFaceSpec(precision="f32", zoom_check=None).build()


@pytest.fixture(scope="module")
def zoomed():
    """The default detector, in float32."""
    spec = CenterFaceSpec(precision="f32")
    assert spec.zoom_check == ZoomCheck()
    return spec.build()


def test_enlarged_crop_maps_back_to_the_image():
    image = np.zeros((300, 400, 3), np.uint8)
    image[100:110, 200:210] = 255  # a 10 px square: the candidate
    box = np.array([200.0, 100.0, 210.0, 110.0])
    check = ZoomCheck(face_px=40.0, context=4.0)
    crop, (x0, y0), zoom = enlarged(image, box, check)
    assert zoom == 4.0 and crop.shape[0] % 32 == 0 and crop.shape[1] % 32 == 0
    ys, xs = np.nonzero(crop[..., 0] > 127)
    # the square's edges in the crop, mapped back, land on its edges in the image (linear
    # interpolation blurs an edge by one source pixel, a quarter of a crop pixel here)
    edges = np.array([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1]) / zoom
    assert np.abs(edges + [x0, y0, x0, y0] - box).max() <= 1.0 / zoom + 1e-9
    # every crop of a small candidate is one canvas of 4 x 40 = 160 px (OpenVINO compiles
    # once per input size): 40 image pixels at 4x, centred on the candidate ...
    assert crop.shape == (160, 160, 3) and (x0, y0) == (185.0, 85.0)
    # ... and moved inside the image at its edges
    corner = enlarged(image, np.array([0.0, 0.0, 10.0, 10.0]), check)
    assert corner[1] == (0.0, 0.0) and corner[0].shape == (160, 160, 3)
    far = enlarged(image, np.array([395.0, 295.0, 400.0, 300.0]), check)
    assert far[2] == 4.0 and far[1] == (360.0, 260.0)
    # a large candidate is not shrunk; its crop (320 px) gets a canvas of a multiple of 128,
    # black where the image ends (300 px tall)
    big = enlarged(image, np.array([100.0, 50.0, 180.0, 130.0]), check)
    assert big[2] == 1.0 and big[0].shape == (384, 384, 3) and big[1] == (0.0, 0.0)
    assert not big[0][300:].any()


def test_bad_settings_are_input_errors():
    with pytest.raises(InputError, match="zoom check score must be in"):
        ZoomCheck(from_score=0.0)
    with pytest.raises(InputError, match="zoom check: face_px must be"):
        ZoomCheck(max_zoom=0.5)


def test_small_real_faces_are_found_more_often_and_empty_frames_stay_empty(
    aria_frames,  # noqa: F811
    face_patch,  # noqa: F811
    once,
    zoomed,
):
    raw, undistorted = aria_frames
    assert [len(d) for d in zoomed.detect(raw + undistorted)] == [0] * 6
    rng = np.random.default_rng(0)
    found = {}
    for width in WIDTHS:
        n_once = n_twice = 0
        for k in range(PLACES):
            x, y = (int(v) for v in rng.integers(40, 440, 2))
            image, region = paste(undistorted[k % 3], face_patch, width, x, y)
            one = any(iou(b, region) >= 0.3 for b in once.detect([image])[0].boxes)
            dets = zoomed.detect([image])[0]
            two = any(iou(b, region) >= 0.3 for b in dets.boxes)
            assert two or not one, f"{width} px at ({x}, {y}): found once, lost zoomed"
            assert all(iou(b, region) > 0 for b in dets.boxes), "a box off the face"
            n_once, n_twice = n_once + one, n_twice + two
        found[width] = (n_once, n_twice)
    print("pasted faces found (one pass, zoom check) by width:", found)
    # measured (AMD EPYC, OpenVINO float32), one pass / zoom check of 12: 0/1, 1/6, 1/7 and
    # 2/9 at 10, 12, 14 and 16 px (19 more found)
    # Near the threshold the float32 kernels of CPU families differ: one pass found the
    # pasted 16 px face 9 times in 24 on an AVX2 EPYC and 10 on an AVX-512 one
    # (`bench/face_recall.py --widths 12,16,20,24`, the same placements): hence margins.
    gained = sum(t - o for o, t in found.values())
    assert gained >= 10, found
    assert found[16][1] >= 7, found
    # the enlarged pass runs at the detector's own threshold: the photo's face is one box
    assert len(zoomed.detect([cv2.resize(face_patch, (64, 80))])[0]) == 1


def test_blur_cli_zoom_check_switch(aria_frames, face_patch, once, zoomed, tmp_path):  # noqa: F811
    """``and-build blur --image``: a 12 px face only the zoom check finds is blurred by
    default and left as it is with ``--no-zoom-check``; EgoBlur has no such check."""
    from click.testing import CliRunner

    from and_cli.blur_cmd import blur

    rng = np.random.default_rng(0)
    for _ in range(40):  # the first placement that one pass misses and the check finds
        x, y = (int(v) for v in rng.integers(40, 440, 2))
        image, region = paste(aria_frames[1][0], face_patch, 12, x, y)
        one = any(iou(b, region) >= 0.3 for b in once.detect([image])[0].boxes)
        if not one and any(iou(b, region) >= 0.3 for b in zoomed.detect([image])[0].boxes):
            break
    else:
        pytest.fail("no placement found that only the zoom check finds")
    cv2.imwrite(str(tmp_path / "in.png"), image)
    x0, y0, x1, y1 = region
    for flag, changed in (([], True), (["--no-zoom-check"], False)):
        out = tmp_path / f"out{len(flag)}.png"
        args = [str(tmp_path / "in.png"), "--out", str(out), "--precision", "f32", *flag]
        r = CliRunner().invoke(blur, ["--image", *args])
        assert r.exit_code == 0, r.output
        diff = cv2.imread(str(out)).astype(int)[y0:y1, x0:x1] - image[y0:y1, x0:x1]
        assert bool(np.abs(diff).max() > 20) is changed, (flag, np.abs(diff).max())
    r = CliRunner().invoke(blur, [str(tmp_path), "--backend", "egoblur", "--no-zoom-check"])
    assert r.exit_code != 0 and "--no-zoom-check is for --backend centerface" in r.output


def test_a_candidate_only_its_mirror_confirms_maps_back_to_the_image():
    """A stand-in network that finds a "face" (the white square) only where its grey
    stripe is on its right: the crop has it on the left, so only the mirrored crop finds
    it, and the box comes back where the square is in the image."""
    image = np.zeros((300, 400, 3), np.uint8)
    image[100:112, 200:212] = 255  # the face, 12 px
    image[100:112, 192:196] = 60  # its stripe, on its left, 4 px apart

    def network(crop):
        white = np.argwhere(crop[:, :, 0] > 127)  # half-way: the edge, enlarged bilinearly
        grey = np.argwhere((crop[:, :, 0] > 30) & (crop[:, :, 0] < 90))
        if not len(white) or not len(grey) or grey[:, 1].mean() < white[:, 1].mean():
            return Detections.empty()
        (y1, x1), (y2, x2) = white.min(axis=0), white.max(axis=0) + 1
        return Detections(
            np.array([[x1, y1, x2, y2]], np.float32), np.array([0.5], np.float32), ("face",)
        )

    candidate = Detections(
        np.array([[191.0, 99.0, 213.0, 113.0]], np.float32), np.array([0.1], np.float32), ("face",)
    )
    for mirror in (True, False):
        kept = confirm(image, candidate, 0.2, ZoomCheck(mirror=mirror), network)
        if not mirror:
            assert len(kept) == 0
            continue
        assert kept.scores.tolist() == [0.5]
        # the crop is enlarged 40 / 22 times: its pixels are 0.55 image px
        np.testing.assert_allclose(kept.boxes[0], [200, 100, 212, 112], atol=0.3)


@pytest.fixture(scope="module")
def demo_walk(tmp_path_factory):
    """The demo's walk (seed 0, 60 s), ingested as the demo ingests it."""
    from and_dataset.clips.segment import ClipConfig
    from and_dataset.ingest.recording import IngestConfig, ingest_recording
    from and_dataset.sources.folder import open_synthetic_recording
    from and_dataset.synthetic import SynthOptions, synthesize

    out = tmp_path_factory.mktemp("demo_walk")
    step = ClipConfig().step_s
    opts = SynthOptions(seed=0, duration_s=60.0, frame_stride=round(step * SynthOptions().fps))
    rec = synthesize(out / "recordings", opts, name="demo_walk", workers=1, progress=False).path
    source = open_synthetic_recording(rec, location="synthetic_plaza")
    ingest_recording(source, out / "work", IngestConfig(every_s=step), progress=False)
    return rec, out / "work" / "demo_walk"


def test_a_profile_only_its_mirror_confirms_is_found(demo_walk):
    """Frame 198 of the demo's walk: a passer-by's face in profile (yaw 86 degrees), 40 px,
    so not enlarged. One pass scores it 0.06, the whole frame mirrored 0.33 (float32 and
    bf16 alike, measured 2026-12-24), so it is blurred; without the mirror it is not."""
    from and_dataset.run.face_recall import synthetic_faces

    rec, ingested = demo_walk
    (face,) = [f for f in synthetic_faces(rec, ingested, {198}) if f.counted]
    assert face.yaw_deg > 80 and face.width >= 36
    image = cv2.imread(str(ingested / "frames" / "000198.jpg"))
    for mirror in (True, False):
        spec = CenterFaceSpec(precision="f32", zoom_check=ZoomCheck(mirror=mirror))
        boxes = spec.build().detect([image])[0].boxes
        assert any(iou(b, face.box) >= 0.3 for b in boxes) is mirror


def test_candidates_at_zoom_1_get_one_mirrored_pass_of_the_whole_image():
    """Candidates already 40 px wide are not enlarged (their crop would be the pixels the
    first pass scored, at its scale): the whole image is run once more, mirrored, for all
    of them, and a face found there comes back where it is in the image; no crop is run,
    and nothing at all without the mirror."""
    image = np.zeros((300, 400, 3), np.uint8)
    image[100:150, 200:250] = 255
    image[200:260, 40:100] = 255
    crops, wholes = [], []

    def on_crop(crop):
        crops.append(crop)
        return Detections.empty()

    def on_image(img):  # "finds" the first square only, in the mirrored image
        wholes.append(img.copy())
        box = np.array([[400 - 250, 100, 400 - 200, 150]], np.float32)
        return Detections(box, np.array([0.4], np.float32), ("face",))

    boxes = np.array([[200.0, 100.0, 250.0, 150.0], [40.0, 200.0, 100.0, 260.0]], np.float32)
    candidates = Detections(boxes, np.array([0.1, 0.1], np.float32), ("face", "face"))
    for mirror, calls in ((True, 1), (False, 0)):
        crops.clear(), wholes.clear()
        kept = confirm(image, candidates, 0.2, ZoomCheck(mirror=mirror), on_crop, on_image)
        assert crops == [] and len(wholes) == calls
        if mirror:
            assert np.array_equal(wholes[0], image[:, ::-1])
            assert kept.boxes.tolist() == [[200.0, 100.0, 250.0, 150.0]]
            assert kept.scores.tolist() == pytest.approx([0.4])
        else:
            assert len(kept) == 0


def test_recall_bench_runtime_names_set_working_size_threshold_and_zoom(monkeypatch):
    from pathlib import Path

    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parents[1] / "bench"))
    from face_recall import spec_of

    spec = spec_of("openvino-f32@0.1~384+nozoom")
    assert (spec.runtime, spec.precision, spec.score_threshold) == ("openvino", "f32", 0.1)
    assert spec.working_size == 384 and spec.zoom_check is None
    # a model path may hold a "~": only a last "~" and digits name the working size
    spec = spec_of("openvino:~/models/x.onnx~448")
    assert spec.model == Path("~/models/x.onnx") and spec.working_size == 448
    spec = spec_of("openvino:~/models/x.onnx")
    assert spec.model == Path("~/models/x.onnx") and spec.working_size == 512
