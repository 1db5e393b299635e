"""The privacy guard of the commands that read a dataset's frames (``check_blurred``: its
privacy record allows no unblurred frame unless the user says so) and ``and-build
validate``'s privacy class: the frames' blur records against that record (meta/info.json
``privacy``) and, with ``deep``, each stored JPEG against the blur record it names, the
checks the loader and the exports make as they read, so that a dataset they refuse for
privacy is not reported valid."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

from and_dataset.core.errors import InputError
from and_dataset.shards.reader import (
    BLUR_MISMATCH,
    AndDataset,
    matches_blur_record,
    read_row_group,
)

MAX_PER_SHARD = 20
COLUMNS = ["recording_id", "frame_index", "blur_record", "blur_backend"]


def check_blurred(data: AndDataset | Path | str, allowed: bool, option: str) -> None:
    """Refuse a dataset (an open one, or its folder) holding frames without a blur record
    unless ``allowed``; ``option`` is how the command's user allows it (``--set
    train.allow_unblurred=true``)."""
    ds = data if isinstance(data, AndDataset) else AndDataset(data)
    unblurred = int(ds.info["privacy"]["unblurred_frames"])
    if unblurred and not allowed:
        raise InputError(
            f"{unblurred} frames have no blur record (the dataset was built with "
            f"--allow-unblurred); blur the recordings and segment again, or for your own "
            f"data pass {option}",
            ds.root,
        )


def privacy_problems(ds: AndDataset, deep: bool = False) -> list[str]:
    """Frames without a blur record where meta/info.json does not allow them, privacy
    counts (``blurred_frames`` by backend, ``unblurred_frames``) other than the frames',
    and with ``deep`` every JPEG whose sha256 is not its ``blur_record``."""
    privacy = ds.info["privacy"]  # its fields were checked by the files class
    allowed = privacy["allow_unblurred"]
    backends, unblurred, seen, problems = Counter(), 0, set(), []
    for shard in ds.shards:
        pf = ds.open_parquet(shard.frames, "frames")
        found, row = [], 0
        for g in range(pf.metadata.num_row_groups):
            t = read_row_group(pf, g, COLUMNS + (["jpeg"] if deep else []), shard.frames)
            rows = zip(*(t[k].to_pylist() for k in COLUMNS), strict=True)
            for i, (rid, fi, record, backend) in enumerate(rows):
                where = f"shard {shard.number:05d} frame row {row} ({rid} frame {fi})"
                row += 1
                if record is None and not allowed:
                    found.append(
                        f"{where}: frame has no blur record, but meta/info.json "
                        "privacy.allow_unblurred is false"
                    )
                elif deep and not matches_blur_record(t["jpeg"][i].as_py(), record):
                    found.append(f"{where}: {BLUR_MISMATCH}")
                if (rid, fi) not in seen:  # a frame near a shard boundary is stored in both
                    seen.add((rid, fi))
                    unblurred += record is None
                    backends.update([] if record is None else [str(backend)])
        problems += found[:MAX_PER_SHARD]
    said = {k: v for k, v in privacy["blurred_frames"].items() if v != 0}
    if said != dict(backends):
        problems.append(
            f"meta/info.json: privacy.blurred_frames is {dict(sorted(said.items()))}, the "
            f"frames tables hold {dict(sorted(backends.items()))}"
        )
    if privacy["unblurred_frames"] != unblurred:
        problems.append(
            f"meta/info.json: privacy.unblurred_frames is {privacy['unblurred_frames']}, the "
            f"frames tables hold {unblurred} frames without a blur record"
        )
    return problems
