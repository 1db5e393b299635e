"""The real Aria Gen2 recording (fixtures/aria/gen2/gen2_unit.vrs: RGB 2016x1512 H.265 at
10 fps, 3 frames; SLAM x4, ET x2, IMU, on-device VIO and eye gaze) through ingest, check,
blur-vrs and the Gen2 calibration and gaze paths, against projectaria-tools.

The recording has no MPS output: where a test needs one it writes an MPS-format folder
for the VRS frame times (``conftest.write_retimed_mps``: the real MPS sample re-timed; an
online calibration written from the recording's own factory calibration), and says so.
"""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from click.testing import CliRunner
from projectaria_tools.core import calibration, data_provider
from projectaria_tools.core.stream_id import StreamId

from and_cli.build import main
from and_dataset.ingest.ingested import read_ingested
from conftest import ARIA, _require, write_retimed_mps

GEN2_VRS = ARIA / "gen2" / "gen2_unit.vrs"
SMALL = ["--width", "256", "--height", "192", "--focal", "120", "--every", "0"]


@pytest.fixture(scope="module")
def gen2_vrs():
    return _require(GEN2_VRS)


@pytest.fixture(scope="module")
def gen2_mps(gen2_vrs, tmp_path_factory):
    """An MPS-format folder for the Gen2 frame times (the MPS sample re-timed: the fixture
    has no MPS output of its own)."""
    folder, _ = write_retimed_mps(gen2_vrs, tmp_path_factory.mktemp("gen2_mps") / "mps")
    return folder


def _ingest(vrs, mps, out, *extra):
    args = ["ingest", str(vrs), str(mps), "--out", str(out), "--quiet", "--frame-workers", "1"]
    return CliRunner().invoke(main, [*args, *SMALL, *extra])


@pytest.fixture(scope="module")
def gen2_ingested(gen2_vrs, gen2_mps, tmp_path_factory):
    """The Gen2 recording ingested with every default decoder option (no Gen2 flag)."""
    out = tmp_path_factory.mktemp("gen2_ingest")
    r = _ingest(gen2_vrs, gen2_mps, out)
    assert r.exit_code == 0, r.output
    return r, read_ingested(out / gen2_vrs.stem)


# --- item 1: --decoder auto ----------------------------------------------------------------


def test_auto_decoder_takes_gen2_video_through_projectaria(
    gen2_ingested, gen2_vrs, gen2_mps, tmp_path
):
    r, ing = gen2_ingested
    assert "RGB H.265 video: decoder projectaria (chosen by --decoder auto)" in r.output
    assert r.output.count("decoder projectaria") == 1  # said once
    camera = json.loads((ing.path / "camera.json").read_text())
    decode = camera["decode"]
    assert decode["decoder"] == "projectaria" and decode["requested"] == "auto"
    assert decode["payload"] == "video/H.265" and decode["video_decoder"].startswith("H.265/")
    assert camera["upright_turn_cw_deg"] == 0 and len(ing) == 3
    # The same frames, byte for byte, as an explicit --decoder projectaria ingest.
    ref = _ingest(gen2_vrs, gen2_mps, tmp_path, "--decoder", "projectaria")
    assert ref.exit_code == 0, ref.output
    ref_ing = read_ingested(tmp_path / gen2_vrs.stem)
    for i in range(len(ing)):
        assert ing.image_path(i).read_bytes() == ref_ing.image_path(i).read_bytes()


def test_auto_frames_match_projectaria_undistortion(gen2_ingested, gen2_vrs):
    """Stored frames against projectaria-tools' own decode + distort_by_calibration."""
    _, ing = gen2_ingested
    provider = data_provider.create_vrs_data_provider(str(gen2_vrs))
    src = provider.get_device_calibration().get_camera_calib("camera-rgb")
    assert list(src.get_image_size()) == [2016, 1512]
    dst = calibration.get_linear_camera_calibration(
        256, 192, 120.0, "camera-rgb", src.get_transform_device_camera()
    )
    for i in range(len(ing)):
        image, _ = provider.get_image_data_by_index(StreamId("214-1"), int(ing.frame_index[i]))
        ref = calibration.distort_by_calibration(image.to_numpy_array(), dst, src)
        diff = np.abs(ing.image(i).astype(int) - ref.astype(int))
        # The JPEG floor: the reference itself through a q90 JPEG (OpenCV's encoder).
        _, enc = cv2.imencode(".jpg", ref[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 90])
        floor = np.abs(cv2.imdecode(enc, cv2.IMREAD_COLOR_RGB).astype(int) - ref.astype(int))
        print(f"frame {i}: mean {diff.mean():.4f} (floor {floor.mean():.4f})")
        # Measured: mean 2.165 / 2.677 / 3.618 levels against a floor of 2.163 / 2.676 /
        # 3.618 (256x192 from 2016x1512 keeps much fine detail for the JPEG to lose).
        assert diff.mean() <= floor.mean() + 0.01
        assert np.percentile(diff, 99) <= np.percentile(floor, 99)


