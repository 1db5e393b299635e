"""Typed training configuration: ``TrainConfig``, TOML ``[train]``/``[model]`` files and
``--set section.key=value`` overrides, all generated from the dataclasses' fields."""

from __future__ import annotations

import ast
import dataclasses
import inspect
import io
import math
import os
import textwrap
import tokenize
import tomllib
import types
import typing
from dataclasses import dataclass
from functools import cache
from pathlib import Path

from and_dataset.core.errors import InputError
from and_dataset.core.untrusted import read_regular


class ConfigError(InputError):
    """A configuration file or override that cannot be used."""


# The largest value of each count: beyond any real run, within a machine's memory and time.
MAXIMA = {
    "steps": 10**9,
    "threads": 1024,
    "workers": 1024,
    "points": 2**20,
    "subset": 2**31,
    "val_batches": 2**31,
    "keep_checkpoints": 10**6,
}


@dataclass(frozen=True)
class TrainConfig:
    """Optimisation, data and bookkeeping of one training run (paper §3.3 defaults)."""

    steps: int = 700_000  # optimiser steps in total (the paper: 700k)
    batch_size: int = 4  # clips per step and process (the paper: 4)
    lr: float = 3e-4  # OneCycle peak learning rate (the paper gives none; SimpleBEV's)
    weight_decay: float = 0.05  # AdamW decay of weights; biases and norms get none
    betas: tuple[float, float] = (0.9, 0.999)  # AdamW betas (beta1 cycles with OneCycle)
    pct_start: float = 0.05  # OneCycle share of steps spent warming up
    div_factor: float = 25.0  # OneCycle: initial lr = lr / div_factor
    final_div_factor: float = 1e4  # OneCycle: final lr = initial lr / final_div_factor
    grad_clip: float = 0.0  # clip the global gradient norm to this (0: no clipping)
    lambda_t: float = 1.0  # weight of the translation L1 term
    lambda_r: float = 1.0  # weight of the rotation L1 term
    rot_loss: str = "transpose"  # "transpose" |R^T R_hat - I|_1, or "paper-literal" |R R_hat - I|_1
    amp: bool = True  # bf16 autocast on CUDA devices (CPU runs are always fp32)
    device: str = "cpu"  # "cpu", "cuda" or "cuda:N" (under torchrun: each rank its local GPU)
    seed: int = 0  # model initialisation and data order
    # DataLoader worker processes per rank; "auto": the cores a rank has beyond the two its
    # own step uses, at most 4 (auto_workers; 0 on 2 cores, where 0-2 workers measured
    # the same steps/s: bench/train_workers.py, docs/performance.md)
    workers: int | str = "auto"
    threads: int = 0  # torch CPU threads per process (0: torch's default)
    train_split: str = "train"  # split the optimiser sees
    subset: int = 0  # train on N clips spread evenly over train_split (0: all; overfit checks)
    val_split: str = "val"  # held-out split evaluated every val_every steps ("" for none)
    val_every: int = 5000  # steps between validations (0: only at the end)
    val_batches: int = 0  # batches per validation and rank (0: the whole split)
    log_every: int = 50  # steps between metrics.csv rows (losses averaged over them)
    checkpoint_every: int = 5000  # steps between checkpoints (one is always written at the end)
    keep_checkpoints: int = 3  # step_*.pt kept besides last.pt
    features: str = "auto"  # frozen-backbone cache: "auto" (use if built), "off", or a folder
    points: int = 4096  # point-cloud crop size when the model takes occupancy
    allow_unblurred: bool = False  # train on frames without a blur record (own data only)

    def loader_workers(self, world_size: int = 1) -> int:
        """``workers`` as a count (``"auto"`` resolved for this machine)."""
        return auto_workers(world_size) if self.workers == "auto" else int(self.workers)

    def check(self) -> None:
        """Refuse values that cannot run, naming the key (NaN and infinities included: they
        pass every ``<=`` test and would train a run to loss nan)."""
        floats = ("lr", "weight_decay", "pct_start", "div_factor", "final_div_factor")
        for key in (*floats, "grad_clip", "lambda_t", "lambda_r"):
            if not math.isfinite(getattr(self, key)):
                raise ConfigError(f"train.{key} must be a finite number, got {getattr(self, key)}")
        if not all(math.isfinite(b) and 0 <= b < 1 for b in self.betas):
            raise ConfigError(f"train.betas must be 2 numbers in [0, 1), got {list(self.betas)}")
        if not 0 <= self.seed < 2**32:
            raise ConfigError(f"train.seed must be in [0, 2**32 - 1], got {self.seed}")
        if self.lambda_t == self.lambda_r == 0:
            raise ConfigError(
                "train.lambda_t and train.lambda_r are both 0: nothing would be learnt"
            )
        positive = ("steps", "batch_size", "lr", "log_every", "div_factor", "final_div_factor")
        for key in positive:
            if getattr(self, key) <= 0:
                raise ConfigError(f"train.{key} must be > 0, got {getattr(self, key)}")
        if isinstance(self.workers, str) and self.workers != "auto":
            raise ConfigError(f'train.workers must be an int >= 0 or "auto", got {self.workers!r}')
        for key in (
            "weight_decay",
            "grad_clip",
            "lambda_t",
            "lambda_r",
            *(() if isinstance(self.workers, str) else ("workers",)),
            "val_every",
            "val_batches",
            "subset",
            "threads",
        ):
            if getattr(self, key) < 0:
                raise ConfigError(f"train.{key} must be >= 0, got {getattr(self, key)}")
        for key, top in MAXIMA.items():
            value = getattr(self, key)
            if not isinstance(value, str) and value > top:
                raise ConfigError(f"train.{key} must be at most {top}, got {value}")
        if not self.lr <= 10:
            raise ConfigError(f"train.lr must be at most 10 (a learning rate), got {self.lr}")
        if not 0.0 < self.pct_start < 1.0:
            raise ConfigError(f"train.pct_start must be in (0, 1), got {self.pct_start}")
        if self.rot_loss not in ("transpose", "paper-literal"):
            raise ConfigError(
                f"train.rot_loss must be transpose or paper-literal, got {self.rot_loss!r}"
            )
        if not (self.device == "cpu" or self.device.split(":")[0] == "cuda"):
            raise ConfigError(f"train.device must be cpu, cuda or cuda:N, got {self.device!r}")
        if self.checkpoint_every <= 0 or self.keep_checkpoints < 0:
            raise ConfigError("train.checkpoint_every must be > 0 and train.keep_checkpoints >= 0")


