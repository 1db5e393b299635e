"""Dataset roots on object stores and web servers (s3://, gs://, hf://, http(s)://) via fsspec.

A remote root is opened with fsspec; its shards are read with range requests through
fsspec's block cache on local disk, so a clip fetches only the blocks holding its rows,
and a second read of the same blocks fetches nothing. The cache of one dataset is keyed
by its URL and the contents of its ``meta/shards.json`` (every shard's sha256), so a
dataset rebuilt at the same URL never mixes with blocks of the old one.
"""

from __future__ import annotations

import hashlib
import os
import re
from dataclasses import dataclass
from pathlib import Path

from and_dataset.core.errors import InputError

# Protocols read through a block cache; "memory" (tests, notebooks) is in RAM already.
CACHED_PROTOCOLS = ("s3", "s3a", "gs", "gcs", "hf", "http", "https")
UNCACHED_PROTOCOLS = ("memory",)
DEFAULT_BLOCK_BYTES = 4 * 2**20  # one clip's frames (1-2 row groups of 64 frames) ~ 2-4 MB
# A server that stops answering fails a read after this long without a byte
# ($AND_REMOTE_TIMEOUT_S), and a meta file (meta/*.json) longer than this is refused.
DEFAULT_TIMEOUT_S = 60.0
MAX_META_BYTES = 64 * 2**20


def timeout_s() -> float:
    """Seconds a remote read waits for the server (``$AND_REMOTE_TIMEOUT_S``, default 60)."""
    text = os.environ.get("AND_REMOTE_TIMEOUT_S", "")
    try:
        value = float(text) if text else DEFAULT_TIMEOUT_S
    except ValueError:
        raise InputError(
            f"AND_REMOTE_TIMEOUT_S must be a number of seconds, got {text!r}"
        ) from None
    if not value > 0:
        raise InputError(f"AND_REMOTE_TIMEOUT_S must be positive, got {text!r}")
    return value


def default_cache_dir() -> Path:
    """``$AND_CACHE_DIR``, else ``$XDG_CACHE_HOME/and-toolkit/remote`` (``~/.cache/...``)."""
    if os.environ.get("AND_CACHE_DIR"):
        return Path(os.environ["AND_CACHE_DIR"])
    base = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache"))
    return base / "and-toolkit" / "remote"


def is_remote(root: Path | str) -> bool:
    """True for a URL with a protocol other than ``file`` (fsspec chains ``a::b://`` too)."""
    if isinstance(root, Path):
        return False
    text = str(root)
    return "://" in text and not text.startswith("file://")


def is_connection_error(exc: BaseException) -> bool:
    """Whether ``exc`` is the connection's (a timeout, a dropped or refused connection, an
    aiohttp error), not the file's."""
    return isinstance(exc, (TimeoutError, ConnectionError)) or type(exc).__module__.startswith(
        "aiohttp"
    )


def reason_of(exc: Exception) -> str:
    """An fsspec / aiohttp error in words (a timeout's message is often empty)."""
    if isinstance(exc, TimeoutError):
        return f"no answer from the server within {timeout_s():g} s ($AND_REMOTE_TIMEOUT_S)"
    return str(exc) or type(exc).__name__


def _options(protocol: str) -> dict:
    """fsspec storage options: for http(s), aiohttp timeouts on connecting and on every
    read (a silent server fails the read instead of hanging it), and responses that read
    no more of a range's body than the range holds (``_capped_response``)."""
    if protocol not in ("http", "https"):
        return {}
    import aiohttp

    t = timeout_s()
    timeout = aiohttp.ClientTimeout(total=None, connect=t, sock_read=t)
    return {"client_kwargs": {"timeout": timeout, "response_class": _capped_response()}}


_RANGE_ASKED = re.compile(r"bytes=(\d+)-(\d+)$")
NO_RANGES = (
    "the server does not answer range requests (200 with the whole file instead of 206 "
    "with the range asked for); serve the dataset from a server or store with range support"
)
_CAPPED: list = []  # the response class, made once aiohttp is imported


def _capped_response():
    """An aiohttp response whose ``read()`` of a request for ``Range: bytes=a-b`` reads at
    most b - a + 1 bytes of body, and fails the read when the server sends more (fsspec reads
    a 206 answer whole: a server sending without end would fill memory)."""
    if _CAPPED:
        return _CAPPED[0]
    import aiohttp

    class CappedResponse(aiohttp.ClientResponse):
        async def read(self) -> bytes:
            asked = _RANGE_ASKED.match(self.request_info.headers.get("Range", ""))
            if asked is None or self._body is not None:
                return await super().read()
            cap = int(asked.group(2)) - int(asked.group(1)) + 1
            whole = self.status == 200 and "Content-Range" not in self.headers
            if whole and self.content_length not in (None, cap):  # the file, not the range
                self.close()
                raise ConnectionError(NO_RANGES)
            chunks, total = [], 0
            try:
                while total <= cap:
                    chunk = await self.content.read(min(2**20, cap + 1 - total))
                    if not chunk:
                        break
                    chunks.append(chunk)
                    total += len(chunk)
            except BaseException:
                self.close()
                raise
            if total > cap:
                self.close()
                raise ConnectionError(  # an OSError: readers name the file and this
                    NO_RANGES
                    if whole
                    else f"the server sent more than the {cap:,} bytes of the range asked for"
                )
            self._body = b"".join(chunks)
            return await super().read()

    _CAPPED.append(CappedResponse)
    return CappedResponse


