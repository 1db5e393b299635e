"""A blurred VRS copy checked against its source: pyvrs's filter drops the records it
cannot read without a word, so the copy's record index is compared with the source's."""

from __future__ import annotations

from collections import Counter
from operator import itemgetter
from pathlib import Path

from and_dataset.core.errors import InputError, OutputError
from and_dataset.core.native_log import capture_native_stderr


def check_all_copied(vrsbindings, source: Path, partial: Path, output: Path) -> None:
    """Refuse a copy short of records of ``source``: pyvrs's filter drops unreadable ones."""
    with capture_native_stderr():  # the files' indexes only: no record is read
        src = vrsbindings.Reader(str(source)).get_all_records_info()
        try:
            out = vrsbindings.Reader(str(partial)).get_all_records_info()
        except (RuntimeError, OSError, ValueError) as exc:  # removed or swapped meanwhile
            raise OutputError(
                "the output's temporary file was removed or replaced while it was written; "
                "nothing else may write beside the output meanwhile",
                output,
            ) from exc
    key = itemgetter("stream_id", "record_type", "record_timestamp")
    missing = Counter(map(key, src)) - Counter(map(key, out))
    if missing:
        first = next(r for r in src if key(r) in missing)
        raise InputError(
            f"{missing.total()} record(s) of stream(s) {', '.join(sorted({k[0] for k in missing}))}"
            f" cannot be read, the file is damaged (first: record #{first['record_index']}, "
            f"stream {first['stream_id']} {first['record_type']} at "
            f"{first['record_timestamp']:.6f} s); nothing was written",
            source,
        )
