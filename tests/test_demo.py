"""`and-build demo` end to end on a short synthetic walk."""

from __future__ import annotations

import re

import cv2
import numpy as np
from click.testing import CliRunner

from and_cli.build import main
from and_dataset.blur.records import read_blur_records
from and_dataset.core.atomic import DEMO, foreign_file
from and_dataset.shards.reader import AndDataset
from and_dataset.shards.validate import validate_dataset


def test_demo_runs_every_stage(tmp_path):
    out = tmp_path / "demo"
    r = CliRunner().invoke(main, ["demo", "--out", str(out), "--duration", "7", "--quiet"])
    assert r.exit_code == 0, r.stderr
    # 7 s at 20 fps = 140 frames; every 6th is rendered and ingested: 0, 6, ..., 138.
    assert "24 frames ingested" in r.stdout
    # Default clips span 91 frames: starts 0, 6, ..., 48 -> 9 clips.
    assert "9 clips" in r.stdout
    # The demo's face recall against its own ground truth (no face >= 16 px faces the
    # camera in the first 7 s of the seed-0 walk; test_demo_finds_the_faces_it_shows).
    assert "blur: faces found 0 of 0 visible >= 16 px wide" in r.stdout
    assert "contact sheet: no face >= 16 px on its frames" in r.stdout
    for stage in ("synthesise", "ingest", "blur", "segment", "pictures"):
        assert f"{stage} " in r.stdout
    assert "clips train       9" in r.stdout
    ds = AndDataset(out / "dataset")
    assert ds.info["privacy"]["unblurred_frames"] == 0
    assert ds.info["privacy"]["blurred_frames"] == {
        "centerface": ds.info["counts"]["frames_stored"]
    }
    assert validate_dataset(out / "dataset").ok
    for name in ("contact_sheet.png", "birdseye.png"):
        img = cv2.imread(str(out / name))
        assert img is not None and img.shape[0] > 100 and img.shape[1] > 100
        assert img.std() > 20  # a picture, not a blank
    sheet = cv2.imread(str(out / "contact_sheet.png"))
    assert (
        np.count_nonzero(sheet.reshape(-1, 3).max(axis=1) > 40)
        > 0.3 * sheet.shape[0] * sheet.shape[1]
    )
    assert foreign_file(out, DEMO) is None  # every file its stages' own: --overwrite replaces it


def test_demo_finds_the_faces_it_shows(tmp_path):
    """The first 10 s of the seed-0 walk meet a person face to face (frames 156-198, faces
    of 16-48 px at yaw 20-83 degrees): the recall line counts them from the ground truth,
    and the blur log has a box on each but perhaps the last, a 44 px face at yaw 83 that one
    pass scores right at the threshold (measured on 2026-12-24: 0.21 in bf16, found, 8 of
    8; 0.19 in float32, 7 of 8; docs/performance.md has the recall by yaw)."""
    out = tmp_path / "demo"
    r = CliRunner().invoke(main, ["demo", "--out", str(out), "--duration", "10", "--quiet"])
    assert r.exit_code == 0, r.stderr
    m = re.search(r"blur: faces found (\d+) of (\d+) visible >= 16 px wide", r.stdout)
    assert m, r.stdout
    found, visible = int(m.group(1)), int(m.group(2))
    assert visible >= 6
    assert found >= visible - 1
    # The contact sheet as drawn: which frames its tiles show, and whether the pixels of
    # each face >= 16 px on them are blurred, against the raw render undistorted.
    m = re.search(
        r"contact sheet: (\d+) faces >= 16 px on its frames, "
        r"(every one blurred|(\d+) of them not blurred)",
        r.stdout,
    )
    assert m, r.stdout
    shown, missed = int(m.group(1)), int(m.group(3) or 0)
    faces = _sheet_faces(out)
    assert shown == len(faces) >= 3  # frames 156-198 are the sheet's last tiles
    assert missed == sum(not blurred for blurred in faces.values()) <= visible - found


