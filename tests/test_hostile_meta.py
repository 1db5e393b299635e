"""Damaged or planted meta/ and schema files of a dataset: ``export --format hub`` never
copies a link's target (or a FIFO) into the export meant for upload and refuses damaged
fields in one line, leaving no export; ``validate`` reports each as a failed files check
naming the file and the field; the reader refuses them where it reads them."""

from __future__ import annotations

import json
import os
import shutil
import signal
from pathlib import Path

import pytest
from click.testing import CliRunner

from and_cli.build import main
from and_dataset.core.errors import InputError
from and_dataset.shards.reader import AndDataset
from and_dataset.shards.validate import validate_dataset

SCHEMA = "schemas/and_shard.v1.json"


@pytest.fixture
def ds(synthetic_dataset, tmp_path) -> Path:
    out = tmp_path / "ds"
    shutil.copytree(synthetic_dataset, out)
    return out


@pytest.fixture(autouse=True)
def _no_hang():
    """A FIFO opened for reading blocks until a writer comes: fail instead of hanging."""

    def stop(*_):
        raise TimeoutError("blocked (a FIFO was opened)")

    old = signal.signal(signal.SIGALRM, stop)
    signal.alarm(120)
    yield
    signal.alarm(0)
    signal.signal(signal.SIGALRM, old)


def _edit(path: Path, change) -> None:
    data = json.loads(path.read_text())
    change(data)
    path.write_text(json.dumps(data))


def _export_refused(ds: Path, text: str) -> str:
    """Hub export of ``ds``: exit 1, one ``error: <file>: ...`` line holding ``text``, and
    nothing left where the export (or its build folder) would be."""
    out = ds.parent / "hub"
    r = CliRunner().invoke(
        main, ["export", str(ds), "--format", "hub", "--out", str(out), "--quiet"]
    )
    assert r.exit_code == 1, r.output
    lines = r.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and text in lines[0], r.output
    assert "Traceback" not in r.output
    assert not out.exists() and not (ds.parent / ".hub.partial").exists()
    return lines[0]


def _validate_fails(ds: Path, text: str) -> None:
    report = validate_dataset(ds)
    assert report.failed_class == "files", (report.failed_class, report.problems)
    assert any(text in p for p in report.problems), report.problems
    r = CliRunner().invoke(main, ["validate", str(ds)])
    assert r.exit_code == 1 and text in r.output and "Traceback" not in r.output, r.output


@pytest.mark.parametrize("rel", ["meta/stats.json", "meta/recordings.json", SCHEMA])
def test_a_symlink_out_of_the_dataset_is_never_copied_into_the_export(ds, tmp_path, rel):
    outside = tmp_path / "outside.json"
    shutil.copyfile(ds / rel, outside)  # a valid file: only the link gives it away
    (ds / rel).unlink()
    (ds / rel).symlink_to(outside)
    line = _export_refused(ds, "is a symlink (to ")
    assert line.startswith(f"error: {ds / rel}: ")
    _validate_fails(ds, f"{rel}: is a symlink")


def test_a_linked_meta_folder_leading_out_is_refused(ds, tmp_path):
    shutil.move(ds / "meta", tmp_path / "elsewhere")
    (ds / "meta").symlink_to(tmp_path / "elsewhere")
    _export_refused(ds, f"leads outside {ds}")  # as the dataset opens: another dataset's meta


@pytest.mark.parametrize("rel", ["meta/recordings.json", "meta/stats.json", SCHEMA])
def test_a_fifo_among_the_meta_files_is_refused_without_waiting(ds, rel):
    (ds / rel).unlink()
    os.mkfifo(ds / rel)
    _export_refused(ds, "is not a regular file")
    _validate_fails(ds, f"{rel}: is not a regular file")


