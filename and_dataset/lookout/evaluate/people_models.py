"""People annotations made with models: metric depth + person masks for every stored frame.

``and-train people`` runs a ``transformers`` metric-depth model (Depth Anything metric or
Depth Pro) and a Mask2Former segmentation model, both from local folders, over a dataset's
stored frames and writes the ``depth-mask`` layout ``people.DepthMaskPeople`` reads, so
evaluation never reruns the models.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import cv2
import numpy as np

from and_dataset.core.atomic import building, check_output
from and_dataset.core.errors import InputError
from and_dataset.core.jpeg import decode_rgb
from and_dataset.core.kinds import PEOPLE, PEOPLE_FORMAT
from and_dataset.lookout.evaluate.people_model_files import load_weights, preprocessor_settings
from and_dataset.lookout.evaluate.same_data import recording_hashes
from and_dataset.shards.reader import AndDataset, check_blur_record, fixed_to_numpy

DEPTH_TYPES = ("depth_anything", "depth_pro")
SEG_TYPES = ("mask2former",)


class PeopleModels(Protocol):
    """Metric z-depth and person masks for a batch of frames. ``depth`` is None when the
    depth is the dataset's own (``frames.depth_png``): only masks are then written."""

    def depth(self, rgbs: list[np.ndarray], Ks: np.ndarray) -> list[np.ndarray]:
        """(H, W) metres per (H, W, 3) uint8 RGB frame; ``Ks`` (B, 3, 3) their intrinsics."""
        ...

    def person_mask(self, rgbs: list[np.ndarray]) -> list[np.ndarray]:
        """(H, W) bool per frame: True = person."""
        ...


def _model_type(path: Path, allowed: tuple[str, ...], what: str) -> str:
    """The folder's ``config.json`` model_type, refused unless one of ``allowed``."""
    cfg_path = Path(path) / "config.json"
    if not Path(path).is_dir():
        wrong = f"is a file, not a {what} folder" if Path(path).exists() else None
        raise InputError(wrong or f"{what} folder does not exist", path)
    try:
        model_type = json.loads(cfg_path.read_text()).get("model_type")
    except (OSError, ValueError, AttributeError) as exc:
        msg = f"not a transformers model folder (no readable config.json: {exc})"
        raise InputError(msg, path) from exc
    if model_type not in allowed:
        raise InputError(f"is a {model_type!r} model, not a {what} ({', '.join(allowed)})", path)
    return model_type


def _processor(path: Path):
    from transformers import AutoImageProcessor

    preprocessor_settings(path)
    try:
        return AutoImageProcessor.from_pretrained(str(path), local_files_only=True)
    except (OSError, ValueError, ImportError, TypeError, KeyError) as exc:
        msg = f"has no readable image processor (preprocessor_config.json: {exc})"
        raise InputError(msg, path) from exc


def _depth_pro_settings(path: Path) -> dict:
    """Depth Pro's preprocessing (its processor's defaults, overridden by the folder's
    preprocessor_config.json): read here because its processor class needs torchvision."""
    given = preprocessor_settings(path)
    size = given.get("size") or {"height": 1536, "width": 1536}
    if not isinstance(size, dict) or {"height", "width"} - set(size):
        raise InputError("preprocessor_config.json: size has no height and width", path)
    return {
        "size": (size["height"], size["width"]),
        "scale": float(given.get("rescale_factor", 1 / 255)),
        "mean": given.get("image_mean", [0.5, 0.5, 0.5]),
        "std": given.get("image_std", [0.5, 0.5, 0.5]),
    }


def depth_pro_pixels(rgbs: list[np.ndarray], settings: dict, torch):
    """(B, 3, h, w) Depth Pro input: rescaled and normalised first, then resized
    (bilinear, no antialiasing), as ``DepthProImageProcessor`` does."""
    out = []
    mean = torch.tensor(settings["mean"], dtype=torch.float32)[:, None, None]
    std = torch.tensor(settings["std"], dtype=torch.float32)[:, None, None]
    for im in rgbs:
        x = torch.from_numpy(np.ascontiguousarray(im)).permute(2, 0, 1).float()
        x = (x * settings["scale"] - mean) / std
        x = torch.nn.functional.interpolate(x[None], settings["size"], mode="bilinear")
        out.append(x[0])
    return torch.stack(out)


