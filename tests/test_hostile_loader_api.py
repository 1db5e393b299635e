"""The loader's Python API under careless use: an error in a DataLoader worker reaches the
user as the worker's one-line message, ``SampleConfig`` refuses values it cannot use, and
clip indices, epochs and resume states are integers or a one-line error naming them."""

from __future__ import annotations

import hashlib
import json
import math
import shutil
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

torch = pytest.importorskip("torch")

from torch.utils.data import DataLoader  # noqa: E402

from and_cli.common import user_errors  # noqa: E402
from and_dataset.core.errors import AndError, InputError  # noqa: E402
from and_dataset.loader import ClipDataset, IterableClips, SampleConfig  # noqa: E402

CFG = SampleConfig(image_size=32)

# --- an error in a DataLoader worker -----------------------------------------------------


@pytest.fixture(scope="module")
def damaged(synthetic_dataset, tmp_path_factory) -> Path:
    """The synthetic dataset with the first JPEG of shard 0 cut in half; the manifest's
    sizes and sha256 follow the edit, so only decoding the frame finds it."""
    root = tmp_path_factory.mktemp("damaged") / "ds"
    shutil.copytree(synthetic_dataset, root)
    path = root / "shards" / "00000.frames.parquet"
    pf = pq.ParquetFile(path)
    table = pf.read()
    jpegs = table["jpeg"].to_pylist()
    jpegs[0] = jpegs[0][: len(jpegs[0]) // 2]
    field = table.schema.field("jpeg")
    column = pa.array(jpegs, field.type)
    table = table.set_column(table.schema.get_field_index("jpeg"), field, column)
    table = table.replace_schema_metadata(pf.schema_arrow.metadata)
    pq.write_table(table, path, row_group_size=pf.metadata.row_group(0).num_rows)
    entries = json.loads((root / "meta" / "shards.json").read_text())
    for e in entries:
        data = (root / e["file"]).read_bytes()
        e["bytes"], e["sha256"] = len(data), hashlib.sha256(data).hexdigest()
    (root / "meta" / "shards.json").write_text(json.dumps(entries))
    return root


@pytest.fixture(scope="module")
def worker_message(damaged) -> str:
    """The error the damaged frame gives when read in this process (no workers)."""
    clips = ClipDataset(damaged, config=CFG, allow_unblurred=True)
    with pytest.raises(InputError) as caught:
        clips[0]
    message = str(caught.value)
    shard = clips.index.ds.shards_by_number[0].frames
    assert message.startswith(f"{shard}: ") and "JPEG cannot be decoded" in message
    return message


def _read_all(root: Path, iterable: bool, context: str) -> None:
    if iterable:
        data = IterableClips(root, config=CFG, allow_unblurred=True, batch_size=4)
    else:
        data = ClipDataset(root, config=CFG, allow_unblurred=True)
    batches = iter(DataLoader(data, batch_size=4, num_workers=2, multiprocessing_context=context))
    try:
        for _ in batches:
            pass
    finally:
        # Stop the workers now: left to the garbage collector (the raised error's traceback
        # holds the iterator), torch's shutdown waits 5 s for each worker.
        batches._shutdown_workers()


@pytest.mark.parametrize("iterable", [False, True], ids=["ClipDataset", "IterableClips"])
def test_a_worker_error_is_the_workers_one_line(damaged, worker_message, iterable):
    with pytest.raises(InputError) as caught:
        _read_all(damaged, iterable, "fork")
    assert type(caught.value) is InputError
    assert str(caught.value) == worker_message
    # the worker's traceback stays with the exception, for a Python traceback only
    notes = caught.value.__notes__
    assert notes[0].startswith("Caught InputError in DataLoader worker process ")


@pytest.mark.slow  # spawned workers each import torch: about 10 s on two cores
def test_a_spawned_worker_error_is_the_workers_one_line(damaged, worker_message):
    with pytest.raises(InputError) as caught:
        _read_all(damaged, False, "spawn")
    assert type(caught.value) is InputError and str(caught.value) == worker_message


def test_a_worker_error_is_one_cli_line(damaged, worker_message, capsys):
    with pytest.raises(SystemExit) as stop:
        user_errors(lambda: _read_all(damaged, False, "fork"))()
    assert stop.value.code == 1
    assert capsys.readouterr().err == f"error: {worker_message}\n"


def test_other_messages_are_still_escaped():
    assert str(AndError("Caught you\nthere")) == "Caught you\\nthere"
    assert str(InputError("Caught x", "a\nb")) == "a\\nb: Caught x"


# --- SampleConfig values -----------------------------------------------------------------

SIZES = "must be an integer in 8..4096 (pixels)"
COUNTS = "must be an integer in 0..1000000 (points)"
POSITIVE = "must be a number in (0, 1000] m"


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("image_size", 20000, f"SampleConfig.image_size {SIZES}, got 20000"),
        ("image_size", 0, f"SampleConfig.image_size {SIZES}, got 0"),
        ("image_size", -5, f"SampleConfig.image_size {SIZES}, got -5"),
        ("image_size", 7.5, f"SampleConfig.image_size {SIZES}, got 7.5"),
        ("image_size", math.nan, f"SampleConfig.image_size {SIZES}, got nan"),
        ("image_size", True, f"SampleConfig.image_size {SIZES}, got True"),
        ("points", 10**9, f"SampleConfig.points {COUNTS}, got 1000000000"),
        ("points", -1, f"SampleConfig.points {COUNTS}, got -1"),
        ("points", 2.0, f"SampleConfig.points {COUNTS}, got 2.0"),
        ("points_radius_m", math.nan, f"SampleConfig.points_radius_m {POSITIVE}, got nan"),
        ("points_radius_m", 0.0, f"SampleConfig.points_radius_m {POSITIVE}, got 0.0"),
        ("points_radius_m", "8", f"SampleConfig.points_radius_m {POSITIVE}, got '8'"),
        ("gaze_depth_m", math.nan, f"SampleConfig.gaze_depth_m {POSITIVE}, got nan"),
        ("gaze_depth_m", -1.0, f"SampleConfig.gaze_depth_m {POSITIVE}, got -1.0"),
        ("gaze_depth_m", math.inf, f"SampleConfig.gaze_depth_m {POSITIVE}, got inf"),
        (
            "points_height_m",
            (2.0, -3.0),
            "SampleConfig.points_height_m must be (low, high) with low < high, got (2.0, -3.0)",
        ),
        (
            "points_height_m",
            (1.0,),
            "SampleConfig.points_height_m must be (low, high) in metres, got (1.0,)",
        ),
        (
            "points_height_m",
            (-3.0, math.nan),
            "SampleConfig.points_height_m must be a number in [-1000, 1000] m, got nan",
        ),
        ("normalize", "no", "SampleConfig.normalize must be True or False, got 'no'"),
        ("normalize", 1, "SampleConfig.normalize must be True or False, got 1"),
        ("gaze", "yes", "SampleConfig.gaze must be True or False, got 'yes'"),
    ],
)
def test_sample_config_refuses_what_it_cannot_use(field, value, message):
    with pytest.raises(AndError) as caught:  # the CLIs' one line
        SampleConfig(**{field: value})
    assert str(caught.value) == message
    assert isinstance(caught.value, ValueError)  # as dataclass value checks raise


