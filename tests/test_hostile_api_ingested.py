"""The researcher's Python API on damaged ingested recordings: ``image`` decodes strictly
(the pixels of a good frame unchanged), ``column`` names a column the recording lacks,
frame numbers and times must increase, the blur questions take a ``read_ingested``
recording, and ``and-train predict`` names the frame file or the frames.parquet row."""

from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner

from and_cli.train import main as train_main
from and_dataset.blur import frame_has_blur_record, read_blur_records, unblurred_frames
from and_dataset.blur.centerface import CenterFaceSpec
from and_dataset.blur.engine import Engine
from and_dataset.blur.recording import BlurConfig, blur_work
from and_dataset.core.errors import AndError, InputError
from and_dataset.ingest.ingested import read_ingested
from and_dataset.lookout.deploy.predictor import Frame, LookOutPredictor, frames_from_ingested
from and_dataset.lookout.model.network import build_model
from and_dataset.lookout.train.config import load
from and_dataset.lookout.train.fit import fit
from and_dataset.viz.pictures import contact_sheet, sheet_positions
from conftest import TINY

WALK = ("work1", "synth_seed1")  # a recording of the trainer tests' dataset (no eye gaze)

# What a user sees for each damage of a frame JPEG (the strict decoder's words).
DAMAGES = {
    "truncated": "JPEG cannot be decoded (image file is truncated)",
    "corrupt": "JPEG cannot be decoded (Corrupt JPEG data: premature end of data segment)",
    "empty": "not a JPEG (found unknown)",
}


@pytest.fixture()
def rec(train_dataset, tmp_path) -> Path:
    """A writable copy of one ingested recording."""
    out = tmp_path / "work" / WALK[1]
    shutil.copytree(train_dataset.parent.joinpath(*WALK), out)
    return out


@pytest.fixture(scope="module")
def tiny_run(train_dataset, tmp_path_factory) -> Path:
    train, model = load(None, TINY + ["train.steps=1", "train.val_split=''"])
    out = tmp_path_factory.mktemp("predict") / "run"
    fit(train_dataset, train, model, out, progress=False, say=lambda *_: None)
    return out


def _damage(path: Path, how: str) -> None:
    data = bytearray(path.read_bytes())
    if how == "truncated":
        data = data[: len(data) // 2]
    elif how == "corrupt":  # restart markers in the middle of the scan: a broken stream
        mid = (data.find(b"\xff\xda") + len(data)) // 2
        data[mid : mid + 8] = b"\xff\xd0\xff\xd3\x00\x00\xff\xd7"
    else:
        data = bytearray()
    path.write_bytes(bytes(data))


def _row(ing) -> int:
    """A posed stored frame that the contact sheet shows."""
    return next(int(i) for i in sheet_positions(len(ing))[1:] if ing.pose_valid[i])


def _set_column(rec: Path, column: str, values) -> None:
    t = pq.read_table(rec / "frames.parquet")
    i = t.column_names.index(column)
    t = t.set_column(i, t.schema.field(column), pa.array(values, t.schema.field(column).type))
    pq.write_table(t, rec / "frames.parquet")


def _one_error(r) -> str:
    assert r.exit_code == 1, (r.exit_code, r.output, r.exception)
    lines = [ln for ln in r.stderr.splitlines() if ln.startswith("error: ")]
    assert len(lines) == 1 and "Traceback" not in r.output + r.stderr, r.stderr
    return lines[0]


def test_image_gives_the_pixels_opencv_gave_for_every_good_frame(train_dataset):
    ing = read_ingested(train_dataset.parent.joinpath(*WALK))
    for i in range(len(ing)):
        bgr = cv2.imread(str(ing.image_path(i)), cv2.IMREAD_COLOR)
        got = ing.image(i)
        assert got.dtype == np.uint8 and got.shape == bgr.shape
        np.testing.assert_array_equal(got, cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))


@pytest.mark.parametrize("damage", sorted(DAMAGES))
def test_a_damaged_frame_is_refused_naming_its_file(rec, tmp_path, damage):
    """``image`` and its users: the contact sheet, the predictor's RGB and JPEG frames."""
    ing = read_ingested(rec)
    i = _row(ing)
    path = ing.image_path(i)
    _damage(path, damage)
    want = f"{path}: {DAMAGES[damage]}"
    with pytest.raises(InputError) as e:
        ing.image(i)
    assert str(e.value) == want
    with pytest.raises(InputError) as e:
        contact_sheet(ing, tmp_path / "sheet.png")
    assert str(e.value) == want and not (tmp_path / "sheet.png").exists()
    with pytest.raises(InputError) as e:
        list(frames_from_ingested(ing, jpeg=False))
    assert str(e.value) == want
    _, model_cfg = load(None, TINY)
    pred = LookOutPredictor(build_model(model_cfg), step_s=0.15)
    with pytest.raises(InputError) as e:
        list(pred.stream(frames_from_ingested(ing)))
    assert str(e.value) == want


