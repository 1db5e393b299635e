"""``and-build run`` end to end on synthetic recordings: local executor with 1 and 2
workers, and Ray on a local instance, each in a fresh process, one after the other.

Prints per stage (check, ingest with fused blur, blur of leftovers, segment) seconds and
used frames/s, end-to-end frames/s,
scaling efficiency against the one-worker run, peak memory of the driver and of its worker
processes (local; Ray's workers are not children of the driver, so ``n/a``), and the
projected time for the paper's 45.7k used frames (274k recorded) at that rate. The Ray
timing starts once its local instance is up (``ray.init``, a few seconds, not counted).

    python bench/build.py [--recordings 3] [--duration 20] [--size 512] [--no-ray]
"""

from __future__ import annotations

import argparse
import json
import re
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

PAPER_USED_FRAMES = 45_700  # the paper's 274k frames at the default clip step (every 6th)
CONFIGS = {  # name: (run options, Ray CPUs or None, workers)
    "local, 1 worker": (["--frame-workers", "1", "--blur-workers", "1"], None, 1),
    "local, 2 workers": (["--frame-workers", "2", "--blur-workers", "2"], None, 2),
    "ray, 2 CPUs": (["--executor", "ray"], 2, 2),
}


def one(site: Path, name: str) -> dict:
    """One build in this process; returns its timings (printed as JSON by --one)."""
    from click.testing import CliRunner

    from and_cli.build import main

    opts, ray_cpus, _ = CONFIGS[name]
    if ray_cpus is not None:
        import ray

        ray.init(num_cpus=ray_cpus, include_dashboard=False, configure_logging=False)
    tag = re.sub(r"\W+", "_", name)
    args = ["run", "--manifest", str(site / "m.toml"), "--work", str(site / f"w_{tag}")]
    start = time.perf_counter()
    r = CliRunner().invoke(main, [*args, "--out", str(site / f"d_{tag}"), "--quiet", *opts])
    total = time.perf_counter() - start
    if ray_cpus is not None:
        ray.shutdown()
    if r.exit_code != 0:
        raise SystemExit(f"{name}: run failed: {r.output}")
    stages = dict(
        (k, float(v)) for k, v in re.findall(r"(\w+) ([\d.]+) s", r.stdout.split("time per")[1])
    )
    frames = sum(int(n) for n in re.findall(r"(\d+) frames, \d+ posed", r.stdout))
    kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    child = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    return {"seconds": total, "stages": stages, "frames": frames, "rss_mib": kib / 1024,
            "worker_rss_mib": None if ray_cpus else child / 1024}  # fmt: skip


def make_site(site: Path, recordings: int, duration: float, size: int) -> None:
    from and_dataset.synthetic import SynthOptions, synthesize

    lines = []
    for i in range(recordings):
        opts = SynthOptions(seed=i + 1, duration_s=duration, image_size=size, frame_stride=6)
        synthesize(site / "recs", opts, name=f"walk{i}", progress=False)
        lines.append(f'[[recording]]\nfolder = "recs/walk{i}"\nlocation = "loc{i}"\n')
    (site / "m.toml").write_text("\n".join(lines))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--recordings", type=int, default=3)
    ap.add_argument("--duration", type=float, default=20.0, help="seconds per recording")
    ap.add_argument("--size", type=int, default=512, help="synthetic frame width, px")
    ap.add_argument("--no-ray", action="store_true")
    ap.add_argument("--one", nargs=2, metavar=("SITE", "CONFIG"), help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.one:
        print(json.dumps(one(Path(a.one[0]), a.one[1])))
        return
    with tempfile.TemporaryDirectory() as tmp:
        site = Path(tmp)
        make_site(site, a.recordings, a.duration, a.size)
        results = {}
        for name in CONFIGS:
            if a.no_ray and CONFIGS[name][1] is not None:
                continue
            cmd = [sys.executable, __file__, "--one", str(site), name]
            out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
            results[name] = json.loads(out.strip().splitlines()[-1])
    base = results["local, 1 worker"]
    print(f"{a.recordings} synthetic walks of {a.duration:g} s at {a.size} px")
    print("config            | frames | check s | ingest+blur f/s | segment s | end-to-end f/s "
          "| efficiency | driver MiB | worker MiB | paper's 45.7k used frames")  # fmt: skip
    for name, r in results.items():
        n, st = r["frames"], r["stages"]
        rate = n / r["seconds"]
        eff = rate / (base["frames"] / base["seconds"]) / CONFIGS[name][2]
        worker = "n/a" if r["worker_rss_mib"] is None else f"{r['worker_rss_mib']:.0f}"
        worker = "none" if worker == "0" else worker  # short recordings: a helper thread
        ingest = st["ingest"] + st["blur"]
        print(f"{name:17s} | {n:6d} | {st['check']:7.1f} | {n / ingest:15.1f} | "
              f"{st['segment']:9.1f} | {rate:14.1f} | {eff:10.0%} | {r['rss_mib']:10.0f} | "
              f"{worker:>10s} | {PAPER_USED_FRAMES / rate / 60:.1f} min")  # fmt: skip


if __name__ == "__main__":
    main()
