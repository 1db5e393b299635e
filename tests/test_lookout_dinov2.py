"""DINOv2 loading: official-checkpoint keys, a reference forward of the official architecture,
round trips through official files and Hugging Face folders (tiny random models, no downloads)."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from and_dataset.core.errors import InputError
from and_dataset.lookout.model import dinov2
from and_dataset.lookout.model.config import ModelConfig
from and_dataset.lookout.model.network import build_model

HIDDEN, HEADS, LAYERS, PATCH, POS_GRID, REG = 24, 2, 2, 14, 6, 4


def official_state(seed: int = 0) -> dict[str, torch.Tensor]:
    """A random state dict with the official DinoVisionTransformer's keys and shapes."""
    g = torch.Generator().manual_seed(seed)
    C = HIDDEN

    def r(*shape, scale=0.2):
        return torch.randn(*shape, generator=g) * scale

    state = {
        "cls_token": r(1, 1, C),
        "register_tokens": r(1, REG, C),
        "mask_token": r(1, C),
        "pos_embed": r(1, 1 + POS_GRID**2, C),
        "patch_embed.proj.weight": r(C, 3, PATCH, PATCH, scale=0.05),
        "patch_embed.proj.bias": r(C),
        "norm.weight": 1 + r(C),
        "norm.bias": r(C),
    }
    for i in range(LAYERS):
        b = f"blocks.{i}."
        state |= {
            b + "norm1.weight": 1 + r(C),
            b + "norm1.bias": r(C),
            b + "attn.qkv.weight": r(3 * C, C),
            b + "attn.qkv.bias": r(3 * C),
            b + "attn.proj.weight": r(C, C),
            b + "attn.proj.bias": r(C),
            b + "ls1.gamma": 1 + r(C),
            b + "norm2.weight": 1 + r(C),
            b + "norm2.bias": r(C),
            b + "mlp.fc1.weight": r(4 * C, C),
            b + "mlp.fc1.bias": r(4 * C),
            b + "mlp.fc2.weight": r(C, 4 * C),
            b + "mlp.fc2.bias": r(C),
            b + "ls2.gamma": 1 + r(C),
        }
    return state


