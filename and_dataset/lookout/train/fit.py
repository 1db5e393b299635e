"""The LookOut trainer: one process or ``torchrun`` DDP, exact resume, a run folder.

Exact resume: the data order is a function of ``(seed, epoch)`` and samples are
deterministic, so a checkpoint holds the model, optimiser, scheduler, RNG states and the
stream position (epoch, batch); a resumed run sees the same batches and computes the
same losses as one that was never stopped.
"""

from __future__ import annotations

import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist

from and_dataset.core.atomic import refuse_overlap
from and_dataset.core.errors import AndError, InputError
from and_dataset.core.interrupts import Interrupted, SigintFlag
from and_dataset.core.provenance import sha256_bytes
from and_dataset.lookout.train import runs
from and_dataset.lookout.train.cache import check_batch, features_source
from and_dataset.lookout.train.config import TrainConfig, to_toml
from and_dataset.lookout.train.data import Position, TrainStream, open_split, to_device, val_batches
from and_dataset.lookout.train.fit_start import check_checksums
from and_dataset.lookout.train.optim import build_optimizer, build_scheduler, clip_gradients
from and_dataset.lookout.train.world import World, all_sum, init_world, leave_world, pick_device
from and_dataset.shards.privacy import check_blurred

LOSSES = ("loss", "trans", "rot")


@dataclass
class FitResult:
    out: Path
    step: int
    train: list[tuple[int, float]] = field(default_factory=list)  # (step, mean loss) rows
    val: list[dict] = field(default_factory=list)
    features: str = ""  # where the backbone's features came from
    main: bool = True  # rank 0 (the process that writes and reports)


def loss_of(model, batch: dict, cfg: TrainConfig, device: torch.device):
    """Forward and pose loss of one batch (bf16 autocast on CUDA when ``cfg.amp``)."""
    from and_dataset.lookout.model.losses import pose_loss

    amp = cfg.amp and device.type == "cuda"
    with torch.autocast(device.type, dtype=torch.bfloat16, enabled=amp):
        pred = model(batch)  # B, T2, 9
    return pose_loss(
        pred.float(), batch["future_9d"], cfg.lambda_t, cfg.lambda_r, rot_form=cfg.rot_loss
    )


def set_train_mode(model) -> None:
    """Train mode, except a frozen backbone, which stays as the feature cache saw it."""
    model.train()
    if model.cfg.freeze_backbone:
        model.backbone.eval()


@torch.no_grad()
def validate(model, dataset, cfg: TrainConfig, device, world: World, cache_dir=None) -> dict:
    """Mean loss and terms over the held-out split (all ranks together)."""
    model.eval()
    sums = [0.0, 0.0, 0.0, 0.0]  # loss, trans, rot (each times clips), clips
    loader = val_batches(
        dataset,
        cfg.batch_size,
        world.rank,
        world.size,
        cfg.loader_workers(world.size),
        cfg.val_batches,
    )
    for batch in loader:
        batch = to_device(check_batch(batch, cache_dir), device)
        loss, parts = loss_of(model, batch, cfg, device)
        n = batch["future_9d"].shape[0]
        for k, v in enumerate((loss, parts["trans"], parts["rot"])):
            sums[k] += float(v) * n
        sums[3] += n
    loss, trans, rot, clips = all_sum(sums, device, world)
    set_train_mode(model)
    return {"loss": loss / clips, "trans": trans / clips, "rot": rot / clips, "clips": int(clips)}


@dataclass
class _Session:
    """Everything one process of a run holds."""

    world: World
    device: torch.device
    run: runs.RunFolder
    model: torch.nn.Module
    train_ds: object
    val_ds: object
    source: str
    cache_dir: Path | None  # where the features come from: checked batch by batch


def _setup(data, train: TrainConfig, model_cfg, out, world, resume, overwrite, say) -> _Session:
    from and_dataset.lookout.model.network import build_model

    device = pick_device(train.device, world)
    refuse_overlap(out, [data])  # a run folder is never in, or around, its dataset
    run = runs.check_folder(out, resume, overwrite)
    check_blurred(data, train.allow_unblurred, "--set train.allow_unblurred=true")
    check_checksums(data)
    if world.size > 1:  # every rank has looked before rank 0 creates anything
        dist.barrier()
    torch.manual_seed(train.seed)  # every rank the same initial weights
    model = build_model(model_cfg).to(device)
    if getattr(model.backbone, "note", None):  # synthetic-pretrained: say what it is not
        say(f"backbone: {model.backbone.note}")
    cache_dir, source = features_source(data, model, train, say)
    feature_id = model.backbone.feature_id() if cache_dir is not None else None
    train_ds = open_split(data, train.train_split, model_cfg, train, cache_dir, feature_id)
    if train_ds is None:
        raise InputError(f"no clips in the {train.train_split!r} split", data)
    if train.subset > len(train_ds):  # "trains on N clips": never fewer without a word
        msg = f"train.subset {train.subset} is more than the {len(train_ds)} clips of"
        raise InputError(f"{msg} the {train.train_split!r} split (0: all of them)", data)
    if train.subset:  # spread over the split: distinct clips
        keep = np.round(np.linspace(0, len(train_ds) - 1, train.subset)).astype(int).tolist()
        train_ds = torch.utils.data.Subset(train_ds, keep)
    val_ds = None
    if train.val_split:
        val_ds = open_split(data, train.val_split, model_cfg, train, cache_dir, feature_id)
        if val_ds is None:
            say(f"validation: the dataset has no {train.val_split!r} clips; none is run")
    return _Session(world, device, run, model, train_ds, val_ds, source, cache_dir)


