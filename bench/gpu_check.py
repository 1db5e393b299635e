"""One prepared GPU check: paper-size LookOut in bf16, the feature cache, torchrun, NVDEC.

    python bench/gpu_check.py [--steps 200] [--device cuda] [--data DATASET] [--out DIR]
    python bench/gpu_check.py --tiny          # CPU, tiny sizes: the same code in seconds

Stages, each timed, one markdown table at the end (for docs/performance.md):

1. ``fit``: the paper's LookOut (DINOv2-S/14 with 4 registers, random init from
   transformers' ``Dinov2WithRegistersConfig``; 96 x 32 x 96 grid; BEV 384; batch 4) for
   ``--steps`` AdamW / OneCycle steps under bf16 autocast on random clips of a level camera
   walking ahead. Forward hooks time the backbone, unprojection, squeeze, BEV net and head;
   then the backward pass and the optimiser step. Peak GPU memory.
2. ``cache``: the same steps with the backbone's features given (what ``train.features``
   reads from the cache): step time against stage 1's, the speed-up.
3. ``torchrun``: ``torchrun --standalone --nproc_per_node 1`` of this script's child mode:
   an nccl (gloo on CPU) process group, an all-reduce checked, then ``and-train``'s ``fit``
   on a small synthetic dataset on that device.
4. ``nvdec``: projectaria-tools decodes the Gen2 fixture's RGB stream (H.265) in a
   subprocess; its log says whether xprs picked the NVDEC (hardware) or the software decoder.

Designed to finish inside 8 minutes on one H100 with the defaults.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
GEN2_VRS = ROOT.parent / "shared" / "fixtures" / "aria" / "gen2" / "gen2_unit.vrs"
PAPER = {}  # the ModelConfig defaults are the paper's sizes
TINY = dict(
    image_size=28,
    vit_dim=24,
    vit_layers=2,
    vit_heads=2,
    grid_zyx=(8, 4, 8),
    voxel_m=(1.2, 0.5, 1.2),
    bev_dim=8,
    head_dim=16,
    T1=4,
    T2=4,
)


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def fake_batch(cfg, B: int, device: torch.device, seed: int = 0) -> dict:
    """Random frames of a level camera walking 1.2 m/s ahead (0.3 s steps), the head at the
    canonical origin at T1; the future continues the walk."""
    from and_dataset.lookout.model.losses import matrix_to_rotation_6d

    g = torch.Generator().manual_seed(seed)
    S, T1, T2 = cfg.image_size, cfg.T1, cfg.T2
    f = 243.0 * S / 512  # the release's 512 px camera at f 243, scaled
    K = torch.tensor([[f, 0, (S - 1) / 2], [0, f, (S - 1) / 2], [0, 0, 1.0]])
    R = torch.diag(torch.tensor([-1.0, -1.0, 1.0]))  # level camera in the canonical frame
    z = 0.36 * torch.arange(-(T1 - 1), T2 + 1, dtype=torch.float32)
    poses = torch.eye(4).repeat(T1 + T2, 1, 1)
    poses[:, :3, :3] = R
    poses[:, 2, 3] = z
    fut = torch.cat([poses[T1:, :3, 3], matrix_to_rotation_6d(poses[T1:, :3, :3])], dim=-1)
    batch = {
        "images": torch.randn(B, T1, 3, S, S, generator=g),
        "K": K.expand(B, T1, 3, 3).clone(),
        "past_poses": poses[:T1].expand(B, T1, 4, 4).clone(),
        "future_9d": fut.expand(B, T2, 9).clone(),
        "goal": fut[-1, :3].expand(B, 3).clone(),
    }
    return {k: v.to(device) for k, v in batch.items()}


class StageTimer:
    """Wall times of the model's stages through forward hooks (synchronised)."""

    def __init__(self, model, device: torch.device):
        self.device, self.times, self._t = device, {}, {}
        # encode_frames calls backbone.encode, not its forward: hook the ViT inside
        vit = getattr(model.backbone, "model", model.backbone)
        parts = {"backbone": vit, "squeeze": model.squeeze, "bev_net": model.net}
        parts["head"] = model.pose_head
        for name, mod in parts.items():
            mod.register_forward_pre_hook(self._start(name))
            mod.register_forward_hook(self._stop(name))

    def _now(self) -> float:
        _sync(self.device)
        return time.perf_counter()

    def _start(self, name):
        def hook(*_):
            now = self._now()
            if name == "squeeze" and "unproject" in self._t:  # volume: backbone end -> here
                self.add("unproject", now - self._t.pop("unproject"))
            self._t[name] = now

        return hook

    def _stop(self, name):
        def hook(*_):
            now = self._now()
            self.add(name, now - self._t.pop(name))
            if name == "backbone":
                self._t["unproject"] = now

        return hook

    def begin_step(self) -> None:
        self._t["unproject"] = self._now()  # with cached features no backbone runs

    def add(self, name: str, seconds: float) -> None:
        self.times.setdefault(name, []).append(seconds)


