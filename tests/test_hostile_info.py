"""A damaged meta/info.json field (valid JSON of the wrong type or out of range):
``and-build info`` and ``info --json`` refuse it in one line naming meta/info.json and the
field (exit 1, no traceback), and ``and-build validate`` fails on every field ``info``
refuses."""

from __future__ import annotations

import copy
import json
import shutil
from pathlib import Path

import pytest
from click.testing import CliRunner

from and_cli.build import main
from and_dataset.shards.validate import validate_dataset

HOSTILE = ("x", None, [1], -1, 1e308)
SECTIONS = (
    "format",
    "schema_version",
    "schema_file",
    "intrinsics",
    "clip",
    "image",
    "coordinates",
    "counts",
    "depth",
    "privacy",
    "build",
    "tool",
)


@pytest.fixture
def ds(synthetic_dataset, tmp_path) -> Path:
    out = tmp_path / "ds"
    shutil.copytree(synthetic_dataset, out)
    return out


def _fields(obj, path=()):
    """Every field of ``obj`` as a key path, objects and the fields inside them."""
    if path:
        yield path
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _fields(v, (*path, k))


def _with(info: dict, path: tuple, value) -> dict:
    changed = copy.deepcopy(info)
    where = changed
    for k in path[:-1]:
        where = where[k]
    where[path[-1]] = value
    return changed


def _edit(ds: Path, change) -> None:
    path = ds / "meta/info.json"
    data = json.loads(path.read_text())
    change(data)
    path.write_text(json.dumps(data))


def _info_refuses(ds: Path, args=()) -> str:
    """``and-build info`` of ``ds``: exit 1 and one ``error:`` line naming its info.json."""
    r = CliRunner().invoke(main, ["info", str(ds), *args])
    assert r.exit_code == 1 and isinstance(r.exception, SystemExit), r.output
    lines = r.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"error: {ds}/meta/info.json: "), r.output
    return lines[0].removeprefix(f"error: {ds}/meta/info.json: ")


@pytest.mark.parametrize("section", SECTIONS)
def test_every_hostile_value_is_one_line_or_read(ds, section):
    """Each field under ``section`` (the section itself too) replaced by each hostile
    value: ``info`` / ``info --json`` either print the summary or refuse in one line naming
    meta/info.json; where they refuse, ``validate`` fails naming meta/info.json."""
    info_path = ds / "meta/info.json"
    base = json.loads(info_path.read_text())
    assert section in base
    refused = 0
    for path in _fields({section: base[section]}):
        for value in HOSTILE:
            info_path.write_text(json.dumps(_with(base, path, value)))
            codes = []
            for args in ((), ("--json",)):
                r = CliRunner().invoke(main, ["info", str(ds), *args])
                case = (".".join(path), value, args)
                assert r.exception is None or isinstance(r.exception, SystemExit), (case, r.output)
                codes.append(r.exit_code)
                if r.exit_code:
                    line = f"error: {ds}/meta/info.json: "
                    assert r.output.startswith(line) and r.output.count("\n") == 1, (case, r.output)
            if any(codes):
                refused += 1
                r = CliRunner().invoke(main, ["validate", str(ds)])
                assert r.exit_code == 1 and isinstance(r.exception, SystemExit), (case, r.output)
                assert "meta/info.json: " in r.output, (case, r.output)
    assert refused or section in ("schema_file", "intrinsics", "coordinates", "tool")


@pytest.mark.parametrize(
    ("change", "expected"),
    [
        (
            lambda d: d["clip"].__setitem__("step_s", "0.3"),
            "clip.step_s is '0.3', not a time in seconds (a number above 0 and at most 1e+06)",
        ),
        (lambda d: d["clip"].__setitem__("stride_s", None), "clip.stride_s is None, not a time"),
        (lambda d: d["clip"].__setitem__("span_s", [1]), "clip.span_s is [1], not a time"),
        (lambda d: d["depth"].__setitem__("frames", "x"), "depth.frames is 'x', not a count"),
        (lambda d: d.__setitem__("depth", "x"), "depth is 'x', not an object"),
        (lambda d: d.__setitem__("counts", "x"), "counts is 'x', not an object"),
        (lambda d: d["counts"].__setitem__("clips", [1]), "counts.clips is [1], not counts by"),
        (lambda d: d["counts"].pop("frames_stored"), "counts.frames_stored is missing; it must"),
        (
            lambda d: d["image"].__setitem__("encoding", 5),
            "image.encoding is 5, not 'jpeg' (the frames are JPEGs)",
        ),
        (lambda d: d["build"].__setitem__("split", None), "build.split is None, not an object"),
        (
            lambda d: d["privacy"].__setitem__("allow_unblurred", "no"),
            "privacy.allow_unblurred is 'no', not true or false",
        ),
    ],
)
def test_a_damaged_field_is_named_by_info_and_validate(ds, change, expected):
    _edit(ds, change)
    for args in ((), ("--json",)):
        assert _info_refuses(ds, args).startswith(expected)
    report = validate_dataset(ds)
    assert report.failed_class == "files"
    assert any(p.startswith(f"meta/info.json: {expected}") for p in report.problems)
    r = CliRunner().invoke(main, ["validate", str(ds)])
    assert r.exit_code == 1 and f"meta/info.json: {expected}" in r.output, r.output


