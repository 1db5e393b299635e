"""Per-field statistics that merge exactly across recordings.

Each field keeps count, sum, sum of squares, min, max and a fixed-bin histogram (bins set
per field here, so histograms of different recordings add bin by bin). Mean and std come
from the sums; quantiles from the histogram, to within one bin width.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from and_dataset.geometry.rotations import geodesic_angle

# field -> (low, high, bins)
FIELDS = {
    "past_translation_x_m": (-10.0, 10.0, 2000),
    "past_translation_y_m": (-10.0, 10.0, 2000),
    "past_translation_z_m": (-10.0, 10.0, 2000),
    "future_translation_x_m": (-10.0, 10.0, 2000),
    "future_translation_y_m": (-10.0, 10.0, 2000),
    "future_translation_z_m": (-10.0, 10.0, 2000),
    "future_rotation_deg": (0.0, 180.0, 1800),
    "goal_distance_m": (0.0, 20.0, 2000),
    "speed_mps": (0.0, 5.0, 1000),
}
QUANTILES = (0.01, 0.05, 0.25, 0.5, 0.75, 0.95, 0.99)


@dataclass
class FieldStats:
    low: float
    high: float
    counts: np.ndarray  # (bins,) int64
    count: int = 0
    total: float = 0.0
    total_sq: float = 0.0
    minimum: float = float("inf")
    maximum: float = float("-inf")
    under: int = 0
    over: int = 0

    @classmethod
    def empty(cls, low: float, high: float, bins: int) -> FieldStats:
        return cls(low, high, np.zeros(bins, np.int64))

    def add(self, values: np.ndarray) -> None:
        v = np.asarray(values, dtype=np.float64).ravel()
        if v.size == 0:
            return
        self.count += int(v.size)
        self.total += float(v.sum())
        self.total_sq += float((v * v).sum())
        self.minimum = min(self.minimum, float(v.min()))
        self.maximum = max(self.maximum, float(v.max()))
        self.under += int((v < self.low).sum())
        self.over += int((v >= self.high).sum())
        inside = v[(v >= self.low) & (v < self.high)]
        bins = len(self.counts)
        idx = ((inside - self.low) / (self.high - self.low) * bins).astype(np.int64)
        np.add.at(self.counts, np.clip(idx, 0, bins - 1), 1)

    def merge(self, other: FieldStats) -> None:
        self.count += other.count
        self.total += other.total
        self.total_sq += other.total_sq
        self.minimum = min(self.minimum, other.minimum)
        self.maximum = max(self.maximum, other.maximum)
        self.under += other.under
        self.over += other.over
        self.counts = self.counts + other.counts

    def quantile(self, q: float) -> float:
        target = q * self.count
        cum = self.under + np.cumsum(self.counts)
        if target <= self.under:
            return self.minimum
        i = int(np.searchsorted(cum, target))
        if i >= len(self.counts):
            return self.maximum
        width = (self.high - self.low) / len(self.counts)
        return float(np.clip(self.low + (i + 0.5) * width, self.minimum, self.maximum))

    def to_json(self) -> dict:
        mean = self.total / self.count if self.count else None
        var = self.total_sq / self.count - mean**2 if self.count else None
        return {
            "count": self.count,
            "mean": mean,
            "std": float(np.sqrt(max(var, 0.0))) if self.count else None,
            "min": self.minimum if self.count else None,
            "max": self.maximum if self.count else None,
            "quantiles": {f"q{int(q * 100):02d}": self.quantile(q) for q in QUANTILES}
            if self.count
            else {},
            "sum": self.total,
            "sum_sq": self.total_sq,
            "histogram": {
                "low": self.low,
                "high": self.high,
                "bins": len(self.counts),
                "counts": {str(i): int(c) for i, c in enumerate(self.counts) if c},
                "under": self.under,
                "over": self.over,
            },
        }

    @classmethod
    def from_json(cls, obj: dict) -> FieldStats:
        h = obj["histogram"]
        counts = np.zeros(h["bins"], np.int64)
        for i, c in h["counts"].items():
            counts[int(i)] = c
        return cls(
            h["low"],
            h["high"],
            counts,
            obj["count"],
            obj["sum"],
            obj["sum_sq"],
            obj["min"] if obj["min"] is not None else float("inf"),
            obj["max"] if obj["max"] is not None else float("-inf"),
            h["under"],
            h["over"],
        )


def empty_stats() -> dict[str, FieldStats]:
    return {k: FieldStats.empty(*v) for k, v in FIELDS.items()}


def add_clip(
    stats: dict[str, FieldStats], canon_T_camera: np.ndarray, t_ns: np.ndarray, past: int
) -> None:
    """Add one clip's poses (T, 4, 4) in the canonical frame."""
    t = canon_T_camera[:, :3, 3]
    for j, axis in enumerate("xyz"):
        stats[f"past_translation_{axis}_m"].add(t[:past, j])
        stats[f"future_translation_{axis}_m"].add(t[past:, j])
    R_anchor = canon_T_camera[past - 1, :3, :3]
    rel = R_anchor.T[None] @ canon_T_camera[past:, :3, :3]
    stats["future_rotation_deg"].add(np.degrees(geodesic_angle(rel)))
    stats["goal_distance_m"].add(np.linalg.norm(t[-1]))
    dt_s = np.diff(t_ns) / 1e9
    stats["speed_mps"].add(np.linalg.norm(np.diff(t, axis=0), axis=1) / dt_s)


def merge_stats(parts: list[dict[str, FieldStats]]) -> dict[str, FieldStats]:
    total = empty_stats()
    for part in parts:
        for k, v in part.items():
            total[k].merge(v)
    return total
