"""Reading files that come with a dataset without running code or leaving its folder.

A pickle can name any importable callable and have it called while loading; a ``.npy``
can hold a pickle; a manifest entry can name ``/etc/passwd``. Everything the toolkit
reads from a dataset or a release folder goes through these functions: pickles through
an unpickler that knows only plain data, arrays with ``allow_pickle=False``, relative
paths checked to stay inside their root.
"""

from __future__ import annotations

import contextlib
import io
import os
import pickle
import re
import stat
import tokenize
from pathlib import Path, PurePosixPath

import numpy as np

from and_dataset.core.errors import InputError

# The only globals a data pickle may name: NumPy scalars, dtypes and plain arrays. Every
# other global (os.system, builtins.eval, a class) is refused before anything is called,
# and these are called only through checks of their arguments (_checked_global).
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
# Work budget of one data pickle: its size on disk, the objects of the tree it unfolds to
# (a shared reference counts once per place it is used: what a reader walking it visits)
# and the bytes of the arrays it builds, each checked before the work is done.
MAX_PICKLE_BYTES = 256 * 2**20
MAX_PICKLE_NODES = 10_000_000
MAX_PICKLE_ARRAY_BYTES = 256 * 2**20
MAX_NPY_BYTES = 4 * 2**30
_DTYPE_CODE = re.compile(r"^[<>=|]?[biuf][1248]$|^[?bBhHiIlLqQefdg]$")


class _NdarrayName:
    """What ``numpy.ndarray`` resolves to in a data pickle: usable as the class argument
    of ``_reconstruct`` (how NumPy pickles arrays), refused when called, since calling it
    makes an array with any strides over any buffer (a (10**12, 2) view of 2 bytes)."""

    def __init__(self, path: Path):
        self.path = path

    def __call__(self, *args, **kwargs):
        raise InputError(
            "builds a numpy.ndarray with its own shape, strides and buffer; refused (NumPy "
            "pickles arrays through _reconstruct)",
            self.path,
        )


class _DataUnpickler(pickle.Unpickler):
    def __init__(self, data: bytes, path: Path):
        super().__init__(io.BytesIO(data))
        self.path = path
        self.array_bytes = 0

    def find_class(self, module: str, name: str):
        if (module, name) in _NUMPY_GLOBALS:
            return self._checked_global(name, super().find_class(module, name))
        raise InputError(
            f"holds a {module}.{name}, which a data file has no reason to hold; refused "
            "without loading it (only lists, tuples, dicts, numbers, strings and NumPy "
            "numbers are read)",
            self.path,
        )

    def _checked_global(self, name: str, real):
        path = self.path
        if name == "ndarray":
            return _NdarrayName(path)
        if name == "dtype":

            def dtype(spec, *args):
                if not (isinstance(spec, str) and _DTYPE_CODE.match(spec)):
                    raise InputError(f"holds a NumPy dtype {spec!r:.40}; numbers expected", path)
                return real(spec, *args)

            return dtype
        if name == "scalar":

            def scalar(dtype, data=b"", *args):
                if not isinstance(dtype, np.dtype) or dtype.kind not in NUMERIC_KINDS:
                    raise InputError(f"holds a NumPy scalar of dtype {dtype!r:.40}", path)
                if not isinstance(data, bytes) or len(data) != dtype.itemsize:
                    raise InputError("holds a NumPy scalar whose bytes do not fit its dtype", path)
                return real(dtype, data, *args)

            return scalar

        def _reconstruct(cls, shape, dtype, *args):  # NumPy writes (ndarray, (0,), b"b")
            if not isinstance(cls, _NdarrayName):
                raise InputError("holds an array of a class other than numpy.ndarray", path)
            ok = isinstance(shape, tuple) and all(
                isinstance(n, int) and not isinstance(n, bool) and 0 <= n for n in shape
            )
            if not ok or len(shape) > 32:
                raise InputError(f"holds an array of shape {shape!r:.60}; refused", path)
            try:
                itemsize = np.dtype(dtype).itemsize if isinstance(dtype, bytes | str) else None
            except TypeError:
                itemsize = None
            if itemsize is None:
                raise InputError(f"holds an array of dtype {dtype!r:.40}; refused", path)
            self._spend(int(np.prod(shape, dtype=object)) * itemsize)
            return real(np.ndarray, shape, dtype, *args)

        return _reconstruct

    def _spend(self, nbytes: int) -> None:
        self.array_bytes += nbytes
        if self.array_bytes > MAX_PICKLE_ARRAY_BYTES:
            raise InputError(
                f"builds arrays of more than {MAX_PICKLE_ARRAY_BYTES // 2**20} MiB; refused "
                "before building them",
                self.path,
            )


