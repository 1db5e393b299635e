"""The head-centred canonical frame of a clip (paper section 3, SPEC section 2).

Origin at the head (camera centre) of the last past frame; Y up (against gravity); Z the
camera's viewing direction projected on the ground plane; X = Y x Z (right-handed, so X
points to the walker's left).
"""

from __future__ import annotations

import numpy as np

from and_dataset.geometry.se3 import inverse, make_T


def world_T_canon(world_T_camera: np.ndarray, gravity_world: np.ndarray) -> np.ndarray:
    """The canonical frame (4, 4) of a head pose ``world_T_camera`` (4, 4)."""
    up = -np.asarray(gravity_world, dtype=np.float64)
    norm = np.linalg.norm(up)
    if not norm > 0:
        raise ValueError("gravity vector is zero")
    y = up / norm
    view = world_T_camera[:3, 2]
    z = view - np.dot(view, y) * y
    zn = np.linalg.norm(z)
    if zn < 1e-6:
        raise ValueError("camera looks straight up or down: heading undefined")
    z = z / zn
    x = np.cross(y, z)
    return make_T(np.stack([x, y, z], axis=1), world_T_camera[:3, 3])


def to_canonical(world_T_cameras: np.ndarray, anchor: int, gravity_world: np.ndarray):
    """``(canon_T_cameras (T, 4, 4), world_T_canon (4, 4))`` for the clip's poses."""
    w_T_c = world_T_canon(world_T_cameras[anchor], gravity_world)
    return inverse(w_T_c)[None] @ world_T_cameras, w_T_c
