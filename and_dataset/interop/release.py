"""The released Aria Navigation Dataset's folder layout, read and checked (docs/release.md).

Per session (``aria_navigation_blurred/<session>/``)::

    rgb_data/device_T_rgbcam.npy        4x4 camera-to-device extrinsic
    rgb_data/pix_T_rgbcam_ver_aa.npy    intrinsics of the stored frames, 3x3 or 4x4
    rgb_data/rgb_info.pkl               list of (frame_index, capture_timestamp_ns, ...)
    rgb_data/undistorted_aa/<N>_undistorted_<size>_<focal>.png            RGB frame
    rgb_data/undistorted_aa/<N>_undistorted_<size>_<focal>_depth_metric.npy  metres (optional)
    slam/closed_loop_trajectory.csv, semidense_points.csv.gz, ...         MPS
    xyz_world.npy                       filtered point cloud, world frame
    eye_gaze/general_eye_gaze.csv       MPS eye gaze (optional)

The layout comes from the release's README, not a specification: every assumption the
import makes is checked here, and a session that fails a check is refused in one line.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from and_dataset.core.checks import name_problem
from and_dataset.core.errors import InputError
from and_dataset.core.untrusted import contained, load_npy, present
from and_dataset.geometry.camera import TURN_NAMES, turn_R
from and_dataset.geometry.se3 import interpolate_poses
from and_dataset.ingest.ingested import MAX_WORLD_M
from and_dataset.interop.release_frames import (  # noqa: F401 (the layout, named here too)
    DEPTH_SUFFIX,
    FRAME_RE,
    FRAMES_DIR,
    UNBLURRED_FILE,
    _png_size,
    list_frames,
    read_rgb_info,
    read_unblurred,
)
from and_dataset.sources.mps import EYE_GAZE, TRAJECTORY, read_eye_gaze, read_trajectory
from and_dataset.sources.recording import EyeGaze, Trajectory

RGB_DIR = "rgb_data"
K_FILE = "rgb_data/pix_T_rgbcam_ver_aa.npy"
EXTRINSIC_FILE = "rgb_data/device_T_rgbcam.npy"
INFO_FILE = "rgb_data/rgb_info.pkl"
POINTS_FILE = "xyz_world.npy"
TRAJECTORY_FILE = f"slam/{TRAJECTORY}"
# Written by `and-build export --format lookout-release` only (the release has none): the
# central pupil frame in the device frame, where MPS eye gaze lives.
CPF_FILE = "rgb_data/device_T_cpf.npy"
OPTIONAL_FILES = {
    "open-loop trajectory": "slam/open_loop_trajectory.csv",
    "semidense observations": "slam/semidense_observations.csv.gz",
    "online calibration": "slam/online_calibration.jsonl",
}
RELEASE_FOCAL = 243.0  # the release's frames: 512 x 512 at f = 243 px (their file names)
# A session name ends in its recording date: Mainquad_jan10, SanmateoDT2_Jan12.
DATE_SUFFIX = re.compile(
    r"_(?:jan|feb|mar|apr|may|jun|jul|aug|sep|sept|oct|nov|dec)[a-z]*_?\d{1,2}(?:_\d+)?$",
    re.IGNORECASE,
)
# projectaria-tools get_transform_device_cpf() of Aria Gen1: the nominal (CAD) central pupil
# frame, the same in both Gen1 fixture calibrations; the release ships no CPF of its own.
GEN1_DEVICE_T_CPF = np.array(
    [
        [-0.031860137254, -0.998629532062, -0.041520950703, 0.004952958465],
        [0.793353401072, 0.000000001748, -0.608761349798, -0.049148368171],
        [0.607927061959, -0.052336007615, 0.792266135616, -0.049185461364],
        [0.0, 0.0, 0.0, 1.0],
    ]
)
FOCAL_RANGE = 1000.0  # focal lengths within [side / 1000, side * 1000] px
MIN_DOWN_COS = 0.5  # image-down within 60 degrees of gravity, on average over the walk


def location_of(session: str) -> str:
    """The location of a session: its name without the date suffix (``Mainquad_jan10`` ->
    ``Mainquad``); a name without one is its own location."""
    return DATE_SUFFIX.sub("", session) or session


def find_sessions(root: Path, hidden: list[Path] | None = None) -> list[Path]:
    """``root`` itself when it is one session (has ``rgb_data/``), else its session folders.
    A session folder whose name starts with ``.`` is left out, and appended to ``hidden``
    (the caller says so)."""
    root = Path(root)
    if not root.is_dir():
        why = "is a file, not a release folder" if root.exists() else "release folder not found"
        raise InputError(why, root)
    if (root / RGB_DIR).is_dir():
        return [root]
    try:
        children = sorted(root.iterdir())
    except OSError as exc:
        raise InputError(f"cannot list the release folder ({exc.strerror})", root) from exc
    # Each session is checked to stay inside ``root`` when it is read (check_session_path):
    # one symlinked session is refused on its own, the others are imported.
    found = [child for child in children if child.is_dir() and (child / RGB_DIR).is_dir()]
    sessions = [child for child in found if not child.name.startswith(".")]
    dotted = [child for child in found if child.name.startswith(".")]
    if hidden is not None:
        hidden.extend(dotted)
    if not sessions:
        names = ", ".join(d.name for d in dotted)
        also = f"; left out, as its name starts with '.': {names}" if dotted else ""
        raise InputError(
            f"no session here (a session folder holds {RGB_DIR}/ and slam/); give the "
            f"aria_navigation_blurred/ folder or one session folder{also}",
            root,
        )
    return sessions


def check_session_path(root: Path, session: Path) -> None:
    """Refuse a session folder of ``root`` that leads outside it (a symlink)."""
    if Path(session) != Path(root):
        contained(root, Path(session).name, root)


@dataclass(frozen=True)
class ReleaseFrame:
    frame_index: int
    t_ns: int
    png: Path
    depth: Path | None


@dataclass
class ReleaseSession:
    """One session of the release, read and checked (nothing written yet)."""

    name: str
    path: Path
    frames: list[ReleaseFrame]
    width: int
    height: int
    K: np.ndarray  # (3, 3) of the frames as stored in the release
    device_T_camera: np.ndarray  # (4, 4) camera-to-device
    device_T_cpf: np.ndarray  # (4, 4)
    cpf_source: str
    trajectory: Trajectory
    xyz_world: np.ndarray  # (M, 3)
    eye_gaze: EyeGaze | None
    input_files: dict[str, Path]
    notes: list[str] = field(default_factory=list)  # what was found and assumed, said once
    unblurred: frozenset[int] = frozenset()  # frames an AND export says have no blur record

    @property
    def t_ns(self) -> np.ndarray:
        return np.array([f.t_ns for f in self.frames], np.int64)

    @property
    def frame_index(self) -> np.ndarray:
        return np.array([f.frame_index for f in self.frames], np.int64)


def _file(session: Path, rel: str, fix: str) -> Path:
    path = contained(session, rel, session)
    if not present(session, rel, session):  # a FIFO or a folder there: named as what it is
        raise InputError(f"{rel} is missing; {fix}", session)
    return path


def read_intrinsics(path: Path) -> np.ndarray:
    """K (3, 3) from a 3x3 or 4x4 ``pix_T_rgbcam``: positive focals, no skew, last row
    ``0 0 1`` (and a 4x4's last row and column those of the identity)."""
    M = load_npy(path, ((3, 3), (4, 4))).astype(np.float64)
    if not np.isfinite(M).all():
        raise InputError("intrinsics hold NaN or inf", path)
    if M.shape == (4, 4) and not (np.allclose(M[3], [0, 0, 0, 1]) and np.allclose(M[:3, 3], 0)):
        raise InputError("4x4 intrinsics whose last row and column are not [0 0 0 1]", path)
    K = M[:3, :3]
    if not (K[0, 0] > 0 and K[1, 1] > 0 and abs(K[0, 1]) < 1e-9 and np.allclose(K[2], [0, 0, 1])):
        raise InputError(
            f"not pinhole intrinsics [[fx 0 cx] [0 fy cy] [0 0 1]]: {K.round(4).tolist()}", path
        )
    return K


def read_extrinsic(path: Path) -> np.ndarray:
    """``device_T_rgbcam`` (4, 4): a rigid transform (orthonormal rotation, det +1) whose
    translation stays within MAX_WORLD_M, the bound of an ingested recording's poses."""
    T = load_npy(path, ((4, 4),)).astype(np.float64)
    R = T[:3, :3]
    if not (
        np.isfinite(T).all()
        and np.allclose(T[3], [0, 0, 0, 1])
        and np.abs(R.T @ R - np.eye(3)).max() < 1e-5
        and abs(np.linalg.det(R) - 1) < 1e-5
    ):
        raise InputError("not a rigid 4x4 transform (rotation and translation)", path)
    if np.abs(T[:3, 3]).max() > MAX_WORLD_M:
        t = ", ".join(f"{v:g}" for v in T[:3, 3])
        raise InputError(f"translation ({t}) m lies beyond {MAX_WORLD_M:g} m", path)
    return T


def check_intrinsics(K: np.ndarray, width: int, height: int, named_focal: float, path) -> list:
    """Notes on K against the frame size and the file names; refuses a principal point
    outside the image."""
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    side = max(width, height)
    if not (side / FOCAL_RANGE <= min(fx, fy) and max(fx, fy) <= side * FOCAL_RANGE):
        raise InputError(
            f"focal length fx {fx:g}, fy {fy:g} px is outside {side / FOCAL_RANGE:g}.."
            f"{side * FOCAL_RANGE:g} px for {width}x{height} frames (a field of view between "
            "0.06 and 179.9 degrees)",
            path,
        )
    if not (0 <= cx <= width - 1 and 0 <= cy <= height - 1):
        raise InputError(
            f"principal point ({cx:g}, {cy:g}) lies outside the {width}x{height} frames", path
        )
    notes = []
    if abs(fx - RELEASE_FOCAL) > 0.5 or abs(fy - RELEASE_FOCAL) > 0.5:
        notes.append(f"focal length fx {fx:g}, fy {fy:g} px, not the release's {RELEASE_FOCAL:g}")
    if abs(fx - named_focal) > 0.5:
        notes.append(f"focal length {fx:g} px differs from the {named_focal:g} in the file names")
    if abs(cx - (width - 1) / 2) > 1 or abs(cy - (height - 1) / 2) > 1:
        notes.append(f"principal point ({cx:g}, {cy:g}) is off the {width}x{height} centre")
    return notes


def down_scores(
    traj: Trajectory, t_ns: np.ndarray, device_T_camera: np.ndarray
) -> dict[int, float]:
    """Per clockwise turn of the frames, the mean cosine between the turned image's down
    axis (+Y of its camera) and gravity, over the frame times inside the trajectory."""
    inside = (t_ns >= traj.t_ns[0]) & (t_ns <= traj.t_ns[-1])
    world_T_device, lo, _ = interpolate_poses(traj.t_ns, traj.world_T_device, t_ns[inside])
    R = world_T_device[:, :3, :3] @ device_T_camera[:3, :3]  # N, 3, 3
    g = traj.gravity_world[lo]
    g_hat = g / np.linalg.norm(g, axis=1, keepdims=True)
    return {
        deg: float(np.mean(np.einsum("nij,j,ni->n", R, turn_R(deg) @ [0.0, 1.0, 0.0], g_hat)))
        for deg in TURN_NAMES
    }


def check_orientation(scores: dict[int, float], turn: int | None, path: Path) -> list[str]:
    """Refuse frames whose image-down axis does not point down in the MPS world when a
    quarter turn would (unless ``turn`` says how to take them); notes otherwise."""
    best = max(scores, key=scores.get)

    def angle(deg: int) -> float:
        return float(np.degrees(np.arccos(np.clip(scores[deg], -1, 1))))

    if turn is None:
        if best != 0:
            raise InputError(
                f"the frames look turned: their image-down axis is {angle(0):.0f} degrees "
                f"from gravity on average over the trajectory, turned {TURN_NAMES[best]} it "
                f"is {angle(best):.0f}; pass --turn {best} to import them turned (or --turn 0 "
                "to keep them as they are)",
                path,
            )
        if scores[0] < MIN_DOWN_COS:
            raise InputError(
                f"the frames' image-down axis is {angle(0):.0f} degrees from gravity on "
                "average and no quarter turn fits better: check device_T_rgbcam.npy and the "
                "trajectory (or pass --turn 0 to import anyway)",
                path,
            )
        return []
    if turn != best:
        return [
            f"--turn {turn}: image-down {angle(turn):.0f} degrees from gravity, while turn "
            f"{best} would give {angle(best):.0f}"
        ]
    return []


def read_session(session: Path, turn: int | None = None) -> ReleaseSession:
    """Read one session folder and run every check on it (docs/release.md)."""
    session = Path(session)
    if (why := name_problem(session.name)) is not None:  # it names the imported recording
        raise InputError(f"session name {session.name!r} {why}", session)
    fix = "not a complete release session (docs/release.md lists the layout)"
    inputs = {
        "intrinsics": _file(session, K_FILE, fix),
        "extrinsic": _file(session, EXTRINSIC_FILE, fix),
        "rgb_info": _file(session, INFO_FILE, fix),
        "trajectory": _file(session, TRAJECTORY_FILE, fix),
        "points": _file(session, POINTS_FILE, fix),
    }
    notes = []
    entries, extra = read_rgb_info(inputs["rgb_info"])
    if extra:
        notes.append(f"rgb_info.pkl entries carry {extra} field(s) beyond (index, time): ignored")
    pngs, depths, (named_size, named_focal) = list_frames(session)
    listed = {i for i, _ in entries}
    missing = sorted(listed - set(pngs))
    if missing:
        name = f"{missing[0]}_undistorted_{named_size}_{named_focal:g}.png"
        raise InputError(
            f"{len(missing)} frame(s) listed in rgb_info.pkl have no PNG (first: {name}); "
            f"the session is incomplete: download it again",
            session / FRAMES_DIR,
        )
    unlisted = sorted(set(pngs) - listed)
    if unlisted:
        raise InputError(
            f"{len(unlisted)} PNG frame(s) are not in rgb_info.pkl (first: "
            f"{pngs[unlisted[0]].name}); their times are unknown: remove them or restore "
            "rgb_info.pkl",
            session / FRAMES_DIR,
        )
    K = read_intrinsics(inputs["intrinsics"])
    device_T_camera = read_extrinsic(inputs["extrinsic"])
    width, height = _png_size(pngs[entries[0][0]])
    notes += check_intrinsics(K, width, height, named_focal, inputs["intrinsics"])
    if width != named_size:
        notes.append(f"frames are {width}x{height}, their names say {named_size}")
    traj = read_trajectory(inputs["trajectory"])
    t_ns = np.array([t for _, t in entries], np.int64)
    inside = (t_ns >= traj.t_ns[0]) & (t_ns <= traj.t_ns[-1])
    if not inside.any():
        raise InputError(
            f"no frame time of rgb_info.pkl ({t_ns[0] / 1e9:.3f}-{t_ns[-1] / 1e9:.3f} s) lies "
            f"inside the trajectory ({traj.t_ns[0] / 1e9:.3f}-{traj.t_ns[-1] / 1e9:.3f} s); "
            "the timestamps must be device capture times in ns, as MPS tracking time",
            inputs["rgb_info"],
        )
    if not inside.all():
        notes.append(
            f"{int((~inside).sum())} of {len(t_ns)} frames lie outside the trajectory "
            "(stored with pose_valid false)"
        )
    notes += check_orientation(down_scores(traj, t_ns, device_T_camera), turn, inputs["extrinsic"])
    xyz = load_npy(inputs["points"], ((None, 3),)).astype(np.float64)
    if not np.isfinite(xyz).all():
        raise InputError(
            f"{int((~np.isfinite(xyz).all(1)).sum())} points hold NaN or inf", inputs["points"]
        )
    # Within MAX_WORLD_M, as ingested poses: finite as the float32 of points.parquet too.
    far = np.flatnonzero(np.abs(xyz).max(axis=1) > MAX_WORLD_M)
    if len(far):
        raise InputError(
            f"{len(far)} points lie more than {MAX_WORLD_M:g} m from the world origin "
            f"(first: row {int(far[0])})",
            inputs["points"],
        )
    gaze_file = next(
        (f"eye_gaze/{n}" for n in EYE_GAZE if present(session, f"eye_gaze/{n}", session)), None
    )
    gaze = None
    if gaze_file is not None:
        inputs["eye_gaze"] = contained(session, gaze_file, session)
        gaze = read_eye_gaze(inputs["eye_gaze"])
    if present(session, CPF_FILE, session):
        inputs["device_T_cpf"] = contained(session, CPF_FILE, session)
        device_T_cpf, cpf_source = read_extrinsic(inputs["device_T_cpf"]), CPF_FILE
    else:
        device_T_cpf, cpf_source = GEN1_DEVICE_T_CPF, "Aria Gen1 nominal (the release has none)"
    absent = [what for what, rel in OPTIONAL_FILES.items() if not present(session, rel, session)]
    if not depths:
        absent.insert(0, f"metric depth (*{DEPTH_SUFFIX})")
    elif len(depths) < len(entries):
        absent.insert(0, f"metric depth of {len(entries) - len(depths)} frame(s)")
    if gaze is None:
        absent.append("eye gaze (eye_gaze/)")
    if absent:
        notes.append("not in the session: " + ", ".join(absent))
    frames = [ReleaseFrame(i, t, pngs[i], depths.get(i)) for i, t in entries]
    unblurred = read_unblurred(session, listed)
    if unblurred:
        notes.append(
            f"{len(unblurred)} frames had no blur record in the AND dataset this session "
            f"was exported from ({UNBLURRED_FILE}): they are not logged as blurred"
        )
    return ReleaseSession(
        name=session.name,
        path=session,
        frames=frames,
        width=width,
        height=height,
        K=K,
        device_T_camera=device_T_camera,
        device_T_cpf=device_T_cpf,
        cpf_source=cpf_source,
        trajectory=traj,
        xyz_world=xyz,
        eye_gaze=gaze,
        input_files=inputs,
        notes=notes,
        unblurred=unblurred,
    )