def test_a_fifo_in_place_of_a_shard_is_refused_by_the_export(ds):
    shard = ds / json.loads((ds / "meta/shards.json").read_text())[0]["file"]
    shard.unlink()
    os.mkfifo(shard)
    _export_refused(ds, "is not a regular file")


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        (None, "not valid JSON (Extra data"),  # the file with '"x"' appended
        ("[]", "has no object of tables; not an AND shard schema"),
        ('{"tables": {"clips": {"columns": [1]}}}', "tables.clips.columns[0] is 1, not a column"),
        ('{"tables": {"clips": {"columns": []}}}', "tables.clips has no split column"),
        ("[" * 100_000 + "]" * 100_000, "not valid JSON"),
    ],
)
def test_a_damaged_schema_file_is_one_line(ds, text, expected):
    path = ds / SCHEMA
    path.write_text(path.read_text() + '"x"\n' if text is None else text)
    line = _export_refused(ds, expected)
    assert line.startswith(f"error: {path}: ")
    _validate_fails(ds, f"{SCHEMA}: {expected}")


def _first(recs: dict) -> str:
    return sorted(recs)[0]


RECORDINGS = [
    (lambda d: d.__setitem__(_first(d), "x"), "is 'x', not an object"),
    (lambda d: d[_first(d)].__setitem__("fps", 0), ".fps is 0, not a frame rate"),
    (lambda d: d[_first(d)].__setitem__("fps", "x"), ".fps is 'x', not a frame rate"),
    (lambda d: d[_first(d)].__setitem__("fps", 1e308), ".fps is 1e+308, not a frame rate"),
    (lambda d: d[_first(d)].__setitem__("location", "../../etc"), "not a location name"),
    (lambda d: d[_first(d)].__setitem__("split", "holdout"), ".split is 'holdout', not one of"),
    (lambda d: d[_first(d)].__setitem__("clips", -3), ".clips is -3, not a count"),
    (lambda d: d.__setitem__("../x", d.pop(_first(d))), "recording name '../x' holds a path"),
]


@pytest.mark.parametrize(("change", "expected"), RECORDINGS)
def test_damaged_recordings_json(ds, change, expected):
    _edit(ds / "meta/recordings.json", change)
    _export_refused(ds, expected)
    _validate_fails(ds, "meta/recordings.json: ")
    _validate_fails(ds, expected)
    with pytest.raises(InputError, match="recordings.json: ") as err:
        _ = AndDataset(ds).recordings
    assert expected in str(err.value) and "\n" not in str(err.value)


def test_damaged_stats_json(ds):
    _edit(ds / "meta/stats.json", lambda d: d.__setitem__("all", "x"))
    expected = "all is 'x', not an object of field statistics"
    _export_refused(ds, expected)
    _validate_fails(ds, f"meta/stats.json: {expected}")
    with pytest.raises(InputError, match="not an object of field statistics"):
        AndDataset(ds).stats("train")


@pytest.mark.parametrize(
    ("change", "expected"),
    [
        (lambda d: d["clip"].__setitem__("step_s", -1), "clip.step_s is -1, not a time"),
        (lambda d: d["clip"].__setitem__("step_s", "x"), "clip.step_s is 'x', not a time"),
        (lambda d: d["clip"].__setitem__("span_s", 1e308), "clip.span_s is 1e+308, not a time"),
        (lambda d: d["depth"].__setitem__("unit_m", 0), "depth.unit_m is 0, not a length"),
        (lambda d: d["privacy"].__setitem__("blurred_frames", [1]), "privacy.blurred_frames"),
    ],
)
def test_damaged_info_json_fields(ds, change, expected):
    _edit(ds / "meta/info.json", change)
    _export_refused(ds, expected)
    _validate_fails(ds, f"meta/info.json: {expected}")


def test_the_intact_dataset_still_exports_and_validates(ds):
    assert validate_dataset(ds).ok
    out = ds.parent / "hub"
    r = CliRunner().invoke(
        main, ["export", str(ds), "--format", "hub", "--out", str(out), "--quiet"]
    )
    assert r.exit_code == 0, r.output
    for rel in ("meta/stats.json", SCHEMA):
        assert (out / rel).read_bytes() == (ds / rel).read_bytes()
        assert not (out / rel).is_symlink()


def test_fit_refuses_damaged_meta_before_training(ds):
    """``fit`` runs validate's files class first: a damaged recordings.json stops it."""
    from and_dataset.lookout.train.fit_start import check_checksums

    _edit(ds / "meta/recordings.json", lambda d: d[_first(d)].__setitem__("fps", 0))
    with pytest.raises(InputError, match=r"meta/recordings.json: .*\.fps is 0, not a frame rate"):
        check_checksums(ds)
