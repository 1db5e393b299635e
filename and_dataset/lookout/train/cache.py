"""Frozen-backbone feature cache: every stored frame's feature map, computed once.

Frames are shared by up to 16 clips, so a frozen backbone need only see each once. The
cache sits beside the dataset (default ``DATASET/features/<feature_id>/``, never in
``meta/``; the dataset's checksummed files are only read):

    info.json            format, feature_id, image_size, channels, feature_hw, the
                         sha256 of every frames shard it was computed from
    NNNNN.feats.npy      (rows, C, h, w) float16, row r = frame row r of shard NNNNN
    NNNNN.K.npy          (rows, 3, 3) float32 intrinsics of the image_size x image_size frame

The folder appears whole or not at all (built as ``.<name>.partial``, then renamed).
"""

from __future__ import annotations

import contextlib
import json
import os
from pathlib import Path

import numpy as np
import torch

from and_dataset.core.atomic import (
    BLURRED_IMAGES,
    DATASET,
    DEMO,
    EXPORT,
    FEATURE_CACHE,
    FEATURE_CACHE_FORMAT,
    INGESTED,
    PARTIAL_MARK,
    SYNTHETIC,
    WORK_MARKER,
    OutputKind,
    building,
    json_field,
    refuse_special,
)
from and_dataset.core.errors import InputError, OutputError
from and_dataset.core.kinds import EVAL_OUTPUT, PEOPLE, VIZ
from and_dataset.core.locks import hold
from and_dataset.core.own_files import is_own
from and_dataset.core.untrusted import check_regular, contained, load_npy, read_regular
from and_dataset.interop.lerobot import LEROBOT
from and_dataset.loader.config import SampleConfig
from and_dataset.loader.frame_cache import IMAGENET_MEAN, IMAGENET_STD, FrameCache
from and_dataset.lookout.train import runs
from and_dataset.lookout.train.demo import TRAIN_DEMO
from and_dataset.shards.reader import AndDataset

FORMAT = FEATURE_CACHE_FORMAT
VERSION = 1
MAX_INFO_BYTES = 64 * 2**20
REBUILD = "rebuild it with `and-train cache-features ... --overwrite`"
# Every output this toolkit writes, by its marker: a --out inside one is refused unless the
# kind keeps feature caches there. The last two are named here: fit's run folder (runs.py)
# and the work folder of and-build ingest.
OUTPUTS = (
    *(INGESTED, FEATURE_CACHE, DATASET, EXPORT, SYNTHETIC, DEMO, BLURRED_IMAGES, PEOPLE),
    *(LEROBOT, TRAIN_DEMO),
    OutputKind("a run folder of and-train fit", lambda p: runs.RunFolder(p).is_run(), runs.FILES),
    *(EVAL_OUTPUT, VIZ),
    OutputKind("a work folder", json_field(WORK_MARKER, "format", "and-work"), ()),
)


def default_dir(dataset: Path | str, feature_id: str) -> Path:
    return Path(dataset) / "features" / feature_id


def _frames_checksums(ds: AndDataset) -> dict[str, str]:
    return {e["file"]: e["sha256"] for e in ds.files if e["table"] == "frames"}


def _normalise(images: np.ndarray) -> torch.Tensor:
    """(N, 3, S, S) uint8 -> float32 ImageNet-normalised, as the loader's ``normalize=True``."""
    x = torch.from_numpy(np.ascontiguousarray(images)).float() / 255.0
    mean = torch.from_numpy(IMAGENET_MEAN)[None, :, None, None]
    std = torch.from_numpy(IMAGENET_STD)[None, :, None, None]
    return (x - mean) / std


def _shard_rows(ds: AndDataset, shard: int) -> int:
    return ds.open_parquet(ds.shards_by_number[shard].frames, "frames").metadata.num_rows


def build_cache(
    dataset: Path | str,
    model,
    out: Path | str | None = None,
    batch: int = 32,
    device: str = "cpu",
    allow_unblurred: bool = False,
    overwrite: bool = False,
    progress: bool = True,
) -> Path:
    """Compute ``model.backbone``'s features of every stored frame; returns the folder.

    ``out`` is the parent folder (default ``DATASET/features``); the cache is
    ``out/<feature_id>``. An existing complete cache of the same backbone is kept as is.
    Another ``out`` is a folder of the user's (``check_parent``), locked for the build.
    """
    ds = AndDataset(dataset)
    feature_id = model.backbone.feature_id()
    parent = Path(out) if out is not None else Path(dataset) / "features"
    plain = out is not None and check_parent(parent, dataset, feature_id)
    with hold(parent) if plain else contextlib.nullcontext():  # no other writer in it
        try:
            parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            if parent.is_file():
                raise OutputError("is a file, not a folder for feature caches", parent) from exc
            hint = "; pass --out" if out is None else ""
            raise OutputError(
                f"cannot write the feature cache ({exc.strerror}){hint}", parent
            ) from exc
        return _build(
            ds, model, parent / feature_id, batch, device, allow_unblurred, overwrite, progress
        )


