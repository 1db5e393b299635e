"""Pictures a newcomer reads without the docs: the bird's-eye legend, captions that fit
narrow panels, and grid.png columns that line up."""

from __future__ import annotations

import json

import cv2
import numpy as np
from click.testing import CliRunner
from test_viz_predictions import _eval_parquet

from and_cli.train import main
from and_dataset.viz.pictures import TopView, legend, scale_bar


def _view(width_px: int) -> TopView:
    e1, e2, up = np.eye(3)
    return TopView(e1, e2, up, np.zeros(2), 0.1, width_px // 4, 40, 4)


def test_a_long_caption_on_a_narrow_panel_is_not_cut():
    """Before: the caption ran past the right edge of a 180 px panel. Now it is wrapped
    onto a strip below the map, whose pixels stay as they were."""
    canvas = np.zeros((160, 180, 3), np.uint8)
    canvas[:100] = 90  # "map" pixels above the bar
    out = scale_bar(canvas.copy(), _view(180), "past white, GT rings, prediction dots", 1.0)
    assert out.shape[0] > 160 and out.shape[1] == 180
    np.testing.assert_array_equal(out[:100], canvas[:100])
    ink = np.flatnonzero((out[160:] > 200).all(axis=2).any(axis=0))
    assert ink.size and ink.max() < 180 - 4  # nothing touches the right edge
    assert ink.max() - ink.min() > 120  # the whole caption is there


def test_the_legend_marks_each_colour_it_names():
    canvas = np.full((300, 600, 3), 16, np.uint8)
    entries = [((0, 200, 0), "start"), ((0, 0, 230), "end"), ((255, 255, 255), "camera path")]
    legend(canvas, entries)
    dots = canvas[:, 16]  # the key's dots are centred on column 16
    for colour, _ in entries:
        assert (dots == colour).all(axis=1).sum() >= 7, colour  # a dot ~11 px tall
    assert (canvas[:, 60:] == 255).all(axis=2).any()  # the words, in white


def test_grid_columns_line_up(train_dataset, tmp_path):
    path, _ = _eval_parquet(train_dataset, tmp_path)
    out = tmp_path / "viz"
    args = ["viz", "--data", str(train_dataset), "--split", "train", "--out", str(out)]
    args += ["--predictions", str(path), "--clips", "3", "--allow-unblurred", "--video", "none"]
    assert CliRunner().invoke(main, args).exit_code == 0
    info = json.loads((out / "viz.json").read_text())
    grid = cv2.imread(str(out / "grid.png"))
    bevs = [cv2.imread(str(out / c["bev"])) for c in info["clips"]]
    xs = []
    for c in (info["clips"][0], info["clips"][2]):  # the first column, rows 1 and 2
        frame = cv2.imread(str(out / c["frame"]))
        w = int(round(frame.shape[1] * 360 / frame.shape[0]))
        small = cv2.resize(frame, (w, 360), interpolation=cv2.INTER_AREA)
        score = cv2.matchTemplate(grid, small, cv2.TM_SQDIFF)
        _, _, best, _ = cv2.minMaxLoc(score)
        assert score[best[1], best[0]] < 1e-3  # found exactly
        xs.append(best[0])
    widths = {int(round(b.shape[1] * 360 / b.shape[0])) for b in bevs}
    assert xs[0] == xs[1], (xs, widths)
