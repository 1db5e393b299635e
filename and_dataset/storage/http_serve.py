"""Serve a folder read-only over HTTP on 127.0.0.1 with single-range requests (tests, bench).

``http.server`` answers every GET with the whole file; object stores and web servers
answer ``Range: bytes=a-b`` with 206 and those bytes, which is what remote readers rely
on. The server counts requests and bytes sent and stops answering (503) past a bound.
"""

from __future__ import annotations

import contextlib
import re
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

_RANGE = re.compile(r"bytes=(\d+)-(\d*)$")


@dataclass
class Traffic:
    """What the server sent: requests, range requests, body bytes, (path, first, last byte)."""

    requests: int = 0
    gets: int = 0
    ranges: int = 0
    body_bytes: int = 0
    paths: list[str] = field(default_factory=list)
    sent: list[tuple[str, int, int]] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)


def _handler(folder: Path, traffic: Traffic, max_requests: int, delay_s: float):
    class Handler(SimpleHTTPRequestHandler):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, directory=str(folder), **kwargs)

        def log_message(self, *args) -> None:  # quiet
            pass

        def _count(self, body: int, ranged: bool, span: tuple[int, int] | None = None) -> bool:
            with traffic.lock:
                if span is not None:
                    traffic.sent.append((self.path, *span))
                traffic.requests += 1
                traffic.gets += self.command == "GET"
                traffic.ranges += ranged
                traffic.body_bytes += body
                traffic.paths.append(self.path)
                return traffic.requests <= max_requests

        def do_HEAD(self) -> None:
            time.sleep(delay_s)
            if not self._count(0, False):
                self.send_error(503, "request bound reached")
                return
            super().do_HEAD()

        def do_GET(self) -> None:
            time.sleep(delay_s)
            path = Path(self.translate_path(self.path))
            match = _RANGE.match(self.headers.get("Range", ""))
            if not path.is_file():
                self._count(0, False)
                self.send_error(404)
                return
            size = path.stat().st_size
            start, end = 0, size - 1
            if match:
                start = int(match.group(1))
                end = min(int(match.group(2)) if match.group(2) else end, size - 1)
            if not self._count(max(0, end - start + 1), bool(match), (start, end)):
                self.send_error(503, "request bound reached")
                return
            if match and start >= size:
                self.send_error(416)
                return
            with path.open("rb") as fh:
                fh.seek(start)
                body = fh.read(end - start + 1)
            self.send_response(206 if match else 200)
            self.send_header("Content-Type", "application/octet-stream")
            self.send_header("Accept-Ranges", "bytes")
            self.send_header("Content-Length", str(len(body)))
            if match:
                self.send_header("Content-Range", f"bytes {start}-{end}/{size}")
            self.end_headers()
            self.wfile.write(body)

    return Handler


@contextlib.contextmanager
def serve_folder(
    folder: Path, max_requests: int = 10_000, delay_s: float = 0.0
) -> Iterator[tuple[str, Traffic]]:
    """``with serve_folder(p) as (url, traffic)``: ``url`` is ``http://127.0.0.1:<port>``;
    ``delay_s`` is added before every answer (a store's latency)."""
    traffic = Traffic()
    handler = _handler(Path(folder), traffic, max_requests, delay_s)
    server = ThreadingHTTPServer(("127.0.0.1", 0), handler)
    server.daemon_threads = True
    thread = threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.05})
    thread.daemon = True
    thread.start()
    try:
        yield f"http://127.0.0.1:{server.server_address[1]}", traffic
    finally:
        server.shutdown()
        server.server_close()
        thread.join(timeout=5)
