"""``and-build check``: is a recording fit for the dataset, before any frame is decoded?

Checks a VRS against the paper's recording profile (RGB, two SLAM cameras, eye tracking
and IMU on; cameras at 20 fps, LookOut Sec. 3), the MPS ``summary.json`` (every stage's
status and warnings), how much of the RGB stream the trajectory covers, the share of
frames that get a valid pose, and ``graph_uid`` changes (disjoint SLAM worlds).
A failed check makes ``run`` leave the recording out; a warning is printed only.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from and_dataset.errors import AndError, InputError

PROFILE_FPS = 20.0  # LookOut Sec. 3: "The cameras all operate at 20fps"
FPS_TOLERANCE = 0.05  # relative
SLAM_STREAMS = ("1201-1", "1201-2")
ET_STREAM = "211-1"
IMU_STREAMS = ("1202-1", "1202-2")
SUMMARY = "summary.json"

OK, WARN, FAIL = "ok", "warn", "FAIL"


@dataclass(frozen=True)
class CheckConfig:
    """Thresholds below which a recording fails."""

    min_coverage: float = 0.5  # share of RGB frames inside the trajectory's time span
    min_valid_poses: float = 0.5  # share of RGB frames with a valid pose (ingest's rules)
    profile_fps: float = PROFILE_FPS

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


@dataclass
class RecordingReport:
    name: str
    inputs: list[Path]
    findings: list[Finding] = field(default_factory=list)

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
    return float(1e9 / np.median(np.diff(t_ns))) if len(t_ns) > 1 else float("nan")


def _stream_rates(provider) -> dict[str, tuple[str, int, float]]:
    """``{stream id: (label, samples, rate in Hz)}`` of every stream of a VRS."""
    from projectaria_tools.core.sensor_data import TimeDomain

    out = {}
    for sid in provider.get_all_streams():
        t = np.asarray(provider.get_timestamps_ns(sid, TimeDomain.DEVICE_TIME), dtype=np.int64)
        out[str(sid)] = (provider.get_label_from_stream_id(sid), len(t), _rate_hz(t))
    return out


def _streams_detail(rates: dict, ids: tuple[str, ...]) -> str:
    return ", ".join(f"{i} {rates[i][0]} {rates[i][2]:.1f} Hz" for i in ids if i in rates)


def check_profile(report: RecordingReport, frames, cfg: CheckConfig) -> None:
    """The VRS streams against the paper's recording profile (warnings, not failures:
    MPS worked from what was recorded, and clip steps are times)."""
    rates = _stream_rates(frames.provider)
    _, n, fps = rates["214-1"]
    w, h = frames.size
    rate_ok = abs(fps - cfg.profile_fps) <= FPS_TOLERANCE * cfg.profile_fps
    report.add(
        "rgb stream",
        OK if rate_ok else WARN,
        f"214-1 {w}x{h}, {n} frames at {fps:.1f} fps (profile {cfg.profile_fps:g} fps)",
    )
    for check, ids in (("slam cameras", SLAM_STREAMS), ("imu", IMU_STREAMS)):
        missing = [i for i in ids if i not in rates]
        detail = _streams_detail(rates, ids)
        if missing:
            detail = f"{detail}; missing {', '.join(missing)}".strip("; ")
        report.add(check, WARN if missing else OK, detail)
    if ET_STREAM in rates:
        report.add("eye tracking", OK, _streams_detail(rates, (ET_STREAM,)))
    else:
        report.add("eye tracking", WARN, f"no {ET_STREAM} stream (no eye gaze from MPS)")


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
    from and_dataset.ingest import IngestConfig, frame_poses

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


def check_entry(entry, cfg: CheckConfig | None = None) -> RecordingReport:
    """Every check for one manifest entry; a problem that stops reading is one failure."""
    from and_dataset.sources import mps as mps_io
    from and_dataset.sources.folder import FolderFrames
    from and_dataset.sources.vrs_mps import VrsFrames

    cfg = cfg or CheckConfig()
    inputs = [p for p in (entry.vrs, entry.mps, entry.folder) if p is not None]
    report = RecordingReport(entry.name, inputs)
    try:
        if entry.vrs is not None:
            frames, mps_root = VrsFrames(entry.vrs), entry.mps
            check_profile(report, frames, cfg)
        else:
            if not entry.folder.is_dir():
                raise InputError("recording folder not found", entry.folder)
            frames, mps_root = FolderFrames(entry.folder / "rgb"), entry.folder / "mps"
            report.add("rgb stream", OK, f"frame folder, {len(frames)} frames (no VRS profile)")
        check_summary(report, mps_root)
        traj = mps_io.read_trajectory(mps_io.find_mps_files(mps_root)["trajectory"])
        check_trajectory(report, traj, frames.t_ns, cfg)
    except AndError as exc:
        report.add("readable", FAIL, str(exc))
    return report


def format_report(report: RecordingReport) -> str:
    """The report as a table, one line per check, and a verdict line."""
    width = max(len(f.check) for f in report.findings)
    lines = [f"{report.name}  ({' + '.join(str(p) for p in report.inputs)})"]
    lines += [f"  {f.check:<{width}}  {f.result:<4}  {f.detail}" for f in report.findings]
    verdict = "pass" if report.passed else "FAIL (left out by run)"
    warns = sum(f.result == WARN for f in report.findings)
    lines.append(f"  => {verdict}" + (f", {warns} warning(s)" if warns else ""))
    return "\n".join(lines)
