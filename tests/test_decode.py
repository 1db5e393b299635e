"""The fast decode path: raw JPEG payloads decoded by libjpeg-turbo, DCT-scaled.

References: projectaria-tools' own decoder (scale 1), OpenCV's INTER_AREA block mean of
the full-size frame (reduced scales), projectaria-tools' ``CameraCalibration.project``
(density of the reduced source), ingest with ``--decoder projectaria``.
"""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from and_cli.build import main
from and_dataset import read_ingested
from and_dataset.geometry.camera import Fisheye624, Pinhole
from and_dataset.sources.folder import FolderFrames
from and_dataset.sources.jpeg import choose_scale, rescaled_calibration
from and_dataset.sources.vrs_mps import VrsFrames
from and_dataset.synthetic import SynthOptions, synthesize
from conftest import write_retimed_mps


def test_raw_jpeg_is_projectarias_pixels(vrs_path):
    frames = VrsFrames(vrs_path)
    for i in range(len(frames)):
        fast = frames.decode(i, decoder="jpeg")
        assert np.array_equal(fast, frames.decode(i))  # bit-identical, every frame


@pytest.mark.parametrize("scale", [2, 4, 8])
def test_dct_scaled_decode_is_the_block_mean(aea_vrs, scale):
    frames = VrsFrames(aea_vrs)
    full = frames.decode(5)
    reduced = frames.decode(5, scale=scale, decoder="jpeg")
    assert reduced.shape == (1408 // scale, 1408 // scale, 3)
    area = cv2.resize(full, reduced.shape[1::-1], interpolation=cv2.INTER_AREA)
    diff = np.abs(reduced.astype(float) - area)
    # measured: mean 0.29-0.39, p99 1-2 levels (IDCT rounding)
    assert diff.mean() < 0.5 and np.percentile(diff, 99) <= 2
    # and no sub-pixel shift: reduced pixel i is the block of full pixels s*i .. s*i+s-1
    g = [cv2.cvtColor(x, cv2.COLOR_RGB2GRAY).astype(np.float32) for x in (area, reduced)]
    (dx, dy), _ = cv2.phaseCorrelate(g[0], g[1])
    assert abs(dx) < 0.02 and abs(dy) < 0.02


def _min_neighbour_distance(calib, target: Pinhole, step: int = 7) -> float:
    """Least distance, in source pixels (projectaria-tools' project), between the
    projections of output pixels one apart (u, v and both diagonals), over the output."""
    best = np.inf
    offsets = [(1, 0), (0, 1), (1, 1), (1, -1)]
    for v in range(1, target.height - 1, step):
        for u in range(1, target.width - 1, step):
            p0 = calib.project(
                np.array([(u - target.cx) / target.fx, (v - target.cy) / target.fy, 1])
            )
            if p0 is None:
                continue
            for du, dv in offsets:
                ray = [(u + du - target.cx) / target.fx, (v + dv - target.cy) / target.fy, 1]
                p1 = calib.project(np.array(ray))
                if p1 is not None:
                    best = min(best, np.hypot(*(p1 - p0)) / np.hypot(du, dv))
    return best


@pytest.mark.parametrize("size, focal, expected", [(512, 150.0, 1), (256, 75.0, 2), (128, 37.5, 4)])
def test_scale_keeps_the_source_at_least_as_dense_as_the_output(aea_vrs, size, focal, expected):
    calib = VrsFrames(aea_vrs).calibration
    target = Pinhole.centered(size, size, focal)
    scale = choose_scale(Fisheye624.from_calibration(calib), target)
    assert scale == expected
    assert _min_neighbour_distance(rescaled_calibration(calib, scale), target) >= 1.0
    if scale < 8:  # the next scale would leave parts of the output sparser than the source
        assert _min_neighbour_distance(rescaled_calibration(calib, 2 * scale), target) < 1.0


def _ingest(vrs, mps, out, *extra):
    args = ["ingest", str(vrs), str(mps), "--out", str(out), "--quiet", "--frame-workers", "1"]
    r = CliRunner().invoke(main, [*args, *extra])
    assert r.exit_code == 0, r.output
    return read_ingested(out / vrs.stem)


def test_ingest_dct_scaled_close_to_projectaria(aea_vrs, tmp_path):
    mps, _ = write_retimed_mps(aea_vrs, tmp_path / "mps")
    small = ["--width", "256", "--height", "256", "--focal", "75"]
    fast = _ingest(aea_vrs, mps, tmp_path / "fast", *small)
    ref = _ingest(aea_vrs, mps, tmp_path / "ref", *small, "--decoder", "projectaria")
    camera = json.loads((tmp_path / "fast" / aea_vrs.stem / "camera.json").read_text())
    decode = {"decoder": "jpeg", "scale": 2, "requested": "auto", "payload": "jpg"}
    assert camera["decode"] == decode
    assert camera["source"]["width"] == 1408  # the recording's calibration, not the decoded
    assert np.allclose(fast.K, ref.K)
    for i in range(len(ref.t_ns)):
        a, b = fast.image(i).astype(float), ref.image(i).astype(float)
        # the same geometry (no shift), less aliasing: measured mean 1.6-1.8 levels
        assert np.abs(a - b).mean() < 2.5
        g = [cv2.cvtColor(x.astype(np.float32), cv2.COLOR_RGB2GRAY) for x in (a, b)]
        (dx, dy), _ = cv2.phaseCorrelate(g[0], g[1])
        assert abs(dx) < 0.05 and abs(dy) < 0.05


def test_decoder_options_are_checked(aea_vrs, tmp_path):
    mps, _ = write_retimed_mps(aea_vrs, tmp_path / "mps")
    base = ["ingest", str(aea_vrs), str(mps), "--out", str(tmp_path / "w"), "--quiet"]
    r = CliRunner().invoke(main, [*base, "--decoder", "projectaria", "--decode-scale", "2"])
    assert r.exit_code == 1 and "--decode-scale above 1 needs --decoder jpeg" in r.stderr
    assert not (tmp_path / "w").exists()


@pytest.mark.parametrize("fmt", ["jpg", "png"])
def test_folder_frames_decode_reduced(tmp_path, fmt):
    opts = SynthOptions(seed=1, duration_s=0.1, image_size=128, image_format=fmt)
    rec = synthesize(tmp_path, opts, progress=False).path
    frames = FolderFrames(rec / "rgb")
    full = frames.decode(0)
    assert np.array_equal(frames.decode(0, decoder="jpeg"), full)
    reduced = frames.decode(0, scale=2, decoder="jpeg")
    area = cv2.resize(full, (64, 64), interpolation=cv2.INTER_AREA).astype(float)
    # PNG: the block mean itself; JPEG: DCT-scaled, measured mean 1.22 levels at this
    # small, sharp frame (0.3-0.4 on the 1408 px fixtures), and no shift
    assert reduced.shape == (64, 64, 3)
    assert np.abs(reduced - area).mean() < (1.4 if fmt == "jpg" else 1e-9)
    g = [cv2.cvtColor(x.astype(np.float32), cv2.COLOR_RGB2GRAY) for x in (area, reduced)]
    (dx, dy), _ = cv2.phaseCorrelate(g[0], g[1])
    assert abs(dx) < 0.02 and abs(dy) < 0.02
    with pytest.raises(ValueError):
        frames.decode(0, scale=2)


def test_a_scale_that_does_not_divide_the_frames_is_refused(tmp_path):
    opts = SynthOptions(seed=1, duration_s=0.1, image_size=100)
    rec = synthesize(tmp_path, opts, progress=False).path
    args = ["ingest", "--folder", str(rec), "--out", str(tmp_path / "w"), "--quiet"]
    r = CliRunner().invoke(main, [*args, "--decode-scale", "8"])
    assert r.exit_code == 1
    assert "--decode-scale 8 does not divide the 100x100 frames" in r.stderr