def test_a_recording_s_pose_source_that_is_not_text_is_one_line(ds):
    path = ds / "meta/recordings.json"
    recs = json.loads(path.read_text())
    name = sorted(recs)[0]
    recs[name]["poses"] = 5
    path.write_text(json.dumps(recs))
    r = CliRunner().invoke(main, ["info", str(ds)])
    assert r.exit_code == 1 and not isinstance(r.exception, AttributeError), r.output
    assert r.output == (
        f"error: {path}: {name}.poses is 5, not text (where its poses come from)\n"
    ), r.output
    assert any(f"{name}.poses is 5" in p for p in validate_dataset(ds).problems)


def test_the_intact_dataset_and_frame_count_clips_are_summarised(ds):
    r = CliRunner().invoke(main, ["info", str(ds), "--json"])
    assert r.exit_code == 0, r.output
    assert json.loads(r.output)["clip"]["step_s"] == 0.05
    assert validate_dataset(ds).ok

    def frame_counts(d):  # a dataset built before clip timing was in seconds
        for key in ("step_s", "stride_s", "span_s"):
            d["clip"].pop(key)
        d["clip"].update(dilation=6, stride=6)

    _edit(ds, frame_counts)
    r = CliRunner().invoke(main, ["info", str(ds)])
    assert r.exit_code == 0, r.output
    assert "past 1, future 1, dilation 6 frames, stride 6 frames" in r.output
    _edit(ds, lambda d: d["clip"].__setitem__("dilation", "x"))
    assert _info_refuses(ds) == "clip.dilation is 'x', not a count of frames above 0"


def test_info_help_says_validate_checks_the_shards():
    r = CliRunner().invoke(main, ["info", "--help"])
    assert r.exit_code == 0
    text = " ".join(r.output.split())
    assert "the shards are not opened or checked; `and-build validate` checks them" in text


def test_info_warns_of_a_shard_missing_or_of_another_size(ds):
    """``info`` opens no shard, but says when a listed file is gone or was rewritten."""
    files = json.loads((ds / "meta" / "shards.json").read_text())
    r = CliRunner().invoke(main, ["info", str(ds)])
    assert r.exit_code == 0 and "meta/shards.json lists" not in r.stderr
    shard = ds / files[0]["file"]
    shard.write_bytes(shard.read_bytes() + b"x")
    (ds / files[-1]["file"]).unlink()
    r = CliRunner().invoke(main, ["info", str(ds)])
    assert r.exit_code == 0, r.output
    size = files[0]["bytes"]
    assert r.stderr.strip().splitlines()[-1] == (
        f"warning: 2 of the {len(files)} files meta/shards.json lists are missing or changed "
        f"(first: {files[0]['file']} is {size + 1} bytes, meta/shards.json lists {size}); "
        "`and-build validate` checks them"
    )


def test_a_meta_folder_linked_to_another_dataset_is_refused(ds, synthetic_dataset, tmp_path):
    """Before, ``info`` (and every reader) summarised the other dataset, exit 0, while
    ``validate`` refused it."""
    other = shutil.copytree(synthetic_dataset, tmp_path / "other")
    shutil.rmtree(ds / "meta")
    (ds / "meta").symlink_to(other / "meta")
    for args in (["info", str(ds)], ["info", "--json", str(ds)], ["validate", str(ds)]):
        r = CliRunner().invoke(main, args)
        assert r.exit_code == 1 and "leads outside" in r.stderr, (args, r.output)
        assert r.stdout == "" or args[0] == "validate", (args, r.stdout)


def test_an_info_json_that_is_a_folder_is_named(ds):
    """Before: "not a complete AND dataset (no meta/info.json)", for a file that is there."""
    (ds / "meta" / "info.json").unlink()
    (ds / "meta" / "info.json").mkdir()
    for command in ("info", "validate"):
        r = CliRunner().invoke(main, [command, str(ds)])
        assert r.exit_code == 1, r.output
        assert f"{ds / 'meta' / 'info.json'}: is not a file: a damaged dataset" in r.output
