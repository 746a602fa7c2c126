"""Golden fixtures for the candle/PyTorch parity tests of rust/nets (CI needs no torch):

    python -m facerig_train fixture --out rust/nets/tests/fixtures/parity.safetensors
    python -m facerig_train fixture --models models --shipped-out rust/nets/tests/fixtures/shipped.safetensors
    python -m facerig_train fixture --compact-out rust/nets/tests/fixtures/compact_parity.safetensors

`parity`: small networks of every kind (two-branch generator with an inactive shape,
tuning generator, weight predictor; random weights and random instance-norm affines), fixed
inputs and their PyTorch outputs, float32. `compact_parity`: small compact
variants (linear and tanh identity code, random support, random weights), fixed identity
coefficients and their offsets on the support. `shipped`: a fixed input, run through the shipped
weights of `models/`, and every 61st output value (the Rust test loads `models/` itself).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch
from safetensors.torch import save_file

from . import export
from . import model as M
from .train import FILES


def _randomize_norms(net, g):
    with torch.no_grad():
        for m in net.modules():
            if isinstance(m, torch.nn.GroupNorm):
                m.weight.copy_(1 + 0.3 * torch.randn(m.weight.shape, generator=g))
                m.bias.copy_(0.3 * torch.randn(m.bias.shape, generator=g))


def parity(out: Path):
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(1)
    n, r = 5, 16
    est_cfg = M.default_generator_config(n, [[0, 2], [1, 3, 4]], [True, True, False, True, True], r, width=0.125)
    est = M.Generator(est_cfg)
    ft = M.Generator(dict(est_cfg, residual=True))
    bwp = M.WeightPredictor(M.default_bwp_config(n, r, width=0.125))
    for net in (est, ft, bwp):
        _randomize_norms(net, g)
        net.eval()
    mask = (torch.rand(n, r, r, generator=g) < 0.7).float()
    with torch.no_grad():
        est.mask.copy_(mask)
        ft.mask.copy_(mask)
    x = 0.4 * torch.randn(2, 3, r, r, generator=g)
    scan = 0.3 * torch.randn(3, 3, r, r, generator=g)
    with torch.no_grad():
        y_est = est(x)
        y_ft = ft(x, y_est)
        y_w = bwp(scan)
    tensors = {"input.x": x, "input.scan": scan, "output.estimation": y_est, "output.tuning": y_ft, "output.weights": y_w}
    for prefix, net in (("estimation", est), ("tuning", ft), ("weights", bwp)):
        for k, v in net.state_dict().items():
            tensors[f"{prefix}.{k}"] = v.contiguous()
    meta = {f"config.{p}": M.config_json(net.config) for p, net in (("estimation", est), ("tuning", ft), ("weights", bwp))}
    out.parent.mkdir(parents=True, exist_ok=True)
    save_file({k: v.contiguous().float() for k, v in tensors.items()}, str(out), metadata=meta)
    print(f"wrote {out} ({out.stat().st_size} bytes)")


def compact_parity(out: Path):
    """Two small compact variants, `linear.*` and `tanh.*`: their exported tensors (the
    support entries only, as shipped), the support mask `support` `[N, V]`, the input
    `input.c` `[2, D]` and PyTorch's offsets `output.<activation>` `[2, N, 3, V]`."""
    from . import compact as C

    g = torch.Generator().manual_seed(3)
    n, v, d, k, q = 5, 12, 7, 3, 6
    support = torch.rand(n, v, generator=g) < 0.6
    support[4] = False  # a shape with no support (like the pupils), inactive
    active = [True, True, True, True, False]
    c = torch.randn(2, d, generator=g)
    tensors = {"support": support.float(), "input.c": c}
    meta = {}
    for activation in C.ACTIVATIONS:
        config = {"kind": "compact", "weights": "solved", "label_share": 0.0, "shapes": n, "rank": k, "bottleneck": q,
                  "activation": activation, "identity": d, "face_vertices": [100, 100 + v], "active": active}
        net = C.Compact(config, support)
        with torch.no_grad():
            for prm in net.parameters():
                prm.copy_(torch.randn(prm.shape, generator=g))
            tensors[f"output.{activation}"] = net(c)
        for name, value in net.export_tensors().items():
            tensors[f"{activation}.{name}"] = value
        meta[f"config.{activation}"] = json.dumps(config)
    out.parent.mkdir(parents=True, exist_ok=True)
    save_file({k: v.contiguous().float() for k, v in tensors.items()}, str(out), metadata=meta)
    print(f"wrote {out} ({out.stat().st_size} bytes)")


def shipped(models: Path, out: Path, stride: int = 61):
    est = export.load(models / FILES["estimation"])
    cfg = est.config
    r = cfg["resolution"]
    g = torch.Generator().manual_seed(2)
    # A smooth, face-scale input: low-frequency noise (cm).
    x = torch.nn.functional.interpolate(0.3 * torch.randn(1, 3, 8, 8, generator=g), size=(r, r), mode="bilinear", align_corners=False)
    tensors = {"input.x": x}
    with torch.no_grad():
        y = est(x)
        tensors["output.estimation"] = y.flatten()[::stride].clone()
        if (models / FILES["tuning"]).exists():
            ft = export.load(models / FILES["tuning"])
            tensors["output.tuning"] = ft(x, y).flatten()[::stride].clone()
        if (models / FILES["single"]).exists():
            single = export.load(models / FILES["single"])
            tensors["output.single"] = single(x).flatten()[::stride].clone()
        if (models / FILES["weights"]).exists():
            bwp = export.load(models / FILES["weights"])
            rb = bwp.config["resolution"]
            scan = torch.nn.functional.interpolate(0.2 * torch.randn(2, 3, 8, 8, generator=g), size=(rb, rb), mode="bilinear", align_corners=False)
            tensors["input.scan"] = scan
            tensors["output.weights"] = bwp(scan)
    out.parent.mkdir(parents=True, exist_ok=True)
    save_file({k: v.contiguous().float() for k, v in tensors.items()}, str(out), metadata={"stride": str(stride)})
    print(f"wrote {out} ({out.stat().st_size} bytes)")


def main(argv):
    p = argparse.ArgumentParser(prog="python -m facerig_train fixture")
    p.add_argument("--out", type=Path, default=None, help="parity fixture (small random networks)")
    p.add_argument("--compact-out", type=Path, default=None, help="compact variant parity fixture")
    p.add_argument("--models", type=Path, default=None, help="shipped models folder")
    p.add_argument("--shipped-out", type=Path, default=None, help="fixture for the shipped weights")
    a = p.parse_args(argv)
    if a.out:
        parity(a.out)
    if a.compact_out:
        compact_parity(a.compact_out)
    if a.models and a.shipped_out:
        shipped(a.models, a.shipped_out)
    if not a.out and not a.compact_out and not (a.models and a.shipped_out):
        p.error("nothing to do: give --out, --compact-out and/or --models with --shipped-out")