def test_sample_config_of_every_caller_holds(synthetic_dataset):
    from and_dataset.lookout.model.config import ModelConfig
    from and_dataset.lookout.train.config import TrainConfig
    from and_dataset.lookout.train.data import sample_config

    assert SampleConfig() == SampleConfig(224, False, False, False, 1.0, 0, 8.0, (-3.0, 2.0))
    model = ModelConfig(backbone_path="random", occupancy=True)
    assert sample_config(model, TrainConfig()).points == 4096
    # numpy numbers and a list (as TOML gives) are taken as the plain values they hold
    cfg = SampleConfig(
        image_size=np.int64(32), normalize=np.bool_(True), points_height_m=[-3, 2], points=8
    )
    assert cfg.points_height_m == (-3.0, 2.0) and type(cfg.image_size) is int
    sample = ClipDataset(synthetic_dataset, config=cfg, allow_unblurred=True)[0]
    assert sample["images"].shape[-2:] == (32, 32) and sample["images"].dtype == torch.float32


# --- clip indices, epochs, resume states -------------------------------------------------


@pytest.fixture(scope="module")
def clips(synthetic_dataset) -> ClipDataset:
    return ClipDataset(synthetic_dataset, config=CFG, allow_unblurred=True)


def test_integer_indices_pick_the_clip(clips, synthetic_dataset):
    files = sorted((synthetic_dataset / "shards").glob("*.clips.parquet"))
    ids = [c for f in files for c in pq.read_table(f, columns=["clip_id"])["clip_id"].to_pylist()]
    assert len(clips) == len(ids) == 100
    assert clips[np.int64(3)]["clip_id"] == clips[3]["clip_id"] == clips.index.clip_id[3]
    assert clips[torch.tensor(2)]["clip_id"] == clips.index.clip_id[2]
    assert clips[-1]["clip_id"] == clips.index.clip_id[99]