def _check_plain(obj, path: Path) -> None:
    """Refuse anything in a loaded pickle other than plain data and numeric NumPy values,
    nesting deeper than 50, cycles, and a tree of more than MAX_PICKLE_NODES objects once
    shared references are unfolded (each object is looked at once: linear work)."""
    sizes: dict[int, int] = {}  # id -> objects in the tree under it, shared ones counted
    active: set[int] = set()
    array_bytes = 0

    def size(node, depth: int) -> int:
        nonlocal array_bytes
        if depth > 50:
            raise InputError("is nested more than 50 levels deep", path)
        if isinstance(node, np.generic | np.ndarray):
            if node.dtype.kind not in NUMERIC_KINDS or node.dtype.fields or node.dtype.subdtype:
                why = f"holds a NumPy value of dtype {node.dtype}; numbers expected"
                raise InputError(why, path)
            if isinstance(node, np.ndarray) and id(node) not in sizes:
                array_bytes += node.nbytes
                sizes[id(node)] = 1 + node.size
            return sizes.get(id(node), 1)
        if not isinstance(node, _PLAIN):
            raise InputError(f"holds a {type(node).__name__}; plain data expected", path)
        if not isinstance(node, list | tuple | dict):
            return 1
        key = id(node)
        if key in sizes:
            return sizes[key]
        if key in active:
            raise InputError("holds a list or dict that contains itself; refused", path)
        active.add(key)
        items = [x for kv in node.items() for x in kv] if isinstance(node, dict) else node
        total = 1
        for item in items:
            total += size(item, depth + 1)
            if total > MAX_PICKLE_NODES:
                raise InputError(
                    f"unfolds to more than {MAX_PICKLE_NODES:,} objects (shared references "
                    "repeated); refused",
                    path,
                )
        active.discard(key)
        sizes[key] = total
        return total

    size(obj, 0)
    if array_bytes > MAX_PICKLE_ARRAY_BYTES:
        raise InputError(f"holds arrays of more than {MAX_PICKLE_ARRAY_BYTES // 2**20} MiB", path)


def load_data_pickle(path: Path | str):
    """A pickle of plain data (lists, tuples, dicts, numbers, strings, NumPy numbers),
    loaded without calling any other global, within a work budget (its size, the objects
    it unfolds to, the bytes of its arrays); anything else is refused with its name."""
    path = Path(path)
    data = read_regular(path, MAX_PICKLE_BYTES)
    try:
        obj = _DataUnpickler(data, path).load()
    except InputError:
        raise
    except (
        pickle.UnpicklingError,
        EOFError,
        ValueError,
        TypeError,
        AttributeError,
        IndexError,
        KeyError,
        OverflowError,
        MemoryError,
        RecursionError,
    ) as exc:
        why = f"not a readable pickle ({type(exc).__name__}: {exc!s:.120})"
        raise InputError(why, path) from exc
    _check_plain(obj, path)
    return obj


def read_regular(path: Path | str, max_bytes: int) -> bytes:
    """The bytes of a regular file (never a FIFO, device or socket, which can block a
    reader forever or never end) of at most ``max_bytes``."""
    path = Path(path)
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
    except OSError as exc:
        raise InputError(f"cannot read ({exc.strerror})", path) from exc
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise InputError(f"is not a regular file ({_kind(st.st_mode)}); refused", path)
        if st.st_size > max_bytes:
            raise InputError(
                f"is {st.st_size:,} bytes, more than the {max_bytes:,} such a file may have",
                path,
            )
        with os.fdopen(fd, "rb", closefd=False) as fh:
            data = fh.read(max_bytes + 1)
    except OSError as exc:
        raise InputError(f"cannot read ({exc.strerror})", path) from exc
    finally:
        os.close(fd)
    if len(data) > max_bytes:
        raise InputError(f"grew past {max_bytes:,} bytes while being read", path)
    return data


def check_regular(path: Path | str) -> None:
    """Refuse a path that is not a regular file (a FIFO, device or socket) before it is
    opened: opening a FIFO blocks until a writer comes."""
    path = Path(path)
    try:
        mode = os.stat(path).st_mode
    except OSError as exc:
        raise InputError(f"cannot read ({exc.strerror})", path) from exc
    if not stat.S_ISREG(mode):
        raise InputError(f"is not a regular file ({_kind(mode)}); refused", path)