def _sheet_faces(out) -> dict:
    """``{(frame_index, person_id): blurred}`` for every face the demo's recall counts on
    the frames its contact sheet shows. A tile is matched to the stored frame it shows by
    its pixels (the part under the title band); a face is blurred when the detail of its
    middle (mean |Laplacian| over the central 60 % of its box) is under half that of the
    same pixels undistorted from the raw render (measured on the 60 s demo: 0.08-0.24
    blurred, 1.03 for the one face left as it is)."""
    from and_dataset import read_ingested
    from and_dataset.run.face_recall import stored_map, synthetic_faces

    ing = read_ingested(out / "work" / "demo_walk")
    sheet = cv2.imread(str(out / "contact_sheet.png"))
    frames = [cv2.cvtColor(ing.image(i), cv2.COLOR_RGB2BGR) for i in range(len(ing))]
    thumbs = [cv2.resize(f, (200, 200), interpolation=cv2.INTER_AREA)[60:] for f in frames]
    shown = set()
    for r in range(4):
        for c in range(6):
            y, x = 4 + r * 204, 4 + c * 204
            tile = sheet[y + 60 : y + 200, x : x + 200].astype(np.float32)
            if tile.max() <= 24:  # an empty tile (the sheet's background)
                continue
            err = [np.abs(tile - t).mean() for t in thumbs]
            assert min(err) < 1.0, min(err)  # the PNG holds the tile exactly
            shown.add(int(ing.frame_index[int(np.argmin(err))]))
    umap = stored_map(ing.path)
    position = {int(f): i for i, f in enumerate(ing.frame_index)}

    def detail(image, box):
        (x0, y0), (x1, y1) = np.asarray(box[:2]), np.asarray(box[2:])
        mid, half = (np.array([x0, y0]) + [x1, y1]) / 2, 0.3 * np.array([x1 - x0, y1 - y0])
        (u0, v0), (u1, v1) = np.round(mid - half).astype(int), np.round(mid + half).astype(int)
        grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY).astype(np.float32)
        return float(np.abs(cv2.Laplacian(grey, cv2.CV_32F)[v0:v1, u0:u1]).mean())

    out_faces = {}
    for face in synthetic_faces(out / "recordings" / "demo_walk", ing.path, shown):
        if not face.counted:
            continue
        raw = cv2.imread(
            str(out / "recordings" / "demo_walk" / "rgb" / f"{face.frame_index:06d}.jpg")
        )
        plain = umap.apply(raw)
        stored = frames[position[face.frame_index]]
        blurred = detail(stored, face.box) < 0.5 * detail(plain, face.box)
        out_faces[(face.frame_index, face.person_id)] = blurred
    return out_faces


def test_demo_face_threshold_finds_every_face_of_the_first_10_s(tmp_path):
    """``--face-threshold 0.05``: the faces of the first 10 s are all found at that
    threshold, the one at yaw 83 degrees too, which the default 0.2 may miss
    (test_demo_finds_the_faces_it_shows), and every blur record says the threshold it ran
    at (measured on 2026-12-24: 8 of 8 at 0.05, bench/demo_recall.py has the whole walk)."""
    out = tmp_path / "demo"
    args = ["demo", "--out", str(out), "--duration", "10", "--quiet", "--face-threshold", "0.05"]
    r = CliRunner().invoke(main, args)
    assert r.exit_code == 0, r.stderr
    m = re.search(r"blur: faces found (\d+) of (\d+) visible >= 16 px wide", r.stdout)
    assert m, r.stdout
    assert int(m.group(2)) >= 6 and m.group(1) == m.group(2)
    assert "face score threshold 0.05" in r.stdout
    records = read_blur_records(out / "work" / "demo_walk")
    assert records and {rec.thresholds["face"] for rec in records.values()} == {0.05}


def test_demo_precision_is_the_one_the_blur_ran_and_printed(tmp_path):
    """``demo --precision f32`` runs CenterFace in float32 on any CPU: the blur summary
    records it and the recall line names it (the recall lines differ by precision)."""
    import json

    from and_dataset.blur.records import summary_path

    out = tmp_path / "demo"
    args = ["demo", "--out", str(out), "--duration", "5", "--quiet", "--precision", "f32"]
    r = CliRunner().invoke(main, args)
    assert r.exit_code == 0, r.stderr
    summary = json.loads(summary_path(out / "work" / "demo_walk").read_text())
    runtime = summary["this_run"]["detector"]["runtime"]
    assert runtime.startswith("openvino ") and runtime.endswith(" cpu f32")
    assert f"face score threshold 0.2 ({runtime})" in r.stdout


def test_demo_refuses_a_face_threshold_outside_0_1(tmp_path):
    r = CliRunner().invoke(main, ["demo", "--out", str(tmp_path / "d"), "--face-threshold", "0"])
    assert r.exit_code == 2 and "--face-threshold" in r.output and "0<x<=1" in r.output
    assert not (tmp_path / "d").exists()


def test_demo_no_zoom_check_blurs_no_more_than_one_pass_finds(tmp_path):
    """``demo --no-zoom-check``: the blur summary names no zoom check, and it blurs at
    most the boxes of the default demo of the same walk, which names the check's settings
    (the check only adds the doubtful faces it finds again enlarged)."""
    import json

    from and_dataset.blur.records import summary_path
    from and_dataset.blur.zoom_check import ZoomCheck

    boxes = {}
    for flag in ("--zoom-check", "--no-zoom-check"):
        out = tmp_path / flag
        args = ["demo", "--out", str(out), "--duration", "10", "--quiet", flag]
        r = CliRunner().invoke(main, args)
        assert r.exit_code == 0, r.stderr
        summary = json.loads(summary_path(out / "work" / "demo_walk").read_text())
        want = ZoomCheck().describe() if flag == "--zoom-check" else None
        assert summary["this_run"]["detector"]["zoom_check"] == want
        boxes[flag] = {
            i: rec.n_boxes for i, rec in read_blur_records(out / "work" / "demo_walk").items()
        }
    assert all(boxes["--no-zoom-check"][i] <= n for i, n in boxes["--zoom-check"].items())
    r = CliRunner().invoke(
        main, ["ingest", "--folder", str(tmp_path), "--out", str(tmp_path / "w"), "--no-zoom-check"]
    )
    assert r.exit_code != 0 and "--no-zoom-check needs --blur" in r.output
