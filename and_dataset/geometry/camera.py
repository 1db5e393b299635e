"""Camera models: vectorised Fisheye624, the pinhole target, and the undistortion map.

Conventions (projectaria-tools'): pixel (u, v) has its centre at integer coordinates, so a
W-wide sensor spans [-0.5, W - 0.5]; the camera looks along +Z, X right, Y down.
Fisheye624 parameters are ``[f, cu, cv, k0..k5, p0, p1, s0..s3]`` (single focal length).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import cv2
import numpy as np

# Rotating an image 90 degrees clockwise (np.rot90(k=3)) turns camera axes by this matrix:
# camCW90 axes in the original camera frame, so device_T_camCW90 = device_T_cam @ R_CAM_CW90.
R_CAM_CW90 = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
TURN_NAMES = {
    0: "none",
    90: "90 degrees clockwise",
    180: "180 degrees",
    270: "90 degrees counterclockwise",
}


def turn_R(turn_cw_deg: int) -> np.ndarray:
    """(3, 3) axes of the camera of an image turned ``turn_cw_deg`` clockwise (0, 90, 180,
    270), in the original camera frame: ``device_T_turned = device_T_cam @ turn_R(deg)``."""
    return np.linalg.matrix_power(R_CAM_CW90, _quarters(turn_cw_deg))


def turn_image(image: np.ndarray, turn_cw_deg: int) -> np.ndarray:
    """``image`` (H, W, ...) turned ``turn_cw_deg`` clockwise (a view, as ``np.rot90``)."""
    return np.rot90(image, k=-_quarters(turn_cw_deg))


def upright_turn(sensor_T_cpf: np.ndarray) -> int:
    """The clockwise turn (0, 90, 180, 270) of the sensor image whose image-down axis (+Y of
    the turned camera) is closest to the wearer's down, -Y of the CPF frame.

    ``sensor_T_cpf`` (4, 4 or 3, 3): the CPF frame seen from the sensor-oriented camera,
    ``inverse(device_T_camera) @ device_T_cpf``.
    """
    down_sensor = np.asarray(sensor_T_cpf)[:3, :3] @ np.array([0.0, -1.0, 0.0])
    scores = {deg: float((turn_R(deg) @ [0.0, 1.0, 0.0]) @ down_sensor) for deg in TURN_NAMES}
    return max(scores, key=scores.get)


def _quarters(turn_cw_deg: int) -> int:
    if turn_cw_deg not in TURN_NAMES:
        raise ValueError(f"a turn is 0, 90, 180 or 270 degrees, got {turn_cw_deg}")
    return turn_cw_deg // 90


@dataclass(frozen=True)
class Fisheye624:
    """The Aria Fisheye624 model (radial k0..k5, tangential p0 p1, thin prism s0..s3)."""

    params: np.ndarray  # (15,)
    width: int
    height: int
    valid_radius: float | None
    max_solid_angle: float

    @classmethod
    def from_calibration(cls, calib) -> Fisheye624:
        """From a projectaria-tools ``CameraCalibration`` of model FISHEYE624."""
        if "624" not in str(calib.get_model_name()):
            raise ValueError(f"expected a Fisheye624 calibration, got {calib.get_model_name()}")
        w, h = (int(x) for x in calib.get_image_size())
        return cls(
            params=np.asarray(calib.get_projection_params(), dtype=np.float64).copy(),
            width=w,
            height=h,
            valid_radius=calib.get_valid_radius(),
            max_solid_angle=float(calib.get_max_solid_angle()),
        )

    def project(self, xyz_cam: np.ndarray) -> np.ndarray:
        """Project points (N, 3) in the camera frame to pixels (N, 2), no validity checks."""
        p = self.params
        f, cu, cv = p[0], p[1], p[2]
        k, tp, s = p[3:9], p[9:11], p[11:15]
        ab = xyz_cam[:, :2] / xyz_cam[:, 2:3]
        r = np.sqrt(np.sum(ab * ab, axis=1))
        th = np.arctan(r)
        th2 = th * th
        radial = np.ones_like(th)
        th2i = th2.copy()
        for ki in k:
            radial += th2i * ki
            th2i *= th2
        with np.errstate(invalid="ignore", divide="ignore"):
            th_divr = np.where(r < np.finfo(np.float64).eps, 1.0, th / r)
        xr_yr = (radial * th_divr)[:, None] * ab
        rd2 = np.sum(xr_yr * xr_yr, axis=1)
        uv = xr_yr.copy()
        temp = 2.0 * (xr_yr @ tp)
        uv += temp[:, None] * xr_yr + rd2[:, None] * tp[None, :]
        rd4 = rd2 * rd2
        uv[:, 0] += s[0] * rd2 + s[1] * rd4
        uv[:, 1] += s[2] * rd2 + s[3] * rd4
        return np.stack([f * uv[:, 0] + cu, f * uv[:, 1] + cv], axis=1)

    def visible(self, xyz_cam: np.ndarray, uv: np.ndarray) -> np.ndarray:
        """projectaria-tools' ``project`` checks: view cone, sensor bounds, valid radius."""
        angle = np.arctan2(np.linalg.norm(xyz_cam[:, :2], axis=1), xyz_cam[:, 2])
        ok = angle <= self.max_solid_angle
        ok &= (uv[:, 0] >= -0.5) & (uv[:, 0] <= self.width - 0.5)
        ok &= (uv[:, 1] >= -0.5) & (uv[:, 1] <= self.height - 0.5)
        if self.valid_radius is not None:
            d2 = (uv[:, 0] - self.params[1]) ** 2 + (uv[:, 1] - self.params[2]) ** 2
            ok &= d2 <= self.valid_radius**2
        return ok

    def unproject(self, uv: np.ndarray, iterations: int = 20) -> np.ndarray:
        """Rays (N, 3) with z = 1 for pixels (N, 2), by Newton iterations as projectaria-tools."""
        p = self.params
        f, cu, cv = p[0], p[1], p[2]
        k, tp, s = p[3:9], p[9:11], p[11:15]
        target = np.stack([(uv[:, 0] - cu) / f, (uv[:, 1] - cv) / f], axis=1)
        xr = target.copy()
        for _ in range(iterations):
            x, y = xr[:, 0], xr[:, 1]
            rd2 = x * x + y * y
            est = xr.copy()
            temp = 2.0 * (xr @ tp)
            est += temp[:, None] * xr + rd2[:, None] * tp[None, :]
            est[:, 0] += s[0] * rd2 + s[1] * rd2 * rd2
            est[:, 1] += s[2] * rd2 + s[3] * rd2 * rd2
            # Jacobian of the tangential + thin-prism terms with respect to (x, y).
            j00 = 1 + 6 * x * tp[0] + 2 * y * tp[1] + (s[0] + 2 * s[1] * rd2) * 2 * x
            j01 = 2 * x * tp[1] + 2 * y * tp[0] + (s[0] + 2 * s[1] * rd2) * 2 * y
            j10 = 2 * y * tp[0] + 2 * x * tp[1] + (s[2] + 2 * s[3] * rd2) * 2 * x
            j11 = 1 + 6 * y * tp[1] + 2 * x * tp[0] + (s[2] + 2 * s[3] * rd2) * 2 * y
            det = j00 * j11 - j01 * j10
            ex, ey = target[:, 0] - est[:, 0], target[:, 1] - est[:, 1]
            xr = xr + np.stack([(j11 * ex - j01 * ey) / det, (-j10 * ex + j00 * ey) / det], 1)
        norm = np.linalg.norm(xr, axis=1)
        th = norm.copy()
        for _ in range(iterations):
            th2 = th * th
            radial = np.ones_like(th)
            deriv = np.ones_like(th)
            th2i = th2.copy()
            for i, ki in enumerate(k):
                radial += th2i * ki
                deriv += (2 * i + 3) * ki * th2i
                th2i *= th2
            th = th + (norm - radial * th) / deriv
            th = np.minimum(th, 0.999 * np.pi / 2)
        with np.errstate(invalid="ignore", divide="ignore"):
            scale = np.where(norm > 0, np.tan(th) / norm, 1.0)
        return np.concatenate([xr * scale[:, None], np.ones((len(uv), 1))], axis=1)


