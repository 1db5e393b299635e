"""`and-train eval` on synthetic recordings: the GT row against an independent computation,
people providers against the generator's ground truth, and the output folder rules."""

from __future__ import annotations

import json

import numpy as np
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner

from and_cli.eval_cmd import eval_
from and_dataset.clips.segment import SplitConfig
from and_dataset.core.errors import AndError, InputError
from and_dataset.geometry.camera import Pinhole
from and_dataset.geometry.rotations import rotation_6d_to_matrix
from and_dataset.ingest.recording import IngestConfig, ingest_recording
from and_dataset.lookout.evaluate import astar as astar_mod
from and_dataset.lookout.evaluate import evaluation as ev
from and_dataset.lookout.evaluate.people import DepthMaskPeople, SyntheticPeople
from and_dataset.lookout.evaluate.report import EVAL_OUTPUT
from and_dataset.shards.writer import SegmentConfig, build_dataset
from and_dataset.sources.folder import open_synthetic_recording
from and_dataset.synthetic import SynthOptions, synthesize
from conftest import assert_overwrite_keeps_users_files

METHODS = "const_vel,lin_ext,astar_lin_ext,gt"


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """Two 7 s synthetic walks at two locations, both held out for test (64 px frames)."""
    tmp = tmp_path_factory.mktemp("eval")
    works = []
    for seed, loc in ((1, "plaza"), (2, "market")):
        opts = SynthOptions(seed=seed, duration_s=7.0, image_size=64, frame_stride=6)
        rec = synthesize(tmp / "recs", opts, name=f"walk{seed}", progress=False).path
        ing = ingest_recording(
            open_synthetic_recording(rec, location=loc),
            tmp / "work",
            IngestConfig(width=64, height=64, focal=20.0, every_s=0.3),
            progress=False,
        )
        works.append(ing.path)
    cfg = SegmentConfig(allow_unblurred=True, split=SplitConfig(test_locations=("plaza", "market")))
    build_dataset(works, tmp / "ds", cfg, progress=False)
    return tmp


def run(args):
    return CliRunner().invoke(eval_, args)


@pytest.fixture(scope="module")
def evaluated(built):
    out = built / "ev"
    r = run(["--data", str(built / "ds"), "--out", str(out), "--methods", METHODS, "--quiet",
             "--people", f"synthetic:{built / 'recs'}"])  # fmt: skip
    assert r.exit_code == 0, r.output
    return out, r.output


def independent_gt(built):
    """GT positions from the frames tables (world_T_camera of each future frame), their
    distance to the point cloud by brute force, with plain pyarrow and numpy."""
    clips = pq.read_table(built / "ds" / "shards" / "00000.clips.parquet").to_pylist()
    frames = pq.read_table(built / "ds" / "shards" / "00000.frames.parquet")
    centres = np.array(frames["world_T_camera"].to_pylist()).reshape(-1, 4, 4)[:, :3, 3]
    out = {}
    for c in clips:
        pts = pq.read_table(built / "ds" / "points" / f"{c['recording_id']}.parquet")
        xyz = np.stack([pts[k].to_numpy() for k in "xyz"], 1)
        pos = centres[c["frame_rows"][8:]]
        out[c["clip_id"]] = (np.sqrt(((pos[:, None] - xyz[None]) ** 2).sum(-1)).min(1), c)
    return out


def test_gt_row_matches_an_independent_computation(built, evaluated):
    out, printed = evaluated
    res = json.loads((out / "results.json").read_text())
    assert res["split"] == "test" and res["kind"] == "and-train eval"
    ref = independent_gt(built)
    d = np.concatenate([v[0] for v in ref.values()])
    gt = res["methods"]["gt"]
    assert gt["clips"] == len(ref) and gt["clips"] > 10
    assert gt["L1_trans"] == pytest.approx(0, abs=1e-6) and gt["L1_rot"] < 1e-6
    for k in (15, 25, 35):
        assert gt[f"Col_stt_{k}"] == pytest.approx(100 * np.mean(d >= k / 100), abs=1e-9)
    assert gt["Col_stt_avg"] == pytest.approx(np.mean([gt[f"Col_stt_{k}"] for k in (15, 25, 35)]))
    # The static scores discriminate here (not all 100 %).
    assert min(res["methods"][m]["Col_stt_35"] for m in res["methods"]) < 100
    # The table is printed in the paper's layout, goal methods after the others.
    lines = printed.splitlines()
    rows = [ln.split("|")[1].strip() for ln in lines if ln.startswith("| ")]
    assert rows[:4] == ["Method", "Const_Vel", "Lin_Ext", "GT"]
    assert rows[4:] == ["*with goal*", "A*+Lin_Ext"]