def run_fit(
    cfg, train, steps: int, device: torch.device, cached: bool, B: int = 4, warm: int = 3
) -> dict:
    """``steps`` training steps after ``warm`` untimed ones; stage times in ms."""
    from and_dataset.lookout.model.losses import pose_loss
    from and_dataset.lookout.model.network import build_model
    from and_dataset.lookout.train.fit import set_train_mode
    from and_dataset.lookout.train.optim import build_optimizer, build_scheduler

    torch.manual_seed(0)
    model = build_model(cfg).to(device)
    opt = build_optimizer(model, train)
    sched = build_scheduler(opt, train)
    batch = fake_batch(cfg, B, device)
    if cached:
        with torch.no_grad():
            batch["feats"] = model.encode_frames(batch.pop("images")).to(torch.float16)
    timer = StageTimer(model, device)
    set_train_mode(model)
    amp = device.type == "cuda"
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
    losses, steps_s = [], []
    for step in range(steps + warm):
        if step == warm:
            timer.times.clear()
        t0 = timer._now()
        timer.begin_step()
        with torch.autocast(device.type, dtype=torch.bfloat16, enabled=amp):
            pred = model(batch)
        loss, _ = pose_loss(pred.float(), batch["future_9d"])
        t1 = timer._now()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        t2 = timer._now()
        opt.step()
        sched.step()
        t3 = timer._now()
        if step >= warm:
            timer.add("forward", t1 - t0)
            timer.add("backward", t2 - t1)
            timer.add("optimizer", t3 - t2)
            steps_s.append(t3 - t0)
        losses.append(float(loss.detach()))
    ms = {k: 1000 * sum(v) / len(v) for k, v in timer.times.items()}
    ms["step"] = 1000 * sum(steps_s) / len(steps_s)
    peak = torch.cuda.max_memory_allocated(device) / 2**30 if device.type == "cuda" else None
    return {"ms": ms, "peak_gib": peak, "loss_first": losses[0], "loss_last": losses[-1]}


def tiny_dataset(out: Path) -> Path:
    """Two 10 s synthetic streets (one held out) at 32 px: enough clips for a few steps."""
    from and_dataset.lookout.train.pipeline import (
        Location,
        SynthDatasetConfig,
        build_synthetic_dataset,
    )

    cfg = SynthDatasetConfig(
        locations=(Location(1, 1.78), Location(2, 1.78)),
        duration_s=10.0,
        render_px=64,
        frame_px=32,
        focal_px=243.0 * 32 / 512,
    )
    return build_synthetic_dataset(cfg, out, say=lambda *_: None)


