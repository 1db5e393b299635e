"""Factory calibrations of the Aria devices the synthetic recordings are rendered through.

Gen1: the device of ``fixtures/aria/gen1/aea_recording.vrs`` (RGB sensor mounted sideways,
1408x1408 stream). Gen2: the device of ``fixtures/aria/gen2/factory_calibration.json``
(RGB sensor mounted upright, calibrated at 4032x3024, streamed at 2016x1512). Values are
projectaria-tools' ``get_projection_params``, ``get_image_size``, ``get_valid_radius``,
``get_max_solid_angle``, ``get_transform_device_camera`` and ``get_transform_device_cpf``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Factory calibration of camera-rgb of the Gen1 device of fixtures/aria/gen1/aea_recording.vrs
# (projectaria-tools: get_projection_params, get_image_size, get_valid_radius,
# get_max_solid_angle, get_transform_device_camera).
ARIA_RGB_FACTORY = {
    "label": "camera-rgb",
    "model": "FISHEYE624",
    "params": [
        607.0129968791215,
        718.517934788257,
        703.0479291982975,
        0.4049855059199108,
        -0.4960655170834019,
        0.2366889743579386,
        0.9948191490966187,
        -1.573948083968366,
        0.6086728193625544,
        -0.0003672190538065101,
        -0.0007413905358394097,
        -0.0005839984838196491,
        -0.0002193412417918993,
        0.0001936268547567258,
        -0.0002042473404798113,
    ],
    "width": 1408,
    "height": 1408,
    "valid_radius": 707.5,
    "max_solid_angle": 1.0,
    "device_T_camera": [
        [0.9947781577228137, -0.03844145874797797, 0.09454454593963686, -0.004554731980229378],
        [0.08878896399704056, 0.7827662456667728, -0.6159492872932623, -0.01169138077305146],
        [-0.05032829015510891, 0.6211274095498226, 0.7820919410887637, -0.004918788973669208],
        [0.0, 0.0, 0.0, 1.0],
    ],
}

# Factory device_T_cpf of the Gen1 device of fixtures/aria/gen1/aea_recording.vrs.
ARIA_DEVICE_T_CPF = np.array(
    [
        [-0.03186013725398906, -0.9986295320622571, -0.04152095070292611, 0.0049529584653817404],
        [0.7933534010715846, 1.7481547320841173e-09, -0.6087613497982192, -0.04914836817050788],
        [0.6079270619591686, -0.05233600761538676, 0.7922661356164198, -0.04918546136427321],
        [0.0, 0.0, 0.0, 1.0],
    ]
)
# Factory camera-rgb calibration of the Gen2 device of fixtures/aria/gen2 (full sensor).
ARIA_GEN2_RGB_FACTORY = {
    "label": "camera-rgb",
    "model": "FISHEYE624",
    "params": [
        1756.332699508418,
        1984.6076382934232,
        1505.2611809746288,
        -0.03062715238872743,
        0.02038251647467475,
        0.12113406270867952,
        -0.22032347837849214,
        0.1344179042987779,
        -0.02895528495961128,
        -0.0009169260734125165,
        0.0001400416624196747,
        0.0005346206071796894,
        0.0006653858183729804,
        -0.00045985819862329804,
        0.00017987103212187256,
    ],
    "width": 4032,
    "height": 3024,
    "valid_radius": 2202.0,
    "max_solid_angle": 1.4,
    "device_T_camera": [
        [0.9418704875580515, -0.05122874735704389, 0.33204758711875426, 0.011351792624016],
        [0.14620423192726642, 0.9523194649476454, -0.267790887164572, 0.00046402823016097346],
        [-0.3024967887990162, 0.30077109589529816, 0.904451458421194, -0.00025762080097300056],
        [0.0, 0.0, 0.0, 1.0],
    ],
}
# Factory device_T_cpf of that Gen2 device (its device frame is slam-front-left).
ARIA_GEN2_DEVICE_T_CPF = np.array(
    [
        [-0.9386713476249442, 0.021240724392863813, 0.34415829610113746, 0.05902104134326709],
        [-0.15204020678694008, -0.9213305619378149, -0.3578180699175705, 0.020072212309615516],
        [0.30948324133651617, -0.38819946840074016, 0.8680560443112106, -0.028663854722957377],
        [0.0, 0.0, 0.0, 1.0],
    ]
)


@dataclass(frozen=True)
class AriaCamera:
    """One device's RGB camera: its factory calibration and the RGB stream size."""

    name: str
    rgb: dict  # factory calibration at the full sensor size (ARIA_RGB_FACTORY layout)
    device_T_cpf: np.ndarray  # (4, 4)
    stream_width: int  # width of the RGB stream the device records (the largest size)

    @property
    def aspect(self) -> tuple[int, int]:
        """(width, height) of the sensor, reduced: (1, 1) for Gen1, (4, 3) for Gen2."""
        w, h = self.rgb["width"], self.rgb["height"]
        g = int(np.gcd(w, h))
        return w // g, h // g


CAMERAS = {
    "gen1": AriaCamera("gen1", ARIA_RGB_FACTORY, ARIA_DEVICE_T_CPF, 1408),
    "gen2": AriaCamera("gen2", ARIA_GEN2_RGB_FACTORY, ARIA_GEN2_DEVICE_T_CPF, 2016),
}


def aria_camera(name: str) -> AriaCamera:
    if name not in CAMERAS:
        raise ValueError(f"camera must be one of {', '.join(CAMERAS)}, got {name!r}")
    return CAMERAS[name]


def rgb_calibration(width: int, camera: str = "gen1") -> dict:
    """The factory camera-rgb calibration rescaled to ``width`` px wide (height by the
    sensor's aspect), as projectaria-tools' ``calib.rescale([w, h], w / sensor_width)``:
    focal and valid radius scale by s, the principal point as (c + 0.5) * s - 0.5,
    distortion unchanged. Also carries the device's ``device_T_cpf``."""
    cam = aria_camera(camera)
    full = cam.rgb["width"]
    aw, ah = cam.aspect
    if not 16 <= width <= cam.stream_width or width % aw:
        extra = f" and a multiple of {aw} ({camera} frames are {aw}:{ah})" if aw > 1 else ""
        raise ValueError(f"image size must be in [16, {cam.stream_width}] px{extra}, got {width}")
    s = width / full
    params = list(cam.rgb["params"])
    params[0] *= s
    params[1] = (params[1] + 0.5) * s - 0.5
    params[2] = (params[2] + 0.5) * s - 0.5
    return {
        **cam.rgb,
        "params": params,
        "width": width,
        "height": width * ah // aw,
        "valid_radius": cam.rgb["valid_radius"] * s,
        "device_T_cpf": cam.device_T_cpf.tolist(),
    }
