"""Checks of a transformers model folder for ``and-train people``: its preprocessing
settings are bounded and its weights load completely into the model class its
config.json names, so a damaged or mismatched folder is one error line naming it."""

from __future__ import annotations

import json
import math
from pathlib import Path

from and_dataset.core.errors import InputError
from and_dataset.lookout.model.quiet_hf import quiet_transformers

MAX_IMAGE_PX = 4096  # the largest model input side accepted (people models take ~0.5-1.5k)
SIZE_KEYS = ("height", "width", "shortest_edge", "longest_edge")


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def _side(value, name: str, path: Path) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= MAX_IMAGE_PX:
        raise InputError(
            f"preprocessor_config.json: {name} {value!r} is not a whole number of pixels "
            f"in 1..{MAX_IMAGE_PX}",
            path,
        )
    return value


def _numbers(value, name: str, path: Path, count: int | None, positive: bool) -> None:
    values = value if isinstance(value, list) else [value]
    ok = (count is None or len(values) == count) and all(
        isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) for v in values
    )
    if ok and positive:
        ok = all(v > 0 for v in values)
    if not ok:
        want = f"{count} " if count else "a "
        kind = "positive finite number" if positive else "finite number"
        raise InputError(
            f"preprocessor_config.json: {name} {value!r} is not {want}{kind}"
            + ("s" if count else ""),
            path,
        )


def preprocessor_settings(path: Path) -> dict:
    """The folder's preprocessor_config.json, refused unless its image sizes are whole
    pixel counts up to ``MAX_IMAGE_PX`` and its rescale / mean / std are finite (std > 0)."""
    try:
        given = json.loads((Path(path) / "preprocessor_config.json").read_text())
    except (OSError, ValueError) as exc:
        msg = f"has no readable image processor (preprocessor_config.json: {exc})"
        raise InputError(msg, path) from exc
    if not isinstance(given, dict):
        raise InputError("preprocessor_config.json: is not a JSON object", path)
    for key in ("size", "crop_size", "pad_size"):
        size = given.get(key)
        if size is None:
            continue
        if isinstance(size, dict):
            unknown = sorted(set(size) - set(SIZE_KEYS))
            if unknown:
                msg = f"preprocessor_config.json: {key} has unknown key {unknown[0]!r}"
                raise InputError(msg, path)
            for side, value in size.items():
                _side(value, f"{key}.{side}", path)
        else:
            _side(size, key, path)
    for key in ("size_divisor", "ensure_multiple_of"):
        if given.get(key) is not None:
            _side(given[key], key, path)
    if "rescale_factor" in given:
        _numbers(given["rescale_factor"], "rescale_factor", path, None, positive=True)
    if "image_mean" in given:
        _numbers(given["image_mean"], "image_mean", path, 3, positive=False)
    if "image_std" in given:
        _numbers(given["image_std"], "image_std", path, 3, positive=True)
    return given


def load_weights(cls, path: Path):
    """``cls.from_pretrained`` of a local folder, refused unless every weight of the model
    comes from the folder's file and every weight of the file has its place in the model
    (a fresh random init passed off as the model's output otherwise)."""
    from safetensors import SafetensorError

    try:
        with quiet_transformers():  # its load report: the error line below says it
            model, info = cls.from_pretrained(
                str(path), local_files_only=True, output_loading_info=True
            )
    except (OSError, ValueError, RuntimeError, TypeError, KeyError, SafetensorError) as exc:
        if "ignore_mismatched_sizes" in str(exc):  # its report of the shapes is not shown
            msg = "model weights do not fit its config.json: weights of another shape"
            raise InputError(msg, path) from exc
        raise InputError(f"model weights are not loadable ({_first_line(exc)})", path) from exc
    for key, what in (
        ("missing_keys", "missing from the weights file"),
        ("mismatched_keys", "of another shape in the weights file"),
        ("unexpected_keys", "in the weights file but not in the model"),
    ):
        names = sorted(str(k[0] if isinstance(k, tuple) else k) for k in info.get(key) or [])
        if names:
            raise InputError(
                f"model weights do not fit its config.json: {len(names)} weights {what} "
                f"(first: {names[0]})",
                path,
            )
    if info.get("error_msgs"):
        msg = f"model weights are not loadable ({_first_line(Exception(info['error_msgs'][0]))})"
        raise InputError(msg, path)
    return model