def child(args) -> None:
    """Under torchrun: a process group on the device, an all-reduce, then a short fit."""
    import torch.distributed as dist

    from and_dataset.loader.samples import ClipIndex
    from and_dataset.lookout.train.config import load
    from and_dataset.lookout.train.fit import fit

    cuda = args.device.startswith("cuda")
    backend = "nccl" if cuda else "gloo"
    dist.init_process_group(backend)
    device = torch.device(args.device)
    t = torch.full((4,), float(dist.get_rank() + 1), device=device)
    dist.all_reduce(t)
    ok = bool((t == sum(range(1, dist.get_world_size() + 1))).all())
    ix = ClipIndex(args.data, "train", allow_unblurred=True)
    sets = [
        "model.backbone=rgb", f"model.image_size={args.child_image_size}",
        "model.feature_size=8", f"model.T1={ix.past}", f"model.T2={ix.T - ix.past}",
        "model.grid_zyx=[16, 4, 16]", "model.voxel_m=[0.6, 0.5, 0.6]", "model.bev_dim=8",
        "model.head_dim=32", "train.allow_unblurred=true", "train.workers=0",
        f"train.steps={args.child_steps}", "train.val_split=''", "train.batch_size=2",
        f"train.device={args.device}", "train.log_every=1",
    ]  # fmt: skip
    train, model = load(None, sets)
    t0 = time.perf_counter()
    res = fit(args.data, train, model, Path(args.out) / "run", progress=False, say=lambda *_: None)
    info = {"backend": backend, "world": dist.get_world_size(), "all_reduce_ok": ok}
    info |= {"steps": res.step, "fit_s": time.perf_counter() - t0}
    info["loss_first_last"] = [res.train[0][1], res.train[-1][1]]
    dist.destroy_process_group()
    (Path(args.out) / "child.json").write_text(json.dumps(info))


def run_torchrun(data: Path, out: Path, device: str, steps: int, image_size: int) -> dict:
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=1"]
    cmd += [str(Path(__file__).resolve()), "--child", "--data", str(data), "--out", str(out)]
    cmd += ["--device", device, "--child-steps", str(steps)]
    cmd += ["--child-image-size", str(image_size)]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}
    t = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env)
    seconds = time.perf_counter() - t
    if proc.returncode != 0:
        tail = (proc.stdout + proc.stderr).strip().splitlines()[-5:]
        return {"ok": False, "error": " | ".join(tail), "s": seconds}
    info = json.loads((out / "child.json").read_text())
    return {"ok": info["all_reduce_ok"], **info, "s": seconds}


NVDEC_CHILD = """
import sys, time
from projectaria_tools.core import data_provider, xprs
p = data_provider.create_vrs_data_provider(sys.argv[1])
s = p.get_stream_id_from_label("camera-rgb")
t = time.perf_counter()
n = p.get_num_data(s)
shape = None
for i in range(n):
    shape = p.get_image_data_by_index(s, i)[0].to_numpy_array().shape
print(f"RESULT frames={n} seconds={time.perf_counter() - t:.4f} shape={shape} "
      f"cuda_support={xprs.has_cuda_support()}", flush=True)
"""


def run_nvdec(vrs: Path) -> dict:
    """Decode the RGB stream; the xprs log line names the decoder it picked."""
    if not vrs.exists():
        return {"ok": False, "error": f"{vrs} is absent"}
    proc = subprocess.run(
        [sys.executable, "-c", NVDEC_CHILD, str(vrs)], capture_output=True, text=True
    )
    log = proc.stdout + proc.stderr
    m = re.search(
        r"RESULT frames=(\d+) seconds=([\d.]+) shape=(\S+ \S+ \S+|\S+) cuda_support=(\w+)", log
    )
    if proc.returncode != 0 or m is None:
        return {"ok": False, "error": (log.strip().splitlines() or ["no output"])[-1]}
    rgb = re.findall(r"make_xprs_decoder, video/(\d+x\d+)/[^:]*: (\S+)", log)
    decoder = next((d for size, d in rgb if size == "2016x1512"), rgb[-1][1] if rgb else "?")
    frames, seconds = int(m.group(1)), float(m.group(2))
    low = decoder.lower()
    hw = "/hw/" in low or "nvdec" in low or "cuvid" in low
    return {
        "ok": True,
        "frames": frames,
        "ms_per_frame": 1000 * seconds / max(frames, 1),
        "decoder": decoder.rstrip(","),
        "cuda_support": m.group(4) == "True",
        "hw": hw,
    }