def refuse_link_out(parent: Path) -> None:
    """Refuse ``/``, home, the current folder and a symlink as ``--out`` (written through,
    its lock would be another's): checked again by ``check_parent``, and by the CLI before
    the backbone is built."""
    refuse_special(parent)
    if Path(parent).is_symlink():
        raise OutputError("is a symlink; not followed: choose another --out", parent)


def check_parent(parent: Path, dataset: Path | str, feature_id: str) -> bool:
    """Refuse a ``--out`` (the parent of the cache) that is, or is inside, an output of this
    toolkit (a dataset, run folder, export, ...) other than a place where that kind keeps
    feature caches (the dataset's own ``features/``, an and-train demo's ``features/``), or
    inside the ``.<name>.partial`` folder of a build. True for a folder of the user's (lock
    it: another command may be about to write an output there)."""
    refuse_link_out(parent)
    path = Path(os.path.realpath(Path(parent).expanduser()))
    if path == Path(os.path.realpath(dataset)) / "features":
        return False  # the default place
    for folder in (path, *path.parents):
        if (folder / PARTIAL_MARK).is_file():
            if not (folder.name.startswith(".") and folder.name.endswith(".partial")):
                return False  # an output built in place (a demo): its command runs this one
            where = "is a folder" if folder == path else f"is inside {folder}, a folder"
            raise OutputError(
                f"{where} that a command of this toolkit is building; choose another --out",
                parent,
            )
        kind = next((k for k in OUTPUTS if k.owns(folder)), None)
        if kind is None:
            continue
        rel = (path / feature_id / "info.json").relative_to(folder).as_posix()
        listed = (kind.files(folder) if callable(kind.files) else kind.files) or ()
        if kind is not DATASET and any(is_own(rel, p) for p in listed):
            return False  # where that output keeps its caches
        where = f"is {kind.name}" if folder == path else f"is inside {kind.name} ({folder})"
        why = "; the cache would be written into it"
        if kind is DATASET and rel.startswith("features/"):
            where = f"is the features folder of another dataset ({folder})"
            why = ", whose fit would find this cache and refuse it"
        raise OutputError(
            f"{where}{why}: choose another --out (by default the cache goes in the "
            "dataset's own features folder)",
            parent,
        )
    return True


def _build(ds, model, final, batch, device, allow_unblurred, overwrite, progress) -> Path:
    from tqdm import tqdm

    backbone, feature_id = model.backbone, model.backbone.feature_id()
    image_size = int(model.cfg.image_size)
    # the check and the build under one lock: a cache another run has just made is kept
    with hold(final):
        if final.exists():
            existing = _read_info(final) if (final / "info.json").is_file() else None
            if existing is None:
                raise OutputError("exists and is not a feature cache; refusing to touch it", final)
            if not overwrite:
                FeatureCache(final, ds, feature_id, image_size)  # raises if stale
                return final
        # built beside; an old cache there (checked above: ours) is replaced
        with building(final, FEATURE_CACHE, overwrite=True) as tmp:
            sample = SampleConfig(image_size=image_size)
            frames = FrameCache(ds, sample, max_groups=2, allow_unblurred=allow_unblurred)
            backbone = backbone.to(device).eval()
            shards = {}
            total = sum(_shard_rows(ds, s.number) for s in ds.shards)
            bar = tqdm(total=total, unit="frame", desc="features", disable=not progress)
            for shard in ds.shards:
                n = _shard_rows(ds, shard.number)
                _cache_shard(frames, backbone, shard.number, n, tmp, batch, device, bar)
                shards[f"{shard.number:05d}"] = n
            bar.close()
            info = {
                "format": FORMAT,
                "version": VERSION,
                "feature_id": feature_id,
                "backbone": model.cfg.backbone,
                "image_size": image_size,
                "channels": int(backbone.out_channels),
                "feature_hw": list(backbone.feature_hw),
                "dtype": "float16",
                "shards": shards,
                "frames_sha256": _frames_checksums(ds),
            }
            (tmp / "info.json").write_text(json.dumps(info, indent=2) + "\n")
    return final


