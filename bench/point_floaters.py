"""How many points of a filtered reconstruction float away from everything else: the real
MPS sample of the fixtures against synthetic training streets, each after ingest's own
point filter (MPS confidence thresholds, then open3d's statistical outlier removal).

A floater is a kept point whose nearest kept neighbour is more than R times the cloud's
median nearest-neighbour distance away: a ratio, since the real sample (about 8,800 points
a second, a 7.7 m walk) and the generator (2,000 a second on a 6 m wide street) differ in
density. On the synthetic streets the generator's labels (``ground_truth/points.parquet``)
say which kept points are its outliers, so the table also gives the floater share of its
outliers and of its surface points, and the outlier share at which the synthetic floater
share would equal the real sample's (linear in the share: floaters = s * outliers' rate +
(1 - s) * surface rate). Only training streets are used (the bench's seeds 31-34, 37-44).

    python bench/point_floaters.py [--fixtures DIR] [--seeds 31,32] [--duration 90]
        [--ratios 3,5,10] [--work DIR]

One real indoor sample against outdoor streets: a proxy, not a calibration (see
docs/experiments.md for how it is read).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
from scipy.spatial import cKDTree

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from and_dataset.ingest.pointcloud import PointFilterConfig, filter_points  # noqa: E402
from and_dataset.sources.mps import find_mps_files, read_points  # noqa: E402
from and_dataset.synthetic import synthesize  # noqa: E402
from and_dataset.synthetic.options import SynthOptions, replace  # noqa: E402
from and_dataset.synthetic.presets import with_preset  # noqa: E402

FIXTURES = Path(
    os.environ.get("AND_FIXTURES", Path(__file__).resolve().parents[2] / "shared/fixtures")
)
REAL = "aria/mps_sample/trajectory/global_points.csv.gz"


def floater_shares(xyz: np.ndarray, ratios: list[float]) -> dict[float, np.ndarray]:
    """Per ratio, whether each point is a floater (its nearest neighbour past the ratio
    times the cloud's median nearest-neighbour distance)."""
    d, _ = cKDTree(xyz).query(xyz, k=2)
    nn = d[:, 1]
    med = float(np.median(nn))
    return {r: nn > r * med for r in ratios}


def street_options(duration: float) -> SynthOptions:
    return with_preset(SynthOptions(duration_s=duration, image_size=64, frame_stride=6), "human")


def synthetic_street(work: Path, seed: int, duration: float) -> Path:
    """A training street of the bench's ``human`` preset, rendered small (the points do
    not depend on the image size beyond the pixels they are picked from)."""
    opts = replace(street_options(duration), seed=seed)
    return synthesize(work, opts, name=f"street_{seed}", progress=False).path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--fixtures", type=Path, default=FIXTURES)
    ap.add_argument("--seeds", default="31,32")
    ap.add_argument("--duration", type=float, default=90.0)
    ap.add_argument("--ratios", default="3,5,10")
    ap.add_argument("--work", type=Path, default=None, help="keep the streets here")
    args = ap.parse_args()
    ratios = [float(r) for r in args.ratios.split(",")]
    cfg = PointFilterConfig()

    real = filter_points(read_points(args.fixtures / REAL), cfg)
    real_f = floater_shares(real.xyz_world.astype(np.float64), ratios)
    kept_share = real.counts["after_outliers"] / max(real.counts["after_confidence"], 1)
    head = "| cloud | input | kept | SOR kept | " + " | ".join(f"> {r:g}x" for r in ratios)
    print(head + " | outliers kept |")
    print("|" + "---|" * (5 + len(ratios)))
    row = (
        f"| real MPS sample | {real.counts['input']} | {len(real.xyz_world)} | {kept_share:.3f} | "
    )
    print(row + " | ".join(f"{m.mean():.4f}" for m in real_f.values()) + " | ? |")

    work = args.work or Path(tempfile.mkdtemp(prefix="floaters_"))
    implied = {r: [] for r in ratios}
    for seed in (int(s) for s in args.seeds.split(",")):
        rec = synthetic_street(work, seed, args.duration)
        pts = read_points(find_mps_files(rec / "mps")["points"])
        out = pq.read_table(rec / "ground_truth/points.parquet")["outlier"].to_numpy()
        kept = filter_points(pts, cfg)
        xyz = kept.xyz_world.astype(np.float64)
        is_out = out[cKDTree(pts.xyz_world).query(xyz)[1]]
        share = is_out.mean()
        fl = floater_shares(xyz, ratios)
        sor = kept.counts["after_outliers"] / max(kept.counts["after_confidence"], 1)
        cells = []
        for r, m in fl.items():
            o, s = m[is_out].mean(), m[~is_out].mean()
            cells.append(f"{m.mean():.4f} (outliers {o:.3f}, surface {s:.4f})")
            # the kept-outlier share at which this street's floater share is the real one's
            if o > s:
                implied[r].append((real_f[r].mean() - s) / (o - s) / max(share, 1e-9))
        row = (
            f"| synthetic seed {seed} | {len(pts.xyz_world)} | {len(kept.xyz_world)} | {sor:.3f} | "
        )
        print(row + " | ".join(cells) + f" | {share:.4f} |")
    print()
    now = street_options(args.duration).points.outlier_share
    for r, v in implied.items():
        if v:
            scale = float(np.mean(v))
            print(
                f"> {r:g}x: the real floater share is {scale:.2f}x what these streets' kept "
                f"outliers give (outlier_share {now * scale:.3f} instead of {now:g}, if "
                "floaters scale with it)"
            )


if __name__ == "__main__":
    main()