def table(report: dict) -> str:
    rows = ["| stage | result |", "|---|---|"]
    fit, cache = report["fit"], report["cache"]
    order = ("backbone", "unproject", "squeeze", "bev_net", "head", "forward", "backward")
    for k in (*order, "optimizer", "step"):
        if k in fit["ms"]:
            rows.append(f"| fit: {k} (ms / step) | {fit['ms'][k]:.1f} |")
    if fit["peak_gib"] is not None:
        rows.append(f"| fit: peak memory (GiB) | {fit['peak_gib']:.2f} |")
    rows.append(f"| fit: loss first → last | {fit['loss_first']:.3f} → {fit['loss_last']:.3f} |")
    speed = fit["ms"]["step"] / cache["ms"]["step"]
    rows.append(f"| cache: step with cached features (ms) | {cache['ms']['step']:.1f} |")
    rows.append(f"| cache: speed-up (images / cached) | {speed:.2f}× |")
    tr = report["torchrun"]
    if tr["ok"]:
        rows.append(
            f"| torchrun ({tr['backend']}, {tr['world']} process) | all-reduce ok, "
            f"{tr['steps']} fit steps in {tr['fit_s']:.1f} s, loss "
            f"{tr['loss_first_last'][0]:.3f} → {tr['loss_first_last'][1]:.3f} |"
        )
    else:
        rows.append(f"| torchrun | FAILED: {tr.get('error', 'all-reduce mismatch')} |")
    nv = report["nvdec"]
    if nv["ok"]:
        rows.append(
            f"| Gen2 RGB decode ({nv['frames']} frames 2016×1512) | {nv['decoder']} "
            f"({'NVDEC' if nv['hw'] else 'software'}; xprs CUDA support "
            f"{nv['cuda_support']}), {nv['ms_per_frame']:.1f} ms / frame |"
        )
    else:
        rows.append(f"| Gen2 RGB decode | FAILED: {nv['error']} |")
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--tiny", action="store_true", help="CPU, tiny sizes (the test's run)")
    ap.add_argument("--steps", type=int, default=200, help="fit steps (default 200; tiny 3)")
    ap.add_argument("--device", default=None, help="default cuda (tiny: cpu)")
    ap.add_argument("--data", type=Path, default=None, help="dataset for torchrun's fit")
    ap.add_argument("--out", type=Path, default=None, help="working folder (default: a temp)")
    ap.add_argument("--json", type=Path, default=None, help="also write the report here")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--child-steps", type=int, default=20, help=argparse.SUPPRESS)
    ap.add_argument("--child-image-size", type=int, default=32, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        child(args)
        return {}
    device = torch.device(args.device or ("cpu" if args.tiny else "cuda"))
    if device.type == "cuda" and not torch.cuda.is_available():
        raise SystemExit("gpu_check: no CUDA device (run with --tiny on a CPU)")
    from and_dataset.lookout.model.config import ModelConfig
    from and_dataset.lookout.train.config import TrainConfig

    steps = args.steps if not args.tiny or args.steps != 200 else 3
    sizes = TINY if args.tiny else PAPER
    cfg = ModelConfig(backbone="dinov2", backbone_path="random", **sizes)
    train = TrainConfig(steps=steps + 3, lr=3e-4)
    out = args.out or Path(tempfile.mkdtemp(prefix="gpu_check_"))
    out.mkdir(parents=True, exist_ok=True)
    report = {"device": str(device), "steps": steps, "tiny": args.tiny}
    if device.type == "cuda":
        report["gpu"] = torch.cuda.get_device_name(device)
    t = time.perf_counter()
    warm = 1 if args.tiny else 3
    report["fit"] = run_fit(cfg, train, steps, device, cached=False, warm=warm)
    report["cache"] = run_fit(cfg, train, steps, device, cached=True, warm=warm)
    report["fit_s"] = time.perf_counter() - t
    data = args.data or tiny_dataset(out / "data")
    child_steps = 3 if args.tiny else 50
    report["torchrun"] = run_torchrun(data, out / "torchrun", str(device), child_steps, 32)
    report["nvdec"] = run_nvdec(GEN2_VRS)
    report["total_s"] = time.perf_counter() - t
    title = report.get("gpu", "CPU") + (" (--tiny)" if args.tiny else "")
    print(f"\n## gpu_check on {title}: {steps} steps, batch 4, total {report['total_s']:.0f} s\n")
    print(table(report))
    if args.json:
        args.json.write_text(json.dumps(report, indent=1))
    return report


if __name__ == "__main__":
    main()
