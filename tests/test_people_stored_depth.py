"""People from the depth a dataset stores: `and-train people` without a depth model writes
masks only, and the depth-mask provider (and so Col_dyn, both variants) unprojects the
shards' own depth (here synth's exact depth: ground pixels land on the ground plane)."""

from __future__ import annotations

import io
import json

import numpy as np
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner
from PIL import Image

from and_cli.train import main
from and_dataset.core.errors import InputError
from and_dataset.lookout.evaluate.people import DepthMaskPeople
from and_dataset.lookout.evaluate.people_models import annotate_people
from and_dataset.shards.reader import AndDataset

ROWS = slice(34, 46)  # the lower image rows of the 48 x 48 frames: the walkway ahead


class MasksOnly:
    """A segmenter stand-in whose "person" is the lower band of every frame; no depth."""

    depth = None

    def person_mask(self, rgbs):
        masks = [np.zeros(im.shape[:2], bool) for im in rgbs]
        for m in masks:
            m[ROWS, 4:44] = True
        return masks


def stored_frames(ds_path) -> dict[tuple[str, int], dict]:
    """Every stored frame's K, pose and depth (Pillow reads the 16-bit PNG: millimetres)."""
    out = {}
    for f in sorted((ds_path / "shards").glob("*.frames.parquet")):
        cols = ["recording_id", "frame_index", "K", "world_T_camera", "depth_png"]
        for r in pq.read_table(f, columns=cols).to_pylist():
            with Image.open(io.BytesIO(r["depth_png"])) as im:
                mm = np.asarray(im).astype(np.float64)
            out.setdefault(
                (r["recording_id"], r["frame_index"]),
                {
                    "K": np.array(r["K"]).reshape(3, 3),
                    "T": np.array(r["world_T_camera"]).reshape(4, 4),
                    "depth_m": mm / 1000.0,
                },
            )
    return out


