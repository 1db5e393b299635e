"""DINOv2 with registers through transformers: official checkpoints and Hugging Face folders.

The official ``dinov2_vits14_reg4_pretrain.pth`` is a flat state dict of the facebookresearch
``DinoVisionTransformer``: ``cls_token``, ``register_tokens``, ``mask_token``, ``pos_embed``
(1, 1 + 37^2, C) for 518-px training, ``patch_embed.proj``, ``blocks.i.{norm1, attn.qkv,
attn.proj, ls1.gamma, norm2, mlp.fc1, mlp.fc2, ls2.gamma}``, ``norm``. The fused ``qkv``
(3C x C) splits by rows into query, key, value (heads contiguous inside each, as the official
``reshape(B, N, 3, heads, C // heads)``). The position embedding is kept at 37 x 37: both
implementations interpolate it to the input's patch grid (bicubic, antialiased, no offset
for the register models), so a 224-px frame gets 16 x 16.
"""

from __future__ import annotations

import re
from pathlib import Path

import torch
from torch import Tensor

from and_dataset.core.errors import InputError
from and_dataset.lookout.model.quiet_hf import quiet_transformers

OFFICIAL_SUFFIXES = (".pth", ".pt")
HF_MODEL_TYPE = "dinov2_with_registers"  # config.json model_type of the class we load
_BLOCK = re.compile(r"^blocks\.(?:\d+\.)?(\d+)\.(.+)$")  # block_chunks > 0 adds a chunk index


def _hf_names(new_style: bool) -> dict[str, str]:
    """Per-block official name -> transformers name (5.x ``q_proj``; 4.x ``attention.query``)."""
    if new_style:
        attn = {"q": "attention.q_proj", "k": "attention.k_proj", "v": "attention.v_proj"}
        proj = "attention.o_proj"
    else:
        attn = {
            "q": "attention.attention.query",
            "k": "attention.attention.key",
            "v": "attention.attention.value",
        }
        proj = "attention.output.dense"
    return {
        "norm1": "norm1",
        "norm2": "norm2",
        "attn.proj": proj,
        "mlp.fc1": "mlp.fc1",
        "mlp.fc2": "mlp.fc2",
        "ls1.gamma": "layer_scale1.lambda1",
        "ls2.gamma": "layer_scale2.lambda1",
        **{f"qkv.{k}": v for k, v in attn.items()},
    }


_TOP = {
    "cls_token": "embeddings.cls_token",
    "mask_token": "embeddings.mask_token",
    "register_tokens": "embeddings.register_tokens",
    "pos_embed": "embeddings.position_embeddings",
    "patch_embed.proj.weight": "embeddings.patch_embeddings.projection.weight",
    "patch_embed.proj.bias": "embeddings.patch_embeddings.projection.bias",
    "norm.weight": "layernorm.weight",
    "norm.bias": "layernorm.bias",
}


def official_to_hf(state: dict[str, Tensor], new_style: bool = True) -> dict[str, Tensor]:
    """Map an official DINOv2 state dict to ``Dinov2WithRegistersModel`` keys."""
    names = _hf_names(new_style)
    out: dict[str, Tensor] = {}
    for key, value in state.items():
        if key in _TOP:
            out[_TOP[key]] = value
            continue
        m = _BLOCK.match(key)
        if m is None:
            raise KeyError(f"unexpected key {key!r} in a DINOv2 checkpoint")
        i, rest = int(m.group(1)), m.group(2)
        prefix = f"encoder.layer.{i}."
        if rest.startswith("attn.qkv."):
            kind = rest.rsplit(".", 1)[1]  # weight | bias
            for part, chunk in zip("qkv", value.chunk(3, dim=0), strict=True):
                out[prefix + names[f"qkv.{part}"] + "." + kind] = chunk.clone()
            continue
        base, _, kind = rest.rpartition(".")
        if rest in names:  # ls1.gamma / ls2.gamma: the name includes the parameter
            out[prefix + names[rest]] = value
        elif base in names:
            out[prefix + names[base] + "." + kind] = value
        else:
            raise KeyError(f"unexpected key {key!r} in a DINOv2 checkpoint")
    return out


def hf_to_official(state: dict[str, Tensor], new_style: bool = True) -> dict[str, Tensor]:
    """The inverse of :func:`official_to_hf` (writes an official-format state dict)."""
    names = {v: k for k, v in _hf_names(new_style).items()}
    top = {v: k for k, v in _TOP.items()}
    out: dict[str, Tensor] = {}
    qkv: dict[tuple[int, str], dict[str, Tensor]] = {}
    for key, value in state.items():
        if key in top:
            out[top[key]] = value
            continue
        m = re.match(r"^encoder\.layer\.(\d+)\.(.+)$", key)
        if m is None:
            raise KeyError(f"unexpected key {key!r} in a Dinov2WithRegistersModel state dict")
        i, rest = int(m.group(1)), m.group(2)
        base, _, kind = rest.rpartition(".")
        if rest in names:
            out[f"blocks.{i}.{names[rest]}"] = value
        elif names.get(base, "").startswith("qkv."):
            qkv.setdefault((i, kind), {})[names[base][-1]] = value
        elif base in names:
            out[f"blocks.{i}.{names[base]}.{kind}"] = value
        else:
            raise KeyError(f"unexpected key {key!r} in a Dinov2WithRegistersModel state dict")
    for (i, kind), parts in qkv.items():
        out[f"blocks.{i}.attn.qkv.{kind}"] = torch.cat([parts["q"], parts["k"], parts["v"]], 0)
    return out


