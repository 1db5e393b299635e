"""`and-build run`: every stage for a recordings manifest; failures listed, others go on."""

from __future__ import annotations

import json

from click.testing import CliRunner

from and_cli.build import main
from and_dataset.shards.reader import AndDataset
from and_dataset.synthetic import SynthOptions, synthesize


def test_run_builds_a_dataset_and_reports_failures(tmp_path):
    for seed in (1, 2):
        synthesize(
            tmp_path / "recs",
            SynthOptions(seed=seed, duration_s=7.0, image_size=256, frame_stride=6),
            name=f"walk{seed}",
            progress=False,
        )
    manifest = tmp_path / "recordings.toml"
    manifest.write_text(
        '[[recording]]\nfolder = "recs/walk1"\nlocation = "plaza"\n\n'
        '[[recording]]\nfolder = "recs/walk2"\nlocation = "station"\n\n'
        '[[recording]]\nfolder = "recs/missing"\nlocation = "plaza"\n'
    )
    args = [
        "run",
        "--manifest",
        str(manifest),
        "--work",
        str(tmp_path / "work"),
        "--out",
        str(tmp_path / "ds"),
        "--test-locations",
        "station",
        "--frame-workers",
        "1",
        "--quiet",
    ]
    r = CliRunner().invoke(main, args)
    assert r.exit_code == 1
    assert "missing: " in r.stderr and "recording folder not found" in r.stderr
    ds = AndDataset(tmp_path / "ds")
    assert ds.info["counts"]["clips"] == {"train": 9, "test": 9}
    assert ds.info["privacy"]["unblurred_frames"] == 0
    # A rerun refuses to replace the dataset unless asked to, and then skips what is
    # complete in the work folder.
    info_before = (tmp_path / "ds" / "meta" / "info.json").read_bytes()
    r = CliRunner().invoke(main, args)
    assert r.exit_code == 1 and "use --overwrite" in r.stderr and r.stdout == ""
    assert (tmp_path / "ds" / "meta" / "info.json").read_bytes() == info_before
    r = CliRunner().invoke(main, [*args, "--overwrite"])
    assert "skipped   walk1" in r.stdout and "0 frames checked, 24 already blurred" in r.stdout


def test_run_after_a_kill_between_the_last_blurred_frame_and_the_blur_summary(tmp_path):
    """SIGKILL after blur replaced the last frame but before it wrote summary.json leaves
    every frame blurred and no summary (found by tests/test_crash_safety.py): the rerun
    writes the summary, from the log, and builds the dataset."""
    synthesize(
        tmp_path / "recs",
        SynthOptions(seed=1, duration_s=7.0, image_size=128, frame_stride=6),
        name="walk1",
        progress=False,
    )
    (tmp_path / "m.toml").write_text('[[recording]]\nfolder = "recs/walk1"\nlocation = "plaza"\n')
    args = ["run", "--manifest", str(tmp_path / "m.toml"), "--work", str(tmp_path / "work")]
    args += ["--out", str(tmp_path / "ds"), "--frame-workers", "1", "--quiet", "--separate-blur"]
    r = CliRunner().invoke(main, [*args, "--test-locations", "plaza"])
    assert r.exit_code == 0, r.output
    summary = tmp_path / "work" / "walk1" / "blur" / "summary.json"
    before = json.loads(summary.read_text())
    frames = {p.name: p.read_bytes() for p in (tmp_path / "work" / "walk1" / "frames").iterdir()}
    summary.unlink()
    r = CliRunner().invoke(main, [*args, "--test-locations", "plaza", "--overwrite"])
    assert r.exit_code == 0, r.output
    assert "blurred   walk1: 0 frames checked, 24 already blurred, " in r.stdout
    after = json.loads(summary.read_text())
    assert after["complete"] and after["frames_with_record"] == 24
    assert (after["boxes"], after["boxes_by_label"]) == (before["boxes"], before["boxes_by_label"])
    assert {
        p.name: p.read_bytes() for p in summary.parent.parent.joinpath("frames").iterdir()
    } == frames
    assert AndDataset(tmp_path / "ds").info["privacy"]["unblurred_frames"] == 0
