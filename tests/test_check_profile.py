"""``check``'s Gen2 recording profile: projectaria-tools' own RGB profiles (profile8 10 Hz
2560x1920, profile9 5 Hz 2560x1920, profile10 30 Hz 2016x1512; the Gen2 technical
specifications at facebookresearch.github.io/projectaria_tools/gen2/technical-specs) give
``ok``, other sizes and rates a warning; on a stream table and on the real Gen2 fixture."""

from __future__ import annotations

import pytest
from click.testing import CliRunner

from and_cli.build import main
from and_dataset.ingest.check import (
    OK,
    WARN,
    CheckConfig,
    RecordingReport,
    check_stream_table,
    format_report,
)
from conftest import ARIA, _require

# The stream table of the real Gen2 fixture (gen2_unit.vrs: label, samples, Hz), less the
# RGB stream, which each case sets.
GEN2_STREAMS = {
    "211-1": ("camera-et-left", 2, 5.0),
    "211-2": ("camera-et-right", 2, 5.0),
    "231-1": ("mic", 15, 50.0),
    "247-1": ("baro0", 15, 49.7),
    "281-2": ("gps", 0, float("nan")),
    "371-2": ("vio", 3, 10.0),
    "1201-1": ("slam-front-left", 9, 30.0),
    "1201-2": ("slam-front-right", 9, 30.0),
    "1201-3": ("slam-side-left", 9, 30.0),
    "1201-4": ("slam-side-right", 9, 30.0),
    "1202-1": ("imu-left", 239, 798.9),
    "1202-2": ("imu-right", 238, 792.7),
    "1203-1": ("mag0", 30, 100.4),
}


def _rgb_finding(size, fps, generation="Gen2", streams=GEN2_STREAMS, cfg=None):
    rates = {**streams, "214-1": ("camera-rgb", 100, fps)}
    report = RecordingReport("rec", [])
    check_stream_table(report, rates, size, generation, cfg or CheckConfig())
    return report, next(f for f in report.findings if f.check == "rgb stream")


@pytest.mark.parametrize(
    "size, fps",
    [
        ((2560, 1920), 10.0),  # profile8 (the EgoBlur repository's Gen2 recording)
        ((2560, 1920), 5.0),  # profile9
        ((2016, 1512), 30.0),  # profile10
        ((2016, 1512), 10.04),  # the unit-test fixture: 2016x1512 at 10 Hz
        ((2560, 1920), 10.4),  # within the 5 % rate tolerance
    ],
)
def test_gen2_profiles_check_ok(size, fps):
    report, rgb = _rgb_finding(size, fps)
    assert rgb.result == OK, rgb.detail
    assert rgb.detail.startswith(f"214-1 {size[0]}x{size[1]}, 100 frames at {fps:.1f} fps")
    assert "(Gen2 profile 5/10/30 fps)" in rgb.detail
    assert {f.check: f.result for f in report.findings} == {
        "rgb stream": OK,
        "slam cameras": OK,
        "imu": OK,
        "eye tracking": OK,
    }
    text = format_report(report, streams=True)
    assert "Aria Gen2" in text.splitlines()[0] and "=> pass" in text
    rows = [ln.split() for ln in text.splitlines() if ln.startswith("    ")]
    assert ["214-1", "camera-rgb", "100", f"{fps:.1f}", "Hz"] in rows
    assert len(rows) == len(GEN2_STREAMS) + 1


@pytest.mark.parametrize(
    "size, fps",
    [
        ((4032, 3024), 10.0),  # the sensor's calibrated size: no profile records it
        ((1408, 1408), 10.0),  # a Gen1 size
        ((2560, 1920), 20.0),  # no Gen2 profile records 20 Hz
        ((2016, 1512), 15.0),
    ],
)
def test_other_gen2_sizes_and_rates_warn(size, fps):
    _, rgb = _rgb_finding(size, fps)
    assert rgb.result == WARN
    sizes_named = "2016x1512 or 2560x1920" in rgb.detail
    assert sizes_named == (size not in ((2016, 1512), (2560, 1920)))


def test_gen1_profile_is_the_papers():
    gen1 = {
        "1201-1": ("camera-slam-left", 100, 10.0),
        "1201-2": ("camera-slam-right", 100, 10.0),
        "211-1": ("camera-et", 100, 10.0),
        "1202-1": ("imu-right", 1000, 1000.0),
        "1202-2": ("imu-left", 800, 800.0),
    }
    for size in ((1408, 1408), (2880, 2880)):
        _, rgb = _rgb_finding(size, 20.0, "Gen1", gen1)
        assert rgb.result == OK and rgb.detail.endswith("(profile 20 fps)")
    _, rgb = _rgb_finding((2560, 1920), 10.0, "Gen1", gen1)
    assert rgb.result == WARN and "1408x1408 or 2880x2880" in rgb.detail
    # --profile-fps replaces the generation's rates.
    _, rgb = _rgb_finding((2560, 1920), 15.0, cfg=CheckConfig(profile_fps=15.0))
    assert rgb.result == OK and "(Gen2 profile 15 fps)" in rgb.detail


def test_a_gen2_profile_missing_a_slam_camera_warns():
    streams = {k: v for k, v in GEN2_STREAMS.items() if k != "1201-4"}
    report, rgb = _rgb_finding((2560, 1920), 10.0, streams=streams)
    slam = next(f for f in report.findings if f.check == "slam cameras")
    assert rgb.result == OK and slam.result == WARN and slam.detail.endswith("missing 1201-4")


def test_check_the_gen2_fixture_end_to_end():
    vrs = _require(ARIA / "gen2" / "gen2_unit.vrs")
    r = CliRunner().invoke(main, ["check", str(vrs), "--no-health"])
    assert r.exit_code == 0, r.output
    rgb = next(ln for ln in r.stdout.splitlines() if ln.startswith("  rgb stream"))
    assert rgb.split()[2] == OK, rgb
    assert "214-1 2016x1512, 3 frames at 10.0 fps (Gen2 profile 5/10/30 fps)" in rgb
    assert "=> pass" in r.stdout and "warning" not in r.stdout.splitlines()[-1]


def _stated_profile(text: str, generation: str):
    """The RGB rates and sizes a text states for ``generation`` ("Gen2: RGB 5/10/30 fps at
    2016x1512 or 2560x1920"), whitespace and line wrapping aside."""
    import re

    m = re.search(
        rf"{generation}: RGB ([\d./]+) fps at (\d+x\d+(?: or \d+x\d+)*)", " ".join(text.split())
    )
    assert m, f"{generation}'s profile not stated"
    fps = tuple(float(f) for f in m.group(1).split("/"))
    sizes = tuple(tuple(int(n) for n in s.split("x")) for s in m.group(2).split(" or "))
    return fps, sizes


@pytest.mark.parametrize("generation", ["Gen1", "Gen2"])
def test_help_and_readme_state_the_checked_profile(generation):
    """`check --help` and the README's command table give the rates and sizes the check
    accepts (PROFILES; the cases above check those against projectaria-tools' profiles)."""
    from pathlib import Path

    from and_dataset.ingest.check import PROFILES

    profile = PROFILES[generation]
    expected = (profile.rgb_fps, profile.rgb_sizes)
    result = CliRunner().invoke(main, ["check", "--help"], terminal_width=80)
    assert result.exit_code == 0, result.output
    assert _stated_profile(result.output, generation) == expected
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    assert _stated_profile(readme, generation) == expected
