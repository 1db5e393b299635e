"""``blur --image``: blur one image file or a folder of images, for quick checks."""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

from and_dataset.blur.engine import Engine, FrameJob
from and_dataset.blur.recording import BlurConfig
from and_dataset.core.atomic import BLURRED_IMAGES, IMAGE_EXTENSIONS, building, check_output
from and_dataset.core.errors import InputError, OutputError
from and_dataset.core.file_outputs import check_file_output, writing_file
from and_dataset.core.safe_files import open_temp

MARKER = ".and-blur.json"  # marks a folder of blurred images this command wrote


@dataclass(frozen=True)
class ImageBlurResult:
    source: Path
    output: Path
    boxes: list  # Detections.to_json()


def _pairs(source: Path, out: Path) -> list[tuple[Path, Path]]:
    if source.is_file():
        target = out / source.name if out.is_dir() else out
        return [(source, target)]
    if not source.is_dir():
        raise InputError("image or folder not found", source)
    images = sorted(
        p for p in source.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_EXTENSIONS
    )
    if not images:
        raise InputError(f"no images ({', '.join(IMAGE_EXTENSIONS)}) in this folder", source)
    if out.exists() and not out.is_dir():
        raise OutputError("output for a folder of images must be a folder", out)
    return [(p, out / p.name) for p in images]


def check_targets(source: Path, out: Path, overwrite: bool) -> list[tuple[Path, Path]]:
    """(image, output) pairs, after checking that no output destroys a file it should not."""
    pairs = _pairs(Path(source), Path(out))
    if Path(source).is_file():
        check_file_output(pairs[0][1], overwrite, [source])
    else:
        check_output(out, BLURRED_IMAGES, overwrite, inputs=[source])
    return pairs


def blur_images(
    source: Path | str,
    out: Path | str,
    engine: Engine,
    cfg: BlurConfig,
    overwrite: bool = False,
) -> list[ImageBlurResult]:
    """Blur ``source`` (a file or a folder's images) into ``out`` (a file, or a folder the
    command owns); existing outputs are replaced only with ``overwrite``."""
    cfg.check()
    source, out = Path(source), Path(out)
    pairs = check_targets(source, out, overwrite)
    if source.is_file():
        with writing_file(pairs[0][1], overwrite, [source]) as tmp:
            return _blur_pairs(pairs, engine, cfg, into=tmp)
    with building(out, BLURRED_IMAGES, overwrite) as tmp:
        results = _blur_pairs([(src, tmp / dst.name) for src, dst in pairs], engine, cfg)
        marker = {"format": "and-blurred-images", "source": str(source.resolve())}
        (tmp / MARKER).write_text(json.dumps(marker) + "\n")
    return [ImageBlurResult(r.source, out / r.output.name, r.boxes) for r in results]


def _blur_pairs(
    pairs, engine: Engine, cfg: BlurConfig, into: Path | None = None
) -> list[ImageBlurResult]:
    """Blur each (image, output) pair; ``into``: where the one output's file goes first
    (the temporary file of ``writing_file``), else each output's own place."""
    for _, target in pairs:
        if not target.parent.is_dir():
            try:
                target.parent.mkdir(parents=True)
            except OSError as exc:
                raise OutputError(
                    f"cannot create the folder ({exc.strerror})", target.parent
                ) from exc
        if target.suffix.lower() not in IMAGE_EXTENSIONS:
            raise OutputError("output file needs an image extension (.jpg, .png, ...)", target)
    jobs = [FrameJob(i, str(src), str(dst)) for i, (src, dst) in enumerate(pairs)]
    batches = [jobs[i : i + cfg.batch_size] for i in range(0, len(jobs), cfg.batch_size)]
    results: dict[int, ImageBlurResult] = {}
    for outcomes, _ in engine.run(batches, cfg.style, cfg.jpeg_quality):
        for o in outcomes:
            if o.tmp is not None and into is None:
                os.replace(o.tmp, o.out_path)
            elif o.tmp is not None:  # into the file writing_file made (it checks it is still that)
                try:
                    with open(o.tmp, "rb") as src, open_temp(into) as dst:
                        shutil.copyfileobj(src, dst)
                finally:
                    os.unlink(o.tmp)
            results[o.key] = ImageBlurResult(Path(o.path), Path(o.out_path), o.boxes)
    return [results[i] for i in range(len(jobs))]
