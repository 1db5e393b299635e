"""The released dataset's layout, out and in: a synthetic walk built into a dataset, exported
as a release (`export --format lookout-release`), imported (`import-release`) and segmented
again gives the same clips; a ViNT export reads back with plain pickle and PIL."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
from click.testing import CliRunner
from PIL import Image

from and_cli.build import main
from and_dataset.core.atomic import EXPORT
from and_dataset.core.depth_png import decode_depth_png
from and_dataset.core.jpeg import decode_rgb
from and_dataset.shards.reader import AndDataset, fixed_to_numpy
from conftest import assert_overwrite_keeps_users_files


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """A synthetic walk ingested at 64 px, f = 24, and segmented (2 + 2 frames, 0.3 s)."""
    from and_dataset.synthetic import SynthOptions, synthesize

    tmp = tmp_path_factory.mktemp("release")
    opts = SynthOptions(seed=5, duration_s=4.0, image_size=96, frame_stride=6)
    synthesize(tmp / "recs", opts, name="plaza_walk", progress=False)
    run = CliRunner().invoke(
        main,
        [
            "ingest", "--folder", str(tmp / "recs" / "plaza_walk"), "--out", str(tmp / "work"),
            "--location", "plaza", "--width", "64", "--height", "64", "--focal", "24",
            "--every", "0.3", "--quiet",
        ],
    )  # fmt: skip
    assert run.exit_code == 0, run.output + run.stderr
    segment = ["--past", "2", "--future", "2", "--step", "0.3", "--stride", "0.3"]
    run = CliRunner().invoke(
        main,
        ["segment", str(tmp / "work"), "--out", str(tmp / "ds"), *segment, "--allow-unblurred",
         "--quiet"],
    )  # fmt: skip
    assert run.exit_code == 0, run.output + run.stderr
    return tmp, segment


def _clips(ds: AndDataset) -> dict:
    t = ds.clips()
    P = fixed_to_numpy(t["canon_T_camera"], (ds.T, 4, 4))
    idx = fixed_to_numpy(t["frame_indices"], (ds.T,))
    return {cid: (P[i], idx[i]) for i, cid in enumerate(t["clip_id"].to_pylist())}


def _frames(ds: AndDataset) -> dict:
    """frame index -> (RGB, world_T_camera, depth in metres)."""
    out = {}
    for shard in ds.shards:
        cols = ["frame_index", "jpeg", "world_T_camera", "depth_png"]
        t = ds.read_table(shard.frames, "frames", cols)
        T = fixed_to_numpy(t["world_T_camera"], (4, 4))
        for i, (fi, jpeg, depth) in enumerate(
            zip(*(t[c].to_pylist() for c in ("frame_index", "jpeg", "depth_png")), strict=True)
        ):
            out[fi] = (decode_rgb(jpeg), T[i], decode_depth_png(depth))
    return out


def test_release_round_trip_gives_the_same_clips(built):
    tmp, segment = built
    rel = tmp / "release"
    args = ["export", str(tmp / "ds"), "--format", "lookout-release", "--out", str(rel)]
    args.append("--allow-unblurred")  # the walk was segmented with --allow-unblurred
    r = CliRunner().invoke(main, args)
    assert r.exit_code == 0, r.output + r.stderr
    rerun = [*args, "--overwrite", "--quiet"]
    assert_overwrite_keeps_users_files(lambda: CliRunner().invoke(main, rerun), rel, EXPORT)
    session = rel / "plaza_walk"
    pngs = sorted((session / "rgb_data" / "undistorted_aa").glob("*.png"))
    assert pngs and all(p.name.endswith("_undistorted_64_24.png") for p in pngs)
    r = CliRunner().invoke(
        main,
        ["import-release", str(rel), "--out", str(tmp / "work2"), "--manifest",
         str(rel / "sessions.csv"), "--quiet"],
    )  # fmt: skip
    assert r.exit_code == 0, r.output + r.stderr
    assert "imported  plaza_walk (plaza)" in r.output
    # The walk was never blurred: the export listed its frames as unblurred, so the import
    # does not log them as blurred upstream and segment asks for --allow-unblurred again.
    seg2 = ["segment", str(tmp / "work2"), "--out", str(tmp / "ds2"), *segment, "--quiet"]
    r = CliRunner().invoke(main, seg2)
    assert r.exit_code == 1 and "frames lack blur records" in r.output + r.stderr
    assert not (tmp / "ds2").exists()
    r = CliRunner().invoke(main, [*seg2, "--allow-unblurred"])
    assert r.exit_code == 0, r.output + r.stderr
    a, b = AndDataset(tmp / "ds"), AndDataset(tmp / "ds2")
    n = len(_frames(b))
    assert b.info["privacy"]["unblurred_frames"] == n == a.info["privacy"]["unblurred_frames"]
    assert not b.info["privacy"]["blurred_frames"]
    ca, cb = _clips(a), _clips(b)
    assert sorted(ca) == sorted(cb) and len(ca) > 5
    pose_err = max(np.abs(ca[k][0] - cb[k][0]).max() for k in ca)
    assert all(np.array_equal(ca[k][1], cb[k][1]) for k in ca)
    assert pose_err < 1e-6, pose_err
    fa, fb = _frames(a), _frames(b)
    assert sorted(fa) == sorted(fb)
    world_err = max(np.abs(fa[k][1] - fb[k][1]).max() for k in fa)
    assert world_err < 1e-6, world_err
    # Frames: PNG is lossless, the import re-encodes as JPEG at quality 90 (ingest's), so
    # the difference is one JPEG generation of the 64 px frames (measured: see docs/release.md).
    diff = np.concatenate([np.abs(fa[k][0].astype(int) - fb[k][0].astype(int)).ravel() for k in fa])
    print(f"pose {pose_err:.2e} world {world_err:.2e} mean {diff.mean():.3f} max {diff.max()}")
    assert diff.mean() < 0.6 and diff.max() <= 12  # measured 0.383 and 8
    # Depth (the renderer's exact z-depth, stored as millimetres): out as the release's
    # metres in float32 .npy, back in as millimetres, so every stored value is the same.
    assert all(np.array_equal(fa[k][2], fb[k][2]) for k in fa)
    assert all((fa[k][2] > 0).mean() > 0.5 for k in fa)
    assert a.info["clip"] == b.info["clip"]
    from and_dataset.loader import ClipDataset

    loaded = ClipDataset(tmp / "ds2", allow_unblurred=True)
    assert len(loaded) == len(cb) and loaded[0]["images"].shape[0] == b.past
    assert b.recordings["plaza_walk"]["location"] == "plaza"


def test_vint_export_reads_back_with_pickle_and_pil(built):
    tmp, _ = built
    out = tmp / "vint"
    args = ["export", str(tmp / "ds"), "--format", "vint", "--out", str(out), "--allow-unblurred"]
    r = CliRunner().invoke(main, args)
    assert r.exit_code == 0, r.output + r.stderr
    rerun = [*args, "--overwrite", "--quiet"]
    assert_overwrite_keeps_users_files(lambda: CliRunner().invoke(main, rerun), out, EXPORT)
    folders = sorted(p for p in out.iterdir() if p.is_dir())
    assert folders
    ds = AndDataset(tmp / "ds")
    frames = _frames(ds)
    total = 0
    for folder in folders:
        with open(folder / "traj_data.pkl", "rb") as fh:
            traj = pickle.load(fh)
        n = len(list(folder.glob("*.jpg")))
        assert traj["position"].shape == (n, 2) and traj["yaw"].shape == (n,)
        assert np.asarray(Image.open(folder / f"{n - 1}.jpg")).shape == (64, 64, 3)
        total += n
    assert total == len(frames)
    # The first trajectory's positions and headings are the stored cameras' (Z-up world).
    first = sorted(frames)[: len(list(folders[0].glob("*.jpg")))]
    with open(folders[0] / "traj_data.pkl", "rb") as fh:
        traj = pickle.load(fh)
    T = np.stack([frames[k][1] for k in first])
    assert np.allclose(traj["position"], T[:, :2, 3])
    fwd = T[:, :3, 2]
    assert np.allclose(np.cos(traj["yaw"]) * np.hypot(fwd[:, 0], fwd[:, 1]), fwd[:, 0])
    img0 = np.asarray(Image.open(folders[0] / "0.jpg"))
    assert np.array_equal(img0, frames[first[0]][0])  # the stored JPEG, copied as is
