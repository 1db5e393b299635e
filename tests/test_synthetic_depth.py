"""Exact depth from `and-build synth`: the ingested z-depth of a synthetic walk against an
independent ray cast of the ground plane through projectaria-tools' own camera model."""

from __future__ import annotations

import numpy as np
import pytest

from and_dataset import read_ingested
from and_dataset.core.depth_png import decode_depth_png
from and_dataset.geometry.camera import turn_R
from and_dataset.ingest.recording import IngestConfig, ingest_recording
from and_dataset.sources.folder import calibration_from_json, open_synthetic_recording
from and_dataset.synthetic import SynthOptions, synthesize
from and_dataset.synthetic.options import replace

WALKWAY_HALF_M = 3.5  # building fronts stand at +-4 m; the ground between is flat (z = 0)


@pytest.fixture(scope="module", params=["gen1", "gen2"])
def walk(request, tmp_path_factory):
    tmp = tmp_path_factory.mktemp(f"synth_depth_{request.param}")
    opts = replace(
        SynthOptions(seed=4, duration_s=0.1, image_size=256, camera=request.param),
        scene__crowd_per_100m2=0.0,
        scene__planters_per_100m=0.0,
    )
    rec = synthesize(tmp / "rec", opts, progress=False).path
    cfg = IngestConfig(width=96, height=80, focal=45.0)
    work = ingest_recording(open_synthetic_recording(rec), tmp / "work", cfg, progress=False)
    return rec, read_ingested(work.path)


def ground_z_reference(ing, calib, i: int) -> tuple[np.ndarray, np.ndarray]:
    """Per stored pixel, the z-depth of the ground point seen by the fisheye pixel nearest
    to its ray (projectaria-tools project / unproject), from the plane z = 0 and the frame's
    pose; 0 where that point is not on the walkway within 8 m or no ground is seen. And the
    pixels whose ray projectaria-tools does not project (outside the fisheye's image)."""
    Rk = turn_R(ing.upright_turn_cw_deg)  # stored camera = sensor camera @ Rk
    T = ing.world_T_camera[i]
    o = T[:3, 3]
    Kinv = np.linalg.inv(ing.K)
    H, W = ing.camera["height"], ing.camera["width"]
    ref = np.zeros((H, W))
    outside = np.zeros((H, W), bool)
    for v in range(H):
        for u in range(W):
            uv = calib.project(Rk @ (Kinv @ [u, v, 1.0]))
            if uv is None:
                outside[v, u] = True
                continue
            ray = Rk.T @ calib.unproject_no_checks(np.floor(np.asarray(uv) + 0.5))
            ray /= np.linalg.norm(ray)
            d = T[:3, :3] @ ray
            if d[2] >= 0:
                continue
            s = -o[2] / d[2]
            if abs(o[1] + s * d[1]) < WALKWAY_HALF_M and s * ray[2] < 8.0:
                ref[v, u] = s * ray[2]
    return ref, outside


def test_ingested_depth_is_the_ground_plane_exactly(walk):
    rec, ing = walk
    assert "depth_file" in ing.column_names
    calib = calibration_from_json(rec / "rgb" / "calibration.json")
    for i in range(len(ing)):
        depth = decode_depth_png((ing.path / ing.column("depth_file")[i]).read_bytes())
        assert depth.shape == (ing.camera["height"], ing.camera["width"])
        ref, outside = ground_z_reference(ing, calib, i)
        ground = ref > 0
        assert ground.sum() > 0.3 * ground.size
        err = depth[ground] - ref[ground]
        # Two millimetre roundings (synth's ray distance, ingest's z): within 1 mm (measured
        # 0.97 mm at most); the rest are pixels where street furniture stands in front of the
        # ground (measured 0.10-0.25 % of them), so their depth is nearer.
        exact = np.abs(err) <= 0.001 + 1e-6
        assert exact.mean() > 0.995
        assert (err[~exact] < 0).all()
        # Outside the fisheye's image there is no depth.
        assert outside.any() == (ing.camera["valid_fraction"] < 1)
        assert not depth[outside].any()