def _protocol(url: str) -> str:
    return url.split("::")[-1].split("://", 1)[0].lower()


def _raise_failed_ranges(fs) -> None:
    """Make ``fs.cat_ranges`` raise a failed range's error. fsspec's block cache asks for its
    blocks with the default ``on_error="return"``, which hands the error back as the
    block's bytes; storing it then fails with a TypeError that names no cause."""
    if getattr(fs, "_and_ranges_raise", False):  # fsspec hands out one instance per options
        return
    fs._and_ranges_raise = True
    cat_ranges = fs.cat_ranges  # the instance's own (fsspec's sync wrapper of an async fs)
    fs.cat_ranges = lambda *args, **kwargs: cat_ranges(*args, **{**kwargs, "on_error": "raise"})


def _chain_why(exc: AttributeError) -> str:
    """An fsspec chain whose cache cannot wrap the store's files (``blockcache::`` over
    ``memory://`` files, which have no blocks) fails on its first open."""
    why = f"the fsspec chain cannot open this store's files ({exc}); use another chain"
    return why + " (simplecache::, filecache::) or none"


@dataclass
class RemoteRoot:
    """A dataset root behind fsspec: join, read small files, open shards for range reads."""

    url: str
    cache_dir: Path | None = None
    block_bytes: int = DEFAULT_BLOCK_BYTES

    def __post_init__(self) -> None:
        self.url = self.url.rstrip("/")
        self.chained = "::" in self.url
        protocol = _protocol(self.url)
        if not self.chained and protocol not in CACHED_PROTOCOLS + UNCACHED_PROTOCOLS:
            known = ", ".join(p + "://" for p in CACHED_PROTOCOLS + UNCACHED_PROTOCOLS)
            raise InputError(
                f"unsupported dataset URL protocol {protocol}:// (known: {known})", self.url
            )
        try:
            import fsspec

            self.fs, self.path = fsspec.core.url_to_fs(self.url, **_options(protocol))
        except ImportError as exc:
            raise InputError(
                f"cannot open {protocol}:// URLs: {exc} (pip install it, or the interop extra)",
                self.url,
            ) from exc
        except (ValueError, OSError) as exc:
            raise InputError(f"cannot open the dataset URL ({exc})", self.url) from exc
        self.cached = None  # the block-cached filesystem, made once meta/shards.json is read

    def join(self, rel: str) -> str:
        return f"{self.url}/{rel}"

    def _target(self, rel: str) -> str:
        return f"{self.path.rstrip('/')}/{rel}"

    def is_file(self, rel: str) -> bool:
        try:  # not fs.isfile, which answers False on a timeout too
            return self.fs.info(self._target(rel)).get("type") == "file"
        except FileNotFoundError as exc:
            cause = exc.__cause__  # fsspec's http raises FileNotFoundError from any failure
            if cause is None or type(cause).__name__ in (
                "FileNotFoundError",
                "ClientResponseError",
            ):
                return False
            raise InputError(
                f"cannot reach the dataset ({reason_of(cause)})", self.join(rel)
            ) from exc
        except (OSError, ValueError) as exc:
            raise InputError(
                f"cannot reach the dataset ({reason_of(exc)})", self.join(rel)
            ) from exc

    def read_bytes(self, rel: str, max_bytes: int | None = None) -> bytes:
        """A whole small file (the meta JSON files), uncached, read as a stream of at
        most ``max_bytes`` (a server sending without end is cut off and refused)."""
        max_bytes = MAX_META_BYTES if max_bytes is None else max_bytes
        streaming = {"block_size": 0} if _protocol(self.url) in ("http", "https") else {}
        chunks, total = [], 0
        try:
            with self.fs.open(self._target(rel), "rb", **streaming) as fh:
                while total <= max_bytes:
                    chunk = fh.read(min(2**20, max_bytes + 1 - total))
                    if not chunk:
                        break
                    chunks.append(chunk)
                    total += len(chunk)
        except FileNotFoundError as exc:
            raise InputError("cannot read (no such file)", self.join(rel)) from exc
        except (OSError, ValueError) as exc:
            raise InputError(f"cannot read ({reason_of(exc)})", self.join(rel)) from exc
        except AttributeError as exc:  # a chain whose cache cannot wrap the store's files
            if not self.chained:
                raise
            raise InputError(_chain_why(exc), self.join(rel)) from exc
        if total > max_bytes:
            raise InputError(
                f"is longer than {max_bytes:,} bytes, more than a meta file holds; refused",
                self.join(rel),
            )
        return b"".join(chunks)

    def start_cache(self, shards_json: bytes) -> None:
        """Put shard reads behind a block cache keyed by the URL and ``shards_json``."""
        if self.chained or _protocol(self.url) in UNCACHED_PROTOCOLS:
            return  # a chain names its own cache; memory needs none
        from fsspec.implementations.cached import CachingFileSystem

        key = hashlib.sha256(self.url.encode() + b"\0" + shards_json).hexdigest()[:32]
        storage = Path(self.cache_dir or default_cache_dir()) / key
        try:
            storage.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            msg = f"cannot create the remote-read cache ({exc.strerror})"
            raise InputError(msg, storage) from exc
        _raise_failed_ranges(self.fs)
        self.cached = CachingFileSystem(
            fs=self.fs,
            cache_storage=str(storage),
            check_files=False,  # the key holds every shard's sha256
            expiry_time=False,
        )

    def _rel(self, rel_or_url: str) -> str:
        return rel_or_url[len(self.url) + 1 :] if rel_or_url.startswith(self.url) else rel_or_url

    def size(self, rel_or_url: str) -> int | None:
        """The file's size as the store lists it, read without its contents (None: the
        store gives none); a missing file raises ``FileNotFoundError``."""
        rel = self._rel(rel_or_url)
        try:
            size = self.fs.info(self._target(rel)).get("size")
        except FileNotFoundError as exc:
            cause = exc.__cause__  # fsspec's http raises FileNotFoundError from any failure
            if cause is None or not is_connection_error(cause):
                raise
            why = f"cannot reach the dataset ({reason_of(cause)})"
            raise InputError(why, self.join(rel)) from exc
        except (OSError, ValueError) as exc:
            why = f"cannot reach the dataset ({reason_of(exc)})"
            raise InputError(why, self.join(rel)) from exc
        return size if isinstance(size, int) and not isinstance(size, bool) else None

    def open(self, rel_or_url: str):
        """A random-access binary file for pyarrow (range reads, cached blocks)."""
        rel = self._rel(rel_or_url)
        fs = self.cached or self.fs
        try:
            f = fs.open(self._target(rel), "rb", block_size=self.block_bytes)
        except FileNotFoundError:
            raise
        except (OSError, ValueError) as exc:
            raise InputError(f"cannot open ({exc})", self.join(rel)) from exc
        except AttributeError as exc:  # a chain whose cache cannot wrap the store's files
            if not self.chained:
                raise
            raise InputError(_chain_why(exc), self.join(rel)) from exc
        if self.cached is not None:
            _keep_good_blocks(f, self.cached)
        return f

    def cache_folder(self) -> Path | None:
        """The folder of this dataset's cached blocks (None when uncached)."""
        return None if self.cached is None else Path(self.cached.storage[-1])