def present(root: Path, rel: str, source: Path | str, folder: bool = False) -> bool:
    """Whether ``root/rel`` is there (False: missing), refusing one of another kind than a
    regular file (with ``folder``, a folder) and a file where one of its folders belongs,
    each named as what it is (a FIFO, a folder, ...)."""
    parts = PurePosixPath(rel).parts
    for n in range(1, len(parts) + 1):
        sub, last = "/".join(parts[:n]), n == len(parts)
        try:
            mode = os.stat(Path(root) / sub).st_mode
        except FileNotFoundError:
            return False
        except OSError as exc:
            raise InputError(f"{sub} cannot be read ({exc.strerror})", source) from exc
        if not stat.S_ISDIR(mode) and (folder or not last):
            raise InputError(f"{sub} is not a folder ({_kind(mode)}); refused", source)
        if last and not folder and not stat.S_ISREG(mode):
            raise InputError(f"{sub} is not a regular file ({_kind(mode)}); refused", source)
    return True


def _kind(mode: int) -> str:
    for test, name in (
        (stat.S_ISREG, "a file"),
        (stat.S_ISFIFO, "a FIFO"),
        (stat.S_ISCHR, "a character device"),
        (stat.S_ISBLK, "a block device"),
        (stat.S_ISSOCK, "a socket"),
        (stat.S_ISDIR, "a folder"),
    ):
        if test(mode):
            return name
    return "not a plain file"


def load_npy(path: Path | str, shapes: tuple[tuple[int | None, ...], ...] | None = None):
    """A numeric ``.npy`` array read with ``allow_pickle=False``; ``shapes`` lists the
    accepted shapes (None: any length on that axis)."""
    path = Path(path)
    _check_npy_header(path)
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


def _check_npy_header(path: Path) -> None:
    """Refuse a ``.npy`` that is not a regular file, or whose header declares more data
    than the file holds (NumPy would allocate the declared size first)."""
    check_regular(path)
    try:
        with path.open("rb") as fh:
            if fh.read(6) != b"\x93NUMPY":
                return  # not .npy (an .npz, a text file): np.load says what it is
            fh.seek(0)
            major, _ = np.lib.format.read_magic(fh)
            read = {1: np.lib.format.read_array_header_1_0, 2: np.lib.format.read_array_header_2_0}
            if major not in read:
                return
            try:
                shape, _, dtype = read[major](fh)
            except (SyntaxError, tokenize.TokenError) as exc:  # a header cut or garbled
                raise ValueError(f"unreadable header ({exc})") from exc
            declared = int(np.prod(shape, dtype=object)) * dtype.itemsize
            held = os.fstat(fh.fileno()).st_size - fh.tell()
    except OSError as exc:
        raise InputError(f"cannot read ({exc.strerror or exc})", path) from exc
    except ValueError as exc:
        raise InputError(f"not a plain NumPy array file ({exc})", path) from exc
    if dtype.hasobject:
        return  # refused by np.load(allow_pickle=False)
    if declared > held or declared > MAX_NPY_BYTES:
        raise InputError(
            f"declares an array of shape {shape} ({declared:,} bytes), but holds {held:,}",
            path,
        )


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


def check_listed_files(root: Path, rels, folder: str, source: Path) -> None:
    """Refuse a column of file names (a work folder's ``frames.parquet`` ``file`` or
    ``depth_file``) naming anything but a file in ``root/folder/``: no absolute path, no
    ``..``, no other folder of the recording, no symlink out, no FIFO, device or socket
    (None: no file)."""
    real_root = os.path.realpath(root)
    inside = os.path.join(real_root, folder) + os.sep
    for n, rel in enumerate(rels):
        if rel is None:
            continue
        problem = relative_path_problem(rel)
        if problem is None and not (rel.startswith(folder + "/") and rel.count("/") == 1):
            problem = f"path {rel!r} is not a file of {folder}/"
        real = os.path.realpath(os.path.join(root, rel)) if problem is None else ""
        if problem is None and not real.startswith(inside):
            problem = f"path {rel!r} leads outside {folder}/ (a symlink)"
        if problem is None:
            with contextlib.suppress(OSError):  # a missing file: its reader says so
                mode = os.stat(real).st_mode
                if not stat.S_ISREG(mode):  # a FIFO would block its reader for ever
                    problem = f"{rel} is not a regular file ({_kind(mode)})"
        if problem is not None:
            raise InputError(f"row {n}: {problem}; a recording's files stay in it", source)


def png_size(data: bytes) -> tuple[int, int] | None:
    """``(width, height)`` a PNG's header (IHDR) declares, read before any decoding; None
    when ``data`` does not start as a PNG does."""
    if len(data) < 24 or data[:8] != b"\x89PNG\r\n\x1a\n" or data[12:16] != b"IHDR":
        return None
    return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
