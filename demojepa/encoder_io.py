"""Loading the frozen encoder `E`: our exported models, or V-JEPA 2 ViT weights from a local file.

A V-JEPA 2 checkpoint (facebookresearch/vjepa2 layout) is a `torch.save`d dict with the state dicts
under `"encoder"` and `"target_encoder"` (keys prefixed `module.` and/or `backbone.` by DDP and the
wrapper), plus `"predictor"`, `"opt"`, `"epoch"`... The ViT's own names (`patch_embed.proj`,
`blocks.<i>.attn.qkv`, `norm`, ...) are ours too, so loading is a prefix strip. The architecture
is read off the tensor shapes (width, depth, patch, tubelet, MLP ratio); the head count is not in
the weights and comes from the config (V-JEPA 2 ViT-L: 16, ViT-g: 16). Nothing is ever downloaded.
"""

from __future__ import annotations

import re
from pathlib import Path

import torch

from collections.abc import Callable

from torch import nn

from demojepa.checkpoint import CheckpointError, check_architecture, load_model, load_state_strict
from demojepa.config import EncoderConfig
from demojepa.encoder import VisionTransformer

VJEPA2_SUFFIXES = (".pt", ".pth", ".tar")


def _strip(sd: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    out = {}
    for k, v in sd.items():
        for prefix in ("module.", "backbone."):
            if k.startswith(prefix):
                k = k[len(prefix):]
        out[k] = v
    return out


def vjepa2_config(sd: dict[str, torch.Tensor], img_size: int, heads: int | None) -> EncoderConfig:
    """Encoder config read off a V-JEPA 2 state dict's shapes; `heads` (not in the weights) defaults
    to width / 64, V-JEPA 2's ViT-L / ViT-H convention."""
    if "patch_embed.proj.weight" not in sd:
        raise CheckpointError("not a V-JEPA 2 ViT state dict: no patch_embed.proj.weight "
                              f"(keys start {sorted(sd)[:4]})")
    if "pos_embed" in sd:
        raise CheckpointError("this V-JEPA checkpoint uses a learned / sincos position table (V-JEPA 1); "
                              "only the RoPE ViTs of V-JEPA 2 are supported")
    w = sd["patch_embed.proj.weight"]
    if w.ndim != 5:
        raise CheckpointError(f"patch_embed.proj.weight has shape {tuple(w.shape)}; expected a Conv3d (video) stem")
    dim, _, tubelet, patch, _ = w.shape
    depth = 1 + max(int(m.group(1)) for k in sd if (m := re.match(r"blocks\.(\d+)\.", k)))
    hidden = sd["blocks.0.mlp.fc1.weight"].shape[0]
    heads = heads or max(1, dim // 64)
    return EncoderConfig(img_size=img_size, patch_size=int(patch), tubelet=int(tubelet), embed_dim=int(dim),
                         depth=depth, heads=heads, mlp_ratio=hidden / dim)


def read_vjepa2(path: str | Path, key: str = "target_encoder") -> dict[str, torch.Tensor]:
    """The ViT state dict of a local V-JEPA 2 checkpoint file (the target encoder by default, else
    `encoder`, else a bare state dict), prefixes stripped."""
    try:
        ckpt = torch.load(str(path), map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 - report any unreadable file the same way
        raise CheckpointError(f"cannot read {path} as a V-JEPA 2 checkpoint: {e}") from None
    if not isinstance(ckpt, dict):
        raise CheckpointError(f"{path}: expected a dict of state dicts")
    sd = ckpt.get(key) or ckpt.get("encoder")
    if sd is None:
        sd = ckpt if "patch_embed.proj.weight" in _strip(ckpt) else None
    if sd is None:
        raise CheckpointError(f"{path}: no {key!r} or 'encoder' state dict (keys: {sorted(ckpt)[:6]})")
    return _strip(sd)


def vjepa2_encoder(sd: dict[str, torch.Tensor], img_size: int, heads: int | None = None,
                   where: str = "V-JEPA 2 checkpoint") -> VisionTransformer:
    model = VisionTransformer(vjepa2_config(sd, img_size, heads))
    load_state_strict(model, sd, where)
    return model


def load_vjepa2(path: str | Path, img_size: int, heads: int | None = None,
                key: str = "target_encoder") -> VisionTransformer:
    """A V-JEPA 2 ViT from a local checkpoint file."""
    return vjepa2_encoder(read_vjepa2(path, key), img_size, heads, f"V-JEPA 2 checkpoint {path}")


def save_vjepa2(encoder: VisionTransformer, path: str | Path) -> None:
    """Write `encoder` in the V-JEPA 2 checkpoint layout (DDP `module.backbone.` prefixes)."""
    sd = {f"module.backbone.{k}": v for k, v in encoder.state_dict().items()}
    torch.save({"encoder": sd, "target_encoder": dict(sd), "predictor": {}, "epoch": 0}, str(path))


def load_encoder(spec: str | Path, hint: EncoderConfig | None = None) -> tuple[VisionTransformer, dict]:
    """The frozen `E`: an exported encoder (run directory or `encoder.safetensors`) or a V-JEPA 2 file
    (`.pt`, `.pth`, `.tar`), whose frame size comes from `hint.img_size` and head count from
    `hint.heads` when the widths agree. Returns the model (eval mode, no grad) and a description."""
    p = Path(spec)
    if p.suffix in VJEPA2_SUFFIXES:
        if not p.exists():
            raise CheckpointError(f"no V-JEPA 2 checkpoint at {p}")
        if hint is None:
            raise CheckpointError("loading V-JEPA 2 weights needs the config's encoder section (img_size, heads)")
        sd = read_vjepa2(p)
        width = sd["patch_embed.proj.weight"].shape[0] if "patch_embed.proj.weight" in sd else None
        enc = vjepa2_encoder(sd, hint.img_size, hint.heads if width == hint.embed_dim else None,
                             f"V-JEPA 2 checkpoint {p}")
        info = {"kind": "encoder", "source": "vjepa2", "path": str(p), "encoder": enc.cfg.model_dump(mode="json")}
    else:
        tensors, meta = load_model(p, "encoder")
        try:
            cfg = EncoderConfig(**meta["encoder"])
        except Exception as e:  # noqa: BLE001
            raise CheckpointError(f"{p}: bad encoder config in its JSON ({e})") from None
        enc = VisionTransformer(cfg)
        load_state_strict(enc, tensors, f"encoder {p}")
        info = {**meta, "path": str(p)}
    enc.eval().requires_grad_(False)
    return enc, info


def load_with_encoder(path: str | Path, kind: str, build: Callable[[dict, EncoderConfig], nn.Module],
                      device: torch.device | None = None) -> tuple[VisionTransformer, nn.Module, dict]:
    """A run's exported `kind` model and the encoder saved beside it (eval mode, frozen).
    `build(meta, encoder_cfg)` makes the empty model from the model's JSON."""
    device = device or torch.device("cpu")
    tensors, meta = load_model(path, kind)
    root = Path(path) if Path(path).is_dir() else Path(path).parent
    encoder, info = load_encoder(root / "encoder")
    check_architecture(meta["encoder"], info["encoder"], f"encoder next to {path}")
    model = build(meta, encoder.cfg)
    load_state_strict(model, tensors, f"{kind} {path}")
    model.eval().requires_grad_(False)
    return encoder.to(device), model.to(device), meta


def check_encoder_overrides(encoder: str | Path, sets: dict) -> None:
    """`sets` ({encoder field: value}, from `--set encoder.<field>=v`) cannot change a trained encoder:
    a value other than the `encoder` run's own is a ConfigError (it would be silently ignored, and the
    run's metadata would record it). V-JEPA 2 weights take img_size / heads from the config: any
    value goes; a missing or broken encoder is left to the training call to report."""
    import json

    from demojepa.checkpoint import resolve_model
    from demojepa.config import ConfigError

    p = Path(encoder)
    if not sets or p.suffix in VJEPA2_SUFFIXES:
        return
    try:
        found = json.loads(resolve_model(p, "encoder").with_suffix(".json").read_text())["encoder"]
    except (CheckpointError, OSError, KeyError, ValueError):
        return
    diffs = [f"{k}={v!r} (the encoder has {found.get(k)!r})" for k, v in sets.items() if found.get(k) != v]
    if diffs:
        raise ConfigError(f"--set {', '.join(diffs)}: the architecture comes from --encoder {encoder}; drop the "
                          f"--set or train another encoder")


def same_weights(a: nn.Module, b: nn.Module) -> bool:
    """Whether two modules hold identical parameters and buffers (e.g. the encoders of two runs)."""
    sa, sb = a.state_dict(), b.state_dict()
    return sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) for k in sa)
