"""``and-build check``: is a recording fit for the dataset, before any frame is decoded?

Checks a VRS against its device generation's recording profile (Gen1, the paper's: RGB
20 fps at 1408 or 2880 px, two SLAM cameras, eye tracking and IMU, LookOut Sec. 3; Gen2,
projectaria-tools' recording profiles: RGB 5/10/30 fps at 2560x1920 or 2016x1512, four
SLAM cameras, two eye-tracking cameras, IMU), the stream health by Meta's own checker
(``projectaria-vrs-health-check``), and, where an MPS folder is given, its
``summary.json`` (every stage's status and warnings), how much of the RGB stream the
trajectory covers, the share of frames that get a valid pose, and ``graph_uid`` changes
(disjoint SLAM worlds). What the next stage reads is read as it reads it (check_reads.py):
every VRS record, every listed frame file (stat only), the point cloud and eye gaze.
A failed check makes ``run`` leave the recording out; a warning is printed only.
"""

from __future__ import annotations

import json
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from and_dataset.core.errors import AndError, InputError, printable
from and_dataset.core.native_log import capture_native_stderr
from and_dataset.ingest import check_reads

PROFILE_FPS = 20.0  # LookOut Sec. 3: "The cameras all operate at 20fps"
FPS_TOLERANCE = 0.05  # relative
SLAM_STREAMS = ("1201-1", "1201-2")
ET_STREAM = "211-1"
IMU_STREAMS = ("1202-1", "1202-2")
SUMMARY = "summary.json"


@dataclass(frozen=True)
class Profile:
    """The streams a recording of one Aria generation is expected to hold."""

    generation: str  # "Gen1" or "Gen2"
    rgb_fps: tuple[float, ...]
    rgb_sizes: tuple[tuple[int, int], ...]
    slam: tuple[str, ...]
    et: tuple[str, ...]
    imu: tuple[str, ...] = IMU_STREAMS

    @property
    def health_config(self) -> str:
        """Meta's health-check configuration for this generation."""
        return f"Aria{self.generation}_Default"


PROFILES = {
    "Gen1": Profile(
        "Gen1", (PROFILE_FPS,), ((1408, 1408), (2880, 2880)), SLAM_STREAMS, (ET_STREAM,)
    ),
    # projectaria-tools' Gen2 recording profiles (facebookresearch.github.io/projectaria_tools/
    # gen2/technical-specs): profile8 RGB 10 Hz 2560x1920, profile9 5 Hz 2560x1920,
    # profile10 30 Hz 2016x1512.
    "Gen2": Profile(
        "Gen2",
        (5.0, 10.0, 30.0),
        ((2016, 1512), (2560, 1920)),
        ("1201-1", "1201-2", "1201-3", "1201-4"),
        ("211-1", "211-2"),
    ),
}

OK, WARN, FAIL = "ok", "warn", "FAIL"