def auto_workers(world_size: int = 1, cpus: int | None = None) -> int:
    """``train.workers = "auto"``: DataLoader workers per rank, the CPUs a rank has beyond
    the two its own step keeps busy, at most 4 (measured: bench/train_workers.py)."""
    cpus = (os.cpu_count() or 1) if cpus is None else cpus
    return max(0, min(4, cpus // max(1, world_size) - 2))


# Keys that may differ when a run is resumed: they change bookkeeping, not the numbers.
RESUMABLE_KEYS = frozenset(
    {
        "workers",
        "threads",
        "log_every",
        "checkpoint_every",
        "keep_checkpoints",
        "device",
        "val_batches",
    }
)


def _model_config_cls():
    from and_dataset.lookout.model.config import ModelConfig

    return ModelConfig


def sections() -> dict[str, type]:
    """The config file's sections and the dataclass each one fills."""
    return {"train": TrainConfig, "model": _model_config_cls()}


@cache
def field_docs(cls: type) -> dict[str, str]:
    """Each field's comment in the class source: trailing, else the comment lines above it,
    else (for a run of adjacent fields under one comment) the previous field's."""
    src = textwrap.dedent(inspect.getsource(cls))
    comments, code_lines = {}, set()
    for tok in tokenize.generate_tokens(io.StringIO(src).readline):
        if tok.type == tokenize.COMMENT:
            comments[tok.start[0]] = tok.string.lstrip("#").strip()
        elif tok.type not in (tokenize.NL, tokenize.NEWLINE, tokenize.INDENT, tokenize.DEDENT):
            code_lines.add(tok.start[0])
    docs, prev_end, prev_doc = {}, None, ""
    for node in ast.parse(src).body[0].body:
        if not (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name)):
            continue
        doc = comments.get(node.end_lineno, "")
        if not doc:
            above, line = [], node.lineno - 1
            while line in comments and line not in code_lines:
                above.insert(0, comments[line])
                line -= 1
            doc = " ".join(above)
        if not doc and prev_end == node.lineno - 1:
            doc = prev_doc
        docs[node.target.id] = doc
        prev_end, prev_doc = node.end_lineno, doc
    return docs


def _type_name(tp) -> str:
    if typing.get_origin(tp) is not None:  # tuple[int, int, int], str | None
        return str(tp).replace("typing.", "")
    return getattr(tp, "__name__", str(tp))


def _a(name: str) -> str:
    """``name`` with its article: "an int", "a float"."""
    return f"an {name}" if name[0] in "aeiou" else f"a {name}"


def _coerce(value, tp, key: str):
    """``value`` (from TOML) as type ``tp``; a ConfigError naming ``key`` if it does not fit."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        if value is None or (isinstance(value, str) and value.lower() == "none"):
            if type(None) in args:
                return None
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _coerce(value, arg, key)
            except ConfigError:
                pass
        raise ConfigError(f"{key}: {value!r} is not {_a(_type_name(tp))}")
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{key}: expected a list like [1, 2], got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(v, args[0], key) for v in value)
        if len(value) != len(args):
            raise ConfigError(f"{key}: expected {len(args)} values, got {len(value)}")
        return tuple(_coerce(v, a, key) for v, a in zip(value, args, strict=True))
    if tp is bool:
        if isinstance(value, bool):
            return value
    elif tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
    elif tp is float:
        if isinstance(value, int | float) and not isinstance(value, bool):
            return float(value)
    elif tp is str:
        if isinstance(value, str):
            return value
    raise ConfigError(f"{key}: {value!r} is not {_a(_type_name(tp))}")


def _parse_literal(text: str):
    """A ``--set`` value: a TOML literal (1, 2.5, true, [96, 32, 96], "x"), else a bare string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def _hints(cls: type) -> dict[str, object]:
    return typing.get_type_hints(cls)


def build(cls: type, values: dict, section: str):
    """``cls(**values)`` with every value checked against the field types; unknown keys refused."""
    hints = _hints(cls)
    known = [f.name for f in dataclasses.fields(cls)]
    out = {}
    for key, value in values.items():
        if key not in known:
            raise ConfigError(
                f"unknown key {section}.{key}; known {section} keys: {', '.join(known)}"
            )
        out[key] = _coerce(value, hints[key], f"{section}.{key}")
    try:
        return cls(**out)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"[{section}]: {exc}") from exc