@torch.no_grad()
def _cache_shard(frames, backbone, shard: int, n: int, tmp: Path, batch: int, device, bar):
    C, (h, w) = int(backbone.out_channels), backbone.feature_hw
    Ks = np.empty((n, 3, 3), np.float32)
    # Rows in order with plain writes, never through a memory map of a sparse file: a full
    # disk is then an OSError here (a page of a map that cannot get a block is SIGBUS).
    with open(tmp / f"{shard:05d}.feats.npy", "wb") as fh:
        np.lib.format.write_array_header_1_0(fh, _npy_header(np.float16, (n, C, h, w)))
        for start in range(0, n, batch):
            rows = np.arange(start, min(start + batch, n))
            got = frames.frames(shard, rows)
            x = _normalise(got["images"]).to(device)
            feats = backbone.encode(x).float().cpu().numpy().astype(np.float16)
            if feats.shape != (len(rows), C, h, w):
                raise ValueError(
                    f"backbone features {feats.shape}, expected {(len(rows), C, h, w)}"
                )
            fh.write(np.ascontiguousarray(feats).data)
            Ks[rows] = got["K"]
            bar.update(len(rows))
    np.save(tmp / f"{shard:05d}.K.npy", Ks)


def _npy_header(dtype, shape: tuple[int, ...]) -> dict:
    """The ``.npy`` header of a C-ordered array (as ``np.save`` writes it)."""
    descr = np.lib.format.dtype_to_descr(np.dtype(dtype))
    return {"descr": descr, "fortran_order": False, "shape": shape}


def _read_info(folder: Path) -> dict:
    path = folder / "info.json"
    try:
        info = json.loads(read_regular(path, MAX_INFO_BYTES))
    except (ValueError, RecursionError) as exc:  # RecursionError: nested too deep
        raise InputError(f"unreadable feature cache info ({str(exc)[:160]})", path) from exc
    if not isinstance(info, dict):
        raise InputError("unreadable feature cache info (not a JSON object)", path)
    if info.get("format") != FORMAT or info.get("version") != VERSION:
        raise InputError(f"not a version {VERSION} feature cache", path)
    return info


def _is_count(v, low: int = 0) -> bool:
    return isinstance(v, int) and not isinstance(v, bool) and v >= low


# what each info.json field must be (checked before a field is used)
_FIELDS = {
    "feature_id": (lambda v: isinstance(v, str), "a string"),
    "image_size": (_is_count, "a pixel count"),
    "channels": (lambda v: _is_count(v, 1), "a channel count"),
    "feature_hw": (
        lambda v: isinstance(v, list) and len(v) == 2 and all(_is_count(n, 1) for n in v),
        "[h, w]",
    ),
    "dtype": (lambda v: v == "float16", '"float16"'),
    "shards": (
        lambda v: isinstance(v, dict) and all(_is_count(n) for n in v.values()),
        "an object of row counts",
    ),
    "frames_sha256": (lambda v: isinstance(v, dict), "an object of checksums"),
}


def _check_fields(info: dict, path: Path) -> None:
    for key, (ok, want) in _FIELDS.items():
        if not ok(info.get(key)):
            raise InputError(
                f"field {key} is {info.get(key)!r:.60}, expected {want}; {REBUILD}", path
            )