def config_from_official(state: dict[str, Tensor], num_heads: int | None = None):
    """A ``Dinov2WithRegistersConfig`` matching an official state dict's shapes."""
    from transformers import Dinov2WithRegistersConfig

    if any(k.endswith("mlp.w12.weight") for k in state):
        raise ValueError("SwiGLU (ViT-g) DINOv2 checkpoints are not supported")
    hidden = state["cls_token"].shape[-1]
    patch = state["patch_embed.proj.weight"].shape[-1]
    grid = round((state["pos_embed"].shape[1] - 1) ** 0.5)
    layers = 1 + max(int(_BLOCK.match(k).group(1)) for k in state if _BLOCK.match(k))
    fc1 = next(v for k, v in state.items() if k.endswith("mlp.fc1.weight"))
    registers = state["register_tokens"].shape[1] if "register_tokens" in state else 0
    return Dinov2WithRegistersConfig(
        hidden_size=hidden,
        num_hidden_layers=layers,
        num_attention_heads=num_heads or max(1, hidden // 64),  # 64-wide heads: S/B/L
        mlp_ratio=fc1.shape[0] // hidden,
        image_size=grid * patch,
        patch_size=patch,
        num_register_tokens=registers,
        layerscale_value=1.0,
        layer_norm_eps=1e-6,
    )


def _is_new_style(model) -> bool:
    return any(".attention.q_proj." in k for k in model.state_dict())


def load_official(path: str | Path, num_heads: int | None = None):
    """``Dinov2WithRegistersModel`` with the weights of an official ``.pth`` state dict."""
    from transformers import Dinov2WithRegistersModel

    path = Path(path)
    if path.stat().st_size == 0:
        raise InputError("the DINOv2 checkpoint is empty (0 bytes)", path)
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises several types for unreadable files
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0][:160]
        raise InputError(f"cannot read the DINOv2 checkpoint ({first})", path) from exc
    if not isinstance(state, dict) or "cls_token" not in state:
        raise InputError("not an official DINOv2 state dict (no cls_token)", path)
    try:
        model = Dinov2WithRegistersModel(config_from_official(state, num_heads))
        mapped = official_to_hf(state, _is_new_style(model))
        model.load_state_dict(mapped, strict=True)
    except (KeyError, RuntimeError, ValueError) as exc:
        raise InputError(f"does not match DINOv2 with registers: {exc}", path) from exc
    return model


def load_dinov2(source: str, num_heads: int | None = None):
    """Load from a local official ``.pth`` file or Hugging Face folder; anything else (a hub
    id, which ``from_pretrained`` would download) is refused."""
    from transformers import Dinov2WithRegistersModel

    path = Path(source)
    if path.is_file():
        if path.suffix not in OFFICIAL_SUFFIXES:
            raise InputError(
                f"expected an official DINOv2 checkpoint ({', '.join(OFFICIAL_SUFFIXES)}) "
                "or a Hugging Face folder",
                path,
            )
        return load_official(path, num_heads)
    if not path.is_dir():  # a hub id would be fetched from the network: never done
        raise InputError(
            "DINOv2 weights not found: backbone_path must be a local official .pth file or "
            "Hugging Face folder (hub ids are not fetched: nothing is downloaded at run time)",
            source,
        )
    if not (path / "config.json").is_file():
        raise InputError("not a Hugging Face model folder (no config.json)", path)
    _check_model_type(path)
    try:
        with quiet_transformers():  # its load report: _check_loading_info says it
            model, info = Dinov2WithRegistersModel.from_pretrained(
                str(path), local_files_only=True, output_loading_info=True
            )
    except (OSError, ValueError, RuntimeError) as exc:
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0][:160]
        raise InputError(f"cannot load DINOv2 with registers ({first})", source) from exc
    _check_loading_info(path, info)
    return model


def _check_model_type(path: Path) -> None:
    """Refuse a folder whose ``config.json`` is not a ``dinov2_with_registers`` model:
    transformers would build one anyway and initialise what the weights lack at random."""
    import json

    try:
        model_type = json.loads((path / "config.json").read_text()).get("model_type")
    except (OSError, ValueError, AttributeError) as exc:
        raise InputError(f"not a Hugging Face model folder (config.json: {exc})", path) from exc
    if model_type != HF_MODEL_TYPE:
        hint = " (DINOv2 without registers)" if model_type == "dinov2" else ""
        raise InputError(
            f"is a {model_type!r} model{hint}, not {HF_MODEL_TYPE!r}: backbone_path needs "
            "DINOv2 with registers (e.g. facebook/dinov2-with-registers-small)",
            path,
        )


def _check_loading_info(path: Path, info: dict) -> None:
    """Refuse weights that leave parameters at their random initialisation, or that hold
    tensors the model does not use: a frozen random backbone would train without a word."""
    for what in ("missing", "unexpected"):
        keys = sorted(info.get(f"{what}_keys") or ())
        if keys:
            first = ", ".join(keys[:3]) + (f" and {len(keys) - 3} more" if len(keys) > 3 else "")
            raise InputError(
                f"weights do not match DINOv2 with registers: {len(keys)} {what} "
                f"tensor(s) ({first})",
                path,
            )


def random_dinov2(
    image_size: int, hidden: int, layers: int, heads: int, patch: int, registers: int = 4
):
    """A random-init model of the same class (tests, benchmarks; no weights needed)."""
    from transformers import Dinov2WithRegistersConfig, Dinov2WithRegistersModel

    config = Dinov2WithRegistersConfig(
        hidden_size=hidden,
        num_hidden_layers=layers,
        num_attention_heads=heads,
        mlp_ratio=4,
        image_size=image_size,
        patch_size=patch,
        num_register_tokens=registers,
        layerscale_value=1.0,
        layer_norm_eps=1e-6,
    )
    return Dinov2WithRegistersModel(config)
