"""Pretraining the ``synthetic-pretrained`` backbone (``and-train pretrain-backbone``):
labelled frames rendered from synthetic streets (per-pixel class and depth, exactly as the
renderer knows them), the encoder and its heads trained on them, held-out metrics; the
network and its weights files are ``lookout.model.synthetic_backbone``."""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import asdict, dataclass

import numpy as np
import torch
from torch import Tensor, nn

from and_dataset.loader.frame_cache import IMAGENET_MEAN, IMAGENET_STD
from and_dataset.lookout.model.synthetic_backbone import (
    FORMAT,
    MAX_DEPTH_M,
    STAND_IN,
    VERSION,
    Arch,
    Encoder,
    Heads,
)

# The largest value of each count (the CLI's option ranges): far beyond the defaults, and
# the rendered frames and the optimiser still fit a machine's memory and a day.
MAXIMA = {
    "frames": 2**20,
    "val_frames": 2**20,
    "frames_per_street": 10**4,
    "steps": 10**8,
    "batch": 4096,
    "threads": 1024,
    "supersample": 8,
}
MAX_PIXELS = 2**29  # rendered pixels in all, (frames + val_frames) * image_size**2 (~12 GB)
MAX_SEED = 2**32 - 1
FOCAL_RANGE = 1000.0  # focal within image_size/1000..image_size*1000, as and-build validate


