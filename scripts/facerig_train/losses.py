"""Losses of docs/design.md#blendshape-losses (x runs over the face region's V vertices; every
sum over x is divided by V, which scales all terms alike and keeps omega_reg = 1 and
omega_FT = 0.1 as specified):

- L_rec = sum_x |P'_k(x) - P_k(x)|_1, with P'_k = S_0^j + sum_i alpha_ik (S_i + dS_i^j);
  in the neutral's frame P'_k - S_0^j = sum_i alpha_ik (S_i + dS_i^j), and the pack stores
  P_k - S_0^j (the scan rigidly aligned to the neutral, minus the neutral).
- L_reg = sum_i sum_x g_i m_i(x) |dS_i(x)|_1.
- Estimation: L_G = L_rec + omega_reg L_reg (alpha = the FACS labels).
- Tuning: L = L_rec (alpha predicted) + omega_FT sum_i |dS_i,FT - dS_i|_1.

A training sample is (subject j, one of its scans k): its loss is L_rec(k) + L_reg(j); a
batch averages over every scan of its subjects.
"""

from __future__ import annotations

import warnings

import torch

OMEGA_REG = 1.0
OMEGA_FT = 0.1


def sampling_matrix(index: torch.Tensor, weight: torch.Tensor, resolution: int) -> torch.Tensor:
    """The pack's bilinear taps (`facerig_core::geometry_image::bilinear`: texel centres at
    half-integers, row 0 at v = 1, border extrapolation) as a sparse `[V, R*R]` CSR matrix."""
    v, t = index.shape
    rows = torch.arange(v, device=index.device).repeat_interleave(t)
    coo = torch.sparse_coo_tensor(torch.stack([rows, index.reshape(-1)]), weight.reshape(-1), (v, resolution * resolution))
    with warnings.catch_warnings():  # "sparse CSR support is in beta"
        warnings.simplefilter("ignore")
        return coo.coalesce().to_sparse_csr()


def sample(images: torch.Tensor, matrix: torch.Tensor) -> torch.Tensor:
    """Offset images `[B, N, 3, R, R]` -> per-vertex offsets `[B, N, 3, V]` (channel-first)."""
    b, n, c, r, _ = images.shape
    flat = images.reshape(b * n * c, r * r)
    return torch.sparse.mm(matrix, flat.t()).t().reshape(b, n, c, -1)


def rec_per_scan(delta: torch.Tensor, template: torch.Tensor, weights: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """One subject: `delta` `[N, 3, V]`, `template` `[N, 3V]` (channel-first), `weights`
    `[K, N]`, `target` `[K, 3V]` -> L_rec of each scan `[K]`."""
    n, _, v = delta.shape
    if weights.is_sparse:  # fixed 0/1 labels: 2-4 of 55 per scan
        pred = torch.sparse.mm(weights, template + delta.reshape(n, 3 * v))
    else:
        pred = weights @ template + weights @ delta.reshape(n, 3 * v)
    return (pred - target).abs().sum(-1) / v


def rec_mm_per_scan(delta, template, weights, target) -> torch.Tensor:
    """Mean per-vertex Euclidean distance (mm) of each scan's reconstruction."""
    n, _, v = delta.shape
    if weights.is_sparse:
        weights = weights.to_dense()
    pred = weights @ template + weights @ delta.reshape(n, 3 * v)
    d2 = (pred - target).square()
    return 10.0 * (d2[:, :v] + d2[:, v:2 * v] + d2[:, 2 * v:]).sqrt().mean(-1)


def reg(delta: torch.Tensor, gm: torch.Tensor) -> torch.Tensor:
    """L_reg of one subject: `delta` `[N, 3, V]`, `gm` = g_i m_i(x) `[N, V]`."""
    return (gm * delta.abs().sum(1)).sum() / delta.shape[-1]


def tuning_anchor(delta_ft: torch.Tensor, delta: torch.Tensor) -> torch.Tensor:
    """sum_i |dS_i,FT - dS_i|_1 of one subject (divided by V)."""
    return (delta_ft - delta).abs().sum() / delta.shape[-1]


def solve_weights(shapes: torch.Tensor, target: torch.Tensor, init: torch.Tensor, iterations: int = 60) -> torch.Tensor:
    """Blending weights in [0, 1] that best reconstruct each scan in the least-squares sense
    (the evaluation's bounded least squares), by accelerated projected gradient (FISTA):
    `shapes` `[N, 3V]` (template + offsets), `target` `[K, 3V]`, `init` `[K, N]`. No gradient
    flows through the solve."""
    with torch.no_grad():
        h = shapes @ shapes.t()  # [N, N]
        g = target @ shapes.t()  # [K, N]
        lip = float(torch.linalg.eigvalsh(h)[-1]) + 1e-12
        w = init.clamp(0, 1)
        y, t = w, 1.0
        for _ in range(iterations):
            w_next = (y - (y @ h - g) / lip).clamp(0, 1)
            t_next = (1 + (1 + 4 * t * t) ** 0.5) / 2
            y = w_next + ((t - 1) / t_next) * (w_next - w)
            w, t = w_next, t_next
        return w