def test_per_location_and_predictions_recompute_the_numbers(built, evaluated):
    out, _ = evaluated
    res = json.loads((out / "results.json").read_text())
    assert set(res["per_location"]) == {"plaza", "market"}
    ref = independent_gt(built)
    for name in METHODS.split(","):
        m = res["methods"][name]
        per = [res["per_location"][loc][name] for loc in ("plaza", "market")]
        assert sum(p["clips"] for p in per) == m["clips"]
        avg = sum(p["L1_trans"] * p["clips"] for p in per) / m["clips"]
        assert avg == pytest.approx(m["L1_trans"])
        t = pq.read_table(out / "predictions" / f"{name}.parquet")
        assert t.num_rows == m["clips"]
        poses = np.array(t["poses"].to_pylist()).reshape(-1, 8, 4, 4)
        nine = np.array(t["poses_9d"].to_pylist()).reshape(-1, 8, 9)
        assert np.allclose(nine[..., :3], poses[..., :3, 3])
        assert np.allclose(rotation_6d_to_matrix(nine[..., 3:]), poses[..., :3, :3], atol=1e-9)
        truth = np.stack([np.array(ref[c][1]["canon_T_camera"]).reshape(16, 4, 4)[8:]
                          for c in t["clip_id"].to_pylist()])  # fmt: skip
        l1 = np.abs(poses[..., :3, 3] - truth[..., :3, 3]).sum(-1).mean()
        assert l1 == pytest.approx(m["L1_trans"], abs=1e-6)
        stt = np.array(t["static_m"].to_pylist())
        dyn = np.array(t["dynamic_m"].to_pylist())
        assert 100 * np.mean(stt >= 0.25) == pytest.approx(m["Col_stt_25"])
        assert 100 * np.mean(dyn >= 0.15) == pytest.approx(m["Col_dyn_15"])
        if name == "gt":
            assert np.abs(poses - truth).max() < 1e-6
    csv_rows = (out / "results.csv").read_text().splitlines()
    assert len(csv_rows) == 1 + 3 * 4 and csv_rows[0].startswith("location,method,L1_trans")
    assert "## Location plaza" in (out / "results.md").read_text()


def test_synthetic_people_match_the_generator(built):
    """Distances from the walker's head to the sampled people against the generator's own
    nearest_person_m (body exact; the head there is a bounding sphere, up to 3.5 cm closer)."""
    people = SyntheticPeople(built / "recs")
    gt = pq.read_table(built / "recs" / "walk1" / "ground_truth" / "frames.parquet").to_pylist()
    for row in gt[::4]:
        head = np.array(row["world_T_cpf"]).reshape(4, 4)[:3, 3]
        pts = people.points("walk1", row["index"], row["t_ns"])
        d = np.linalg.norm(pts - head, axis=1).min()
        assert row["nearest_person_m"] - 1e-3 <= d <= row["nearest_person_m"] + 0.035 + 0.01
    with pytest.raises(InputError, match="no synthetic recording 'nope'"):
        people.points("nope", 0, 0)