def test_jpeg_decoder_on_video_stays_an_error(gen2_vrs, gen2_mps, tmp_path):
    r = _ingest(gen2_vrs, gen2_mps, tmp_path, "--decoder", "jpeg")
    assert r.exit_code == 1
    assert (
        "RGB frames are H.265 video, not JPEG: --decoder jpeg reads JPEG streams only" in r.stderr
    )
    assert not (tmp_path / gen2_vrs.stem).exists()
    r = _ingest(gen2_vrs, gen2_mps, tmp_path, "--decode-scale", "2")
    assert r.exit_code == 1 and "--decode-scale above 1 needs JPEG frames" in r.stderr


# --- item 2: and-build check VRS [MPS] -----------------------------------------------------


def _meta_health(vrs, tmp_path) -> dict:
    """Meta's own health-check CLI (run_vrs_health_check) on ``vrs``: its compact JSON."""
    import subprocess
    import sys
    from pathlib import Path

    out = tmp_path / "health.json"
    cli = Path(sys.executable).parent / "run_vrs_health_check"
    subprocess.run(
        [str(cli), "--path", str(vrs), "--output-json-compact", str(out), "-q"],
        capture_output=True,
        check=False,
    )
    return json.loads(out.read_text())


@pytest.mark.filterwarnings("error")  # no numpy warning on 0-, 1- or 2-sample streams
def test_check_a_gen2_vrs_alone(gen2_vrs, tmp_path):
    import pyvrs

    r = CliRunner().invoke(main, ["check", str(gen2_vrs)])
    assert r.exit_code == 0, r.output
    out = r.stdout
    assert "Aria Gen2" in out.splitlines()[0]
    # The stream table: every stream, with the record counts pyvrs reads.
    reader = pyvrs.SyncVRSReader(str(gen2_vrs))
    rows = {ln.split()[0]: ln.split() for ln in out.splitlines() if ln.startswith("    ")}
    assert set(rows) == {str(s) for s in reader.stream_ids}
    for sid in reader.stream_ids:
        assert int(rows[sid][2]) == reader.get_records_count(sid, pyvrs.RecordType.DATA)
    assert rows["214-1"][1:] == ["camera-rgb", "3", "10.0", "Hz"]
    assert rows["500-1"][-2:] == ["-", "Hz"] and rows["283-1"][-2:] == ["-", "Hz"]
    assert "rgb stream    ok    214-1 2016x1512, 3 frames at 10.0 fps (Gen2 profile" in out
    assert "slam cameras  ok    1201-1 slam-front-left 30.0 Hz" in out and "1201-4" in out
    assert "eye tracking  ok    211-1 camera-et-left 5.0 Hz, 211-2 camera-et-right" in out
    assert "mps summary" not in out and "coverage" not in out  # MPS columns only when given
    # Meta's verdict and failed checks, as its own CLI reports them.
    meta = _meta_health(gen2_vrs, tmp_path)["AriaGen2_Default"]
    assert meta["final_result"] == "fail" and meta["failed_checks"]
    health = next(ln for ln in out.splitlines() if ln.startswith("  vrs health"))
    assert health.split()[2] == "warn" and "AriaGen2_Default: fail" in health
    for name in meta["failed_checks"] + meta["warn_checks"]:
        assert name in health
    assert "ALS" in health and "GPS" in health