@dataclass(frozen=True)
class CheckConfig:
    """Thresholds below which a recording fails."""

    min_coverage: float = 0.5  # share of RGB frames inside the trajectory's time span
    min_valid_poses: float = 0.5  # share of RGB frames with a valid pose (ingest's rules)
    profile_fps: float = 0.0  # expected RGB rate; 0: the device generation's profile
    health: bool = True  # run Meta's VRS health check
    health_config: str = ""  # its configuration; "": Aria<Gen>_Default of the recording
    require_health: bool = False  # a failed health check fails the recording (run skips it)
    # read the point cloud as ingest does (off in run: its ingest reads it next, and a bad
    # cloud is that recording's error there; an hour's cloud takes minutes to read)
    read_points: bool = True

    def check(self) -> None:
        for name in ("min_coverage", "min_valid_poses"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise AndError(f"--{name.replace('_', '-')} must be in [0, 1], got {value}")


@dataclass(frozen=True)
class Finding:
    check: str
    result: str  # OK, WARN or FAIL
    detail: str


@dataclass(frozen=True)
class StreamRow:
    stream_id: str
    label: str
    samples: int
    rate_hz: float  # NaN below two samples


@dataclass
class RecordingReport:
    name: str
    inputs: list[Path]
    findings: list[Finding] = field(default_factory=list)
    streams: list[StreamRow] = field(default_factory=list)  # every stream of the VRS
    generation: str = ""

    def add(self, check: str, result: str, detail: str) -> None:
        self.findings.append(Finding(check, result, detail))

    @property
    def passed(self) -> bool:
        return all(f.result != FAIL for f in self.findings)

    @property
    def reasons(self) -> list[str]:
        """``check: detail`` of every failed check."""
        return [f"{f.check}: {f.detail}" for f in self.findings if f.result == FAIL]


def _rate_hz(t_ns: np.ndarray) -> float:
    """Samples per second from the median step; NaN below two samples or with no step
    (a burst of equal timestamps), with no numpy warning on short streams."""
    if len(t_ns) < 2:
        return float("nan")
    step = float(np.median(np.diff(t_ns)))
    return 1e9 / step if step > 0 else float("nan")


def _stream_rates(provider) -> dict[str, tuple[str, int, float]]:
    """``{stream id: (label, samples, rate in Hz)}`` of every stream of a VRS."""
    from projectaria_tools.core.sensor_data import TimeDomain

    out = {}
    for sid in provider.get_all_streams():
        with capture_native_stderr():  # reads the stream's records: a damaged one is logged
            t = provider.get_timestamps_ns(sid, TimeDomain.DEVICE_TIME)
        t = np.asarray(t, dtype=np.int64)
        out[str(sid)] = (provider.get_label_from_stream_id(sid), len(t), _rate_hz(t))
    return out


def _streams_detail(rates: dict, ids: tuple[str, ...]) -> str:
    return ", ".join(f"{i} {rates[i][0]} {rates[i][2]:.1f} Hz" for i in ids if i in rates)


def device_generation(provider) -> str:
    """ "Gen1" or "Gen2" from the VRS's device calibration (Gen1 when it does not say)."""
    calib = provider.get_device_calibration()
    version = str(calib.get_device_version()) if calib is not None else ""
    return "Gen2" if version.endswith("Gen2") else "Gen1"


def _fps_ok(fps: float, expected: tuple[float, ...]) -> bool:
    return any(abs(fps - f) <= FPS_TOLERANCE * f for f in expected)


def check_profile(report: RecordingReport, frames, cfg: CheckConfig) -> Profile:
    """The VRS streams against its generation's recording profile (warnings, not
    failures: MPS worked from what was recorded, and clip steps are times)."""
    generation = device_generation(frames.provider)
    return check_stream_table(report, _stream_rates(frames.provider), frames.size, generation, cfg)


def check_stream_table(
    report: RecordingReport,
    rates: dict[str, tuple[str, int, float]],
    rgb_size: tuple[int, int],
    generation: str,
    cfg: CheckConfig,
) -> Profile:
    """``check_profile`` on a stream table (``{stream id: (label, samples, Hz)}``) and the
    RGB frame size (width, height) of a recording of ``generation``."""
    profile = PROFILES[generation]
    report.generation = profile.generation
    report.streams = [StreamRow(i, *rates[i]) for i in sorted(rates, key=_stream_key)]
    _, n, fps = rates["214-1"]
    w, h = rgb_size
    expected = (cfg.profile_fps,) if cfg.profile_fps > 0 else profile.rgb_fps
    fps_text = "/".join(f"{f:g}" for f in expected)
    size_ok = (w, h) in profile.rgb_sizes
    detail = f"214-1 {w}x{h}, {n} frames at {fps:.1f} fps ("
    detail += "profile" if profile.generation == "Gen1" else f"{profile.generation} profile"
    detail += f" {fps_text} fps"
    if not size_ok:
        sizes = " or ".join(f"{a}x{b}" for a, b in profile.rgb_sizes)
        detail += f", {sizes}"
    report.add("rgb stream", OK if _fps_ok(fps, expected) and size_ok else WARN, detail + ")")
    for check, ids in (("slam cameras", profile.slam), ("imu", profile.imu)):
        missing = [i for i in ids if i not in rates]
        detail = _streams_detail(rates, ids)
        if missing:
            detail = f"{detail}; missing {', '.join(missing)}".strip("; ")
        report.add(check, WARN if missing else OK, detail)
    missing = [i for i in profile.et if i not in rates]
    if not missing:
        report.add("eye tracking", OK, _streams_detail(rates, profile.et))
    else:
        report.add("eye tracking", WARN, f"no {', '.join(missing)} stream (no eye gaze from MPS)")
    return profile


def _stream_key(sid: str) -> tuple[int, int]:
    type_id, _, instance = sid.partition("-")
    return (int(type_id), int(instance or 0))


def check_health(report: RecordingReport, vrs: Path, profile: Profile, cfg: CheckConfig) -> None:
    """Meta's VRS health check (``projectaria-vrs-health-check``): its verdict for the
    configuration and the checks that failed or warned, as one finding."""
    config = cfg.health_config or profile.health_config
    try:
        from projectaria_vrs_health_check import vrs_health_check
    except ImportError:
        report.add(
            "vrs health",
            FAIL if cfg.require_health else WARN,
            "projectaria-vrs-health-check is not installed (pip install "
            "projectaria-vrs-health-check)",
        )
        return
    with tempfile.TemporaryDirectory(prefix="and-health-") as tmp:
        out = Path(tmp) / "health.json"
        with capture_native_stderr() as log:
            vrs_health_check.run_vrs_health_check(
                path=str(vrs), json_compact_out_filename=str(out), disable_logging=True
            )
        results = json.loads(out.read_text()) if out.is_file() else None
    if not results:
        errors = log.lines("ERROR", "rror")
        why = errors[-1] if errors else "no result written"
        report.add("vrs health", FAIL if cfg.require_health else WARN, f"did not run ({why})")
        return
    if config not in results:
        raise InputError(
            f"VRS health configuration {config} does not apply to this recording "
            f"(its configurations: {', '.join(results)})",
            vrs,
        )
    result = results[config]
    verdict = str(result.get("final_result", "?"))
    details = result.get("failed_and_warn_checks_with_details") or {}

    def described(name: str) -> str:
        group, _, key = name.rpartition(".")
        d = details.get(group, {}).get(key)
        if not d:
            return name
        op = {"GE": ">=", "LE": "<=", "GT": ">", "LT": "<", "EQ": "=="}.get(d.get("check_type"))
        limit = d.get("fail_threshold", d.get("warn_threshold"))
        return f"{name} {d.get('value'):g} (needs {op} {limit:g})" if op else name

    parts = [f"{config}: {verdict}"]
    if result.get("failed_checks"):
        parts.append("failed " + ", ".join(described(c) for c in result["failed_checks"]))
    if result.get("warn_checks"):
        parts.append("warned " + ", ".join(described(c) for c in result["warn_checks"]))
    if verdict == "pass":
        outcome = WARN if result.get("warn_checks") else OK
    else:
        outcome = FAIL if cfg.require_health else WARN
    report.add("vrs health", outcome, "; ".join(parts))


def find_summary(mps_root: Path) -> Path | None:
    """MPS ``summary.json`` in ``slam/``, ``trajectory/`` or the folder itself."""
    for sub in ("slam", "trajectory", ""):
        path = Path(mps_root) / sub / SUMMARY if sub else Path(mps_root) / SUMMARY
        if path.is_file():
            return path
    return None


def check_summary(report: RecordingReport, mps_root: Path) -> None:
    """Every MPS stage in ``summary.json`` reports SUCCESS; its warnings are listed."""
    path = find_summary(mps_root)
    if path is None:
        report.add("mps summary", WARN, f"no {SUMMARY} in slam/, trajectory/ or the folder")
        return
    try:
        summary = json.loads(path.read_text())
        stages = {k: v for k, v in summary.items() if isinstance(v, dict) and "status" in v}
    except (OSError, ValueError, AttributeError) as exc:
        report.add("mps summary", FAIL, f"{path}: not readable JSON ({exc})")
        return
    if not stages:
        report.add("mps summary", FAIL, f"{path}: no stage with a status")
        return
    failed = [f"{k} {v['status']}" for k, v in stages.items() if v["status"] != "SUCCESS"]
    errors = [str(e) for v in stages.values() for e in v.get("errors") or []]
    warnings = [f"{k}: {w}" for k, v in stages.items() for w in v.get("warnings") or []]
    if failed:
        detail = ", ".join(failed) + (f" ({'; '.join(errors)})" if errors else "")
        report.add("mps summary", FAIL, detail)
    else:
        report.add("mps summary", OK, f"{len(stages)} stages SUCCESS")
    if warnings:
        report.add("mps warnings", WARN, "; ".join(warnings))


def check_trajectory(report: RecordingReport, traj, t_ns: np.ndarray, cfg: CheckConfig) -> None:
    """Coverage of the RGB frames (times ``t_ns``) by the trajectory, valid poses, graphs."""
    from and_dataset.ingest.recording import IngestConfig, frame_poses

    inside = (t_ns >= traj.t_ns[0]) & (t_ns <= traj.t_ns[-1])
    span = f"trajectory {traj.t_ns[0] / 1e9:.3f}-{traj.t_ns[-1] / 1e9:.3f} s"
    frames = f"RGB {t_ns[0] / 1e9:.3f}-{t_ns[-1] / 1e9:.3f} s"
    coverage = float(inside.mean())
    report.add(
        "coverage",
        OK if coverage >= cfg.min_coverage else FAIL,
        f"{100 * coverage:.1f} % of {len(t_ns)} RGB frames inside the trajectory "
        f"({span}, {frames}; at least {100 * cfg.min_coverage:g} %)",
    )
    valid = frame_poses(traj, t_ns, np.eye(4), IngestConfig()).pose_valid
    share = float(valid.mean())
    report.add(
        "valid poses",
        OK if share >= cfg.min_valid_poses else FAIL,
        f"{100 * share:.1f} % of RGB frames ({int(valid.sum())} of {len(valid)}; "
        f"at least {100 * cfg.min_valid_poses:g} %)",
    )
    if traj.graph_changes:
        report.add(
            "graph_uid",
            WARN,
            f"{traj.graph_count} graphs, {traj.graph_changes} changes; kept {traj.graph_uid} "
            f"({len(traj.t_ns)} of {traj.rows_total} rows, the others are disjoint worlds)",
        )
    else:
        report.add("graph_uid", OK, f"one graph ({traj.graph_uid}), no change")


def _read(report: RecordingReport, check: str, read, *args) -> None:
    """A ``check_reads`` read as one finding: its detail, or the next stage's refusal."""
    try:
        detail = read(*args)
    except AndError as exc:
        report.add(check, FAIL, str(exc))
        return
    if detail is not None:
        report.add(check, OK, detail)


def check_entry(entry, cfg: CheckConfig | None = None) -> RecordingReport:
    """Every check for one manifest entry (the MPS checks only where it names an MPS
    folder); a problem that stops reading is one failure."""
    from and_dataset.sources import mps as mps_io
    from and_dataset.sources.folder import open_folder_frames
    from and_dataset.sources.vrs_mps import VrsFrames

    cfg = cfg or CheckConfig()
    inputs = [p for p in (entry.vrs, entry.mps, entry.folder) if p is not None]
    report = RecordingReport(entry.name, inputs)
    try:
        if entry.vrs is not None:
            frames, mps_root = VrsFrames(entry.vrs), entry.mps
            profile = check_profile(report, frames, cfg)
            _read(report, "vrs records", check_reads.vrs_records, entry.vrs)
            if cfg.health:
                check_health(report, entry.vrs, profile, cfg)
        else:
            frames, mps_root = open_folder_frames(entry.folder), entry.folder / "mps"
            report.add("rgb stream", OK, f"frame folder, {len(frames)} frames (no VRS profile)")
            _read(report, "frame files", check_reads.frame_files, frames)
        if mps_root is not None:
            check_summary(report, mps_root)
            files = mps_io.find_mps_files(mps_root)
            traj = mps_io.read_trajectory(files["trajectory"])
            check_trajectory(report, traj, frames.t_ns, cfg)
            if cfg.read_points:
                _read(
                    report, "point cloud", check_reads.point_cloud, files["points"], traj.graph_uid
                )
            _read(report, "eye gaze", check_reads.eye_gaze, files["eye_gaze"])
    except AndError as exc:
        report.add("readable", FAIL, str(exc))
    return report


def format_report(report: RecordingReport, streams: bool = False) -> str:
    """The report as a table, one line per check, and a verdict line; with ``streams``
    the VRS's stream table (id, label, samples, rate) first. Names, paths and details are
    printed escaped (``printable``): a newline in a file name cannot start a line."""
    width = max(len(f.check) for f in report.findings)
    gen = f", Aria {report.generation}" if report.generation else ""
    lines = [f"{report.name}  ({' + '.join(str(p) for p in report.inputs)}{gen})"]
    if streams and report.streams:
        label_w = max(len(s.label) for s in report.streams)
        lines.append("  streams:")
        for s in report.streams:
            rate = f"{s.rate_hz:8.1f} Hz" if np.isfinite(s.rate_hz) else "       - Hz"
            lines.append(f"    {s.stream_id:<7}  {s.label:<{label_w}}  {s.samples:7d}  {rate}")
    lines += [f"  {f.check:<{width}}  {f.result:<4}  {f.detail}" for f in report.findings]
    verdict = "pass" if report.passed else "FAIL (left out by run)"
    warns = sum(f.result == WARN for f in report.findings)
    lines.append(f"  => {verdict}" + (f", {warns} warning(s)" if warns else ""))
    return "\n".join(map(printable, lines))