@dataclass(frozen=True)
class Pinhole:
    """A pinhole camera: ``u = fx * x / z + cx``, pixel centres at integer coordinates."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @classmethod
    def centered(cls, width: int, height: int, focal: float) -> Pinhole:
        """The target projectaria-tools' ``get_linear_camera_calibration`` builds."""
        return cls(width, height, focal, focal, (width - 1) / 2.0, (height - 1) / 2.0)

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def rotated_cw90(self) -> Pinhole:
        """The camera of the image turned 90 degrees clockwise (np.rot90(k=3))."""
        return Pinhole(
            self.height, self.width, self.fy, self.fx, self.height - 1 - self.cy, self.cx
        )

    def turned(self, turn_cw_deg: int) -> Pinhole:
        """The camera of the image turned ``turn_cw_deg`` clockwise (see ``turn_image``)."""
        pin = self
        for _ in range(_quarters(turn_cw_deg)):
            pin = pin.rotated_cw90()
        return pin

    def scaled(self, width: int, height: int) -> Pinhole:
        """The camera of the image resized to (width, height), half-pixel term included."""
        sx, sy = width / self.width, height / self.height
        return Pinhole(
            width,
            height,
            self.fx * sx,
            self.fy * sy,
            (self.cx + 0.5) * sx - 0.5,
            (self.cy + 0.5) * sy - 0.5,
        )

    def project(self, xyz_cam: np.ndarray) -> np.ndarray:
        """Pixels (N, 2) of points (N, 3) in the camera frame."""
        z = xyz_cam[:, 2]
        return np.stack(
            [self.fx * xyz_cam[:, 0] / z + self.cx, self.fy * xyz_cam[:, 1] / z + self.cy], 1
        )

    def rays(self) -> np.ndarray:
        """Rays (H, W, 3) with z = 1 through every pixel centre."""
        u, v = np.meshgrid(np.arange(self.width), np.arange(self.height))
        x = (u - self.cx) / self.fx
        y = (v - self.cy) / self.fy
        return np.stack([x, y, np.ones_like(x)], axis=-1)

    def to_dict(self) -> dict:
        return {
            "width": self.width,
            "height": self.height,
            "fx": self.fx,
            "fy": self.fy,
            "cx": self.cx,
            "cy": self.cy,
        }