def read_toml(path: Path | str) -> dict[str, dict]:
    """A config file's sections (only ``[train]`` and ``[model]``)."""
    path = Path(path)
    try:
        data = tomllib.loads(read_regular(path, 2**24).decode())  # never blocks on a FIFO
    except OSError as exc:
        raise ConfigError(f"cannot read ({exc.strerror})", path) from exc
    except (tomllib.TOMLDecodeError, UnicodeDecodeError, RecursionError) as exc:
        raise ConfigError(f"not valid TOML ({str(exc)[:160]})", path) from exc
    known = sections()
    for name, value in data.items():
        if name not in known:
            raise ConfigError(f"unknown section [{name}]; known sections: {', '.join(known)}", path)
        if not isinstance(value, dict):
            raise ConfigError(f"{name} = ... is a value where the section [{name}] belongs", path)
        for key in value:
            if problem := _unknown(name, key):
                raise ConfigError(problem, path)
    return data


def _unknown(section: str, key: str) -> str | None:
    """Why ``section.key`` is no configuration key (None: it is one)."""
    known = [f.name for f in dataclasses.fields(sections()[section])]
    if key in known:
        return None
    return f"unknown key {section}.{key}; known {section} keys: {', '.join(known)}"


def apply_sets(data: dict[str, dict], sets: list[str] | tuple[str, ...]) -> dict[str, dict]:
    """Fold ``section.key=value`` overrides into ``data`` (a new dict)."""
    out = {k: dict(v) for k, v in data.items()}
    known = sections()
    for item in sets:
        name, eq, text = item.partition("=")
        section, dot, key = name.strip().partition(".")
        if not eq or not dot or not key:
            raise ConfigError(f"--set {item!r}: expected section.key=value (e.g. train.steps=100)")
        if section not in known:
            raise ConfigError(
                f"--set {item!r}: unknown section {section!r}; known: {', '.join(known)}"
            )
        if problem := _unknown(section, key.strip()):
            raise ConfigError(f"--set {item!r}: {problem}")
        out.setdefault(section, {})[key] = _parse_literal(text.strip())
    return out


def resolve(data: dict[str, dict]):
    """``(TrainConfig, ModelConfig)`` from parsed sections; defaults fill the gaps."""
    train = build(TrainConfig, data.get("train", {}), "train")
    train.check()
    model = build(_model_config_cls(), data.get("model", {}), "model")
    return train, model


def load(config: Path | str | None = None, sets=()):
    """The resolved ``(TrainConfig, ModelConfig)`` of an optional file plus overrides."""
    data = read_toml(config) if config is not None else {}
    return resolve(apply_sets(data, sets))


def _toml_value(value) -> str:
    if value is None:
        return '"none"'
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(value)
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, tuple | list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {value!r} to TOML")


def to_toml(train: TrainConfig, model) -> str:
    """The resolved configuration as TOML (read back by ``load`` to the same values)."""
    parts = []
    for name, obj in (("train", train), ("model", model)):
        docs = field_docs(type(obj))
        parts.append(f"[{name}]")
        for f in dataclasses.fields(obj):
            comment = f"  # {docs[f.name]}" if docs.get(f.name) else ""
            parts.append(f"{f.name} = {_toml_value(getattr(obj, f.name))}{comment}")
        parts.append("")
    return "\n".join(parts)


def options_help() -> str:
    """Every ``section.key`` with its type, default and comment, for ``--help``."""
    lines = []
    for name, cls in sections().items():
        docs, hints = field_docs(cls), _hints(cls)
        lines.append(f"[{name}]")
        for f in dataclasses.fields(cls):
            default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
            lines.append(
                f"  {name}.{f.name} ({_type_name(hints[f.name])}, default "
                f"{_toml_value(default)}): {docs.get(f.name, '')}"
            )
    return "\n".join(lines)


def diff(a, b, section: str) -> list[str]:
    """``section.key`` of the fields whose values differ between two configs."""
    return [
        f"{section}.{f.name}"
        for f in dataclasses.fields(a)
        if getattr(a, f.name) != getattr(b, f.name)
    ]
