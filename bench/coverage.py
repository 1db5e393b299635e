"""How much of a stored frame sees the fisheye: the share of output pixels outside the
fisheye's valid area, per fixture calibration and output camera.

    python bench/coverage.py [--sizes 512x512:150,512x512:243,512x384:150,512x384:243]

For each factory calibration of the fixtures (the two Gen1 VRS files' RGB camera at
1408x1408, the Gen2 device's at its 2016x1512 stream size) the stored upright pinhole is
built as ingest builds it (``ingest.upright_camera``) and mapped through the undistortion
(``UndistortMap``): "outside" is the share of output pixels that read no fisheye pixel
(black in the frame, no depth), ``1 - valid_fraction`` of camera.json. The decode scale
ingest's ``--decode-scale auto`` picks for that output is printed too.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
FIXTURES = Path(os.environ.get("AND_FIXTURES", ROOT.parent / "shared" / "fixtures"))
ARIA = FIXTURES / "aria"

from and_dataset.core.native_log import capture_native_stderr  # noqa: E402
from and_dataset.geometry.camera import Fisheye624, UndistortMap  # noqa: E402
from and_dataset.ingest.recording import IngestConfig, upright_camera  # noqa: E402
from and_dataset.sources.jpeg import choose_scale  # noqa: E402


def calibrations() -> list[tuple[str, object, np.ndarray]]:
    """(name, RGB CameraCalibration at the stream size, device_T_cpf) of each fixture."""
    from projectaria_tools.core import calibration, data_provider

    out = []
    for name in ("aea_recording", "timecode_calib"):
        vrs = ARIA / "gen1" / f"{name}.vrs"
        with capture_native_stderr():  # the provider's INFO lines
            provider = data_provider.create_vrs_data_provider(str(vrs))
        device = provider.get_device_calibration()
        out.append((f"Gen1 {name}.vrs", device.get_camera_calib("camera-rgb"), device))
    text = (ARIA / "gen2" / "factory_calibration.json").read_text()
    device = calibration.device_calibration_from_json_string(text)
    rgb = device.get_camera_calib("camera-rgb")
    stream = rgb.rescale(np.array([2016, 1512]), 2016 / rgb.get_image_size()[0])
    out.append(("Gen2 factory_calibration.json (2016x1512)", stream, device))
    return [(n, c, d.get_transform_device_cpf().to_matrix()) for n, c, d in out]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--sizes",
        default="512x512:150,512x512:243,512x384:150,512x384:243",
        help="output cameras WIDTHxHEIGHT:FOCAL, comma-separated",
    )
    args = parser.parse_args()
    sizes = []
    for spec in args.sizes.split(","):
        wh, f = spec.split(":")
        w, h = (int(x) for x in wh.split("x"))
        sizes.append((w, h, float(f)))
    print("| calibration | output | outside the fisheye | decode scale (auto) |")
    print("| --- | --- | --- | --- |")
    for name, calib, device_T_cpf in calibrations():
        source = Fisheye624.from_calibration(calib)
        for w, h, f in sizes:
            up = upright_camera(calib, device_T_cpf, IngestConfig(width=w, height=h, focal=f))
            valid = UndistortMap(source, up.sensor_target, up.turn_cw_deg).valid
            scale = choose_scale(source, up.sensor_target)
            print(
                f"| {name} | {w}x{h}, f = {f:g} px | {100 * (1 - valid.mean()):.1f} % | {scale} |"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
