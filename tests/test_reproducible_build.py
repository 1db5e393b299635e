"""Two builds of the same recording with the same parameters give the same dataset, byte
for byte, ``meta/`` included (no creation or run time reaches what is hashed)."""

from __future__ import annotations

import json
import time

from click.testing import CliRunner

from and_cli.build import main
from and_dataset.synthetic import SynthOptions, synthesize


def _files(root):
    return {
        str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()
    }


def test_two_builds_of_the_same_inputs_are_byte_identical(tmp_path):
    opts = SynthOptions(seed=3, duration_s=6.0, image_size=64, frame_stride=6)
    rec = synthesize(tmp_path / "recs", opts, name="walk", progress=False).path
    for n in (1, 2):
        if n == 2:
            time.sleep(1.1)  # the second ingest's manifest has another creation time
        args = ["ingest", "--folder", str(rec), "--location", "plaza", "--out"]
        args += [str(tmp_path / f"work{n}"), "--width", "64", "--height", "64", "--focal", "30"]
        r = CliRunner().invoke(main, [*args, "--quiet"])
        assert r.exit_code == 0, r.output
        args = ["segment", str(tmp_path / f"work{n}"), "--out", str(tmp_path / f"ds{n}")]
        args += ["--past", "4", "--future", "4", "--allow-unblurred", "--quiet"]
        r = CliRunner().invoke(main, args)
        assert r.exit_code == 0, r.output
    m1, m2 = (json.loads((tmp_path / f"work{n}/walk/manifest.json").read_text()) for n in (1, 2))
    assert m1["created_utc"] != m2["created_utc"]  # the manifests themselves keep their times
    one, two = _files(tmp_path / "ds1"), _files(tmp_path / "ds2")
    assert "meta/recordings.json" in one and any(k.endswith(".frames.parquet") for k in one)
    assert one.keys() == two.keys()
    assert [k for k in one if one[k] != two[k]] == []