def test_depth_mask_people_unproject_with_the_dataset_camera(built, tmp_path):
    es = ev.EvalSet(built / "ds", "test")
    people = DepthMaskPeople(tmp_path, es.ds)
    rid, fi = es.recording_id[0], int(es.frame_indices[0, 9])
    pin, world_T_camera = people._camera(rid, fi)
    # A half-size map (32 x 32): one person pixel at (20, 9), 3 m deep.
    depth = np.full((32, 32), 7.0, np.float32)
    mask = np.zeros((32, 32), np.uint8)
    mask[9, 20] = 255
    (tmp_path / rid).mkdir()
    np.save(tmp_path / rid / f"{fi:06d}.depth.npy", np.where(mask > 0, 3.0, depth))
    import cv2

    cv2.imwrite(str(tmp_path / rid / f"{fi:06d}.mask.png"), mask)
    pts = people.points(rid, fi, 0)
    assert pts.shape == (1, 3)
    # Back into the camera: 3 m deep, and on pixel (20, 9) of the half-size pinhole.
    cam = (pts - world_T_camera[:3, 3]) @ world_T_camera[:3, :3]
    assert cam[0, 2] == pytest.approx(3.0)
    half = Pinhole(
        32, 32, pin.fx / 2, pin.fy / 2, (pin.cx + 0.5) / 2 - 0.5, (pin.cy + 0.5) / 2 - 0.5
    )
    assert half.project(cam)[0] == pytest.approx([20.0, 9.0])
    # Another frame has no files: its depth would come from the dataset (synth stores it),
    # but its person mask is missing.
    with pytest.raises(InputError, match="person mask is missing"):
        people.points(rid, int(es.frame_indices[0, 10]), 0)


def test_output_folder_rules_and_errors(built, evaluated, tmp_path):
    data = str(built / "ds")
    out, _ = evaluated
    before = (out / "results.json").read_bytes()
    r = run(["--data", data, "--out", str(out), "--methods", "gt", "--quiet"])
    assert r.exit_code == 1 and "pass --overwrite" in r.output
    assert (out / "results.json").read_bytes() == before
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    r = run(["--data", data, "--out", str(other), "--methods", "gt", "--quiet"])
    assert r.exit_code == 1 and "not an evaluation output" in r.output
    assert sorted(p.name for p in other.iterdir()) == ["notes.txt"]
    fresh = tmp_path / "fresh"
    r = run(["--data", data, "--out", str(fresh), "--methods", "gt,lin_ext", "--quiet"])
    assert r.exit_code == 0, r.output
    r = run(["--data", data, "--out", str(fresh), "--methods", "gt", "--quiet", "--overwrite"])
    assert r.exit_code == 0
    assert sorted(p.name for p in (fresh / "predictions").iterdir()) == ["gt.parquet"]
    res = json.loads((fresh / "results.json").read_text())
    assert res["methods"]["gt"]["Col_dyn_15"] is None  # no --people: no dynamic scores
    people = ["--people", f"synthetic:{built / 'recs'}", "--dyn-variant", "depth"]
    r = run(
        ["--data", data, "--out", str(fresh), "--methods", "gt", "--quiet", "--overwrite", *people]
    )
    assert r.exit_code == 0, r.output
    res = json.loads((fresh / "results.json").read_text())
    assert res["options"]["dyn_variant"] == "depth" and res["options"]["people"] == "synthetic"
    assert 0 <= res["methods"]["gt"]["Col_dyn_avg"] <= 100
    rerun = ["--data", data, "--out", str(fresh), "--methods", "gt", "--quiet", "--overwrite"]
    assert_overwrite_keeps_users_files(lambda: run(rerun), fresh, EVAL_OUTPUT)
    (fresh / "predictions" / "mine.parquet").write_text("the user's")  # not a method it ran
    r = run(rerun)
    assert r.exit_code == 1 and "holds predictions/mine.parquet, which this" in r.output
    assert (fresh / "predictions" / "mine.parquet").read_text() == "the user's"
    (fresh / "predictions" / "mine.parquet").unlink()
    for args, msg in (
        (["--methods", "nope"], "unknown method 'nope'"),
        (["--methods", "gt:x"], "takes no argument"),
        (["--methods", "run:somewhere"], "no such run folder"),
        (["--split", "val"], "no clips in split 'val'"),
        (["--people", "ghosts:x"], "unknown provider"),
    ):
        r = run(["--data", data, "--out", str(tmp_path / "x"), "--quiet", *args])
        assert r.exit_code == 1 and msg in r.output and "Traceback" not in r.output, r.output
        assert not (tmp_path / "x").exists()
    # Out-of-range numbers are refused as the command line is read (click's usage error).
    r = run(["--data", data, "--out", str(tmp_path / "x"), "--quiet", "--astar-cell", "0"])
    assert r.exit_code == 2 and "Invalid value for '--astar-cell'" in r.output, r.output
    assert not (tmp_path / "x").exists()