def _keep_good_blocks(f, cached) -> None:
    """Have the block cache of ``f`` (fsspec's sparse file) keep only whole answers and
    list its blocks on disk as they arrive, so that another process reuses them.

    fsspec marks blocks as cached before it fetches them and saves that list when a file
    is closed: a range answered short would fail with an IndexError, a failed fetch would
    leave its blocks listed (read back as zeros), and blocks of a file kept open would be
    fetched again by every other process. Here a short answer fails the read as the
    server's, a failed fetch unlists its blocks, and the list is saved after each fetch.
    """
    from fsspec.caching import MMapCache

    blocks = getattr(f, "cache", None)
    if not isinstance(blocks, MMapCache):  # a file cached whole is a local file
        return
    fetch_ranges, fetch_one, fetch = blocks.multi_fetcher, blocks.fetcher, blocks._fetch

    def whole_ranges(ranges):
        parts = list(fetch_ranges(ranges))
        if len(parts) != len(ranges):
            raise ConnectionError(f"{len(parts)} answers to {len(ranges)} range requests")
        for (start, stop), part in zip(ranges, parts, strict=True):
            _check_length(part, start, stop)
        return parts

    def whole_range(start, stop):
        return _check_length(fetch_one(start, stop), start, stop)

    def fetch_listed(start, end):
        before = set(blocks.blocks)
        try:
            data = fetch(start, end)
        except BaseException:
            blocks.blocks.intersection_update(before)  # the same set: fsspec's list holds it
            raise
        if len(blocks.blocks) > len(before):
            try:
                cached.save_cache()
            except OSError as exc:
                where = cached.storage[-1]
                why = f"cannot save the remote-read cache's block list ({exc.strerror or exc})"
                raise InputError(why, where) from exc
        return data

    if fetch_ranges is not None:
        blocks.multi_fetcher = whole_ranges
    blocks.fetcher, blocks._fetch = whole_range, fetch_listed


def _check_length(part: bytes, start: int, stop: int) -> bytes:
    if len(part) != stop - start:
        raise ConnectionError(  # an OSError: readers name the file and this
            f"the server sent {len(part):,} bytes for a range of {stop - start:,} "
            f"(bytes {start}-{stop - 1})"
        )
    return part
