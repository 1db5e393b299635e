"""Training step cost per stage, and cached against uncached frozen-backbone steps/s.

At the paper's sizes by default (224 px, T1 = T2 = 8, 96 x 32 x 96 grid, batch 4,
DINOv2 ViT-S/14 + 4 registers, random init: the weights do not change the cost) on
synthetic inputs (frames of noise; every camera looks along +Z from near the grid's
origin, so the unprojection does its full work). Per stage: wall time (median over
steps) and the peak resident memory above the stage's start, sampled every 2 ms.

    python bench/train.py [--steps 3] [--batch 4] [--device cpu|cuda] [--small]
                          [--set model.grid_zyx=[48,16,48] ...]

``--small`` runs a tiny cnn model (a smoke test of the script, seconds).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import threading
import time

import torch

PAPER = [
    "model.backbone=dinov2",
    "model.backbone_path=random",
    "model.freeze_backbone=true",
]
SMALL = [
    "model.backbone=cnn",
    "model.image_size=32",
    "model.feature_size=8",
    "model.cnn_dim=16",
    "model.grid_zyx=[16, 8, 16]",
    "model.voxel_m=[0.6, 0.25, 0.6]",
    "model.bev_dim=16",
    "model.head_dim=32",
]


class PeakRSS:
    """Peak resident set size (bytes) above the level at ``__enter__``, by sampling."""

    def __init__(self, device: torch.device, period_s: float = 0.002):
        self.device, self.period = device, period_s
        self.page = 4096

    def _rss(self) -> int:
        with open("/proc/self/statm") as fh:
            return int(fh.read().split()[1]) * self.page

    def _run(self) -> None:
        while not self._stop.is_set():
            self.peak = max(self.peak, self._rss())
            time.sleep(self.period)

    def __enter__(self):
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)
            torch.cuda.reset_peak_memory_stats(self.device)
            self.base = torch.cuda.memory_allocated(self.device)
        else:
            self.base = self.peak = self._rss()
            self._stop = threading.Event()
            self._thread = threading.Thread(target=self._run, daemon=True)
            self._thread.start()
        self.t0 = time.perf_counter()
        return self

    def __exit__(self, *exc):
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)
            self.seconds = time.perf_counter() - self.t0
            self.bytes = torch.cuda.max_memory_allocated(self.device) - self.base
        else:
            self.seconds = time.perf_counter() - self.t0
            self._stop.set()
            self._thread.join()
            self.peak = max(self.peak, self._rss())
            self.bytes = self.peak - self.base


def synthetic_batch(cfg, B: int, device: torch.device) -> dict:
    """Noise frames, forward-looking cameras near the origin, ground-truth poses."""
    g = torch.Generator().manual_seed(0)
    S, T1, T2 = cfg.image_size, cfg.T1, cfg.T2
    f = S / 2.0
    K = torch.tensor([[f, 0, (S - 1) / 2], [0, f, (S - 1) / 2], [0, 0, 1.0]])
    # Camera x right, y down, z forward; canonical X left, Y up, Z forward.
    R = torch.diag(torch.tensor([-1.0, -1.0, 1.0]))
    poses = torch.eye(4).repeat(B, T1, 1, 1)
    poses[..., :3, :3] = R
    poses[..., 2, 3] = -0.2 * torch.arange(T1 - 1, -1, -1.0)  # walking forward, 0.2 m a step
    r6 = torch.cat([R[:, 0], R[:, 1]])
    fut = torch.cat([torch.zeros(3), r6]).repeat(B, T2, 1)
    fut[..., 2] = 0.2 * torch.arange(1, T2 + 1.0)
    batch = {
        "images": torch.randn(B, T1, 3, S, S, generator=g),
        "K": K.repeat(B, T1, 1, 1),
        "past_poses": poses,
        "future_9d": fut,
        "goal": fut[:, -1, :3].clone(),
    }
    return {k: v.to(device) for k, v in batch.items()}


def run(sets: list[str], steps: int, B: int, device: torch.device) -> dict:
    from and_dataset.lookout.model.losses import pose_loss
    from and_dataset.lookout.model.network import build_model
    from and_dataset.lookout.train.config import load
    from and_dataset.lookout.train.optim import build_optimizer, build_scheduler

    train, cfg = load(None, sets + [f"train.batch_size={B}", "train.steps=1000"])
    torch.manual_seed(0)
    model = build_model(cfg).to(device)
    model.train()
    opt = build_optimizer(model, train)
    sched = build_scheduler(opt, train)
    batch = synthetic_batch(cfg, B, device)
    amp = device.type == "cuda"
    stages = {k: [] for k in ("backbone", "unprojection", "bev net", "backward", "cached step")}
    mem = {k: 0 for k in stages}
    steps_s = {"uncached": [], "cached": []}

    def autocast():
        return torch.autocast(device.type, dtype=torch.bfloat16, enabled=amp)

    def record(name: str, m: PeakRSS) -> None:
        stages[name].append(m.seconds)
        mem[name] = max(mem[name], m.bytes)

    Z, Y, X = cfg.grid_zyx
    for i in range(steps + 1):  # the first step warms up and is not counted
        t0 = time.perf_counter()
        with autocast():
            with PeakRSS(device) as m:
                feats = model.encode_frames(batch["images"])  # B, T1, C, h, w
            record("backbone", m)
            with PeakRSS(device) as m:
                vol = model.volume(feats, batch["K"], batch["past_poses"])  # B, C, Y, Z, X
            record("unprojection", m)
            with PeakRSS(device) as m:
                x = model.net(model.squeeze(vol.reshape(B, -1, Z, X)))
                pred = model.pose_head(x.flatten(2).mean(dim=-1))
            record("bev net", m)
        with PeakRSS(device) as m:
            loss, _ = pose_loss(pred.float(), batch["future_9d"])
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
        record("backward", m)
        t_uncached = time.perf_counter() - t0
        cached = {k: v for k, v in batch.items() if k != "images"}
        cached["feats"] = feats.detach().half().float()  # what the cache holds: fp16
        del feats, vol, x, pred, loss
        with PeakRSS(device) as m:
            with autocast():
                p = model(cached)
            loss, _ = pose_loss(p.float(), cached["future_9d"])
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
        record("cached step", m)
        del p, loss, cached
        done = ", ".join(f"{k} {v[-1]:.2f}" for k, v in stages.items())
        print(f"step {i}{' (warm-up)' if i == 0 else ''}: {done} s", file=sys.stderr, flush=True)
        if i:
            steps_s["uncached"].append(1.0 / t_uncached)
            steps_s["cached"].append(1.0 / stages["cached step"][-1])
    med = {k: statistics.median(v[1:]) for k, v in stages.items()}
    return {
        "seconds": med,
        "peak_bytes": mem,
        "steps_per_s": {k: statistics.median(v) for k, v in steps_s.items()},
        "cfg": cfg,
        "params": sum(p.numel() for p in model.parameters()),
        "trainable": sum(p.numel() for p in model.parameters() if p.requires_grad),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=3)
    ap.add_argument("--batch", type=int, default=4)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--small", action="store_true")
    ap.add_argument(
        "--set",
        dest="sets",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a config override, as `and-train fit --set`",
    )
    ap.add_argument("--threads", type=int, default=0, help="torch CPU threads (0: default)")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    r = run((SMALL if args.small else PAPER) + args.sets, args.steps, args.batch, device)
    cfg = r["cfg"]
    print(
        f"{cfg.backbone} backbone (frozen), {cfg.image_size} px, T1 {cfg.T1}, grid "
        f"{'x'.join(map(str, cfg.grid_zyx))}, batch {args.batch}, {device}"
        f"{' bf16' if device.type == 'cuda' else ' fp32'}, torch threads "
        f"{torch.get_num_threads()}; {r['params'] / 1e6:.1f} M parameters, "
        f"{r['trainable'] / 1e6:.1f} M trained; median of {args.steps} steps"
    )
    mem = "GPU memory" if device.type == "cuda" else "peak RSS"
    print(f"| stage | time (s) | {mem} above start (MiB) |")
    print("|---|---:|---:|")
    for k, v in r["seconds"].items():
        print(f"| {k} | {v:.3f} | {r['peak_bytes'][k] / 2**20:.0f} |")
    sps = r["steps_per_s"]
    print(
        f"\nsteps/s: uncached {sps['uncached']:.3f}, cached {sps['cached']:.3f} "
        f"({sps['cached'] / sps['uncached']:.1f}x)"
    )


if __name__ == "__main__":
    main()