def test_a_registered_predictor_plugs_in(built):
    """Any callable clip -> (T2, 4, 4) is a method; a wrong shape is refused by name."""

    @ev.register_predictor("stand_still")
    def _stand(evalset, arg, options):
        return ev.FunctionPredictor("stand_still", lambda c: np.repeat(c.past[-1:], 8, 0))

    try:
        es = ev.EvalSet(built / "ds", "test")
        res = ev.evaluate(es, [ev.make_predictor("stand_still", es)], progress=False)
        expected = np.abs(es.future[..., :3, 3]).sum(-1).mean()  # the anchor is the origin
        assert res.methods["stand_still"]["L1_trans"] == pytest.approx(expected)
        bad = ev.FunctionPredictor("bad", lambda c: np.zeros((7, 4, 4)))
        with pytest.raises(AndError, match="method 'bad' returned shape"):
            ev.evaluate(es, [bad], progress=False)
    finally:
        ev.PREDICTORS.pop("stand_still")


def test_unreachable_goals_are_counted_and_named(built, tmp_path, monkeypatch):
    """Goals enclosed by obstacles: the clips are counted in results.json and results.md."""
    es = ev.EvalSet(built / "ds", "test")
    a = np.linspace(0, 2 * np.pi, 300, endpoint=False)
    ring = np.stack([0.5 * np.cos(a), np.zeros_like(a), 0.5 * np.sin(a)], 1)
    monkeypatch.setattr(es, "points_canon", lambda c: ring + c.goal * [1, 0, 1])
    # The ring is not in the frames' depth maps: they would see through it.
    cfg = astar_mod.AStarConfig(see_through=False)
    res = ev.evaluate(es, [ev.make_predictor("astar_lin_ext", es, {"astar": cfg})], progress=False)
    info = res.info["astar_lin_ext"]
    assert info["unreachable"] == len(es) and info["unreachable_clips"] == es.clip_id
    # The straight line to the goal there, at most 2 m/s: the last step is on the goal or
    # 2 m/s x 2.4 s along the line to it.
    g = es.goal[:, [0, 2]]
    reach = 2.0 * (es.t_ns[:, -1] - es.t_ns[:, 7]) * 1e-9
    expected = g * np.minimum(1.0, reach / np.linalg.norm(g, axis=1))[:, None]
    assert np.allclose(res.predictions["astar_lin_ext"][:, -1, :3, 3][:, [0, 2]], expected)
    from and_dataset.lookout.evaluate.report import write_results

    write_results(res, tmp_path / "ev")
    saved = json.loads((tmp_path / "ev" / "results.json").read_text())
    assert saved["methods"]["astar_lin_ext"]["info"]["unreachable"] == len(es)
    assert (
        f"unreachable on the occupancy grid in {len(es)} clips"
        in (tmp_path / "ev" / "results.md").read_text()
    )