def test_require_health_fails_the_gen2_fixture(gen2_vrs, gen2_mps, tmp_path):
    from and_cli.run_cmd import check_recordings
    from and_dataset.ingest.check import CheckConfig
    from and_dataset.sources.manifest import RecordingEntry

    r = CliRunner().invoke(main, ["check", str(gen2_vrs), str(gen2_mps), "--require-health"])
    assert r.exit_code == 1 and "vrs health    FAIL  AriaGen2_Default: fail" in r.stdout
    assert "coverage      ok    100.0 % of 3 RGB frames" in r.stdout
    entry = RecordingEntry("g2", "x", None, vrs=gen2_vrs, mps=gen2_mps)
    assert check_recordings([entry])[0] == [entry]  # by default run keeps it
    passed, failures = check_recordings([entry], CheckConfig(require_health=True))
    assert passed == [] and failures[0][1].startswith("vrs health: AriaGen2_Default: fail")
    # Location configuration: only GPS fails there (Meta's own verdict).
    r = CliRunner().invoke(main, ["check", str(gen2_vrs), "--health-config", "AriaGen2_Location"])
    meta = _meta_health(gen2_vrs, tmp_path)["AriaGen2_Location"]
    line = next(ln for ln in r.stdout.splitlines() if ln.startswith("  vrs health"))
    assert meta["failed_checks"] == ["GPS Data Class #2.total"] and "GPS" in line
    assert "ALS" not in line
    r = CliRunner().invoke(main, ["check", str(gen2_vrs), "--health-config", "AriaGen1_Default"])
    assert r.exit_code == 1 and "configuration AriaGen1_Default does not apply" in r.stdout


def test_gen1_passes_meta_health_check(tmp_path):
    from conftest import VRS_FILES

    vrs = _require(VRS_FILES["aea"])
    r = CliRunner().invoke(main, ["check", str(vrs)])
    assert r.exit_code == 0, r.output
    assert _meta_health(vrs, tmp_path)["AriaGen1_Default"]["final_result"] == "pass"
    assert "vrs health    ok    AriaGen1_Default: pass" in r.stdout
    assert "rgb stream    ok    214-1 1408x1408, 8 frames at 20.0 fps (profile 20 fps)" in r.stdout


# --- item 3: blur-vrs on Gen2 (H.265) ------------------------------------------------------

FACE_BOX = (900, 450, 1170, 930)  # where the face photo is pasted into RGB frame 1 (x0 y0 x1 y1)


def _paste_face(src, out, face_jpg, frame: int = 1, box=FACE_BOX) -> None:
    """Test input: ``src`` with the fixture face photo pasted into RGB frame ``frame``
    (re-encoded with libx265 at crf 8, every other record copied): the Gen2 fixture has no
    face of its own."""
    import vrsbindings

    from and_dataset.blur.vrs_video import VideoConfig, VideoStream

    face = cv2.imread(str(face_jpg), cv2.IMREAD_COLOR_RGB)
    x0, y0, x1, y1 = box
    face = cv2.resize(face, (x1 - x0, y1 - y0), interpolation=cv2.INTER_AREA)
    filt = vrsbindings.AsyncImageFilter(vrsbindings.FilteredFileReader(str(src)))
    assert filt.create_output_file(str(out)) == 0
    stream, n = VideoStream("214-1", "H.265", VideoConfig(crf=8, preset="ultrafast")), 0
    for buf in filt:
        if filt.get_image_record_info(buf.record_index).streamId.get_numeric_name() != "214-1":
            filt.write_processed_image(buf)
            continue
        decoded, image = stream.decode(bytes(buf.bytes))
        if n == frame:
            image = image.copy()
            image[y0:y1, x0:x1] = face
            changed = np.zeros(image.shape[:2], bool)
            changed[y0:y1, x0:x1] = True
            data = stream.reencode(decoded, image, changed)
            filt.write_processed_image(vrsbindings.ImageBuffer(buf.spec, buf.record_index, data))
        else:
            stream.keep(decoded)
            filt.write_processed_image(buf)
        n += 1
    assert filt.close_file() == 0


