"""Velocity and head commands for a humanoid controller from predicted future head poses.

Frame: the clip's canonical frame at the newest frame (origin at the head, X left, Y up,
Z the head's heading on the ground), the frame the model predicts in. With ``n`` the
command step (1: the first predicted step, 0.3 s ahead), ``p`` its head position and
``tau`` its time after the newest frame (seconds):

    forward_mps     p_z / tau            (m/s, positive forward)
    lateral_mps     p_x / tau            (m/s, positive to the left)
    yaw_rate_radps  heading_n / tau      (rad/s, positive turning left: counter-clockwise
                                          seen from above, about +Y)
    head_yaw_rad    heading_n            (rad, the head's heading at step n relative to
                                          the heading now, positive left)
    head_pitch_rad  elevation of the head's viewing direction at step n above the
                    horizontal (rad, positive up)

``heading`` of a camera pose is ``atan2(v_x, v_z)`` of its viewing direction ``v`` (the
camera's Z axis) in the canonical frame. A body that turns with the yaw rate faces
``head_yaw_rad`` after ``tau`` seconds; a body that cannot turn holds the neck at it.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from and_dataset.core.errors import AndError

FIELDS = ("forward_mps", "lateral_mps", "yaw_rate_radps", "head_yaw_rad", "head_pitch_rad")


@dataclass(frozen=True)
class Commands:
    """Base velocity (forward, lateral, yaw rate) and head targets (yaw, pitch); SI units."""

    forward_mps: float
    lateral_mps: float
    yaw_rate_radps: float
    head_yaw_rad: float
    head_pitch_rad: float

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


def heading_pitch(canon_T_cameras: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Heading and pitch (rad) of the viewing direction of poses (..., 4, 4), canonical."""
    view = canon_T_cameras[..., :3, 2]  # ..., 3 (camera Z axis)
    heading = np.arctan2(view[..., 0], view[..., 2])
    pitch = np.arctan2(view[..., 1], np.hypot(view[..., 0], view[..., 2]))
    return heading, pitch


def velocity_commands(
    canon_T_future: np.ndarray, future_dt_s: np.ndarray, steps: int = 1
) -> Commands:
    """Commands from predicted future poses (T2, 4, 4) at ``future_dt_s`` (T2,) seconds after
    the newest frame, averaged over the first ``steps`` predicted steps."""
    canon_T_future = np.asarray(canon_T_future, dtype=np.float64)
    dt = np.asarray(future_dt_s, dtype=np.float64)
    if canon_T_future.ndim != 3 or canon_T_future.shape[1:] != (4, 4):
        raise AndError(f"future poses must be (T2, 4, 4), got {canon_T_future.shape}")
    if not 1 <= steps <= len(canon_T_future) or len(dt) != len(canon_T_future):
        raise AndError(
            f"command steps must be 1..{len(canon_T_future)} with one time per future pose"
        )
    tau = float(dt[steps - 1])
    if not tau > 0:
        raise AndError(f"future step times must be after the newest frame, got {tau} s")
    pose = canon_T_future[steps - 1]
    heading, pitch = heading_pitch(pose)
    return Commands(
        forward_mps=float(pose[2, 3] / tau),
        lateral_mps=float(pose[0, 3] / tau),
        yaw_rate_radps=float(heading / tau),
        head_yaw_rad=float(heading),
        head_pitch_rad=float(pitch),
    )