class UndistortMap:
    """Fisheye624 to pinhole resampling, precomputed once, applied with ``cv2.remap``.

    ``target`` is the pinhole in the sensor's orientation; with ``turn_cw_deg`` the map
    produces the undistorted image turned that much clockwise directly (the same as
    ``turn_image(undistorted, turn_cw_deg)``), and ``pinhole`` is the turned camera.
    Output pixels whose source falls outside the fisheye's valid area are zero, as in
    projectaria-tools' ``distort_by_calibration``.

    ``rounding="floor"`` (default) truncates the bilinear value as projectaria-tools does
    (it resamples a 16-bit copy and keeps the high byte); ``"nearest"`` rounds, which is
    about three times faster and half a gray level brighter on average than the reference.
    """

    ROUNDINGS = ("floor", "nearest")

    def __init__(
        self,
        source: Fisheye624,
        target: Pinhole,
        turn_cw_deg: int = 0,
        rounding: str = "floor",
    ):
        if rounding not in self.ROUNDINGS:
            raise ValueError(f"rounding must be one of {self.ROUNDINGS}, got {rounding!r}")
        rays = target.rays().reshape(-1, 3)
        uv = source.project(rays)
        valid = source.visible(rays, uv)
        # distort_by_calibration then samples only where all four bilinear neighbours exist,
        # 0 <= x < W - 1, tested on the float32 coordinate.
        uv32 = uv.astype(np.float32)
        valid &= (uv32[:, 0] >= 0) & (uv32[:, 0] < source.width - 1)
        valid &= (uv32[:, 1] >= 0) & (uv32[:, 1] < source.height - 1)
        uv32[~valid] = -16.0  # far outside: BORDER_CONSTANT gives 0
        map_x = uv32[:, 0].reshape(target.height, target.width)
        map_y = uv32[:, 1].reshape(target.height, target.width)
        valid = valid.reshape(target.height, target.width)
        map_x, map_y = turn_image(map_x, turn_cw_deg), turn_image(map_y, turn_cw_deg)
        valid = turn_image(valid, turn_cw_deg)
        target = target.turned(turn_cw_deg)
        self.turn_cw_deg = turn_cw_deg
        self.map_x = np.ascontiguousarray(map_x)
        self.map_y = np.ascontiguousarray(map_y)
        self.valid = np.ascontiguousarray(valid)
        self.pinhole = target
        self.source = source
        self.rounding = rounding
        self._fixed = cv2.convertMaps(self.map_x, self.map_y, cv2.CV_16SC2)
        self._local = threading.local()

    def apply(self, image: np.ndarray, bgr: bool = False) -> np.ndarray:
        """Resample one fisheye image (H, W, 3) uint8 to the pinhole image.

        ``bgr=True`` also reverses the channel order (RGB in, BGR out, ready for
        ``cv2.imencode``) at no extra cost in the default rounding.
        """
        if self.rounding == "nearest":
            out = cv2.remap(
                image,
                self._fixed[0],
                self._fixed[1],
                cv2.INTER_LINEAR,
                borderMode=cv2.BORDER_CONSTANT,
                borderValue=0,
            )
            return cv2.cvtColor(out, cv2.COLOR_RGB2BGR) if bgr else out
        # floor(bilinear) = high byte of the bilinear value of the image scaled by 256.
        image16, out16 = self._buffers(image.shape)
        np.left_shift(image, 8, out=image16, dtype=np.uint16)  # 2.1 ms at 1408 px (LUT: 5.1)
        cv2.remap(
            image16,
            self.map_x,
            self.map_y,
            cv2.INTER_LINEAR,
            dst=out16,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=0,
        )
        high = np.right_shift(out16, 8, out=out16).astype(np.uint8)  # 0.4 ms (a strided
        # copy of the high bytes, reversed: 1.9 ms)
        return cv2.cvtColor(high, cv2.COLOR_RGB2BGR) if bgr else high

    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        state.pop("_local")  # per-thread buffers are rebuilt where the map is used
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._local = threading.local()

    def _buffers(self, shape: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
        """Per-thread 16-bit work buffers, reused across frames (no 12 MB allocation each)."""
        local = self._local
        if getattr(local, "shape", None) != shape:
            local.shape = shape
            local.image16 = np.empty(shape, np.uint16)
            local.out16 = np.empty(self.map_x.shape + shape[2:], np.uint16)
        return local.image16, local.out16
