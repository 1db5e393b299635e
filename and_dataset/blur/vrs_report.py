"""What ``blur-vrs`` did to each selected camera stream, as the command reports it."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

SHOWN = 3  # frames copied unblurred that the report line names (the rest: in --log)


@dataclass
class StreamReport:
    stream_id: str
    image_format: str = ""
    frames: int = 0
    frames_with_detections: int = 0
    boxes: int = 0
    action: str = "blurred"  # or "copied UNBLURRED (<reason>)": the whole stream
    # single frames that did not decode, copied unblurred: "record #<i> at <t> s"
    unblurred_frames: list[str] = field(default_factory=list)

    def line(self) -> str:
        head = f"{self.stream_id} ({self.image_format}): {self.frames} frames"
        if self.action != "blurred":
            return f"{head} {self.action}"
        text = f"{head}, {self.frames_with_detections} with detections, {self.boxes} boxes blurred"
        bad = self.unblurred_frames
        if bad:
            more = f" and {len(bad) - SHOWN} more (see --log)" if len(bad) > SHOWN else ""
            text += (
                f"; {len(bad)} frame(s) copied UNBLURRED, they did not decode: "
                f"{', '.join(bad[:SHOWN])}{more}"
            )
        return text


@dataclass
class VrsBlurReport:
    source: Path
    output: Path
    streams: dict[str, StreamReport] = field(default_factory=dict)
    detector: dict = field(default_factory=dict)

    def lines(self) -> list[str]:
        return [s.line() for s in self.streams.values()]
