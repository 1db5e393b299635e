"""What segmenting into shards is configured by, and one recording as segmented: the types
the shard writer, its file planner and its meta/ writer share."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

from and_dataset.clips.segment import BlurState, Clip, ClipConfig, ClipFrames, SplitConfig
from and_dataset.core.checks import check_segment
from and_dataset.ingest.ingested import IngestedRecording


@dataclass(frozen=True)
class SegmentConfig:
    clip: ClipConfig = field(default_factory=ClipConfig)
    split: SplitConfig = field(default_factory=SplitConfig)
    shard_bytes: int = 256 * 1024 * 1024  # target JPEG bytes per shard
    row_group_frames: int = 64  # >= clip length, so a clip spans at most two row groups
    allow_unblurred: bool = False
    compression: str = "zstd"

    def check(self) -> None:
        check_segment(self)


@dataclass
class SegmentedRecording:
    """One ingested recording as segmented: its clips, drops, blur state and stats."""

    ing: IngestedRecording
    frames: ClipFrames
    location: str
    split: str
    clips: list[Clip]
    drops: Counter
    blur: BlurState
    stats: dict
    gaze: dict | None
    depth: dict[int, bytes] | None = None  # row -> stored depth PNG (None: no depth column)
    folder_id: tuple[int, ...] | None = None  # its folder's and manifest's ids when read began
