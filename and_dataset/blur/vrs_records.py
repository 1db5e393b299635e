"""A blurred VRS copy checked against its source: pyvrs's filter drops the records it
cannot read without a word, and copies a file cut short as if it were whole, so the
source's index is checked as it opens and the copy's index compared with the source's."""

from __future__ import annotations

from collections import Counter
from operator import itemgetter
from pathlib import Path

from and_dataset.core.errors import InputError, OutputError
from and_dataset.core.native_log import capture_native_stderr


class TrackedFilter:
    """pyvrs's ``AsyncImageFilter`` with the buffers it handed out and that were not yet
    written back: a run that stops (an error, Ctrl-C) discards them, so the partial file
    can be closed where VRS's log of its index is captured (it cannot close with buffers
    pending, and would log that index later, when the filter is freed)."""

    def __init__(self, filt):
        self._filt = filt
        self._out: dict[int, object] = {}  # record index: buffer

    def __iter__(self):
        for buf in self._filt:
            self._out[int(buf.record_index)] = buf
            yield buf

    def info(self, record_index: int):
        return self._filt.get_image_record_info(record_index)

    def write(self, buf) -> None:
        """Write back a handed-out buffer, or a new one with its record index."""
        self._out.pop(int(buf.record_index), None)
        self._filt.write_processed_image(buf)

    def close(self) -> int:
        return self._filt.close_file()

    def abort(self) -> None:
        """Discard the pending buffers and close the partial file (it is deleted anyway)."""
        for buf in self._out.values():
            self._filt.discard_record(buf)
        self._out.clear()
        self._filt.close_file()


def open_filter(vrsbindings, source: Path, partial: Path, output: Path) -> TrackedFilter:
    """pyvrs's filter from ``source``, writing to ``partial`` (``output``'s temporary
    file); a truncated ``source`` is refused, as ``check`` and ingest do."""
    with capture_native_stderr() as opened:
        try:
            reader = vrsbindings.FilteredFileReader(str(source))
        except Exception as exc:  # the bindings raise plain RuntimeError/ValueError
            raise InputError(f"not a VRS file pyvrs can read ({exc})", source) from exc
    dropped = opened.lines("beyond the end of the file")  # pyvrs copies the rest silently
    if dropped:
        raise InputError(f"truncated VRS file: {dropped[0]}", source)
    with capture_native_stderr() as created:
        try:
            filt = vrsbindings.AsyncImageFilter(reader)
            status = filt.create_output_file(str(partial))
        except Exception as exc:
            raise InputError(f"not a VRS file pyvrs can read ({exc})", source) from exc
    if status != 0:
        errors = [ln.split("]: ", 1)[-1] for log in (opened, created) for ln in log.lines("ERROR")]
        hint = f" ({'; '.join(errors)[:200]})" if errors else ""
        if any("input file" in e for e in errors):
            raise InputError(f"not a VRS file pyvrs can read{hint}", source)
        raise OutputError(f"cannot create the output VRS (code {status}){hint}", output)
    return TrackedFilter(filt)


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