def test_a_column_the_recording_lacks_is_one_line_naming_frames_parquet(rec):
    ing = read_ingested(rec)
    names = ing.column_names
    assert "gaze_valid" in names and "gaze_yaw" not in names  # no eye gaze
    assert not ing.column("gaze_valid").any()
    with pytest.raises(InputError) as e:
        ing.column("gaze_yaw")
    assert str(e.value) == (
        f"{rec / 'frames.parquet'}: has no column gaze_yaw (its columns: {', '.join(names)})"
    )


@pytest.mark.parametrize("column", ["t_ns", "frame_index"])
def test_frame_numbers_and_times_that_do_not_increase_are_refused(rec, column):
    values = pq.read_table(rec / "frames.parquet")[column].to_numpy().copy()
    values[5] = values[4]
    _set_column(rec, column, values)
    with pytest.raises(InputError) as e:
        len(read_ingested(rec))
    assert str(e.value) == (
        f"{rec / 'frames.parquet'}: row 5: {column} {values[5]} is not after row 4's "
        f"{values[4]}; frame numbers and times must increase"
    )


def test_blur_questions_take_the_ingested_recording(rec):
    with Engine(CenterFaceSpec(), workers=1) as engine:
        blur_work(rec, engine, BlurConfig(), progress=False)
    ing = read_ingested(rec)
    first, second = int(ing.frame_index[0]), int(ing.frame_index[1])
    shutil.copy(ing.image_path(1), ing.image_path(0))  # a new file: no longer blurred
    assert unblurred_frames(ing) == unblurred_frames(rec) == [first]
    assert unblurred_frames(ing, verify=False) == []
    assert not frame_has_blur_record(ing, first) and frame_has_blur_record(ing, second)
    assert frame_has_blur_record(ing, first, verify=False)
    records = read_blur_records(ing)
    assert records == read_blur_records(rec) and len(records) == len(ing)
    assert records[second].matches(ing) and not records[first].matches(ing)


def test_a_pushed_frame_names_its_source_in_errors():
    _, model_cfg = load(None, TINY)
    pred = LookOutPredictor(build_model(model_cfg), step_s=0.15)
    image = np.zeros((16, 16, 3), np.uint8)
    K = np.array([[10.0, 0, 7.5], [0, 10.0, 7.5], [0, 0, 1]])
    pred.add(Frame(1_000, image, K, np.eye(4), source="cam/000001.jpg"))
    with pytest.raises(AndError) as e:
        pred.add(Frame(1_000, image, K, np.eye(4), source="cam/000002.jpg"))
    assert str(e.value) == "cam/000002.jpg: frame times must increase: 1000 after 1000"
    jpeg = Frame(2_000, b"\xff\xd8 not much", K, np.eye(4), (16, 16), source="cam/3.jpg")
    with pytest.raises(InputError) as e:
        pred.add(jpeg)
    assert str(e.value).startswith("cam/3.jpg: JPEG cannot be decoded")


def test_predict_names_the_damaged_frame_file(rec, tiny_run, tmp_path):
    ing = read_ingested(rec)
    path = ing.image_path(_row(ing))
    _damage(path, "truncated")
    out = tmp_path / "pred.csv"
    r = CliRunner().invoke(train_main, ["predict", str(tiny_run), str(rec), "--out", str(out)])
    assert _one_error(r) == f"error: {path}: {DAMAGES['truncated']}"
    assert not out.exists()


def test_predict_names_the_frames_parquet_row_whose_time_repeats(rec, tiny_run, tmp_path):
    t = pq.read_table(rec / "frames.parquet")["t_ns"].to_numpy().copy()
    t[7] = t[6]
    _set_column(rec, "t_ns", t)
    out = tmp_path / "pred.csv"
    r = CliRunner().invoke(train_main, ["predict", str(tiny_run), str(rec), "--out", str(out)])
    assert _one_error(r) == (
        f"error: {rec / 'frames.parquet'}: row 7: t_ns {t[7]} is not after row 6's {t[6]}; "
        "frame numbers and times must increase"
    )
    assert not out.exists()