class TransformersPeople:
    """A depth model and a Mask2Former model from local folders (nothing is downloaded)."""

    def __init__(
        self,
        depth_path: Path | None,
        seg_path: Path,
        person_label: str = "person",
        device: str = "cpu",
    ):
        import torch
        from transformers import AutoModelForDepthEstimation, Mask2FormerForUniversalSegmentation

        self.torch, self.device = torch, torch.device(device)
        self.depth_path = depth_path
        if depth_path is not None:
            self.depth_type = _model_type(depth_path, DEPTH_TYPES, "metric depth model")
            cfg = json.loads((Path(depth_path) / "config.json").read_text())
            if self.depth_type == "depth_anything" and cfg.get("depth_estimation_type") != "metric":
                raise InputError(
                    "is a relative-depth Depth Anything model; use a metric one "
                    "(depth_estimation_type 'metric')",
                    depth_path,
                )
        _model_type(seg_path, SEG_TYPES, "Mask2Former segmentation model")
        self.seg_model = load_weights(Mask2FormerForUniversalSegmentation, seg_path)
        self.seg_model.eval().to(self.device)
        self.seg_proc = _processor(seg_path)
        labels = {str(v): int(k) for k, v in self.seg_model.config.id2label.items()}
        if person_label not in labels:
            raise InputError(
                f"has no class {person_label!r} in id2label (choose one with --person-label)",
                seg_path,
            )
        self.person_id = labels[person_label]
        if depth_path is None:  # the dataset's stored depth: masks only
            self.depth = None
            return
        self.depth_model = load_weights(AutoModelForDepthEstimation, depth_path)
        self.depth_model.eval().to(self.device)
        if self.depth_type == "depth_pro":
            self.depth_proc, self.depth_pro = None, _depth_pro_settings(depth_path)
        else:
            self.depth_proc = _processor(depth_path)

    def depth(self, rgbs: list[np.ndarray], Ks: np.ndarray) -> list[np.ndarray]:
        """Metric z-depth (H, W) per frame; Depth Pro's scale uses the frame's own fx."""
        torch = self.torch
        sizes = [im.shape[:2] for im in rgbs]
        if self.depth_proc is None:
            pixels = depth_pro_pixels(rgbs, self.depth_pro, torch)
        else:
            pixels = self.depth_proc(images=rgbs, return_tensors="pt")["pixel_values"]
        with torch.no_grad():
            out = self.depth_model(pixel_values=pixels.to(self.device))
        if self.depth_type == "depth_anything":
            res = self.depth_proc.post_process_depth_estimation(out, target_sizes=sizes)
            return [r["predicted_depth"].float().cpu().numpy() for r in res]
        # Depth Pro: canonical inverse depth; depth = fx / (W * inverse depth) (its paper).
        maps = []
        for inv, (h, w), K in zip(out.predicted_depth, sizes, Ks, strict=True):
            inv = torch.nn.functional.interpolate(inv[None, None], (h, w), mode="bilinear")[0, 0]
            inv = inv.clamp(1e-4, 1e4).float().cpu().numpy()
            maps.append(float(K[0, 0]) / (w * inv))
        return maps

    def person_mask(self, rgbs: list[np.ndarray]) -> list[np.ndarray]:
        """Mask2Former semantic segmentation, person class only."""
        sizes = [im.shape[:2] for im in rgbs]
        x = self.seg_proc(images=rgbs, return_tensors="pt").to(self.device)
        with self.torch.no_grad():
            out = self.seg_model(pixel_values=x["pixel_values"])
        seg = self.seg_proc.post_process_semantic_segmentation(out, target_sizes=sizes)
        return [s.cpu().numpy() == self.person_id for s in seg]


@dataclass(frozen=True)
class StoredFrame:
    recording_id: str
    frame_index: int
    rgb: np.ndarray  # (H, W, 3) uint8
    K: np.ndarray  # (3, 3)


def split_frames(ds: AndDataset, split: str | None) -> set[tuple[str, int]] | None:
    """The (recording_id, frame_index) of every frame a split's clips use (None: all)."""
    if split is None:
        return None
    t = ds.clips(split, ["recording_id", "frame_indices", "split"])
    if t.num_rows == 0:
        raise InputError(f"has no clip of split {split!r}", ds.root)
    return {
        (rid, int(f))
        for rid, fis in zip(
            t["recording_id"].to_pylist(), t["frame_indices"].to_pylist(), strict=True
        )
        for f in fis
    }


def stored_frames(
    ds: AndDataset, wanted: set[tuple[str, int]] | None, allow_unblurred: bool = False
) -> Iterator[StoredFrame]:
    """Every stored frame of ``ds`` once (those in ``wanted`` when given), decoded."""
    cols = ["recording_id", "frame_index", "jpeg", "K", "blur_record"]
    seen: set[tuple[str, int]] = set()  # a frame near a shard boundary is stored in both
    for shard in ds.shards:
        t = ds.read_table(shard.frames, "frames", cols)
        if t["blur_record"].null_count and not allow_unblurred:
            raise InputError(
                "holds frames without a blur record (pass --allow-unblurred to read them)",
                shard.frames,
            )
        K = fixed_to_numpy(t["K"], (3, 3))
        rids, fis = t["recording_id"].to_pylist(), t["frame_index"].to_pylist()
        records = t["blur_record"].to_pylist()
        for i, blob in enumerate(t["jpeg"].to_pylist()):
            key = (rids[i], int(fis[i]))
            if key in seen or (wanted is not None and key not in wanted):
                continue
            seen.add(key)
            where = f"{shard.frames}: {rids[i]} frame {fis[i]}"
            check_blur_record(blob, records[i], where)
            yield StoredFrame(rids[i], int(fis[i]), decode_rgb(blob, where=where), K[i])


