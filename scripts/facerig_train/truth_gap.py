"""`python -m facerig_train truth-gap --models DIR --truth PACK`: how far an exported compact
network's shapes are from the true personalized shapes of a synthetic database's training-split
subjects (docs/blendshape-nets.md#truth-shapes), per shape and in all, next to the template's
(zero offsets) and to the network with its mean offsets `b_i` alone. The inputs are the MAP
identity fits of PACK (exactly inference's); the low-frequency step of inference is not applied."""

from __future__ import annotations

import argparse
import json
import sys
import types

import torch
from safetensors import safe_open

from . import compact as C
from .data import TruthError, load_truth_shapes


def load_exported(path, support: torch.Tensor) -> C.Compact:
    """The inverse of `Compact.export_tensors`: support entries back into the full layout."""
    with safe_open(str(path), "pt") as f:
        config = json.loads(f.metadata()["facerig_config"])
        t = {k: f.get_tensor(k).float() for k in f.keys()}
    net = C.Compact(config, support)
    n, v = support.shape
    idx = support.reshape(-1).nonzero().squeeze(1)
    k = config["rank"]
    with torch.no_grad():
        for name in ("P", "A", "a") + (("p",) if net.hidden else ()):
            getattr(net, name).copy_(t[name])
        u = torch.zeros(k, 3, n * v)
        u[:, :, idx] = t["U"]
        net.U.copy_(u.reshape(k, 3, n, v).permute(2, 0, 1, 3))
        b = torch.zeros(3, n * v)
        b[:, idx] = t["b"]
        net.b.copy_(b.reshape(3, n, v).permute(1, 0, 2))
    return net.eval()


def gap(net: C.Compact, truth) -> dict:
    """Per shape, summed over the truth's subjects: `‖ΔS_i − P_i‖² / ‖P_i‖²` (RMS ratio to the
    template's error) for the network and for its mean offsets alone, and each shape's share of
    `Σ‖P‖²`; and the L1 truth loss (`compact.truth_loss`) of the network and of the template."""
    rows = torch.arange(len(truth.subjects))
    n, v = net.support.shape
    shape_of = truth.support_index // v
    with torch.no_grad():
        d = net(truth.coeffs)
        b, _, _, _ = d.shape
        on = d.permute(0, 2, 1, 3).reshape(b, 3, n * v)[:, :, truth.support_index]
        mean = (net.b * net.support[:, None, :]).permute(1, 0, 2).reshape(3, n * v)[:, truth.support_index]
        p2 = torch.zeros(n).index_add_(0, shape_of, truth.offsets.square().sum((0, 1)))
        e2 = torch.zeros(n).index_add_(0, shape_of, (on - truth.offsets).square().sum((0, 1)))
        m2 = torch.zeros(n).index_add_(0, shape_of, (mean[None] - truth.offsets).square().sum((0, 1)))
        zero = C.Compact(net.config, net.support)
        out = {"subjects": len(truth.subjects),
               "l1_network": float(C.truth_loss(net, truth, rows)), "l1_template": float(C.truth_loss(zero, truth, rows)),
               "rms_ratio_network": float((e2.sum() / p2.sum()).sqrt()), "rms_ratio_mean_only": float((m2.sum() / p2.sum()).sqrt()),
               "shapes": {}}
    return out, p2, e2, m2


def main(argv):
    p = argparse.ArgumentParser(prog="python -m facerig_train truth-gap", description=__doc__)
    p.add_argument("--models", required=True, help="folder with blendshape_compact.safetensors")
    p.add_argument("--truth", required=True, help="a pack of the synthetic database (its identity fits, splits)")
    p.add_argument("--dataset", default=None, help="the database (default the path recorded in the pack)")
    p.add_argument("--json", default=None, help="also write the numbers here")
    a = p.parse_args(argv)
    with safe_open(a.truth, "pt") as f:
        meta = json.loads(f.metadata()["facerig_pack"])
        template = f.get_tensor("template_delta")
    support = template.abs().sum(-1) > 0
    try:
        truth = load_truth_shapes(a.truth, types.SimpleNamespace(meta=meta, t={"template_delta": template}), support, a.dataset)
    except TruthError as e:
        sys.exit(f"truth-gap: {e}")
    net = load_exported(f"{a.models}/blendshape_compact.safetensors", support)
    out, p2, e2, m2 = gap(net, truth)
    names = meta["shape_names"]
    print(f"{out['subjects']} training-split subjects of {meta['dataset']}; L1 truth loss: network {out['l1_network']:.4f}, "
          f"template {out['l1_template']:.4f}; RMS error / template's: network {out['rms_ratio_network']:.3f}, "
          f"its mean offsets alone {out['rms_ratio_mean_only']:.3f}")
    print(f"{'shape':18s} {'share of |P|^2':>14s} {'network':>8s} {'mean only':>9s}")
    for i in sorted(range(len(names)), key=lambda i: -float(p2[i])):
        if p2[i] == 0:
            continue
        r, m = float((e2[i] / p2[i]).sqrt()), float((m2[i] / p2[i]).sqrt())
        out["shapes"][names[i]] = {"share": float(p2[i] / p2.sum()), "network": r, "mean_only": m}
        print(f"{names[i]:18s} {float(p2[i] / p2.sum()):14.3f} {r:8.3f} {m:9.3f}")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(out, f, indent=1)
