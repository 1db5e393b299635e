"""``bench/backbone_choice.py`` chooses the results bench's backbone pretraining on training
streets only: its validation streets are two of the results bench's training streets, and
no street of the results bench's test family is in its data."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _choice():
    sys.path.insert(0, str(ROOT / "bench"))
    spec = importlib.util.spec_from_file_location(
        "bench_choice", ROOT / "bench" / "backbone_choice.py"
    )
    mod = importlib.util.module_from_spec(spec)
    sys.modules["bench_choice"] = mod
    spec.loader.exec_module(mod)
    return mod


def test_validation_streets_are_training_streets_and_no_test_street_is_built():
    mod = _choice()
    full, val = mod.results.FULL.data, mod.validation_data()
    train = {full.location_name(loc) for loc in full.locations[: -full.n_test]}
    built = [val.location_name(loc) for loc in val.locations]
    assert sorted(built) == sorted(train)  # the same eighteen streets, nothing else
    assert val.test_locations == ("street_44", "corners_50")
    assert not set(built) & set(full.test_locations)
    assert all(val.layout_of(loc) in (None, "corners") for loc in val.locations)
    # every street is built with the results bench's own options (walker, length, duration)
    assert (val.preset, val.duration_s, val.frame_px) == (
        full.preset,
        full.duration_s,
        full.frame_px,
    )


def test_the_chosen_pretraining_is_the_results_bench_s():
    mod = _choice()
    record = ROOT / "bench" / "experiments" / "backbone_choice" / "results.json"
    chosen = json.loads(record.read_text())
    options = next(
        r["pretrain_options"] for r in chosen["rows"] if r["candidate"] == chosen["chosen"]
    )
    assert tuple(options) == mod.results.FULL.pretrain
