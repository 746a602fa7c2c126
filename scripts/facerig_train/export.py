"""Safetensors export of a network: the state dict under the module's own names (what
candle's VarBuilder reads in rust/nets), and the network config as JSON metadata
(`facerig_config`) so the Rust side builds the same layers."""

from __future__ import annotations

import json
from pathlib import Path

import torch
from safetensors import safe_open
from safetensors.torch import save_file

from . import model as M


def save(net: torch.nn.Module, path: str | Path, dtype: torch.dtype = torch.float16, extra: dict | None = None) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tensors = {k: v.detach().to("cpu", dtype).contiguous() for k, v in net.state_dict().items()}
    meta = {"facerig_config": M.config_json(net.config)}
    if extra:
        meta["facerig_training"] = json.dumps(extra, sort_keys=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    save_file(tensors, str(tmp), metadata=meta)
    tmp.replace(path)
    path.chmod(0o644)
    return path


def save_tensors(tensors: dict, config: dict, path: str | Path, dtype: torch.dtype = torch.float16, extra: dict | None = None) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    meta = {"facerig_config": M.config_json(config)}
    if extra:
        meta["facerig_training"] = json.dumps(extra, sort_keys=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    save_file({k: v.detach().to("cpu", dtype).contiguous() for k, v in tensors.items()}, str(tmp), metadata=meta)
    tmp.replace(path)
    path.chmod(0o644)
    return path


def load(path: str | Path, device="cpu") -> torch.nn.Module:
    with safe_open(str(path), "pt") as f:
        config = json.loads(f.metadata()["facerig_config"])
        state = {k: f.get_tensor(k).float() for k in f.keys()}
    net = M.build(config)
    net.load_state_dict(state)
    return net.to(device).eval()


def round_weights(net: torch.nn.Module, dtype: torch.dtype = torch.float16) -> torch.nn.Module:
    """The weights as an export in `dtype` stores them (for reference outputs)."""
    with torch.no_grad():
        for p in net.state_dict().values():
            if p.is_floating_point():
                p.copy_(p.to(dtype).float())
    return net
