"""Reading files that come with a dataset without running code or leaving its folder.

A pickle can name any importable callable and have it called while loading; a ``.npy``
can hold a pickle; a manifest entry can name ``/etc/passwd``. Everything the toolkit
reads from a dataset or a release folder goes through these functions: pickles through
an unpickler that knows only plain data, arrays with ``allow_pickle=False``, relative
paths checked to stay inside their root.
"""

from __future__ import annotations

import io
import os
import pickle
from pathlib import Path, PurePosixPath

import numpy as np

from and_dataset.core.errors import InputError

# The only globals a data pickle may name: NumPy scalars, dtypes and plain arrays. Every
# other global (os.system, builtins.eval, a class) is refused before anything is called.
_NUMPY_GLOBALS = {
    ("numpy.core.multiarray", "scalar"),
    ("numpy._core.multiarray", "scalar"),
    ("numpy.core.multiarray", "_reconstruct"),
    ("numpy._core.multiarray", "_reconstruct"),
    ("numpy", "dtype"),
    ("numpy", "ndarray"),
}
_PLAIN = (list, tuple, dict, int, float, str, bytes, bool, type(None))
NUMERIC_KINDS = "biuf"  # bool, signed, unsigned, float


class _DataUnpickler(pickle.Unpickler):
    def __init__(self, data: bytes, path: Path):
        super().__init__(io.BytesIO(data))
        self.path = path

    def find_class(self, module: str, name: str):
        if (module, name) in _NUMPY_GLOBALS:
            return super().find_class(module, name)
        raise InputError(
            f"holds a {module}.{name}, which a data file has no reason to hold; refused "
            "without loading it (only lists, tuples, dicts, numbers, strings and NumPy "
            "numbers are read)",
            self.path,
        )


def _check_plain(obj, path: Path, depth: int = 0) -> None:
    """Refuse anything in a loaded pickle other than plain data and numeric NumPy values."""
    if depth > 50:
        raise InputError("is nested more than 50 levels deep", path)
    if isinstance(obj, np.generic | np.ndarray):
        if obj.dtype.kind not in NUMERIC_KINDS:
            raise InputError(f"holds a NumPy value of dtype {obj.dtype}; numbers expected", path)
        return
    if not isinstance(obj, _PLAIN):
        raise InputError(f"holds a {type(obj).__name__}; plain data expected", path)
    if isinstance(obj, list | tuple):
        for item in obj:
            _check_plain(item, path, depth + 1)
    elif isinstance(obj, dict):
        for key, value in obj.items():
            _check_plain(key, path, depth + 1)
            _check_plain(value, path, depth + 1)


def load_data_pickle(path: Path | str):
    """A pickle of plain data (lists, tuples, dicts, numbers, strings, NumPy numbers),
    loaded without calling any other global; anything else is refused with its name."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise InputError(f"cannot read ({exc.strerror})", path) from exc
    try:
        obj = _DataUnpickler(data, path).load()
    except InputError:
        raise
    except (pickle.UnpicklingError, EOFError, ValueError, TypeError, AttributeError) as exc:
        raise InputError(f"not a readable pickle ({exc})", path) from exc
    _check_plain(obj, path)
    return obj


def load_npy(path: Path | str, shapes: tuple[tuple[int | None, ...], ...] | None = None):
    """A numeric ``.npy`` array read with ``allow_pickle=False``; ``shapes`` lists the
    accepted shapes (None: any length on that axis)."""
    path = Path(path)
    try:
        arr = np.load(path, allow_pickle=False)
    except OSError as exc:
        raise InputError(f"cannot read ({exc.strerror or exc})", path) from exc
    except ValueError as exc:
        raise InputError(f"not a plain NumPy array file ({exc})", path) from exc
    if not isinstance(arr, np.ndarray):
        raise InputError("is an .npz archive; one array (.npy) expected", path)
    if arr.dtype.kind not in NUMERIC_KINDS:
        raise InputError(f"holds dtype {arr.dtype}; numbers expected", path)
    if shapes is not None and not any(_fits(arr.shape, s) for s in shapes):
        want = " or ".join("x".join("N" if n is None else str(n) for n in s) for s in shapes)
        raise InputError(f"has shape {arr.shape}, expected {want}", path)
    return arr


def _fits(shape: tuple[int, ...], want: tuple[int | None, ...]) -> bool:
    return len(shape) == len(want) and all(
        w is None or w == n for n, w in zip(shape, want, strict=True)
    )


def relative_path_problem(rel: object) -> str | None:
    """Why ``rel`` (a path read from a data file) is not a plain relative path inside its
    root, or None: absolute paths, ``..``, backslashes, URLs and empty names are refused."""
    if not isinstance(rel, str) or not rel:
        return f"path {rel!r} is not a non-empty string"
    if "://" in rel or "\\" in rel or "\0" in rel or rel.startswith(("/", "~")):
        return f"path {rel!r} is not relative to the dataset folder"
    parts = PurePosixPath(rel).parts
    if any(p in ("..", "") for p in parts) or (len(rel) > 1 and rel[1] == ":"):
        return f"path {rel!r} leaves the dataset folder"
    return None


def contained(root: Path, rel: str, source: Path | str) -> Path:
    """``root / rel`` for a relative path read from ``source``, refused when it is not
    relative, climbs out with ``..`` or reaches outside ``root`` through a symlink."""
    problem = relative_path_problem(rel)
    if problem is not None:
        raise InputError(f"{problem}; paths in it must stay inside {root}", source)
    path = Path(root) / rel
    real_root = os.path.realpath(root)
    real = os.path.realpath(path)
    if real != real_root and not real.startswith(real_root.rstrip(os.sep) + os.sep):
        raise InputError(
            f"path {rel!r} leads outside {root} (a symlink to {real}); refused", source
        )
    return path
