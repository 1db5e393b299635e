"""What flushing every output to disk costs: ingest, blur and segment of one synthetic
walk, with the writers' fsyncs as shipped and with ``os.fsync`` made a no-op (the
writers as they were before they flushed), alternating, side by side in one run.

    python bench/durable_writes.py [--duration 10] [--repeats 3] [--tmp DIR]

Prints the median wall time of each stage per mode and their ratio. The outputs are
written under ``--tmp`` (default: the system's temporary folder): run it on the disk a
build writes to, since the cost of fsync is the disk's.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

from click.testing import CliRunner

from and_cli.blur_cmd import blur
from and_dataset.clips.segment import ClipConfig
from and_dataset.ingest.recording import IngestConfig, ingest_recording
from and_dataset.shards.writer import SegmentConfig, build_dataset
from and_dataset.sources.folder import open_synthetic_recording
from and_dataset.synthetic import SynthOptions, synthesize

STAGES = ("ingest", "blur", "segment")


def one_build(rec: Path, out: Path) -> dict[str, float]:
    times = {}
    start = time.perf_counter()
    work = ingest_recording(
        open_synthetic_recording(rec), out / "work", IngestConfig(), progress=False
    ).path
    times["ingest"] = time.perf_counter() - start
    start = time.perf_counter()
    result = CliRunner().invoke(blur, [str(out / "work"), "--quiet", "--workers", "1"])
    if result.exit_code:
        raise SystemExit(result.output)
    times["blur"] = time.perf_counter() - start
    start = time.perf_counter()
    build_dataset([work], out / "dataset", SegmentConfig(clip=ClipConfig()), progress=False)
    times["segment"] = time.perf_counter() - start
    return times


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=10.0, help="walk length, s")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--tmp", type=Path, default=None)
    args = ap.parse_args()
    real_fsync = os.fsync
    runs: dict[str, list[dict[str, float]]] = {"flushed": [], "not flushed": []}
    with tempfile.TemporaryDirectory(dir=args.tmp) as tmp:
        rec = synthesize(
            Path(tmp, "rec"), SynthOptions(seed=1, duration_s=args.duration), progress=False
        ).path
        n = 0
        for _ in range(args.repeats):
            for mode in runs:
                os.fsync = real_fsync if mode == "flushed" else (lambda fd: None)
                try:
                    runs[mode].append(one_build(rec, Path(tmp, f"out{n}")))
                finally:
                    os.fsync = real_fsync
                n += 1
        frames = len(list(Path(tmp, "out0", "work").glob("*/frames/*.jpg")))
    print(f"{frames} frames, 512 px; median of {args.repeats} alternating builds, seconds")
    print("| stage | flushed | not flushed | ratio |\n|---|---|---|---|")
    for stage in (*STAGES, "all"):
        med = {}
        for mode, rows in runs.items():
            med[mode] = statistics.median(
                sum(r.values()) if stage == "all" else r[stage] for r in rows
            )
        a, b = med["flushed"], med["not flushed"]
        print(f"| {stage} | {a:.2f} | {b:.2f} | {a / b:.3f} |")


if __name__ == "__main__":
    main()