def official_forward(s: dict[str, torch.Tensor], x: torch.Tensor) -> torch.Tensor:
    """Patch tokens (N, h w, C) by the official DinoVisionTransformer's forward_features."""
    N, C = x.shape[0], HIDDEN
    tok = F.conv2d(x, s["patch_embed.proj.weight"], s["patch_embed.proj.bias"], stride=PATCH)
    h, w = tok.shape[-2:]
    tok = torch.cat([s["cls_token"].expand(N, -1, -1), tok.flatten(2).transpose(1, 2)], 1)
    pos = s["pos_embed"][:, 1:].reshape(1, POS_GRID, POS_GRID, C).permute(0, 3, 1, 2)
    pos = F.interpolate(pos, size=(h, w), mode="bicubic", antialias=True)
    pos = torch.cat([s["pos_embed"][:, :1], pos.permute(0, 2, 3, 1).reshape(1, h * w, C)], 1)
    tok = tok + pos
    tok = torch.cat([tok[:, :1], s["register_tokens"].expand(N, -1, -1), tok[:, 1:]], 1)
    for i in range(LAYERS):
        p = lambda k, i=i: s[f"blocks.{i}.{k}"]  # noqa: E731
        y = F.layer_norm(tok, (C,), p("norm1.weight"), p("norm1.bias"), eps=1e-6)
        qkv = (y @ p("attn.qkv.weight").T + p("attn.qkv.bias")).reshape(N, -1, 3, HEADS, C // HEADS)
        q, k, v = qkv.permute(2, 0, 3, 1, 4)
        attn = ((q * (C // HEADS) ** -0.5) @ k.transpose(-2, -1)).softmax(-1)
        y = (attn @ v).transpose(1, 2).reshape(N, -1, C) @ p("attn.proj.weight").T
        tok = tok + p("ls1.gamma") * (y + p("attn.proj.bias"))
        y = F.layer_norm(tok, (C,), p("norm2.weight"), p("norm2.bias"), eps=1e-6)
        y = F.gelu(y @ p("mlp.fc1.weight").T + p("mlp.fc1.bias"))
        tok = tok + p("ls2.gamma") * (y @ p("mlp.fc2.weight").T + p("mlp.fc2.bias"))
    tok = F.layer_norm(tok, (C,), s["norm.weight"], s["norm.bias"], eps=1e-6)
    return tok[:, 1 + REG :]


def images(n: int = 2, size: int = 56) -> torch.Tensor:
    return torch.randn(n, 3, size, size, generator=torch.Generator().manual_seed(5))


def test_official_checkpoint_matches_the_official_architecture(tmp_path):
    state = official_state()
    path = tmp_path / "dinov2_tiny_reg4_pretrain.pth"
    torch.save(state, path)
    model = dinov2.load_official(path, num_heads=HEADS).eval()
    cfg = model.config
    assert (cfg.hidden_size, cfg.num_hidden_layers, cfg.patch_size) == (HIDDEN, LAYERS, PATCH)
    assert (cfg.num_register_tokens, cfg.image_size) == (REG, POS_GRID * PATCH)
    x = images()  # 56 px: a 4 x 4 patch grid, position embedding interpolated from 6 x 6
    with torch.no_grad():
        want = official_forward(state, x)
        got = model(pixel_values=x).last_hidden_state[:, 1 + REG :]
    # float32, two implementations of the same sums in other orders: the worst case at the
    # longest sum (the patch embedding's 3 x 14 x 14 = 588 terms) is 588 eps = 7e-5 of the
    # terms; the typical error is ~sqrt(588) eps = 3e-6, and this bound (84 eps at the
    # LayerNorm's unit scale) holds on an Intel Xeon and an AMD EPYC (2026-12-23).
    torch.testing.assert_close(got, want, atol=1e-5, rtol=1e-5)


def test_official_round_trip_from_a_random_model(tmp_path):
    """Random HF model -> official state dict (inverse map) -> file -> build_model: same output."""
    ref = dinov2.random_dinov2(56, 128, 2, 2, 14).eval()  # 64-wide heads, as S/B/L
    official = dinov2.hf_to_official(ref.state_dict())
    assert official["blocks.1.attn.qkv.weight"].shape == (3 * 128, 128)
    assert official["pos_embed"].shape == (1, 1 + 16, 128)
    assert "blocks.0.ls1.gamma" in official and "norm.bias" in official
    assert len(official) == 8 + 14 * 2  # 8 top-level tensors, 14 per block
    back = dinov2.official_to_hf(official)
    assert back.keys() == ref.state_dict().keys()
    assert all(torch.equal(back[k], v) for k, v in ref.state_dict().items())
    path = tmp_path / "dinov2.pth"
    torch.save(official, path)
    cfg = ModelConfig(
        backbone="dinov2",
        backbone_path=str(path),
        image_size=56,
        T1=1,
        T2=1,
        grid_zyx=(4, 2, 4),
        bev_dim=4,
        head_dim=8,
    )
    backbone = build_model(cfg).backbone.eval()
    x = images()
    with torch.no_grad():
        want = ref(pixel_values=x).last_hidden_state[:, 5:]  # CLS, 4 registers, patches
        got = backbone.encode(x)
    assert got.shape == (2, 128, 4, 4)
    torch.testing.assert_close(got.flatten(2).transpose(1, 2), want)


def test_chunked_block_keys_and_vits14_shapes():
    state = official_state()
    chunked = {
        k.replace("blocks.1.", "blocks.0.1.") if k.startswith("blocks.1.") else k: v
        for k, v in state.items()
    }
    mapped = dinov2.official_to_hf(chunked)
    torch.testing.assert_close(
        mapped["encoder.layer.1.norm1.weight"], state["blocks.1.norm1.weight"]
    )
    shapes = {  # dinov2_vits14_reg4_pretrain.pth (only the shapes matter)
        "cls_token": (1, 1, 384),
        "register_tokens": (1, 4, 384),
        "pos_embed": (1, 1370, 384),
        "patch_embed.proj.weight": (384, 3, 14, 14),
        **{f"blocks.{i}.mlp.fc1.weight": (1536, 384) for i in range(12)},
    }
    cfg = dinov2.config_from_official({k: torch.empty(s, device="meta") for k, s in shapes.items()})
    assert (cfg.hidden_size, cfg.num_hidden_layers, cfg.num_attention_heads) == (384, 12, 6)
    assert (cfg.patch_size, cfg.image_size, cfg.num_register_tokens) == (14, 518, 4)
    assert (cfg.layerscale_value, cfg.layer_norm_eps, cfg.mlp_ratio) == (1.0, 1e-6, 4)


def test_hugging_face_folder(tmp_path):
    ref = dinov2.random_dinov2(56, 24, 2, 2, 14).eval()
    ref.save_pretrained(tmp_path / "hf")
    model = dinov2.load_dinov2(str(tmp_path / "hf")).eval()
    x = images()
    with torch.no_grad():
        torch.testing.assert_close(
            model(pixel_values=x).last_hidden_state, ref(pixel_values=x).last_hidden_state
        )


def test_hugging_face_folder_of_another_model_is_refused(tmp_path):
    """A DINOv2 without registers (facebook/dinov2-small) or another model's folder would
    load with random tensors where its weights lack them: refused, naming the folder."""
    from transformers import Dinov2Config, Dinov2Model

    cfg = Dinov2Config(
        hidden_size=24, num_hidden_layers=2, num_attention_heads=2, image_size=56, patch_size=14
    )
    Dinov2Model(cfg).save_pretrained(tmp_path / "noreg")
    with pytest.raises(InputError, match=r"noreg: is a 'dinov2' model.*dinov2_with_registers"):
        dinov2.load_dinov2(str(tmp_path / "noreg"))
    other = tmp_path / "m2f"
    other.mkdir()
    (other / "config.json").write_text('{"model_type": "mask2former"}')
    with pytest.raises(InputError, match=r"m2f: is a 'mask2former' model"):
        dinov2.load_dinov2(str(other))


def test_hugging_face_folder_with_missing_or_unexpected_weights_is_refused(tmp_path, capfd):
    """Refused in the one line, with nothing of transformers' own before it (its load
    report and progress bar were printed first)."""
    from safetensors.torch import load_file, save_file

    dinov2.random_dinov2(56, 24, 2, 2, 14).save_pretrained(tmp_path / "hf")
    weights = tmp_path / "hf" / "model.safetensors"
    full = load_file(weights)
    missing = {k: v for k, v in full.items() if k != "embeddings.register_tokens"}
    save_file(missing, weights, metadata={"format": "pt"})
    capfd.readouterr()
    with pytest.raises(InputError, match=r"hf: .*1 missing tensor\(s\) \(embeddings.register"):
        dinov2.load_dinov2(str(tmp_path / "hf"))
    assert capfd.readouterr() == ("", "")
    save_file({**full, "decoder.extra.weight": torch.zeros(2)}, weights, metadata={"format": "pt"})
    with pytest.raises(InputError, match=r"hf: .*1 unexpected tensor\(s\) \(decoder.extra"):
        dinov2.load_dinov2(str(tmp_path / "hf"))


def test_empty_weights_files_are_named_empty(tmp_path):
    from and_dataset.lookout.model.synthetic_backbone import load_weights

    empty = tmp_path / "empty.pt"
    empty.touch()
    with pytest.raises(InputError, match=r"empty.pt: the DINOv2 checkpoint is empty"):
        dinov2.load_dinov2(str(empty))
    with pytest.raises(InputError, match=r"empty.pt: the backbone weights file is empty"):
        load_weights(empty)
    with pytest.raises(InputError, match=r"is a folder, not a synthetic-pretrained"):
        load_weights(tmp_path)


def test_bad_sources_name_the_file(tmp_path):
    bad = tmp_path / "weights.pth"
    torch.save({"foo": torch.zeros(1)}, bad)
    with pytest.raises(InputError, match="weights.pth.*cls_token"):
        dinov2.load_dinov2(str(bad))
    with pytest.raises(InputError, match="not found"):
        dinov2.load_dinov2(str(tmp_path / "missing.pth"))
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="config.json"):
        dinov2.load_dinov2(str(tmp_path / "empty"))
    text = tmp_path / "weights.txt"
    text.write_text("x")
    with pytest.raises(InputError, match="weights.txt"):
        dinov2.load_dinov2(str(text))
    truncated = official_state()
    del truncated["blocks.1.mlp.fc2.bias"]
    torch.save(truncated, bad)
    with pytest.raises(InputError, match="does not match"):
        dinov2.load_official(bad, num_heads=HEADS)


def test_hub_ids_are_refused_never_fetched(monkeypatch):
    from transformers import Dinov2WithRegistersModel

    seen = []

    def fake(cls, source, *args, **kwargs):
        seen.append(source)
        raise OSError("no network")

    monkeypatch.setattr(Dinov2WithRegistersModel, "from_pretrained", classmethod(fake))
    with pytest.raises(InputError, match="facebook/dinov2-with-registers-small.*not fetched"):
        dinov2.load_dinov2("facebook/dinov2-with-registers-small")
    assert seen == []  # from_pretrained, which would download, is never called
    with pytest.raises(InputError, match="not found"):
        dinov2.load_dinov2("weights/dinov2_vits14_reg4_pretrain.pth")  # a missing file