def fit(
    data: Path | str,
    train: TrainConfig,
    model_cfg,
    out: Path | str,
    resume: bool = False,
    overwrite: bool = False,
    progress: bool = True,
    say=print,
    stop_after: int | None = None,
) -> FitResult:
    """Train ``model_cfg`` on ``data`` into the run folder ``out`` (see module docstring).

    ``stop_after``: end this invocation after that many steps in all (checkpointed there),
    to be continued with ``resume=True``. Under ``torchrun`` the process group is begun
    here (unless the caller began one) and ended when the run ends, however it ends.
    """
    train.check()
    if train.threads:
        torch.set_num_threads(train.threads)
    world = init_world(train.device)
    try:
        say = say if world.main else (lambda *_: None)
        s = _setup(data, train, model_cfg, out, world, resume, overwrite, say)
        return _fit(s, data, train, model_cfg, out, resume, overwrite, progress, say, stop_after)
    finally:
        leave_world(world)


def _fit(s: _Session, data, train, model_cfg, out, resume, overwrite, progress, say, stop_after):
    from tqdm import tqdm

    world, device, model, run = s.world, s.device, s.model, s.run
    opt = build_optimizer(model, train)
    sched = build_scheduler(opt, train)
    step, position, acc = 0, Position(), _Acc()
    if resume:
        try:
            state = runs.restore(run, model, opt, sched, device, world.size, data, train.steps)
        except (KeyError, RuntimeError, ValueError, TypeError, IndexError) as exc:
            raise InputError(
                f"does not fit this run's model and optimiser ({type(exc).__name__}: "
                f"{str(exc).splitlines()[0][:160] if str(exc) else ''}); resume with the "
                "checkpoint the run wrote, or start a new run",
                run.last,
            ) from exc
        step, position, acc = state["step"], Position(**state["position"]), _Acc(**state["acc"])
        say(f"resuming from step {step} ({run.last})")
    workers = train.loader_workers(world.size)
    if train.workers == "auto":
        say(
            f"loader: {workers} DataLoader workers per rank (train.workers = auto, "
            f"{os.cpu_count()} CPUs)"
        )
    stream = TrainStream(s.train_ds, train.batch_size, world.rank, world.size, train.seed, workers)
    stream.position = position
    batches = iter(stream)
    first = _next_batch(batches, s.cache_dir, device, world)  # read before anything is written
    if not resume and world.main:
        info = {
            "made_by": "and-train fit",
            "dataset": str(Path(data).resolve()),
            "world": world.size,
        }
        if getattr(model.backbone, "note", None):
            info["backbone_note"] = model.backbone.note
        config_toml = to_toml(train, model_cfg)
        info["config_sha256"] = sha256_bytes(config_toml.encode())  # --resume checks it
        runs.create(run, info, config_toml, overwrite)
    if world.size > 1:
        dist.barrier()
    tb = runs.tensorboard(run, say) if world.main else None  # refused before a file changes
    metrics = runs.Metrics(run.metrics)
    if resume and world.main and not metrics.truncate_after(step):
        say(f"{run.metrics}: was missing; made anew, without the rows up to step {step}")
    net = model
    if world.size > 1:
        ids = [device.index] if device.type == "cuda" else None
        net = torch.nn.parallel.DistributedDataParallel(model, device_ids=ids)
    result = FitResult(Path(out), step, features=s.source, main=world.main)
    end = train.steps if stop_after is None else min(train.steps, stop_after)
    bar = tqdm(
        total=train.steps,
        initial=step,
        unit="step",
        desc="fit",
        disable=not (progress and world.main),
    )
    set_train_mode(model)
    t_log = time.perf_counter()
    sigint, stop = SigintFlag.install(), False  # Ctrl-C: finish the step, checkpoint, stop
    try:  # a divergence or a failed write leaves no handler or writer behind
        while step < end:
            batch = first if first is not None else _next_batch(batches, s.cache_dir, device, world)
            batch = to_device(batch, device)
            first = None
            loss, parts = loss_of(net, batch, train, device)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            grad_norm = clip_gradients(model, train.grad_clip)
            if all_sum([float(not _finite(loss, grad_norm))], device, world)[0] > 0:
                what = f"loss {float(loss.detach()):g}, gradient norm {grad_norm:g}"
                raise _diverged(step + 1, what, run, train)
            lr = sched.get_last_lr()[0]  # the rate this step used
            opt.step()
            sched.step()
            step += 1
            acc.add(loss, parts, grad_norm)
            bar.update(1)
            if step % train.log_every == 0 or step == train.steps:
                now = time.perf_counter()
                row = {
                    **acc.reduce(device, world),
                    "step": step,
                    "split": "train",
                    "lr": lr,
                    "steps_per_s": acc.steps / (now - t_log),
                    "clips": acc.steps * train.batch_size * world.size,
                }
                t_log, acc = now, _Acc()
                if world.main:
                    metrics.write(row)
                    runs.tb_write(tb, row, step)
                    bar.set_postfix(loss=f"{row['loss']:.4f}", refresh=False)
                result.train.append((step, row["loss"]))
            if s.val_ds is not None and (
                (train.val_every and step % train.val_every == 0) or step == train.steps
            ):
                row = {
                    **validate(model, s.val_ds, train, device, world, s.cache_dir),
                    "step": step,
                    "split": "val",
                }
                if world.main:
                    metrics.write(row)
                    runs.tb_write(tb, row, step)
                    say(f"step {step}: val " + ", ".join(f"{k} {row[k]:.4f}" for k in LOSSES))
                result.val.append(row)
            stop = _interrupt_asked(sigint, device, world)
            if step % train.checkpoint_every == 0 or step == end or stop:
                if not all(torch.isfinite(v).all() for v in model.state_dict().values()):
                    raise _diverged(step, "the weights are not finite", run, train)
                if world.main:
                    stream_state = {"position": asdict(stream.position), "acc": asdict(acc)}
                    configs = {"train": asdict(train), "model": asdict(model_cfg)}
                    state = runs.checkpoint_state(
                        model, opt, sched, step, stream_state, device, configs, world.size
                    )
                    runs.save_checkpoint(run, state, step, train.keep_checkpoints)
                if world.size > 1:
                    dist.barrier()
            if stop:
                break
    finally:
        sigint.restore()
        bar.close()
        if tb is not None:
            tb.close()
        # DDP holds the process group: an error's traceback (which holds this frame)
        # must not keep it, and its threads, past the group's end
        net = None  # noqa: F841
    if stop:
        raise Interrupted(f"the checkpoint of step {step} is kept ({run.last})")
    result.step = step
    return result