def _records(path) -> list[tuple]:
    """Every record of a VRS as (stream, type, timestamp, image and audio specs, content
    bytes, metadata), images as their raw payloads (pyvrs)."""
    import pyvrs

    reader = pyvrs.SyncVRSReader(str(path))
    for sid in reader.stream_ids:
        reader.set_stream_image_conversion(sid, pyvrs.ImageConversion.RAW_BUFFER)
    out = []
    for rec in reader:
        blocks = [bytes(b) for b in rec.image_blocks] + [bytes(b) for b in rec.custom_blocks]
        # Audio: its spec only. pyvrs hands this mic stream's (compressed) blocks out as a
        # 320 x 8 int16 array whose tail past the payload differs from read to read.
        specs = [dict(s.items()) for s in rec.image_specs]
        specs += [dict(s.items()) for s in rec.audio_specs]
        meta = json.dumps([dict(m) for m in rec.metadata_blocks], sort_keys=True, default=str)
        out.append((rec.stream_id, str(rec.record_type), rec.timestamp, specs, blocks, meta))
    return out


@pytest.fixture(scope="module")
def gen2_face_blurred(gen2_vrs, tmp_path_factory):
    pytest.importorskip("av")
    from conftest import FIXTURES

    tmp = tmp_path_factory.mktemp("gen2_blur")
    face_vrs, out, log = tmp / "face.vrs", tmp / "blurred.vrs", tmp / "blur.jsonl"
    _paste_face(gen2_vrs, face_vrs, _require(FIXTURES / "faces" / "one_face.jpg"))
    args = ["blur-vrs", str(face_vrs), str(out), "--log", str(log), "--no-progress"]
    # 0.5: CenterFace's default 0.2 also fires on two textures of this recording (scores
    # 0.22, 0.27): they would be blurred too, and this test wants one known face.
    r = CliRunner().invoke(main, [*args, "--face-threshold", "0.5"])
    assert r.exit_code == 0, r.output
    return face_vrs, out, [json.loads(ln) for ln in log.read_text().splitlines()], r.output


@pytest.mark.slow
def test_blur_vrs_gen2_blurs_the_face_only(gen2_face_blurred):
    from and_dataset.blur.anonymize import scale_boxes

    face_vrs, out, log, output = gen2_face_blurred
    assert "214-1 (video): 3 frames, 1 with detections, 1 boxes blurred" in output
    assert log[0]["video"] == {"encoder": "libx265", "crf": 12.0, "preset": "veryfast", "keyint": 1}
    frames = log[1:]
    assert [len(f["boxes"]) for f in frames] == [0, 1, 0]
    x1, y1, x2, y2 = frames[1]["boxes"][0]["xyxy"]
    cx, cy = (x1 + x2) / 2, (y1 + y2) / 2  # the pasted face (its head in the photo)
    assert FACE_BOX[0] < cx < FACE_BOX[2] and FACE_BOX[1] < cy < FACE_BOX[3]
    a = data_provider.create_vrs_data_provider(str(face_vrs))
    b = data_provider.create_vrs_data_provider(str(out))
    src, dst = _records(face_vrs), _records(out)
    rgb_src = [r for r in src if r[0] == "214-1" and r[1] == "data"]
    rgb_dst = [r for r in dst if r[0] == "214-1" and r[1] == "data"]
    assert rgb_dst[0][4] == rgb_src[0][4] and rgb_dst[2][4] == rgb_src[2][4]  # byte for byte
    assert rgb_dst[1][4] != rgb_src[1][4]
    assert [r[3] for r in rgb_dst] == [r[3] for r in rgb_src]  # image specs as they were
    x = a.get_image_data_by_index(StreamId("214-1"), 1)[0].to_numpy_array().astype(float)
    y = b.get_image_data_by_index(StreamId("214-1"), 1)[0].to_numpy_array().astype(float)
    inside = np.zeros(x.shape[:2], bool)
    bx = scale_boxes(np.array([[x1, y1, x2, y2]]), log[0]["style"]["box_scale"], *x.shape[:2])[0]
    inside[int(bx[1]) : int(np.ceil(bx[3])), int(bx[0]) : int(np.ceil(bx[2]))] = True
    mse = ((x - y) ** 2)[~inside].mean()
    psnr = 10 * np.log10(255**2 / mse)
    print(f"PSNR outside the blurred box: {psnr:.2f} dB, max {np.abs(x - y)[~inside].max():.0f}")
    # Measured 51.3 dB (max 6 levels) outside the box at crf 12 veryfast: the codec's
    # error; inside, the blur: mean 30 levels from the face.
    assert psnr > 49.0 and np.abs(x - y)[~inside].max() <= 12
    assert np.abs(x - y)[inside].mean() > 15
    # The re-encoded record is an intra frame that decodes on its own.
    import av

    packet = av.Packet(rgb_dst[1][4][0])
    (alone,) = av.CodecContext.create("hevc", "r").decode(packet)
    assert alone.key_frame and (alone.width, alone.height) == (2016, 1512)
    # Every other record (streams, configuration and state records) byte for byte.
    others = [r for r in src if not (r[0] == "214-1" and r[1] == "data")]
    assert [r for r in dst if not (r[0] == "214-1" and r[1] == "data")] == others


