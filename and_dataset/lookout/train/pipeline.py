"""The whole loop on synthetic data: recordings over several locations -> an AND dataset
with one location held out -> ``and-train fit`` runs -> ``and-train eval``.

Used by ``bench/results.py`` (docs/results.md) and ``and-train demo``. Synthetic frames
carry no real faces, so the datasets skip the blur stage (``allow_unblurred``).
"""

from __future__ import annotations

import shlex
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from and_dataset.core.errors import AndError


@dataclass(frozen=True)
class Location:
    """One synthetic recording: its scene seed names its location."""

    seed: int
    eye_height_m: float | None = None
    # its street family (synthetic SceneOptions.layout) where it is not the preset's or
    # the test split's (SynthDatasetConfig.test_layout); None: theirs
    layout: str | None = None


@dataclass(frozen=True)
class SynthDatasetConfig:
    """Recordings, scenes and clips; the last ``n_test`` locations are the test split
    (``locations``: ``Location``s, or bare seeds for ``Location(seed)``)."""

    locations: tuple[Location, ...]
    duration_s: float = 90.0
    render_px: int = 128  # synthetic fisheye frame width
    frame_px: int = 64  # stored (undistorted, upright) frame side
    focal_px: float = 18.75  # the AND build's 150 px at 512, scaled
    walkway_width_m: float = 6.0
    planters_per_100m: float = 12.0
    crowd_per_100m2: float = 3.0
    overhangs_per_100m: float = 6.0
    clip_stride_s: float = 0.3  # time between clip starts
    length_m: float = 80.0  # walkway length
    # a named street (and_dataset.synthetic.presets): its values replace the scene and
    # walker values above that it names
    preset: str | None = None
    n_test: int = 1  # held-out locations, the last ones
    # the held-out locations' street family (synthetic SceneOptions.layout, e.g.
    # "junctions": train on straight streets, test on unseen ones); None: as the others
    test_layout: str | None = None

    def __post_init__(self):
        from and_dataset.synthetic.scene import LAYOUTS

        if self.test_layout is not None and self.test_layout not in LAYOUTS:
            raise AndError(
                f"test_layout must be one of {', '.join(LAYOUTS)}, got {self.test_layout!r}"
            )
        locations = tuple(
            Location(x) if isinstance(x, int) and not isinstance(x, bool) else x
            for x in self.locations
        )  # a bare seed is the location of that seed
        object.__setattr__(self, "locations", locations)
        for loc in locations:
            if not isinstance(loc, Location):
                raise AndError(f"locations: {loc!r} is neither a Location nor a seed")
            if loc.layout is not None and loc.layout not in LAYOUTS:
                raise AndError(
                    f"location {loc.seed}: layout must be one of {', '.join(LAYOUTS)}, "
                    f"got {loc.layout!r}"
                )

    def layout_of(self, loc: Location) -> str | None:
        """The street family ``loc`` is built on where it is not the preset's (None)."""
        if loc.layout is not None:
            return loc.layout
        if self.test_layout is not None and loc in self.locations[-self.n_test :]:
            return self.test_layout
        return None

    def location_name(self, loc: Location) -> str:
        layout = self.layout_of(loc)
        return f"street_{loc.seed}" if layout in (None, "straight") else f"{layout}_{loc.seed}"

    @property
    def test_location(self) -> str:
        return self.location_name(self.locations[-1])

    @property
    def test_locations(self) -> tuple[str, ...]:
        return tuple(self.location_name(x) for x in self.locations[-self.n_test :])