class FeatureCache:
    """Read side: features and intrinsics of frame rows, checked against the dataset.

    Every shard's files are checked when the cache is opened: regular files inside the
    folder, float16 features of shape (rows, C, h, w) and finite float32 K of shape
    (rows, 3, 3) as ``info.json`` and the dataset say (the feature arrays' headers only;
    their values are checked batch by batch, ``check_batch``)."""

    def __init__(self, folder: Path | str, ds: AndDataset, feature_id: str, image_size: int):
        self.folder = Path(folder)
        self.info = _read_info(self.folder)
        _check_fields(self.info, self.folder / "info.json")
        if self.info["feature_id"] != feature_id:
            raise InputError(
                f"holds features of backbone {self.info['feature_id'][:12]}, the model's is "
                f"{feature_id[:12]} (another backbone, weights or seed)",
                self.folder,
            )
        if self.info["image_size"] != image_size:
            raise InputError(
                f"computed at {self.info['image_size']} px, the model uses {image_size} px; "
                + REBUILD,
                self.folder,
            )
        if self.info["frames_sha256"] != _frames_checksums(ds):
            raise InputError(
                f"computed from another version of the dataset; {REBUILD}", self.folder
            )
        rows = {Path(e["file"]).name[:5]: e["rows"] for e in ds.files if e["table"] == "frames"}
        for name, n in sorted(rows.items()):
            got = self.info["shards"].get(name)
            if got != n:
                raise InputError(
                    f"says shard {name} has {got} frames, the dataset's has {n}; {REBUILD}",
                    self.folder / "info.json",
                )
        self._feats: dict[int, np.ndarray] = {}
        self._K: dict[int, np.ndarray] = {}
        for name in rows:
            self._open(int(name))

    def __getstate__(self) -> dict:  # a spawned worker maps the files itself
        return {**self.__dict__, "_feats": {}, "_K": {}}

    def _file(self, name: str) -> Path:
        path = contained(self.folder, name, self.folder)  # no symlink out of the folder
        check_regular(path)  # a FIFO would block for ever
        return path

    def _open(self, shard: int) -> None:
        name = f"{shard:05d}"
        if name not in self.info["shards"]:
            raise InputError(f"has no features of shard {name}", self.folder)
        n, C, (h, w) = self.info["shards"][name], self.info["channels"], self.info["feature_hw"]
        path = self._file(f"{name}.feats.npy")
        try:  # memory-mapped: DataLoader workers share the page cache
            feats = np.load(path, mmap_mode="r", allow_pickle=False)
        except (OSError, ValueError) as exc:
            raise InputError(f"cannot read shard {name}'s features ({exc})", path) from exc
        if not isinstance(feats, np.ndarray) or (feats.dtype, feats.shape) != (
            np.float16,
            (n, C, h, w),
        ):
            got = f"{feats.dtype} {feats.shape}" if isinstance(feats, np.ndarray) else "no array"
            raise InputError(f"holds {got}, info.json says float16 {(n, C, h, w)}; {REBUILD}", path)
        path = self._file(f"{name}.K.npy")
        K = load_npy(path, shapes=((n, 3, 3),))
        if K.dtype != np.float32:
            raise InputError(f"holds {K.dtype} intrinsics, float32 expected; {REBUILD}", path)
        if not np.isfinite(K).all():
            raise InputError(f"holds NaN or infinite intrinsics; {REBUILD}", path)
        self._feats[shard], self._K[shard] = feats, K

    def frames(self, shard: int, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Features (n, C, h, w) float16 and K (n, 3, 3) float32 of frame rows of a shard."""
        if shard not in self._feats:
            self._open(shard)
        return np.asarray(self._feats[shard][rows]), self._K[shard][rows]


def check_batch(batch, source: Path | str | None):
    """``batch`` itself, unless its cached features (``feats``) hold NaN or infinity: a
    damaged cache is refused before a step trains on it (checked in the training process,
    where the error reaches the user as one line)."""
    feats = batch.get("feats") if source is not None else None
    if feats is not None and not bool(torch.isfinite(feats).all()):
        raise InputError(f"holds NaN or infinite features; {REBUILD}", source)
    return batch


def features_source(data, model, cfg, say):
    """The cache folder to read features from (None: run the backbone), said once, and
    where the features come from."""
    if not model.cfg.freeze_backbone:
        if cfg.features not in ("auto", "off"):
            raise InputError("train.features needs a frozen backbone (model.freeze_backbone=true)")
        return None, "backbone (fine-tuned)"
    folder = find_cache(data, cfg.features, model.backbone.feature_id())
    if folder is None:
        how = (
            "the cache is off (train.features=off)"
            if cfg.features == "off"
            else "no cache is built; `and-train cache-features` makes one"
        )
        say(f"features: the frozen backbone runs every step ({how})")
        return None, "backbone"
    say(f"features: read from the cache {folder}")
    return folder, str(folder)


def find_cache(dataset: Path | str, setting: str, feature_id: str) -> Path | None:
    """The cache folder a ``train.features`` setting names (``auto``, ``off``, a path)."""
    if setting == "off":
        return None
    if setting == "auto":
        folder = default_dir(dataset, feature_id)
        return folder if (folder / "info.json").is_file() else None
    path = Path(setting)
    for folder in (path, path / feature_id):
        if (folder / "info.json").is_file():
            return folder
    raise InputError(f"no feature cache of backbone {feature_id[:12]} here", path)