@pytest.mark.parametrize(
    ("index", "error", "message"),
    [
        (1.5, TypeError, "clip index must be an integer, not float (1.5)"),
        ("3", TypeError, "clip index must be an integer, not str ('3')"),
        (True, TypeError, "clip index must be an integer, not bool (True)"),
        (np.float64(2.0), TypeError, "clip index must be an integer, not float64"),
        (
            slice(1, 3),
            TypeError,
            "clip index must be an integer, not a slice (slice(1, 3, None)): take a range "
            "of clips with torch.utils.data.Subset(dataset, range(...))",
        ),
        (100, IndexError, "clip index 100 is out of range: the dataset has 100 clips"),
        (-101, IndexError, "clip index -101 is out of range: the dataset has 100 clips"),
    ],
)
def test_other_indices_are_refused(clips, index, error, message):
    with pytest.raises(error) as caught:
        clips[index]
    assert str(caught.value).startswith(message)


@pytest.mark.parametrize("epoch", [-3, 2**70, 1.5, True, "1"])
def test_set_epoch_takes_an_epoch_number(synthetic_dataset, epoch):
    it = IterableClips(synthetic_dataset, config=CFG, allow_unblurred=True)
    with pytest.raises(AndError) as caught:
        it.set_epoch(epoch)
    assert str(caught.value) == f"epoch must be an integer in 0..2**63-1, got {epoch!r}"
    it.set_epoch(np.int64(4))
    assert it.epoch == 4


@pytest.mark.parametrize(
    ("key", "value", "message"),
    [
        ("epoch", math.nan, "loader state's epoch must be an integer in 0..2**63-1, got nan"),
        ("epoch", 1.5, "loader state's epoch must be an integer in 0..2**63-1, got 1.5"),
        ("epoch", -1, "loader state's epoch must be an integer in 0..2**63-1, got -1"),
        ("samples_done", 1.5, "loader state's samples_done must be an integer, got 1.5"),
        ("samples_done", math.nan, "loader state's samples_done must be an integer, got nan"),
    ],
)
def test_a_resume_state_holds_integers(synthetic_dataset, key, value, message):
    it = IterableClips(synthetic_dataset, config=CFG, allow_unblurred=True)
    state = it.state_dict()
    with pytest.raises(AndError) as caught:
        it.load_state_dict({**state, key: value})
    assert str(caught.value) == message
    it.load_state_dict({**state, "samples_done": 5})
    assert it.state_dict()["samples_done"] == 5


def test_the_trainers_loaders_stop_their_workers_when_a_worker_fails(damaged, worker_message):
    """ClipLoader (fit's train stream and validation batches) stops its workers as a
    worker's error comes up, not when the error's traceback is freed (torch then waits 5 s
    a worker, after the error line): here the error is still held, and no worker is left."""
    import multiprocessing

    from and_dataset.loader import ClipLoader
    from and_dataset.lookout.train.data import TrainStream

    data = ClipDataset(damaged, config=CFG, allow_unblurred=True)
    for batches in (
        lambda: TrainStream(data, 4, 0, 1, seed=0, workers=2),
        lambda: ClipLoader(data, batch_size=4, num_workers=2),  # its workers start at iter()
    ):
        with pytest.raises(InputError) as caught:
            for _ in batches():
                pass
        assert str(caught.value) == worker_message
        assert multiprocessing.active_children() == []