def sha256(folder: Path) -> dict[str, str]:
    """sha256 of every file of a model folder, by relative path."""
    out = {}
    for p in sorted(Path(folder).rglob("*")):
        if p.is_file():
            h = hashlib.sha256()
            with p.open("rb") as f:
                for block in iter(lambda: f.read(1 << 20), b""):
                    h.update(block)
            out[p.relative_to(folder).as_posix()] = h.hexdigest()
    return out


def _write(tmp: Path, frames: list[StoredFrame], models: PeopleModels, counts: dict) -> None:
    """Depth (.depth.npy, float32; unless the depth is the dataset's) and mask (.mask.png,
    0/255) of a batch of frames."""
    rgbs = [f.rgb for f in frames]
    masks = models.person_mask(rgbs)
    if models.depth is None:
        depths = [None] * len(frames)
    else:
        depths = models.depth(rgbs, np.stack([f.K for f in frames]))
    for f, depth, mask in zip(frames, depths, masks, strict=True):
        shape = mask.shape if depth is None else depth.shape
        if shape != f.rgb.shape[:2] or mask.shape != f.rgb.shape[:2]:
            raise InputError(f"model output {shape}/{mask.shape} is not the frame's size")
        folder = tmp / f.recording_id
        folder.mkdir(exist_ok=True)
        if depth is not None and not np.isfinite(depth).all():
            bad = int(np.size(depth) - np.isfinite(depth).sum())
            raise InputError(
                f"depth model output for {f.recording_id} frame {f.frame_index} is not finite "
                f"({bad} of {np.size(depth)} pixels NaN or infinite)",
                getattr(models, "depth_path", None),
            )
        if depth is not None:
            np.save(folder / f"{f.frame_index:06d}.depth.npy", depth.astype(np.float32))
        cv2.imwrite(str(folder / f"{f.frame_index:06d}.mask.png"), mask.astype(np.uint8) * 255)
        c = counts.setdefault(f.recording_id, {"frames": 0, "person_pixels": 0})
        c["frames"] += 1
        c["person_pixels"] += int(mask.sum())


def annotate_people(
    dataset: Path | str,
    models: PeopleModels,
    out: Path,
    split: str | None = None,
    overwrite: bool = False,
    batch: int = 8,
    allow_unblurred: bool = False,
    model_info: dict | None = None,
    progress: bool = True,
) -> dict:
    """Write ``out/<recording_id>/<frame_index:06d>.{depth.npy,mask.png}`` for every stored
    frame (of ``split``'s clips when given) and ``out/people.json``; returns people.json.
    With ``models.depth`` None only masks are written: the depth is the dataset's own."""
    from tqdm import tqdm

    ds = AndDataset(dataset)
    stored_depth = int((ds.info.get("depth") or {}).get("frames", 0))
    if models.depth is None and not stored_depth:
        raise InputError(
            "stores no depth (frames.depth_png): give --depth-model to estimate it", ds.root
        )
    wanted = split_frames(ds, split)
    counts: dict[str, dict] = {}
    with building(out, PEOPLE, overwrite) as tmp:
        pending: list[StoredFrame] = []
        for frame in tqdm(
            stored_frames(ds, wanted, allow_unblurred), "frames", disable=not progress
        ):
            pending.append(frame)
            if len(pending) >= batch:
                _write(tmp, pending, models, counts)
                pending = []
        if pending:
            _write(tmp, pending, models, counts)
        if not counts:
            raise InputError("has no stored frame to annotate", ds.root)
        meta = {
            "format": PEOPLE_FORMAT,
            "dataset": str(Path(dataset).resolve()),
            "split": split,
            "layout": "<recording_id>/<frame_index:06d>.depth.npy (metres) + .mask.png"
            if models.depth is not None
            else "<recording_id>/<frame_index:06d>.mask.png; depth: the dataset's frames.depth_png",
            "models": model_info or {},
            "depth_files": models.depth is not None,  # the .depth.npy files (core.kinds.PEOPLE)
            "recordings": counts,
            "ingest_sha256": recording_hashes(ds, counts),  # which recordings these are
            "frames": sum(c["frames"] for c in counts.values()),
        }
        (tmp / "people.json").write_text(json.dumps(meta, indent=2) + "\n")  # written last
    return meta


def check_people_output(out: Path, overwrite: bool, inputs: list[Path]) -> None:
    """Refuse ``out`` before any model loads (see ``atomic.check_output``)."""
    check_output(out, PEOPLE, overwrite, inputs)


def model_info(depth_path: Path | None, seg_path: Path, person_label: str) -> dict:
    """people.json's record of the models: paths, types, every file's sha256 (depth: the
    dataset's when ``depth_path`` is None)."""
    depth = (
        {"source": "dataset frames.depth_png"}
        if depth_path is None
        else {"path": str(Path(depth_path).resolve()), "sha256": sha256(depth_path)}
    )
    return {
        "depth": depth,
        "segmentation": {
            "path": str(Path(seg_path).resolve()),
            "sha256": sha256(seg_path),
            "person_label": person_label,
        },
    }
