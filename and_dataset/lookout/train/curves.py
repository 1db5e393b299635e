"""A run's progress as it goes: ``curves.png`` (each loss term against the step, train and
val, redrawn from ``metrics.csv`` whenever a row is added, so the run's progress is one
picture away) and the same scalars in ``tensorboard/``. A file the run writes as it goes
that cannot be written (a full disk) is a ``RunFileError``."""

from __future__ import annotations

import contextlib
import threading
from pathlib import Path

import cv2
import numpy as np

from and_dataset.core.errors import OutputError
from and_dataset.core.safe_files import write_atomic


class RunFileError(OutputError):
    """A file the run writes as it goes (metrics, curves, tensorboard logs, a checkpoint)
    cannot be written: the run stops there, its last checkpoint is kept."""


@contextlib.contextmanager
def writing(path: Path, what: str):
    """Turn an ``OSError`` of the block (a full disk) into a ``RunFileError`` naming ``path``."""
    try:
        yield
    except OSError as exc:
        raise RunFileError(f"cannot write {what} ({exc.strerror or exc})", path) from exc


TERMS = ("loss", "trans", "rot")
TRAIN = (230, 160, 40)  # BGR: blue line
VAL = (40, 140, 250)  # orange dots
PANEL_W, PANEL_H, MARGIN = 360, 240, 44
FONT = cv2.FONT_HERSHEY_SIMPLEX


def _series(rows: list[dict], term: str) -> tuple[np.ndarray, np.ndarray]:
    pts = [(r["step"], r[term]) for r in rows if isinstance(r.get(term), float)]
    pts = [(s, v) for s, v in pts if np.isfinite(v) and v > 0]
    arr = np.array(pts, float).reshape(-1, 2)
    return arr[:, 0], arr[:, 1]


def _text(img, text: str, org, scale: float = 0.4, colour=(220, 220, 220)) -> None:
    cv2.putText(img, text, org, FONT, scale, colour, 1, cv2.LINE_AA)


def _panel(term: str, train, val, max_step: float) -> np.ndarray:
    """One term: log10 loss against the step, train as a line, val as dots."""
    img = np.full((PANEL_H, PANEL_W, 3), 20, np.uint8)
    x0, y0, x1, y1 = MARGIN, 24, PANEL_W - 10, PANEL_H - 30
    cv2.rectangle(img, (x0, y0), (x1, y1), (90, 90, 90), 1)
    _text(img, term, (x0, 16), 0.5)
    values = np.concatenate([train[1], val[1]])
    if not len(values):
        _text(img, "no rows yet", (x0 + 10, (y0 + y1) // 2))
        return img
    lo, hi = np.log10(values.min()), np.log10(values.max())
    if hi - lo < 1e-6:
        lo, hi = lo - 0.5, hi + 0.5

    def px(steps, v):
        u = x0 + (np.asarray(steps) / max(max_step, 1)) * (x1 - x0)
        w = y1 - (np.log10(v) - lo) / (hi - lo) * (y1 - y0)
        return np.stack([u, w], 1).round().astype(np.int32)

    for steps, v, colour, dots in ((*train, TRAIN, False), (*val, VAL, True)):
        if not len(steps):
            continue
        p = px(steps, v)
        if len(p) > 1:
            cv2.polylines(img, [p.reshape(-1, 1, 2)], False, colour, 2, cv2.LINE_AA)
        if dots or len(p) == 1:
            for q in p:
                cv2.circle(img, (int(q[0]), int(q[1])), 3, colour, -1, cv2.LINE_AA)
    _text(img, f"{10**hi:.3g}", (2, y0 + 10))
    _text(img, f"{10**lo:.3g}", (2, y1))
    _text(img, "0", (x0 - 4, y1 + 14))
    _text(img, f"step {max_step:g}", (x1 - 70, y1 + 14))
    return img


def draw_curves(rows: dict[str, list[dict]], png: Path | str) -> Path:
    """``png`` (replaced whole) from a run's metrics rows (``{"train": [...], "val": [...]}``,
    as ``runs.read_metrics`` reads them): a panel per loss term, log scale."""
    max_step = max([r["step"] for rs in rows.values() for r in rs], default=1)
    panels = [
        _panel(t, _series(rows["train"], t), _series(rows["val"], t), max_step) for t in TERMS
    ]
    picture = np.concatenate(panels, axis=1)
    key = np.full((26, picture.shape[1], 3), 20, np.uint8)
    cv2.line(key, (MARGIN, 13), (MARGIN + 30, 13), TRAIN, 2, cv2.LINE_AA)
    _text(key, "train (mean over each log interval)", (MARGIN + 38, 17))
    if rows.get("val"):  # no entry for a run without validation
        cv2.circle(key, (MARGIN + 330, 13), 4, VAL, -1, cv2.LINE_AA)
        _text(key, "val (the held-out split)", (MARGIN + 340, 17))
    _text(key, "log scale", (picture.shape[1] - 80, 17))
    picture = np.concatenate([picture, key], axis=0)
    png = Path(png)
    ok, data = cv2.imencode(".png", picture)
    if ok:
        write_atomic(png, data.tobytes())  # a temporary file of our own, never a link
    return png


class _Board:
    """The run's ``SummaryWriter``: a failed write (a full disk) is a ``RunFileError``."""

    def __init__(self, writer, folder: Path):
        self.writer, self.folder = writer, folder

    def add_scalar(self, tag: str, value: float, step: int) -> None:
        with writing(self.folder, "the run's tensorboard logs"):
            self.writer.add_scalar(tag, value, step)

    def close(self) -> None:
        with writing(self.folder, "the run's tensorboard logs"):
            self.writer.flush()  # raises what its thread could not write
            self.writer.close()


def _quiet_writer_thread(args) -> None:
    """``threading.excepthook`` that leaves out the traceback of tensorboard's writer thread
    for a file it cannot write: the writer raises that error again on its next call in the
    training process (``_Board``), where it is one line. Anything else as before."""
    if isinstance(args.exc_value, OSError) and type(args.thread).__module__.startswith(
        "tensorboard."
    ):
        return
    _quiet_writer_thread.previous(args)


def tensorboard(run, say) -> _Board | None:
    """A writer in the run folder's ``tensorboard/``, or None (said once) without the package."""
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:
        say("tensorboard is not installed: metrics go to metrics.csv only")
        return None
    folder = run.path / "tensorboard"
    if folder.is_symlink() or (folder.exists() and not folder.is_dir()):
        raise OutputError(
            "is a symlink or not a folder where this command writes the run's tensorboard "
            "logs; not followed: remove it",
            folder,
        )
    if threading.excepthook is not _quiet_writer_thread:
        _quiet_writer_thread.previous = threading.excepthook
        threading.excepthook = _quiet_writer_thread
    try:
        return _Board(SummaryWriter(str(folder)), folder)
    except OSError as exc:
        raise OutputError(f"cannot write the tensorboard logs ({exc.strerror})", folder) from exc


def tb_write(tb: _Board | None, row: dict, step: int) -> None:
    if tb is None:
        return
    for key in ("loss", "trans", "rot", "lr", "grad_norm", "steps_per_s"):
        if key in row and row[key] != "":
            tb.add_scalar(f"{row['split']}/{key}", row[key], step)
