"""What starting a face detector costs a process, side by side with another checkout's code.

    python bench/detector_startup.py [--baseline CHECKOUT] [--turns 5]

Each turn starts a fresh Python process per code (this checkout's, and ``--baseline``'s
through ``PYTHONPATH``, alternating) that imports the blur package, builds CenterFace with
its defaults (OpenVINO, ``auto`` precision, the zoom check) and runs one pass on a blank
512 x 512 frame: what every ``and-build`` process that blurs, and every frame worker,
pays before its first frame. Prints CPU seconds of that process (its ``process_time``),
the fastest of the turns and the median, and which of ``onnx`` / ``ml_dtypes`` it loaded.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))
from build import check_checkout, code_path  # noqa: E402

CHILD = """
import json, sys, time
start = time.process_time()
import numpy as np
from and_dataset.blur.centerface import CenterFaceSpec
detector = CenterFaceSpec().build()
detector.detect([np.zeros((512, 512, 3), np.uint8)])
seconds = time.process_time() - start
print(json.dumps({"cpu_s": seconds, "onnx": "onnx" in sys.modules,
                  "ml_dtypes": "ml_dtypes" in sys.modules,
                  "runtime": detector.runtime_version}))
"""


def one(pythonpath: str | None) -> dict:
    env = dict(os.environ)
    if pythonpath:
        env["PYTHONPATH"] = pythonpath
    run = subprocess.run(
        [sys.executable, "-c", CHILD], env=env, capture_output=True, text=True, check=True
    )
    return json.loads(run.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", type=Path, help="another checkout, run in the same turns")
    ap.add_argument("--turns", type=int, default=5, help="processes per code (default 5)")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        codes = {"this checkout": None}
        if a.baseline is not None:
            check_checkout(a.baseline)
            codes[f"baseline ({a.baseline})"] = code_path(Path(tmp) / "baseline_code", a.baseline)
        runs: dict[str, list[dict]] = {name: [] for name in codes}
        for _ in range(a.turns):
            for name, path in codes.items():
                runs[name].append(one(path))
    print(f"CPU s to import, build CenterFace and run one 512 px pass; {a.turns} turns each")
    print("| code | fastest | median | imports onnx | imports ml_dtypes | runtime |")
    print("|---|---|---|---|---|---|")
    for name, rs in runs.items():
        cpu = [r["cpu_s"] for r in rs]
        last = rs[-1]
        print(
            f"| {name} | {min(cpu):.3f} | {statistics.median(cpu):.3f} | "
            f"{'yes' if last['onnx'] else 'no'} | {'yes' if last['ml_dtypes'] else 'no'} | "
            f"{last['runtime']} |"
        )


if __name__ == "__main__":
    main()