def build_synthetic_dataset(
    cfg: SynthDatasetConfig, out: Path, workers: int = 1, progress: bool = False, say=print
) -> Path:
    """Synthesise, ingest and segment every location into ``out/dataset`` (returned);
    recordings and ingested folders already complete with the same options are reused."""
    from and_dataset.clips.segment import ClipConfig, SplitConfig
    from and_dataset.ingest.recording import IngestConfig, ingest_recording
    from and_dataset.shards.writer import SegmentConfig, build_dataset
    from and_dataset.sources.folder import open_synthetic_recording
    from and_dataset.synthetic import SceneOptions, SynthOptions, WalkOptions, replace, synthesize
    from and_dataset.synthetic.presets import with_preset

    clip = ClipConfig(stride_s=cfg.clip_stride_s)
    scene = SceneOptions(
        length_m=cfg.length_m,
        walkway_width_m=cfg.walkway_width_m,
        planters_per_100m=cfg.planters_per_100m,
        crowd_per_100m2=cfg.crowd_per_100m2,
        overhangs_per_100m=cfg.overhangs_per_100m,
    )
    works = []
    for loc in cfg.locations:
        t = time.perf_counter()
        name = cfg.location_name(loc)
        opts = SynthOptions(
            seed=loc.seed,
            duration_s=cfg.duration_s,
            image_size=cfg.render_px,
            frame_stride=round(clip.step_s * SynthOptions().fps),  # the clip frames only
            scene=scene,
            walker=WalkOptions(eye_height_m=loc.eye_height_m),
        )
        opts = with_preset(opts, cfg.preset)
        if cfg.layout_of(loc) is not None:
            opts = replace(opts, scene__layout=cfg.layout_of(loc))
        rec = synthesize(out / "recordings", opts, name=name, workers=workers, progress=progress)
        ingested = ingest_recording(
            open_synthetic_recording(rec.path, location=name),
            out / "work",
            IngestConfig(
                width=cfg.frame_px, height=cfg.frame_px, focal=cfg.focal_px, every_s=clip.step_s
            ),
            progress=progress,
            frame_workers=workers,
        )
        works.append(ingested.path)
        say(f"  {name}: synthesised and ingested in {time.perf_counter() - t:.1f} s")
    segment = SegmentConfig(
        clip=clip, split=SplitConfig(test_locations=cfg.test_locations), allow_unblurred=True
    )
    build_dataset(works, out / "dataset", segment, progress=progress, overwrite=True)
    return out / "dataset"


@dataclass
class Step:
    """One command of the loop, as run (and as docs/results.md prints it)."""

    argv: list[str]
    seconds: float = 0.0
    output: str = field(default="", repr=False)

    @property
    def line(self) -> str:
        return shlex.join(self.argv)


def run_cli(argv: list[str], say=print, echo: bool = False) -> Step:
    """Run ``and-train ...`` (``argv[0] == "and-train"``) in a fresh interpreter, timed."""
    if argv[0] != "and-train":
        raise ValueError(f"not an and-train command: {argv}")
    cmd = [sys.executable, "-c", "from and_cli.train import main; main()", *argv[1:]]
    say(f"$ {shlex.join(argv)}")
    t = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True)
    step = Step(argv, time.perf_counter() - t, proc.stdout + proc.stderr)
    if proc.returncode != 0:
        tail = step.output.strip().splitlines()[-1:] or ["(no output)"]
        raise AndError(f"{shlex.join(argv[:2])} failed: {tail[0]}")
    if echo:
        say(proc.stdout.rstrip())
    return step


def fit_argv(data: Path, out: Path, sets: list[str], model: str | None = None) -> list[str]:
    argv = ["and-train", "fit", "--data", str(data), "--out", str(out), "--quiet", "--overwrite"]
    argv += ["--model", model] if model else []
    for s in sets:
        argv += ["--set", s]
    return argv


def eval_argv(
    data: Path,
    out: Path,
    methods: list[str],
    people: Path | None = None,
    astar_cell_m: float | None = None,
) -> list[str]:
    """``and-train eval`` of ``methods`` on the test split; ``astar_cell_m``: the A* grid
    (the model's XZ voxel; default: the runs' among the methods)."""
    argv = ["and-train", "eval", "--data", str(data), "--split", "test", "--out", str(out)]
    argv += ["--methods", ",".join(methods), "--quiet", "--overwrite"]
    argv += ["--astar-cell", f"{astar_cell_m:g}"] if astar_cell_m is not None else []
    return argv + (["--people", f"synthetic:{people}"] if people else [])
