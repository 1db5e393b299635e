"""Two gloo processes on loopback: averaged gradients and the loss curve equal a single
process's on the union of the two ranks' batches."""

from __future__ import annotations

import glob
import os
import socket
from pathlib import Path

import pytest
import torch
import torch.multiprocessing as mp

from and_dataset.lookout.train.config import load
from and_dataset.lookout.train.data import TrainStream, open_split
from and_dataset.lookout.train.fit import fit, loss_of
from and_dataset.lookout.train.runs import read_metrics
from and_dataset.lookout.train.world import init_world, leave_world
from conftest import TINY

SETS = TINY + [
    "train.steps=2",
    "train.log_every=1",
    "train.val_every=1",
    "train.val_batches=2",
    "train.batch_size=2",
]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _first_batch_grads(data, train, model_cfg, rank: int, world: int, net_of=lambda m: m):
    from and_dataset.lookout.model.network import build_model

    torch.manual_seed(train.seed)
    model = build_model(model_cfg)
    net = net_of(model)
    ds = open_split(data, train.train_split, model_cfg, train)
    batch = next(iter(TrainStream(ds, train.batch_size, rank, world, train.seed, 0)))
    loss, _ = loss_of(net, batch, train, torch.device("cpu"))
    loss.backward()
    return {n: p.grad.clone() for n, p in model.named_parameters() if p.grad is not None}


def _rank(rank: int, world: int, port: int, data: str, out: str) -> None:
    os.environ.update(
        MASTER_ADDR="127.0.0.1",
        MASTER_PORT=str(port),
        RANK=str(rank),
        WORLD_SIZE=str(world),
        LOCAL_RANK=str(rank),
    )
    torch.set_num_threads(1)
    group = init_world("cpu")  # begun by the caller: fit leaves it to the caller to end
    train, model_cfg = load(None, SETS)
    ddp = torch.nn.parallel.DistributedDataParallel
    grads = _first_batch_grads(data, train, model_cfg, rank, world, net_of=ddp)
    if rank == 0:
        torch.save(grads, os.path.join(out, "ddp_grads.pt"))
    fit(data, train, model_cfg, os.path.join(out, "run"), progress=False, say=lambda *_: None)
    assert torch.distributed.is_initialized()
    leave_world(group)
    with open(os.path.join(out, f"threads{rank}.txt"), "w") as fh:
        fh.write(" ".join(_gloo_threads()))


def _gloo_threads() -> list[str]:
    """This process's threads of a gloo process group (Linux names them)."""
    names = (Path(p).read_text().strip() for p in glob.glob("/proc/self/task/*/comm"))
    return sorted(n for n in names if n.startswith(("pt_gloo", "gloo")))


@pytest.mark.slow  # two processes that import torch: ~30 s on a busy 2-core machine
def test_two_gloo_ranks_match_one_process(train_dataset, tmp_path):
    mp.spawn(_rank, args=(2, _free_port(), str(train_dataset), str(tmp_path)), nprocs=2)
    # Ended, the group's threads are gone: none outlives the interpreter to abort it at exit
    assert [(tmp_path / f"threads{r}.txt").read_text() for r in (0, 1)] == ["", ""]
    ddp_grads = torch.load(tmp_path / "ddp_grads.pt")
    # One process, batch 4: the union of the ranks' batches of 2 (rank r takes every
    # second clip of the shuffled order), gradients of the mean loss over it.
    train, model_cfg = load(None, SETS + ["train.batch_size=4"])
    single = _first_batch_grads(train_dataset, train, model_cfg, 0, 1)
    assert ddp_grads.keys() == single.keys() and len(single) > 4
    for name, g in single.items():
        # fp32 reduction order (all-reduce of two half-batch means vs one mean): measured
        # differences up to 6e-6 of the tensor's largest gradient on an Intel Xeon, within
        # this bound on an AMD EPYC too (2026-12-23)
        atol = 2e-5 * float(g.abs().max())
        torch.testing.assert_close(ddp_grads[name], g, rtol=1e-4, atol=atol, msg=name)
    fit(train_dataset, train, model_cfg, tmp_path / "single", progress=False, say=lambda *_: None)
    for split in ("train", "val"):
        a = read_metrics(tmp_path / "run" / "metrics.csv", split)
        b = read_metrics(tmp_path / "single" / "metrics.csv", split)
        assert [r["step"] for r in a] == [r["step"] for r in b] and len(a) >= 2
        for ra, rb in zip(a, b, strict=True):
            assert ra["clips"] == rb["clips"]
            for key in ("loss", "trans", "rot"):
                assert abs(ra[key] - rb[key]) <= 1e-5 * max(1.0, abs(rb[key])), (split, key)


def _rank_failing(rank: int, world: int, port: int, data: str, out: str, at: int) -> None:
    """Rank 1's batch number ``at`` is refused as damaged; both ranks write what they
    raised, and the gloo threads left after it, to ``out`` and end. ``fit`` begins the
    process group, as under ``torchrun``."""
    import and_dataset.lookout.train.fit as fit_module
    from and_dataset.core.errors import AndError

    os.environ.update(
        MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), RANK=str(rank), WORLD_SIZE=str(world)
    )
    torch.set_num_threads(1)
    real, seen = fit_module.check_batch, []

    def check(batch, source):
        seen.append(1)
        if rank == 1 and len(seen) == at:
            raise AndError("ds/shards/00000.frames.parquet: frame 7: JPEG cannot be decoded")
        return real(batch, source)

    fit_module.check_batch = check
    train, model_cfg = load(None, [*SETS, "train.steps=3", "train.val_every=0"])
    try:
        fit(data, train, model_cfg, os.path.join(out, "run"), progress=False, say=lambda *_: None)
        said = "finished"
    except AndError as exc:
        said = str(exc)
    with open(os.path.join(out, f"rank{rank}.txt"), "w") as fh:
        fh.write(said)
    with open(os.path.join(out, f"threads{rank}.txt"), "w") as fh:
        fh.write(f"{torch.distributed.is_initialized()} " + " ".join(_gloo_threads()))


@pytest.mark.slow  # two processes that import torch
@pytest.mark.parametrize("at", [1, 2])  # the batch read before the run starts, and a later one
def test_an_error_on_one_rank_stops_every_rank(train_dataset, tmp_path, at):
    """Before, the other rank waited in the gradient all-reduce (or the start's barrier)
    until gloo's 30 min timeout; now both end at that step, each with one line. The group
    fit began is ended with it: before, its threads outlived the interpreter and at times
    aborted it (SIGABRT, "terminate called without an active exception")."""
    from conftest import deadline

    with deadline(240):
        mp.spawn(
            _rank_failing,
            args=(2, _free_port(), str(train_dataset), str(tmp_path), at),
            nprocs=2,
        )
    assert (tmp_path / "rank1.txt").read_text().endswith("JPEG cannot be decoded")
    assert (tmp_path / "rank0.txt").read_text() == (
        "another rank of this fit stopped on an error (its own line says which); this rank "
        "stops with it"
    )
    assert [(tmp_path / f"threads{r}.txt").read_text() for r in (0, 1)] == ["False "] * 2