def test_goals_past_a_narrow_gap_are_reached_with_a_shrunk_clearance(built, tmp_path, monkeypatch):
    """A wall across each clip's way to its goal, open only by 0.4 m (narrower than the
    0.5 m body): no goal is unreachable, and the clips that needed the body's clearance
    shrunk are counted in results.json and results.md."""
    es = ev.EvalSet(built / "ds", "test")
    far = np.linalg.norm(es.goal[:, [0, 2]], axis=1) >= 1.2
    assert far.sum() >= 5

    def points(c):
        g = c.goal[[0, 2]]
        if np.linalg.norm(g) < 1.2:
            return np.zeros((0, 3))
        u = g / np.linalg.norm(g)
        n = np.array([-u[1], u[0]])
        s = np.concatenate([np.arange(-12.0, -0.2 + 1e-9, 0.02), np.arange(0.2, 12.0, 0.02)])
        xz = g / 2 + s[:, None] * n
        return np.stack([xz[:, 0], np.full(len(s), -0.5), xz[:, 1]], 1)

    monkeypatch.setattr(es, "points_canon", points)
    cfg = astar_mod.AStarConfig(see_through=False)
    res = ev.evaluate(es, [ev.make_predictor("astar_lin_ext", es, {"astar": cfg})], progress=False)
    info = res.info["astar_lin_ext"]
    assert info["unreachable"] == 0
    assert info["shrunk_clips"] == [cid for cid, f in zip(es.clip_id, far, strict=True) if f]
    # The last predicted position is the goal or on the way through the gap (2 m/s cap).
    last = res.predictions["astar_lin_ext"][:, -1, :3, 3][:, [0, 2]]
    reach = 2.0 * (es.t_ns[:, -1] - es.t_ns[:, 7]) * 1e-9
    done = np.linalg.norm(es.goal[:, [0, 2]], axis=1) < 0.9 * reach
    assert np.allclose(last[done], es.goal[done][:, [0, 2]])
    from and_dataset.lookout.evaluate.report import write_results

    write_results(res, tmp_path / "ev")
    text = (tmp_path / "ev" / "results.md").read_text()
    assert f"clearance was shrunk to reach the goal in {far.sum()} clips" in text
    assert "unreachable" not in text


def test_a_model_plugs_in_through_the_loader(built):
    """A tiny random-init LookOut as a method: its poses are the model's own outputs on the
    loader's samples of the same clips."""
    torch = pytest.importorskip("torch")
    from and_dataset.loader import ClipDataset, SampleConfig
    from and_dataset.lookout.deploy.model_predictor import ModelPredictor
    from and_dataset.lookout.model.config import ModelConfig
    from and_dataset.lookout.model.network import build_model

    torch.manual_seed(0)
    cfg = ModelConfig(backbone="cnn", image_size=32, feature_size=4, grid_zyx=(12, 4, 12),
                      voxel_m=(0.5, 0.5, 0.5), grid_min_m=(-1.0, -1.5, -3.0), bev_dim=8,
                      head_dim=16, cnn_dim=8, goal=True)  # fmt: skip
    model = build_model(cfg)
    es = ev.EvalSet(built / "ds", "test")
    pred = ModelPredictor(model, es, name="tiny", batch_size=5, allow_unblurred=True)
    res = ev.evaluate(es, [pred, ev.make_predictor("gt", es)], progress=False)
    assert res.order == ["gt", "tiny"] and res.uses_goal["tiny"]
    poses = res.predictions["tiny"]
    ds = ClipDataset(built / "ds", "test", SampleConfig(image_size=32, normalize=True),
                     allow_unblurred=True)  # fmt: skip
    for i in (0, len(es) - 1):
        s = ds[i]
        with torch.no_grad():
            nine = model.eval()({k: s[k][None] for k in ("images", "K", "past_poses", "goal")})
        assert np.allclose(poses[i, :, :3, 3], nine[0, :, :3].numpy(), atol=1e-5)
        assert np.allclose(poses[i, :, :3, 0], nine[0, :, 3:6].numpy(), atol=1e-5)
        assert np.allclose(poses[i, :, :3, 1], nine[0, :, 6:9].numpy(), atol=1e-5)
    assert res.methods["tiny"]["L1_trans"] > 0


def test_a_users_file_in_an_earlier_output_is_refused_before_the_evaluation(
    built, evaluated, tmp_path, monkeypatch
):
    out = tmp_path / "ev"
    r = run(["--data", str(built / "ds"), "--out", str(out), "--methods", "gt", "--quiet"])
    assert r.exit_code == 0, r.output
    (out / "mine.txt").write_text("the user's notes")

    def never(*args, **kwargs):
        raise AssertionError("evaluated before the output was checked")

    monkeypatch.setattr(ev, "evaluate", never)
    r = run(["--data", str(built / "ds"), "--out", str(out), "--methods", "gt", "--quiet",
             "--overwrite"])  # fmt: skip
    assert r.exit_code == 1 and "holds mine.txt, which this toolkit did not write" in r.output
    assert (out / "mine.txt").read_text() == "the user's notes"