@pytest.mark.slow
def test_blurred_gen2_vrs_checks_and_reingests(gen2_face_blurred, gen2_mps, tmp_path):
    face_vrs, out, _, _ = gen2_face_blurred
    r = CliRunner().invoke(main, ["check", str(out), "--no-health"])
    ref = CliRunner().invoke(main, ["check", str(face_vrs), "--no-health"])
    assert r.exit_code == 0 and "=> pass" in r.stdout
    assert r.stdout.splitlines()[1:] == ref.stdout.splitlines()[1:]  # the same stream table
    r = _ingest(out, gen2_mps, tmp_path)
    assert r.exit_code == 0, r.output
    ing = read_ingested(tmp_path / out.stem)
    assert len(ing) == 3 and ing.pose_valid.all()


# --- item 4: Gen2 online calibration -------------------------------------------------------


def _write_gen2_online_calibration(mps, times_us) -> None:
    """An MPS-format online_calibration.jsonl for the Gen2 fixture, written from the
    device's factory calibration (fixtures/aria/gen2/factory_calibration.json, 4032x3024
    camera-rgb, as projectaria-tools serialises it): the fixture has no MPS output."""
    from conftest import ARIA

    text = _require(ARIA / "gen2" / "factory_calibration.json").read_text()
    device = json.loads(
        calibration.device_calibration_to_json_string(
            calibration.device_calibration_from_json_string(text)
        )
    )
    with (mps / "slam" / "online_calibration.jsonl").open("w") as fh:
        for t in times_us:
            row = {"tracking_timestamp_us": int(t), "utc_timestamp_ns": 0}
            row.update({k: device[k] for k in ("CameraCalibrations", "ImuCalibrations")})
            fh.write(json.dumps(row) + "\n")