@pytest.fixture(scope="module")
def annotated(synthetic_dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("people_stored") / "people"
    meta = annotate_people(
        synthetic_dataset, MasksOnly(), out, allow_unblurred=True, progress=False
    )
    return out, meta


def test_masks_only_annotation_uses_the_stored_depth(synthetic_dataset, annotated):
    out, meta = annotated
    frames = stored_frames(synthetic_dataset)
    assert meta["frames"] == len(frames)
    assert "frames.depth_png" in meta["layout"]
    assert not list(out.rglob("*.depth.npy")) and len(list(out.rglob("*.mask.png"))) == len(frames)
    provider = DepthMaskPeople(out, AndDataset(synthetic_dataset))
    v, u = np.mgrid[ROWS, 4:44].reshape(2, -1)
    heights = []
    for (rid, fi), fr in list(frames.items())[::7]:
        pts = provider.points(rid, fi, 0)
        z = fr["depth_m"][v, u]
        ok = z > 0
        rays = np.linalg.solve(fr["K"], np.stack([u[ok], v[ok], np.ones(ok.sum())]))
        expected = (fr["T"][:3, :3] @ (rays * z[ok])).T + fr["T"][:3, 3]
        np.testing.assert_allclose(pts, expected, rtol=0, atol=1e-6)  # float32 depth
        heights.append(pts[:, 2])
    # The band sees mostly walkway: those points are on the ground (z = 0) to within what
    # the nearest fisheye pixel's depth allows at these coarse 48 px, f = 15 frames (a
    # pixel spans up to 0.4 m of ground; measured median 1.2 cm, 90th percentile 2.4 cm; the
    # rest are people and planters standing in the band).
    heights = np.abs(np.concatenate(heights))
    assert np.median(heights) < 0.015 and np.percentile(heights, 90) < 0.03


def test_col_dyn_from_stored_depth_equals_the_same_depth_as_files(
    synthetic_dataset, annotated, tmp_path
):
    """Both Col_dyn variants measure the masks-only folder as a folder that holds
    the stored depth (read by Pillow) as .depth.npy files; `and-train eval` runs on it."""
    from and_dataset.lookout.evaluate import evaluation as ev

    out, _ = annotated
    files = tmp_path / "files"
    for (rid, fi), fr in stored_frames(synthetic_dataset).items():
        (files / rid).mkdir(parents=True, exist_ok=True)
        np.save(files / rid / f"{fi:06d}.depth.npy", fr["depth_m"].astype(np.float32))
        mask = (out / rid / f"{fi:06d}.mask.png").read_bytes()
        (files / rid / f"{fi:06d}.mask.png").write_bytes(mask)
    es = ev.EvalSet(synthetic_dataset, "train")
    preds = {"gt": es.poses[:, es.T1 :], "shifted": es.poses[:, es.T1 :] + 0.0}
    preds["shifted"][..., 2, 3] += 1.0  # one metre further ahead
    for variant in ("distance", "depth"):
        got = [
            ev.dynamic_distances(es, preds, DepthMaskPeople(f, es.ds), variant, False)
            for f in (out, files)
        ]
        for name in preds:
            # the same millimetres; float32 metres from either path agree to a few ulp
            np.testing.assert_allclose(got[0][name], got[1][name], rtol=0, atol=1e-6)
            assert np.isfinite(got[0][name]).any()
    res = CliRunner().invoke(
        main,
        ["eval", "--data", str(synthetic_dataset), "--split", "train", "--methods", "gt"]
        + ["--people", f"depth-mask:{out}", "--dyn-variant", "depth"]
        + ["--out", str(tmp_path / "eval")],
    )
    assert res.exit_code == 0, res.output
    gt = json.loads((tmp_path / "eval" / "results.json").read_text())["methods"]["gt"]
    assert all(gt[f"Col_dyn_{k}"] is not None for k in (15, 25, 35))


def test_no_depth_anywhere_is_one_line(synthetic_dataset, annotated, tmp_path):
    """A dataset from before stored depth (no ``depth`` in meta/info.json): masks alone are
    refused when annotating and when reading."""
    import shutil

    out, _ = annotated
    old = tmp_path / "old"
    shutil.copytree(synthetic_dataset, old)
    info = json.loads((old / "meta" / "info.json").read_text())
    del info["depth"]
    (old / "meta" / "info.json").write_text(json.dumps(info))
    with pytest.raises(InputError, match="stores no depth .frames.depth_png.: give --depth-model"):
        annotate_people(old, MasksOnly(), tmp_path / "p", allow_unblurred=True, progress=False)
    rid, fi = next(iter(stored_frames(old)))
    with pytest.raises(
        InputError, match="depth file is missing \\(and the dataset stores no depth"
    ):
        DepthMaskPeople(out, AndDataset(old)).points(rid, fi, 0)


def test_people_command_without_a_depth_model(synthetic_dataset, tmp_path):
    """`and-train people` with a segmenter alone on a dataset that stores depth: masks for
    every frame, no .depth.npy, people.json says where the depth comes from."""
    pytest.importorskip("transformers")
    from test_people_models import _mask2former

    seg = _mask2former(tmp_path / "seg")
    out = tmp_path / "people"
    args = ["people", str(synthetic_dataset), "--seg-model", str(seg), "--out", str(out)]
    res = CliRunner().invoke(main, [*args, "--allow-unblurred"])
    assert res.exit_code == 0, res.output
    meta = json.loads((out / "people.json").read_text())
    assert meta["models"]["depth"] == {"source": "dataset frames.depth_png"}
    assert meta["frames"] == len(stored_frames(synthetic_dataset))
    assert not list(out.rglob("*.depth.npy"))
    assert len(list(out.rglob("*.mask.png"))) == meta["frames"]
    # your own depth beside the masks it wrote is not its to replace: --overwrite refuses
    rid = next(iter(meta["recordings"]))
    mine = out / rid / "000000.depth.npy"
    np.save(mine, np.ones((48, 48), np.float32))
    again = CliRunner().invoke(main, [*args, "--allow-unblurred", "--overwrite", "--quiet"])
    assert again.exit_code == 1, again.output
    assert f"holds {rid}/000000.depth.npy, which this toolkit did not write" in again.output
    assert np.load(mine).sum() == 48 * 48
    (out / rid / "000000.depth.npy").rename(out / "elsewhere.npy")
    (out / "other").mkdir()  # a recording it did not annotate
    (out / rid / "000000.mask.png").rename(out / "other" / "000000.mask.png")
    again = CliRunner().invoke(main, [*args, "--allow-unblurred", "--overwrite", "--quiet"])
    assert "holds elsewhere.npy, which" in again.output
    (out / "elsewhere.npy").unlink()
    again = CliRunner().invoke(main, [*args, "--allow-unblurred", "--overwrite", "--quiet"])
    assert again.exit_code == 1 and "holds other/000000.mask.png, which" in again.output