class Diverged(AndError):
    """The loss, gradients or weights went non-finite: the run stops before saving them."""


def _finite(loss, grad_norm: float) -> bool:
    return bool(torch.isfinite(loss.detach())) and np.isfinite(grad_norm)


def _diverged(step: int, what: str, run: runs.RunFolder, train: TrainConfig) -> Diverged:
    """Why the run stopped, the last (finite) checkpoint it keeps, and what to change."""
    ours = (p for p in run.checkpoints.glob("step_*.pt") if runs.CHECKPOINT.fullmatch(p.name))
    kept = sorted(ours, key=runs.by_step)
    clip = f"{train.grad_clip:g}" if train.grad_clip > 0 else "0, off"
    return Diverged(
        f"training diverged at step {step} ({what}); stopped without saving it; "
        + (f"the last finite checkpoint is kept ({kept[-1]}); " if kept else "no checkpoint yet; ")
        + f"start a new run (another --out, or --overwrite) with a lower train.lr (now "
        f"{train.lr:g}) or a train.grad_clip (now {clip}), e.g. --set train.grad_clip=1.0",
        run.path,
    )


def _next_batch(batches, cache_dir, device, world: World) -> dict:
    """The next batch; a data error on one rank stops every rank at the same step (the
    others would otherwise wait for it in the next collective for ever)."""
    failed = None
    try:
        batch = check_batch(next(batches), cache_dir)
    except AndError as exc:
        failed = exc
    if world.size > 1 and all_sum([float(failed is not None)], device, world)[0] > 0:
        failed = failed or AndError(
            "another rank of this fit stopped on an error (its own line says which); this "
            "rank stops with it"
        )
    if failed is not None:
        raise failed
    return batch


def _interrupt_asked(sigint, device, world: World) -> bool:
    """Whether Ctrl-C came during this step, on any rank (all ranks stop at one step)."""
    return all_sum([float(sigint.set)], device, world)[0] > 0


@dataclass
class _Acc:
    """Sums of the losses of the steps since the last metrics row."""

    loss: float = 0.0
    trans: float = 0.0
    rot: float = 0.0
    grad_norm: float = 0.0
    steps: int = 0

    def add(self, loss, parts, grad_norm: float) -> None:
        self.loss += float(loss.detach())
        self.trans += float(parts["trans"].detach())
        self.rot += float(parts["rot"].detach())
        self.grad_norm += grad_norm
        self.steps += 1

    def reduce(self, device, world: World) -> dict:
        """Means over the interval's steps and all ranks (equal batches: the union's mean)."""
        loss, trans, rot, n = all_sum(
            [self.loss, self.trans, self.rot, float(self.steps)], device, world
        )
        return {
            "loss": loss / n,
            "trans": trans / n,
            "rot": rot / n,
            "grad_norm": self.grad_norm / max(self.steps, 1),
        }
