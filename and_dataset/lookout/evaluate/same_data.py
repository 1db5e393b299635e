"""Whether an output or a synthetic recording belongs to this dataset: recording ids such
as ``street_2`` repeat across datasets, so a name alone does not say.

An evaluation's predictions and ``and-train people``'s annotations record the
``ingest_sha256`` of each recording they were made from (``recording_hashes``); a
synthetic recording is compared with the dataset's frames directly (``SyntheticCheck``):
its ground-truth camera positions at the dataset's frame times, exact for the walk the
dataset was ingested from.
"""

from __future__ import annotations

import json
import weakref
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from and_dataset.core.errors import InputError
from and_dataset.core.untrusted import read_regular
from and_dataset.shards.reader import AndDataset, fixed_to_numpy

MAX_MARKER_BYTES = 64 * 2**20
TOLERANCE_M = 1e-3  # the same walk: the ingest copies the trajectory's poses (float64)


def recording_hashes(ds: AndDataset, ids=None) -> dict[str, str]:
    """``ingest_sha256`` of each recording of ``ds`` (of ``ids`` only, when given)."""
    recordings = ds.recordings
    wanted = recordings if ids is None else dict.fromkeys(ids)
    return {
        rid: recordings[rid]["ingest_sha256"]
        for rid in wanted
        if isinstance(recordings.get(rid), dict) and "ingest_sha256" in recordings[rid]
    }


def check_made_from(made_from, made_on, ds: AndDataset, path: Path, what: str) -> None:
    """Refuse an output whose recorded ``{recording_id: ingest_sha256}`` differs from
    ``ds``'s for a recording of the same name; one that records none (an older toolkit,
    or files of the user's) is taken as it is."""
    if not isinstance(made_from, dict):
        return
    here = recording_hashes(ds, made_from)
    for rid, sha in made_from.items():
        if rid in here and here[rid] != sha:
            raise InputError(
                f"{what} were made from recording {rid!r} of {made_on} (ingest "
                f"{str(sha)[:12]}), not from the one of {ds.root} (ingest {here[rid][:12]}): "
                "use the ones made from this dataset, or make them anew",
                path,
            )


def check_people_json(folder: Path, ds: AndDataset) -> None:
    """An ``and-train people`` folder's ``people.json`` (if any) against ``ds``."""
    path = Path(folder) / "people.json"
    if not path.is_file():
        return  # a folder of the user's own files
    try:
        meta = json.loads(read_regular(path, MAX_MARKER_BYTES))
    except (ValueError, RecursionError) as exc:
        raise InputError(f"not a readable people.json ({str(exc)[:160]})", path) from exc
    if isinstance(meta, dict):
        made_on = meta.get("dataset", "another dataset")
        check_made_from(meta.get("ingest_sha256"), made_on, ds, path, "its people annotations")


class SyntheticCheck:
    """Refuses a synthetic recording folder that is not the walk a recording of ``ds`` was
    ingested from (each folder checked once, against every stored frame of it)."""

    def __init__(self, ds: AndDataset):
        self.ds = ds
        self._stored: dict[str, tuple[np.ndarray, np.ndarray]] | None = None
        self._done: set[tuple[Path, str]] = set()

    def _positions(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """recording_id -> (t_ns (N,), camera centres (N, 3)) of its stored frames."""
        if self._stored is None:
            parts: dict[str, list] = {}
            for shard in self.ds.shards:
                t = self.ds.read_table(
                    shard.frames, "frames", ["recording_id", "t_ns", "world_T_camera"]
                )
                xyz = fixed_to_numpy(t["world_T_camera"], (4, 4))[:, :3, 3]
                times = t["t_ns"].to_numpy()
                for i, rid in enumerate(t["recording_id"].to_pylist()):
                    parts.setdefault(rid, []).append((times[i], xyz[i]))
            self._stored = {
                rid: (np.array([p[0] for p in v]), np.array([p[1] for p in v]))
                for rid, v in parts.items()
            }
        return self._stored

    def check(self, folder: Path, recording_id: str) -> None:
        if (folder, recording_id) in self._done:
            return
        path = Path(folder) / "ground_truth" / "frames.parquet"
        try:
            gt = pq.read_table(path, columns=["t_ns", "world_T_camera"])
            truth = dict(
                zip(
                    gt["t_ns"].to_pylist(),
                    fixed_to_numpy(gt["world_T_camera"], (4, 4))[:, :3, 3],
                    strict=True,
                )
            )
        except (OSError, ValueError, KeyError) as exc:
            raise InputError(f"not a readable synthetic ground truth ({exc})", path) from exc
        times, xyz = self._positions().get(recording_id, (np.zeros(0), np.zeros((0, 3))))
        shared = [i for i, t in enumerate(times.tolist()) if t in truth]
        gap = max((float(np.linalg.norm(xyz[i] - truth[times[i]])) for i in shared), default=np.inf)
        if not shared or gap > TOLERANCE_M:
            why = (
                "no frame at the dataset's frame times"
                if not shared
                else f"its camera is up to {gap:.2f} m from the dataset's"
            )
            raise InputError(
                f"is not the synthetic recording {recording_id!r} of {self.ds.root} ({why}); "
                "give the recordings this dataset was made from",
                folder,
            )
        self._done.add((folder, recording_id))


def synthetic_check(ds: AndDataset) -> SyntheticCheck:
    """The one ``SyntheticCheck`` of ``ds``: the oracle and the synthetic people read its
    frames' camera positions once between them."""
    if ds not in _CHECKS:
        _CHECKS[ds] = SyntheticCheck(ds)
    return _CHECKS[ds]


_CHECKS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
