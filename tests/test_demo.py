"""`and-build demo` end to end on a short synthetic walk."""

from __future__ import annotations

import cv2
import numpy as np
from click.testing import CliRunner

from and_cli.build import main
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
