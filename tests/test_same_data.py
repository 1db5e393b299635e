"""Outputs made for one dataset are not used on another whose recording has the same name:
an evaluation's predictions (``viz --predictions``), ``and-train people``'s annotations
(``eval --people depth-mask:``) and synthetic recordings (``--people synthetic:``, the
oracle) are refused, naming both; the right ones are used as before."""

from __future__ import annotations

import json

import numpy as np
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner
from test_hostile_outputs import one_error
from test_people_stored_depth import MasksOnly

from and_cli.train import main
from and_dataset.clips.segment import SplitConfig
from and_dataset.ingest.recording import IngestConfig, ingest_recording
from and_dataset.lookout.evaluate.people_models import annotate_people
from and_dataset.shards.writer import SegmentConfig, build_dataset
from and_dataset.sources.folder import open_synthetic_recording
from and_dataset.synthetic import SynthOptions, synthesize


def _dataset(tmp, seed: int):
    """A dataset of one 7 s synthetic walk named "walk" (``seed`` picks the street)."""
    opts = SynthOptions(seed=seed, duration_s=7.0, image_size=48, frame_stride=6)
    rec = synthesize(tmp / "recs", opts, name="walk", progress=False).path
    ing = ingest_recording(
        open_synthetic_recording(rec, location="plaza"),
        tmp / "work",
        IngestConfig(width=48, height=48, focal=16.0, every_s=0.3),
        progress=False,
    )
    cfg = SegmentConfig(allow_unblurred=True, split=SplitConfig(test_locations=("plaza",)))
    build_dataset([ing.path], tmp / "ds", cfg, progress=False)
    return tmp


@pytest.fixture(scope="module")
def two(tmp_path_factory):
    """(a, b): two datasets, each of a recording "walk", of two streets; a's evaluation."""
    a = _dataset(tmp_path_factory.mktemp("same_a"), 1)
    b = _dataset(tmp_path_factory.mktemp("same_b"), 2)
    r = train("eval", a / "ds", "--methods", "const_vel", "--out", a / "ev", "--quiet")
    assert r.exit_code == 0, r.output
    return a, b


def train(*args):
    return CliRunner().invoke(main, [str(x) for x in args])


def test_predictions_record_the_recordings_they_were_made_from(two):
    a, _ = two
    recordings = json.loads((a / "ds" / "meta" / "recordings.json").read_text())
    sha = recordings["walk"]["ingest_sha256"]
    meta = pq.read_schema(a / "ev" / "predictions" / "const_vel.parquet").metadata
    assert json.loads(meta[b"and.recordings"]) == {"walk": sha}
    assert json.loads((a / "ev" / "results.json").read_text())["recordings"] == {"walk": sha}


def test_viz_refuses_predictions_of_another_dataset(two, tmp_path):
    a, b = two
    preds = a / "ev" / "predictions" / "const_vel.parquet"
    args = ["viz", "--predictions", preds, "--clips", "1", "--video", "none"]
    args += ["--allow-unblurred", "--quiet", "--out"]
    r = train(*args[:1], b / "ds", *args[1:], tmp_path / "viz")
    one_error(r, f"{preds}: its predictions were made from recording 'walk' of {a / 'ds'}")
    assert f"not from the one of {b / 'ds'}" in r.output and not (tmp_path / "viz").exists()
    r = train(*args[:1], a / "ds", *args[1:], tmp_path / "viz")
    assert r.exit_code == 0, r.output


def test_eval_refuses_people_annotations_of_another_dataset(two, tmp_path):
    a, b = two
    people = tmp_path / "people"
    annotate_people(a / "ds", MasksOnly(), people, allow_unblurred=True, progress=False)
    args = ["--methods", "const_vel", "--people", f"depth-mask:{people}", "--quiet", "--out"]
    r = train("eval", b / "ds", *args, tmp_path / "ev")
    one_error(r, f"{people / 'people.json'}: its people annotations were made from recording")
    assert not (tmp_path / "ev").exists()
    r = train("eval", a / "ds", *args, tmp_path / "ev")
    assert r.exit_code == 0, r.output


@pytest.mark.parametrize("methods", ["const_vel", "oracle"])
def test_eval_refuses_synthetic_recordings_of_another_street(two, tmp_path, methods):
    a, b = two
    said = f"{a / 'recs' / 'walk'}: is not the synthetic recording 'walk' of {b / 'ds'}"
    r = train("eval", b / "ds", "--methods", methods, "--people", f"synthetic:{a / 'recs'}",
              "--quiet", "--out", tmp_path / "ev")  # fmt: skip
    one_error(r, said, "give the recordings this dataset was made from")
    r = train("eval", b / "ds", "--methods", methods, "--people", f"synthetic:{b / 'recs'}",
              "--quiet", "--out", tmp_path / "ev")  # fmt: skip
    assert r.exit_code == 0, r.output
    res = json.loads((tmp_path / "ev" / "results.json").read_text())
    assert np.isfinite(res["methods"][methods]["Col_dyn_avg"])