def test_gen2_online_calibration_is_scaled_as_projectaria_does(gen2_vrs, tmp_path):
    from and_dataset.sources.mps import read_online_rgb_calibrations
    from and_dataset.sources.vrs_mps import VrsFrames

    mps, _ = write_retimed_mps(gen2_vrs, tmp_path / "mps")
    frames = VrsFrames(gen2_vrs)
    _write_gen2_online_calibration(mps, frames.t_ns[[0, 2]] // 1000)
    online = read_online_rgb_calibrations(mps / "slam" / "online_calibration.jsonl", frames.size)
    assert [t for t, _ in online] == list(frames.t_ns[[0, 2]] // 1000 * 1000)
    # projectaria's VRS data provider hands out this device's factory calibration rescaled
    # to the 2016x1512 stream: the online rows (written from it) must come out the same.
    ref = data_provider.create_vrs_data_provider(str(gen2_vrs)).get_device_calibration()
    ref = ref.get_camera_calib("camera-rgb")
    for _, calib in online:
        assert list(calib.get_image_size()) == [2016, 1512]
        np.testing.assert_allclose(
            calib.get_projection_params(), ref.get_projection_params(), rtol=0, atol=1e-9
        )
        assert calib.get_valid_radius() == pytest.approx(ref.get_valid_radius(), abs=1e-9)
    # ingest --calibration online takes it, and stores the frames factory would (same model).
    r = _ingest(gen2_vrs, mps, tmp_path / "online", "--calibration", "online")
    assert r.exit_code == 0, r.output
    f = _ingest(gen2_vrs, mps, tmp_path / "factory")
    assert f.exit_code == 0, f.output
    online_ing = read_ingested(tmp_path / "online" / gen2_vrs.stem)
    factory_ing = read_ingested(tmp_path / "factory" / gen2_vrs.stem)
    camera = json.loads((online_ing.path / "camera.json").read_text())
    assert camera["source"]["source"] == "online" and camera["source"]["width"] == 2016
    for i in range(3):
        assert online_ing.image_path(i).read_bytes() == factory_ing.image_path(i).read_bytes()


# --- item 5: Gen2 eye gaze -----------------------------------------------------------------


@pytest.fixture(scope="module")
def gen2_on_device_mps(gen2_vrs, tmp_path_factory):
    """The recording's own on-device perception in MPS formats, as projectaria-tools'
    gen2_mp_csv_exporter writes it (slam/open_loop_trajectory.csv from the VIO,
    eye_gaze/generalized_eye_gaze.csv in the Gen2 schema: left/right yaw, eye origins)."""
    from projectaria_tools.core import gen2_mp_csv_exporter

    out = tmp_path_factory.mktemp("gen2_mp")
    gen2_mp_csv_exporter.run_gen2_mp_csv_exporter(str(gen2_vrs), str(out), 1)
    return out


def test_gen2_gaze_lands_where_projectaria_puts_it(gen2_vrs, gen2_on_device_mps, tmp_path):
    """Gen2 eye-gaze MPS (two eyes; the exporter's file: the fixture has no MPS eye gaze)
    through ingest, placed in the stored camera and pixel, against projectaria-tools'
    get_eyegaze_point_at_depth, the Gen2 calibration's CPF and its linear camera."""
    import shutil

    from projectaria_tools.core import mps as pmps

    from and_dataset.geometry.gaze import gaze_in_camera

    mps, _ = write_retimed_mps(gen2_vrs, tmp_path / "mps")
    gaze_csv = gen2_on_device_mps / "eye_gaze" / "generalized_eye_gaze.csv"
    assert "left_yaw_rads_cpf" in gaze_csv.read_text().splitlines()[0]  # the Gen2 schema
    shutil.copy(gaze_csv, mps / "eye_gaze" / "generalized_eye_gaze.csv")
    r = _ingest(gen2_vrs, mps, tmp_path / "w")
    assert r.exit_code == 0, r.output
    ing = read_ingested(tmp_path / "w" / gen2_vrs.stem)
    device = data_provider.create_vrs_data_provider(str(gen2_vrs)).get_device_calibration()
    # The Gen2 CPF convention: projectaria's default for Gen2 is the SVD-based CPF.
    svd = device.get_transform_device_cpf(calibration.CpfType.SvdBased).to_matrix()
    cad = device.get_transform_device_cpf(calibration.CpfType.CadBased).to_matrix()
    np.testing.assert_allclose(ing.device_T_cpf, svd, rtol=0, atol=1e-12)
    assert np.abs(ing.device_T_cpf - cad).max() > 1e-3
    samples = pmps.read_eyegaze(str(gaze_csv))
    t = np.array([int(s.tracking_timestamp.total_seconds() * 1e6) * 1000 for s in samples])
    yaw, pitch = ing.column("gaze_yaw"), ing.column("gaze_pitch")
    valid = ing.column("gaze_valid")
    assert valid[1:].all()  # frame 0 is 1 ms before the first gaze sample
    np.testing.assert_allclose(yaw[1:], np.interp(ing.t_ns[1:], t, [s.yaw for s in samples]))
    depth = ing.column("gaze_depth_m")
    _, uv = gaze_in_camera(yaw, pitch, depth, ing.camera_T_cpf, np.stack([ing.K] * len(ing)))
    rgb = device.get_camera_calib("camera-rgb")
    cam = calibration.get_linear_camera_calibration(
        256, 192, 120.0, "camera-rgb", rgb.get_transform_device_camera()
    )
    camera_T_device = cam.get_transform_device_camera().inverse()
    for i in np.flatnonzero(valid):
        p_cpf = pmps.get_eyegaze_point_at_depth(yaw[i], pitch[i], depth[i])
        p_cam = camera_T_device @ device.get_transform_device_cpf() @ p_cpf
        ref = cam.project(p_cam.ravel())
        print(f"frame {i}: ours {uv[i]}, projectaria {ref}")
        np.testing.assert_allclose(uv[i], ref, rtol=0, atol=1e-6)


# --- item 6: EgoBlur's Gen2 thresholds per camera ------------------------------------------


class _FixedScores:
    """Finds one face (score 0.69) and one licence plate (0.80) in every image: stands in
    for EgoBlur, whose weights cannot be fetched here, to test which stream keeps which
    detection under EgoBlur's Gen2 per-camera thresholds."""

    def describe(self) -> dict:
        return {"backend": "fixed scores (test)"}

    def detect(self, images):
        from and_dataset.blur.detector import FACE, LICENSE_PLATE, Detections

        boxes = np.array([[10, 10, 40, 40], [60, 60, 120, 90]], np.float32)
        scores = np.array([0.69, 0.80], np.float32)
        return [Detections(boxes, scores, (FACE, LICENSE_PLATE)) for _ in images]


@pytest.mark.slow
def test_egoblur_gen2_thresholds_per_camera(gen2_vrs, tmp_path):
    pytest.importorskip("av")
    from and_dataset.blur.recording import BlurConfig
    from and_dataset.blur.vrs import blur_vrs
    from and_dataset.blur.vrs_video import VideoConfig

    log = tmp_path / "log.jsonl"
    report = blur_vrs(
        gen2_vrs,
        tmp_path / "out.vrs",
        _FixedScores(),
        BlurConfig(),
        slam=True,
        progress=False,
        log=log,
        video=VideoConfig(crf=30, preset="ultrafast"),
        gen2_thresholds=True,
    )
    header, *frames = [json.loads(ln) for ln in log.read_text().splitlines()]
    limits = header["detector"]["stream_thresholds"]
    assert limits["214-1"] == {"face": 0.67416, "license_plate": 0.74475}
    kept = {}
    for f in frames:
        kept.setdefault(f["stream_id"], set()).add(tuple(b["label"] for b in f["boxes"]))
    # RGB keeps both (0.69 >= 0.67416, 0.80 >= 0.74475); the side SLAM cameras the face
    # only (0.69 >= 0.68160, 0.80 < 0.95242); the front ones nothing (0.69 < 0.69862).
    assert kept["214-1"] == {("face", "license_plate")}
    assert kept["1201-3"] == kept["1201-4"] == {("face",)}
    assert kept["1201-1"] == kept["1201-2"] == {()}
    assert report.streams["1201-1"].boxes == 0 and report.streams["1201-3"].boxes == 9


# --- item 7: Gen2 without MPS (--on-device) ------------------------------------------------


@pytest.fixture(scope="module")
def gen2_on_device(gen2_vrs, tmp_path_factory):
    out = tmp_path_factory.mktemp("gen2_on_device")
    args = ["ingest", str(gen2_vrs), "--on-device", "--out", str(out), "--quiet"]
    r = CliRunner().invoke(main, [*args, "--frame-workers", "1", *SMALL])
    assert r.exit_code == 0, r.output
    return read_ingested(out / gen2_vrs.stem)


def test_on_device_poses_are_projectaria_vio(gen2_on_device, gen2_vrs, gen2_on_device_mps):
    """Poses against the open-loop trajectory projectaria-tools' gen2_mp_csv_exporter
    writes from the same VIO stream, read with mps.read_open_loop_trajectory and
    interpolated here (slerp), times the RGB camera's extrinsics."""
    from projectaria_tools.core import mps as pmps
    from scipy.spatial.transform import Rotation, Slerp

    ing = gen2_on_device
    manifest = json.loads((ing.path / "manifest.json").read_text())
    assert manifest["trajectory"]["source"] == "on-device VIO (open loop, no point cloud)"
    assert manifest["counts"]["points"]["input"] == 0 and len(ing.points) == 0
    assert ing.pose_valid.all()
    rows = pmps.read_open_loop_trajectory(
        str(gen2_on_device_mps / "slam" / "open_loop_trajectory.csv")
    )
    t = np.array([r.tracking_timestamp.total_seconds() for r in rows]) * 1e9
    T = np.stack([r.transform_odometry_device.to_matrix() for r in rows])
    assert manifest["counts"]["trajectory_rows"] == len(rows) == 237
    device = data_provider.create_vrs_data_provider(str(gen2_vrs)).get_device_calibration()
    device_T_cam = device.get_camera_calib("camera-rgb").get_transform_device_camera()
    slerp = Slerp(t, Rotation.from_matrix(T[:, :3, :3]))
    for i, t_ns in enumerate(ing.t_ns):
        ref = np.eye(4)
        ref[:3, :3] = slerp([t_ns]).as_matrix()[0]
        ref[:3, 3] = [np.interp(t_ns, t, T[:, k, 3]) for k in range(3)]
        ref = ref @ device_T_cam.to_matrix()
        np.testing.assert_allclose(ing.world_T_camera[i], ref, rtol=0, atol=2e-6)


def test_on_device_gaze_is_projectaria_gaze_point(gen2_vrs, gen2_on_device):
    """Each on-device gaze record, as stored (CPF-origin yaw, pitch, depth), gives back
    projectaria-tools' own 3D gaze point of the record (get_eyegaze_point_at_depth)."""
    from projectaria_tools.core import mps as pmps
    from projectaria_tools.core.stream_id import StreamId

    from and_dataset.sources.on_device import read_on_device_gaze
    from and_dataset.sources.vrs_mps import VrsFrames

    frames = VrsFrames(gen2_vrs)
    gaze = read_on_device_gaze(frames)
    assert len(gaze.t_ns) == 9
    for i in range(len(gaze.t_ns)):
        rec = frames.provider.get_eye_gaze_data_by_index(StreamId("373-1"), i)
        assert rec.spatial_gaze_point_valid
        point = pmps.get_eyegaze_point_at_depth(gaze.yaw[i], gaze.pitch[i], gaze.depth_m[i])
        np.testing.assert_allclose(
            point.ravel(), np.ravel(rec.spatial_gaze_point_in_cpf), rtol=0, atol=1e-6
        )
    # ingest stores it for the frames inside the gaze samples (frame 0 is 1 ms before).
    assert list(gen2_on_device.column("gaze_valid")) == [False, True, True]
    r = CliRunner().invoke(main, ["ingest", str(gen2_vrs), "x", "--on-device", "--out", "o"])
    assert r.exit_code == 2 and "--on-device takes a VRS alone" in r.output


def test_on_device_recordings_are_marked_in_the_dataset(gen2_on_device, tmp_path):
    """The pose source reaches meta/recordings.json and `info` (text and --json)."""
    out = tmp_path / "ds"
    args = ["segment", str(gen2_on_device.path), "--out", str(out), "--allow-unblurred"]
    args += ["--past", "2", "--future", "1", "--step", "0.1", "--stride", "0.1", "--quiet"]
    r = CliRunner().invoke(main, args)  # 3 frames at 10 fps: one clip of 2 + 1
    assert r.exit_code == 0, r.output
    recs = json.loads((out / "meta" / "recordings.json").read_text())
    assert recs["gen2_unit"]["poses"] == "on-device VIO (open loop, no point cloud)"
    assert recs["gen2_unit"]["points"] == 0
    r = CliRunner().invoke(main, ["info", str(out)])
    assert r.exit_code == 0, r.output
    line = next(x for x in r.output.splitlines() if x.startswith("poses"))
    assert line.split(None, 1)[1] == (
        "on-device VIO (open loop, no point cloud) 1; Col_stt and the PCD input need MPS's "
        "poses and points"
    )
    r = CliRunner().invoke(main, ["info", str(out), "--json"])
    assert json.loads(r.output)["poses"] == {"on-device VIO (open loop, no point cloud)": 1}


def test_manifest_on_device_column(gen2_vrs, tmp_path):
    from and_dataset.core.errors import InputError
    from and_dataset.sources.manifest import read_manifest

    path = tmp_path / "m.csv"
    path.write_text(f"vrs,mps,location,on_device\n{gen2_vrs},,plaza,true\n")
    (entry,) = read_manifest(path)
    assert entry.on_device and entry.mps is None
    rec = entry.open()  # poses from the VRS itself
    assert rec.trajectory.path == gen2_vrs.resolve() and rec.pose_source.startswith("on-device")
    path.write_text(f"vrs,mps,location,on_device\n{gen2_vrs},,plaza,maybe\n")
    with pytest.raises(InputError, match="on_device must be true or false, got maybe"):
        read_manifest(path)
    toml = tmp_path / "m.toml"
    toml.write_text(
        f'[[recording]]\nvrs = "{gen2_vrs}"\nmps = "{tmp_path}"\nlocation = "p"\non_device = true\n'
    )
    with pytest.raises(InputError, match="on_device needs a vrs and no mps or folder"):
        read_manifest(toml)
