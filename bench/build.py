"""``and-build run`` end to end on synthetic recordings at the Aria RGB stream's size:
local executor with 1 and 2 workers, and Ray on a local instance, each in a fresh
process, one after the other, on the same recordings.

One walk is rendered (``--duration`` s, every 6th frame of a 20 fps stream, 1408 px
frames as Gen1 records them, so decoding costs what a real recording's does) and copied
by hard links into ``--recordings`` recordings (``--cache DIR`` keeps the rendering for
the next run: 1408 px frames take about a second each to render). With
``--every-frame`` each rendered frame also stands for the five frames after it (hard
links, 20 fps times), and the runs keep every frame (``--every 0``); otherwise they use
the default 0.3 s step, i.e. the frames the default clips use.

The configurations take ``--repeat`` turns each, one after the other, and each keeps its
fastest turn (this VM's speed drifts by 20-30 % within minutes). The one-worker run is
held to one core (``sched_setaffinity``, inherited by every
process and thread it starts), so that it is the per-core baseline. Prints per stage
(check, ingest with fused blur, segment) seconds, used frames/s end to end and for
ingest, scaling efficiency against the one-worker run, CPU ms per frame of the driver and
its worker processes together with the cores that kept busy (CPU s over wall s: where a
two-worker run loses against twice the one-worker rate, extra CPU per frame is overhead,
fewer busy cores is waiting), peak memory of the driver and of
its worker processes (local; Ray's workers are not children of the driver: ``n/a``), and
the projected time for the paper's dataset (274k frames recorded, 45.7k of them on the
default step) at the measured rate, on this machine and on more cores (the one-worker
rate per core times the measured two-worker efficiency: a projection). The Ray timing
starts once its local instance is up (``ray.init``, a few seconds, not counted).

    python bench/build.py [--recordings 4] [--duration 30] [--size 1408] [--every-frame]
                          [--no-ray] [--configs local1,local2,ray] [--cache DIR]
                          (also local1-nozoom, local2-nozoom: without the zoom check)
                          [--repeat 2] [--baseline CHECKOUT]

``--baseline CHECKOUT`` (another checkout of this repository, e.g. ``git worktree add
/tmp/base COMMIT``) runs every chosen configuration a second time on that checkout's code,
in the same turns on the same recordings: a before/after measured side by side. Its rows
are named ``... (baseline)``; the ratio column is this code's end-to-end rate over the
baseline's.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import re
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from cputime import process_tree_cpu_s

PAPER_FRAMES = 274_000  # recorded RGB frames
PAPER_USED_FRAMES = 45_700  # on the default 0.3 s step (every 6th frame at 20 fps)
CONFIGS = {  # name: (run options, Ray CPUs or None, workers)
    "local, 1 worker": (["--frame-workers", "1"], None, 1),
    "local, 2 workers": (["--frame-workers", "2"], None, 2),
    "ray, 2 CPUs": (["--executor", "ray"], 2, 2),
    # CenterFace's single pass (the default looks again at doubtful faces, enlarged)
    "local, 1 worker, no zoom check": (["--frame-workers", "1", "--no-zoom-check"], None, 1),
    "local, 2 workers, no zoom check": (["--frame-workers", "2", "--no-zoom-check"], None, 2),
}
KEYS = dict(  # for --configs
    zip(("local1", "local2", "ray", "local1-nozoom", "local2-nozoom"), CONFIGS, strict=True)
)


PACKAGES = (("and_dataset", "and_dataset"), ("and_cli", "cli"), ("and_schemas", "schemas"))


def code_path(links: Path, checkout: Path) -> str:
    """A new folder ``links`` of links that puts ``checkout``'s packages first on
    ``PYTHONPATH``."""
    links.mkdir()
    for name, folder in PACKAGES:
        (links / name).symlink_to((checkout / folder).resolve(), target_is_directory=True)
    return str(links)


def check_checkout(checkout: Path) -> None:
    """Stop, before anything is rendered, where ``checkout`` lacks a package folder."""
    for _, folder in PACKAGES:
        if not (checkout / folder).is_dir():
            raise SystemExit(f"--baseline: {checkout} has no {folder}/ (not a checkout)")


def one(site: Path, name: str, every: str) -> dict:
    """One build in this process; returns its timings (printed as JSON by --one)."""
    from click.testing import CliRunner

    from and_cli.build import main

    opts, ray_cpus, workers = CONFIGS[name]
    if workers == 1:  # one core, for this process and every process and thread it starts
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    if ray_cpus is not None:
        import ray

        ray.init(num_cpus=ray_cpus, include_dashboard=False, configure_logging=False)
    tag = re.sub(r"\W+", "_", name)
    args = ["run", "--manifest", str(site / "m.toml"), "--work", str(site / f"w_{tag}")]
    args += ["--out", str(site / f"d_{tag}"), "--quiet", "--every", every, *opts]
    start, cpu_start = time.perf_counter(), process_tree_cpu_s()
    r = CliRunner().invoke(main, args)
    total, cpu = time.perf_counter() - start, process_tree_cpu_s() - cpu_start
    if ray_cpus is not None:
        ray.shutdown()
    if r.exit_code != 0:
        raise SystemExit(f"{name}: run failed: {r.output}")
    for built in (f"w_{tag}", f"d_{tag}"):  # the next turn builds from scratch again
        shutil.rmtree(site / built)
    stages = dict(
        (k, float(v)) for k, v in re.findall(r"(\w+) ([\d.]+) s", r.stdout.split("time per")[1])
    )
    frames = sum(int(n) for n in re.findall(r"(\d+) frames, \d+ posed", r.stdout))
    kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    child = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    return {"seconds": total, "stages": stages, "frames": frames, "rss_mib": kib / 1024,
            "worker_rss_mib": None if ray_cpus else child / 1024,
            "cpu_s": None if ray_cpus else cpu}  # fmt: skip


def every_frame(rec: Path, stride: int = 6, fps: float = 20.0) -> None:
    """Make ``rec`` (every ``stride``-th frame rendered) a recording of every frame: each
    rendered image also stands for the ``stride - 1`` frames after it."""
    table = rec / "rgb" / "frames.csv"
    with table.open(newline="") as fh:
        rows = [(int(r["index"]), int(r["t_ns"])) for r in csv.DictReader(fh)]
    table.unlink()  # a hard link to the cached rendering: write a file of its own
    out = []
    for index, t_ns in rows:
        src = rec / "rgb" / f"{index:06d}.jpg"
        for j in range(stride):
            out.append((index + j, t_ns + round(j * 1e9 / fps)))
            if j:
                os.link(src, src.with_name(f"{index + j:06d}.jpg"))
    with table.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["index", "t_ns"])
        w.writerows(out)


def make_site(
    site: Path, recordings: int, duration: float, size: int, all_frames: bool, cache, depth=False
):
    from and_dataset.sources.folder import RAY_DEPTH_DIR
    from and_dataset.synthetic import SynthOptions, synthesize

    render = Path(cache) if cache else site / "render"
    name = f"walk_{duration:g}s_{size}px"
    if not (render / name / "rgb" / "frames.csv").is_file():
        opts = SynthOptions(seed=1, duration_s=duration, image_size=size, frame_stride=6)
        synthesize(render, opts, name=name, workers=os.cpu_count() or 1, progress=False)
    lines = []
    for i in range(recordings):
        rec = site / "recs" / f"walk{i}"
        shutil.copytree(render / name, rec, copy_function=os.link)
        if not depth:  # real Aria recordings carry no per-frame depth: ingest has none to do
            shutil.rmtree(rec / "rgb" / RAY_DEPTH_DIR)
        if all_frames:
            every_frame(rec)
        lines.append(f'[[recording]]\nfolder = "recs/walk{i}"\nlocation = "loc{i}"\n')
    (site / "m.toml").write_text("\n".join(lines))


def reference_decode_ms(site: Path) -> float:
    """ms to decode one rendered frame on one core: this machine's speed, for comparing
    runs taken on different days (the same VM has measured 8 and 18 ms here)."""
    import cv2
    import numpy as np

    frame = next(iter(sorted((site / "recs" / "walk0" / "rgb").glob("*.jpg"))))
    buf = np.frombuffer(frame.read_bytes(), np.uint8)
    cv2.setNumThreads(1)
    cv2.imdecode(buf, cv2.IMREAD_COLOR)
    t = time.perf_counter()
    for _ in range(20):
        cv2.imdecode(buf, cv2.IMREAD_COLOR)
    return (time.perf_counter() - t) / 20 * 1000


def report(results: dict, a, decode_ms: float) -> None:
    base = results.get("local, 1 worker")
    kind = "every frame (--every 0)" if a.every_frame else "default step (--every 0.3)"
    print(f"{a.recordings} synthetic recordings of {a.duration:g} s at {a.size} px, {kind}; "
          f"one frame's JPEG decode on one core: {decode_ms:.1f} ms")  # fmt: skip
    print("| config | frames | check s | ingest+blur f/s | segment s | end-to-end f/s "
          "| efficiency | CPU ms / frame | cores busy | driver MiB | worker MiB "
          "| paper's dataset |")  # fmt: skip
    print("|---" * 12 + "|")
    paper = PAPER_FRAMES if a.every_frame else PAPER_USED_FRAMES
    for key, r in results.items():
        name = key.removesuffix(" (baseline)")
        n, st = r["frames"], r["stages"]
        rate = n / r["seconds"]
        before = results.get(f"{name} (baseline)") if key == name else None
        ratio = ""
        if before:
            ratio = f" ({rate / (before['frames'] / before['seconds']):.2f}x the baseline)"
        one_core = results.get("local, 1 worker" + key[len(name) :])
        eff = (
            rate / (one_core["frames"] / one_core["seconds"]) / CONFIGS[name][2]
            if one_core
            else 1.0
        )
        worker = "n/a" if r["worker_rss_mib"] is None else f"{r['worker_rss_mib']:.0f}"
        worker = "none" if worker == "0" else worker  # one process: a helper thread
        cpu = r.get("cpu_s")
        cpu_ms = "n/a" if cpu is None else f"{1000 * cpu / n:.1f}"
        busy = "n/a" if cpu is None else f"{cpu / r['seconds']:.2f} of {CONFIGS[name][2]}"
        ingest = st["ingest"] + st["blur"]
        print(f"| {key} | {n} | {st['check']:.1f} | {n / ingest:.1f} | {st['segment']:.1f} | "
              f"{rate:.1f}{ratio} | {eff:.0%} | {cpu_ms} | {busy} | {r['rss_mib']:.0f} | "
              f"{worker} | {paper / rate / 60:.1f} min |")  # fmt: skip
    two = results.get("local, 2 workers")
    if base and two:
        per_core = base["frames"] / base["seconds"]
        eff = two["frames"] / two["seconds"] / per_core / 2
        cells = " | ".join(
            f"{cores} cores {paper / (per_core * cores * eff) / 60:.1f} min"
            for cores in (2, 4, 8, 16)
        )
        print(f"projected ({per_core:.1f} f/s per core x {eff:.0%}): {cells}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--recordings", type=int, default=4)
    ap.add_argument("--duration", type=float, default=30.0, help="seconds per recording")
    ap.add_argument("--size", type=int, default=1408, help="synthetic frame width, px")
    ap.add_argument("--every-frame", action="store_true", help="keep every frame (--every 0)")
    ap.add_argument("--no-ray", action="store_true")
    ap.add_argument("--repeat", type=int, default=2, help="turns per configuration (fastest kept)")
    ap.add_argument("--cache", help="keep the rendered walk in this folder, reuse it next time")
    ap.add_argument("--configs", help="comma-separated subset of the configurations")
    ap.add_argument(
        "--depth",
        action="store_true",
        help="keep synth's per-frame depth maps (real recordings have none; ingest converts "
        "them, about a fifth of a frame's CPU)",
    )
    ap.add_argument("--baseline", type=Path, help="another checkout to run beside this code")
    ap.add_argument("--one", nargs=3, metavar=("SITE", "CONFIG", "EVERY"), help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.one:
        print(json.dumps(one(Path(a.one[0]), a.one[1], a.one[2])))
        return
    names = [n for n in CONFIGS if not (a.no_ray and CONFIGS[n][1] is not None)]
    names = [n for n in names if "no zoom" not in n]  # by --configs only
    if a.configs:
        names = [KEYS[k] for k in a.configs.split(",")]
    if a.baseline is not None:
        check_checkout(a.baseline)
    with tempfile.TemporaryDirectory() as tmp:
        site = Path(tmp)
        t = time.perf_counter()
        make_site(site, a.recordings, a.duration, a.size, a.every_frame, a.cache, a.depth)
        print(f"rendered in {time.perf_counter() - t:.0f} s", file=sys.stderr)
        decode_ms = reference_decode_ms(site)
        results = {}
        codes = [("", None)]
        if a.baseline is not None:
            codes.append((" (baseline)", code_path(site / "baseline_code", a.baseline)))
        for _ in range(a.repeat):  # the configurations take turns; each keeps its fastest
            for name in names:
                for suffix, path in codes:
                    every = "0" if a.every_frame else "0.3"
                    cmd = [sys.executable, __file__, "--one", str(site), name, every]
                    env = dict(os.environ)
                    if path is not None:
                        env["PYTHONPATH"] = os.pathsep.join([path, env.get("PYTHONPATH", "")])
                    run = subprocess.run(cmd, capture_output=True, text=True, env=env)
                    if run.returncode != 0:
                        raise SystemExit(f"{name}{suffix}: {run.stderr.strip()[-2000:]}")
                    r = json.loads(run.stdout.strip().splitlines()[-1])
                    key = name + suffix
                    if key not in results or r["seconds"] < results[key]["seconds"]:
                        results[key] = r
    report(results, a, decode_ms)


if __name__ == "__main__":
    main()