@dataclass(frozen=True)
class PretrainConfig:
    """What ``and-train pretrain-backbone`` renders and trains (defaults: a few CPU minutes)."""

    frames: int = 512  # training frames (32 per synthetic street)
    val_frames: int = 128  # held-out frames, from other streets
    frames_per_street: int = 32
    steps: int = 1500
    batch: int = 16
    lr: float = 2e-3
    seed: int = 0
    focal_px: float | None = None  # at image_size; None: the synthetic benchmark's camera
    supersample: int = 2
    threads: int = 1
    # street layouts the frames come from, street by street in turn (synthetic.LAYOUTS)
    layouts: tuple[str, ...] = ("straight",)

    def __post_init__(self) -> None:
        from and_dataset.synthetic.scene import LAYOUTS

        for name in ("frames", "val_frames", "frames_per_street", "steps", "batch", "threads"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        for name, top in MAXIMA.items():
            if getattr(self, name) > top:
                raise ValueError(f"{name} must be at most {top}, got {getattr(self, name)}")
        if not 0 <= self.seed <= MAX_SEED:
            raise ValueError(f"seed must be in 0..{MAX_SEED}, got {self.seed}")
        if not (math.isfinite(self.lr) and 0 < self.lr <= 10):
            raise ValueError(f"lr must be a finite number in (0, 10], got {self.lr}")
        object.__setattr__(self, "layouts", tuple(self.layouts))
        bad = [x for x in self.layouts if x not in LAYOUTS]
        if not self.layouts or bad:
            raise ValueError(f"layouts must name some of {', '.join(LAYOUTS)}, got {self.layouts}")


def check_sizes(arch: Arch, cfg: PretrainConfig) -> None:
    """Refuse a render that would not fit in memory and a focal length no camera has."""
    pixels = (cfg.frames + cfg.val_frames) * arch.image_size**2
    if pixels > MAX_PIXELS:
        raise ValueError(
            f"(frames + val_frames) x image_size^2 = {pixels} rendered pixels; at most "
            f"{MAX_PIXELS} (fewer frames or a smaller image size)"
        )
    S = arch.image_size
    if cfg.focal_px is not None and not S / FOCAL_RANGE <= cfg.focal_px <= S * FOCAL_RANGE:
        raise ValueError(
            f"focal {cfg.focal_px:g} px is no camera's at image size {S} (within "
            f"{S / FOCAL_RANGE:g}..{S * FOCAL_RANGE:g} px)"
        )


def default_focal(image_size: int) -> float:
    """The synthetic benchmark's pinhole (``SynthDatasetConfig``'s focal at its frame size),
    scaled to ``image_size``."""
    from and_dataset.lookout.train.pipeline import SynthDatasetConfig

    cfg = SynthDatasetConfig(locations=())
    return cfg.focal_px * image_size / cfg.frame_px


def _street_seeds(seed: int, split: int, n: int) -> list[int]:
    """Scene seeds of a split: drawn above 10^6, away from the benchmarks' small seeds."""
    rng = np.random.default_rng([seed, 17, split])
    return [int(s) for s in rng.integers(10**6, 2**31 - 1, size=n)]


def render_set(
    n: int,
    seed: int,
    split: int,
    size: int,
    focal: float,
    per_street: int,
    supersample: int,
    progress: bool = True,
    layouts: tuple[str, ...] = ("straight",),
) -> dict[str, np.ndarray]:
    """``n`` labelled frames from synthetic streets (varied width, crowd, planters,
    awnings, eye height; ``layouts`` street by street in turn), the walker's upright camera
    every 0.4 s."""
    from tqdm import tqdm

    from and_dataset.synthetic import SceneOptions, SynthOptions, build_world
    from and_dataset.synthetic.labels import render_labelled, upright_world_T_cameras

    images = np.zeros((n, size, size, 3), np.uint8)
    labels = np.zeros((n, size, size), np.uint8)
    depth = np.zeros((n, size, size), np.float32)
    streets = -(-n // per_street)
    i = 0
    bar = tqdm(
        total=n,
        desc=f"render {'train' if split == 0 else 'held-out'}",
        unit="frame",
        disable=not progress,
    )
    for k, street_seed in enumerate(_street_seeds(seed, split, streets)):
        rng = np.random.default_rng(street_seed)
        scene = SceneOptions(
            length_m=60.0,
            walkway_width_m=float(rng.uniform(6.0, 10.0)),
            crowd_per_100m2=float(rng.uniform(1.0, 4.0)),
            planters_per_100m=float(rng.uniform(4.0, 14.0)),
            overhangs_per_100m=float(rng.choice([0.0, rng.uniform(2.0, 8.0)])),
            layout=layouts[k % len(layouts)],
        )
        take = min(per_street, n - i)
        opts = SynthOptions(
            seed=street_seed,
            duration_s=0.4 * take + 0.5,
            image_size=128,
            frame_stride=8,
            scene=scene,
        )
        world = build_world(opts)
        poses = upright_world_T_cameras(world)
        for j in range(take):
            t_s = float(world.walk_time(world.frame_t_ns[j]))
            f = render_labelled(world.scene, poses[j], t_s, size, focal, supersample)
            images[i], labels[i], depth[i] = f.image, f.label, f.depth
            i += 1
            bar.update(1)
    bar.close()
    return {"images": images, "labels": labels, "depth": depth}


def _normalise(images: np.ndarray) -> Tensor:
    x = torch.from_numpy(images).permute(0, 3, 1, 2).float() / 255.0
    return (x - torch.from_numpy(IMAGENET_MEAN)[:, None, None]) / torch.from_numpy(IMAGENET_STD)[
        :, None, None
    ]


def losses(
    heads_out: tuple[Tensor, Tensor], labels: Tensor, depth: Tensor
) -> tuple[Tensor, Tensor]:
    """Cross-entropy over classes, and L1 of log depth where there is a surface."""
    logits, log_depth = heads_out
    ce = nn.functional.cross_entropy(logits, labels.long())
    has = depth > 0
    target = torch.log(depth.clamp(0.1, MAX_DEPTH_M))
    l1 = (log_depth - target).abs()[has].mean() if has.any() else log_depth.sum() * 0
    return ce, l1


@torch.no_grad()
def evaluate(
    encoder: Encoder, heads: Heads, data: dict, train: dict, names=(), batch: int = 64
) -> dict:
    """Held-out class accuracy and depth L1 (m, surfaces within ``MAX_DEPTH_M``), with the
    trivial baselines from the training frames: the most frequent class and the median
    depth at each pixel position."""
    encoder.eval(), heads.eval()
    n = len(data["images"])
    pred_c = np.zeros(data["labels"].shape, np.uint8)
    pred_d = np.zeros(data["depth"].shape, np.float32)
    for s in range(0, n, batch):
        logits, log_depth = heads(encoder(_normalise(data["images"][s : s + batch])))
        pred_c[s : s + batch] = logits.argmax(1).numpy()
        pred_d[s : s + batch] = torch.exp(log_depth).numpy()
    k = int(max(train["labels"].max(), data["labels"].max())) + 1
    counts = np.stack([(train["labels"] == c).sum(0) for c in range(k)])  # (K, S, S)
    majority = counts.argmax(0)
    tr_depth = np.where(train["depth"] > 0, np.minimum(train["depth"], MAX_DEPTH_M), np.nan)
    with warnings.catch_warnings():  # pixels that only ever see sky: no median
        warnings.simplefilter("ignore", RuntimeWarning)
        median = np.nan_to_num(np.nanmedian(tr_depth, axis=0), nan=MAX_DEPTH_M)
    lab, dep = data["labels"], data["depth"]
    has = (dep > 0) & (dep <= MAX_DEPTH_M)
    per_class = {}
    for c in range(k):
        m = lab == c
        if m.any():
            per_class[names[c] if c < len(names) else str(c)] = float((pred_c[m] == c).mean())
    return {
        "class_accuracy": float((pred_c == lab).mean()),
        "class_accuracy_pixel_majority": float((majority[None] == lab).mean()),
        "class_accuracy_global_majority": float(
            (lab == np.bincount(train["labels"].ravel()).argmax()).mean()
        ),
        "class_recall": per_class,
        "depth_l1_m": float(np.abs(pred_d - dep)[has].mean()),
        "depth_l1_m_pixel_median": float(
            np.abs(np.broadcast_to(median, dep.shape) - dep)[has].mean()
        ),
        "depth_rel": float((np.abs(pred_d - dep)[has] / dep[has]).mean()),
    }


def _warm_cosine(steps: int):
    """Learning-rate factor: linear warm-up over 5 % of the steps, then a cosine to zero."""
    warm = max(1, steps // 20)

    def factor(step: int) -> float:
        if step < warm:
            return (step + 1) / warm
        return 0.5 * (1.0 + math.cos(math.pi * (step - warm) / max(1, steps - warm)))

    return factor


def pretrain(arch: Arch, cfg: PretrainConfig, progress: bool = True) -> tuple[dict, dict]:
    """Render, train and evaluate; returns the weights file's dict and a summary."""
    check_sizes(arch, cfg)
    threads = torch.get_num_threads()
    torch.set_num_threads(cfg.threads)
    try:
        return _pretrain(arch, cfg, progress)
    finally:
        torch.set_num_threads(threads)


def _pretrain(arch: Arch, cfg: PretrainConfig, progress: bool) -> tuple[dict, dict]:
    from tqdm import tqdm

    focal = cfg.focal_px if cfg.focal_px is not None else default_focal(arch.image_size)
    t0 = time.perf_counter()
    args = (arch.image_size, focal, cfg.frames_per_street, cfg.supersample, progress)
    train = render_set(cfg.frames, cfg.seed, 0, *args, layouts=cfg.layouts)
    val = render_set(cfg.val_frames, cfg.seed, 1, *args, layouts=cfg.layouts)
    t_render = time.perf_counter() - t0
    torch.manual_seed(cfg.seed)
    encoder, heads = Encoder(arch), Heads(arch)
    params = list(encoder.parameters()) + list(heads.parameters())
    opt = torch.optim.AdamW(params, lr=cfg.lr, weight_decay=1e-4)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, _warm_cosine(cfg.steps))
    gen = torch.Generator().manual_seed(cfg.seed)
    images = _normalise(train["images"])
    labels = torch.from_numpy(train["labels"])
    depth = torch.from_numpy(train["depth"])
    curve = []
    t1 = time.perf_counter()
    encoder.train(), heads.train()
    for _ in tqdm(range(cfg.steps), desc="pretrain", unit="step", disable=not progress):
        idx = torch.randint(len(images), (cfg.batch,), generator=gen)
        flip = torch.rand(cfg.batch, generator=gen) < 0.5  # a mirrored street is a street
        x, y, d = images[idx], labels[idx], depth[idx]
        x = torch.where(flip[:, None, None, None], x.flip(-1), x)
        y = torch.where(flip[:, None, None], y.flip(-1), y)
        d = torch.where(flip[:, None, None], d.flip(-1), d)
        ce, l1 = losses(heads(encoder(x)), y, d)
        loss = ce + l1
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
        curve.append((float(ce.detach()), float(l1.detach())))
    t_train = time.perf_counter() - t1
    metrics = evaluate(encoder, heads, val, train, arch.classes)
    window = max(1, min(50, cfg.steps // 10))
    first = np.mean(curve[:window], axis=0)
    last = np.mean(curve[-window:], axis=0)
    summary = {
        "stand_in": STAND_IN,
        "config": asdict(cfg) | {"focal_px": focal},
        "render_s": round(t_render, 1),
        "train_s": round(t_train, 1),
        "loss_first": {"class_ce": float(first[0]), "log_depth_l1": float(first[1])},
        "loss_last": {"class_ce": float(last[0]), "log_depth_l1": float(last[1])},
        "held_out": metrics,
        "classes": list(arch.classes),
    }
    arch_d = {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(arch).items()}
    weights = {
        "format": FORMAT,
        "version": VERSION,
        "arch": arch_d,
        "encoder": encoder.state_dict(),
        "heads": heads.state_dict(),
        "pretraining": summary,
    }
    return weights, summary
