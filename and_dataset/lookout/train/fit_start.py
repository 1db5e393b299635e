"""What ``and-train fit`` and ``cache-features`` check of a dataset before writing anything:
the privacy guard (in the CLI's spelling) and every shard file's checksum, once per start."""

from __future__ import annotations

from pathlib import Path

from and_dataset.core.errors import InputError
from and_dataset.shards.reader import AndDataset


def check_blurred(data: Path | str, allowed: bool, option: str) -> None:
    """Refuse a dataset holding frames without a blur record unless ``allowed``; ``option``
    is how the command's user allows it (``--set train.allow_unblurred=true``)."""
    ds = AndDataset(data)
    unblurred = int(ds.info["privacy"]["unblurred_frames"])
    if unblurred and not allowed:
        raise InputError(
            f"{unblurred} frames have no blur record (the dataset was built with "
            f"--allow-unblurred); blur the recordings and segment again, or for your own "
            f"data pass {option}",
            ds.root,
        )


def check_checksums(data: Path | str) -> int:
    """Every shard and meta file against the sizes and sha256 of ``meta/shards.json``
    (``and-build validate``'s first class); returns the files checked (0 for a remote
    root, whose files are not read whole)."""
    from and_dataset.shards.validate import _check_files

    if "://" in str(data):
        return 0
    ds = AndDataset(data)
    problems = _check_files(ds)
    if problems:
        more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
        raise InputError(
            f"{problems[0]}{more}; the dataset is damaged: `and-build validate` lists every "
            "problem, rebuild it with `and-build segment`",
            ds.root,
        )
    return len(ds.files)
