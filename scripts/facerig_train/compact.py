"""The compact variant (docs/design.md#compact-variant): the neutral's identity coefficients
`c` (the MAP fit on the template's 100 identity modes, `identity_coeffs` in the pack;
docs/blendshape-nets.md#input-the-identity-fit) ->
per shape a reduced-rank linear map to its offsets on the face region:

    dS_i(x) = b_i(x) + sum_k h_ik U_ik(x),   h_i = A_i g(c) + a_i   (k < K)

with `g` shared by all shapes (the shapes' personalizations draw on common identity traits,
so one map is estimated from all): `g(c) = P c` (`activation: linear`, Q < 100 outputs, the
shipped variant until issue 24) or `g(c) = tanh(P c + p)` (`activation: tanh`, a hidden
layer of Q units: the population's personalization is a tanh perceptron of the identity,
docs/synth.md, of which a linear map captures only the linear part; K up to the nine
personalization parameters per shape). On the vertices the template shape moves (its
support; zero elsewhere), trained with the
Estimation Stage loss L_rec + L_reg, where the weights are either the FACS labels
(`weights: labels`) or, per step, the bounded least-squares weights of each scan for the
current shapes, started from the labels (`weights: solved`: the evaluation's own solve).
With `label_share` α > 0 (solved weights only) the reconstruction is
`(1 − α) L_rec(solved) + α L_rec(labels)`: the solved weights alone let one shape drift as
long as the combinations fit the scans (a smile that closes the lips, undone by the
solve's other weights), while a rig is posed at the labels' weights; the label term keeps
each shape's meaning. Exported with the support entries only (shape-major, vertices
ascending), which rust/nets rebuilds from the template.
"""

from __future__ import annotations

import torch
from torch import nn

from . import losses
from .data import Pack


ACTIVATIONS = ("linear", "tanh")


def default_config(pack: Pack, rank: int = 4, bottleneck: int = 32, weights: str = "labels", label_share: float = 0.0,
                   activation: str = "linear") -> dict:
    if activation not in ACTIVATIONS:
        raise ValueError(f"activation must be one of {ACTIVATIONS}, not {activation!r}")
    if not 0.0 <= label_share <= 1.0:
        raise ValueError(f"label_share must lie in [0, 1], not {label_share}")
    if label_share > 0.0 and weights != "solved":
        raise ValueError("label_share mixes the labels into solved weights: it needs weights 'solved'")
    return {
        "kind": "compact",
        "weights": weights,
        "label_share": label_share,
        "shapes": pack.shapes,
        "rank": rank,
        "bottleneck": bottleneck,
        "activation": activation,
        "identity": pack.t["identity_coeffs"].shape[1],
        "face_vertices": pack.meta["face_vertices"],
        "active": pack.active(),
    }


class Compact(nn.Module):
    def __init__(self, config: dict, support: torch.Tensor):
        super().__init__()
        self.config = config
        n, k, d, q = config["shapes"], config["rank"], config["identity"], config["bottleneck"]
        v = support.shape[1]
        self.register_buffer("support", support.float(), persistent=False)  # [N, V]
        # Unit-variance pre-activations for c ~ N(0, I): tanh starts in its curved range.
        self.P = nn.Parameter(torch.randn(q, d) / d**0.5)
        self.hidden = config.get("activation", "linear") == "tanh"
        if self.hidden:
            self.p = nn.Parameter(torch.zeros(q))
        self.A = nn.Parameter(torch.randn(n, k, q) / q**0.5)
        self.a = nn.Parameter(torch.zeros(n, k))
        self.U = nn.Parameter(torch.zeros(n, k, 3, v))
        self.b = nn.Parameter(torch.zeros(n, 3, v))

    def code(self, c: torch.Tensor) -> torch.Tensor:
        """The shared identity code `g(c)` `[B, Q]`."""
        g = c @ self.P.t()
        return torch.tanh(g + self.p) if self.hidden else g

    def forward(self, c: torch.Tensor) -> torch.Tensor:
        """`c` `[B, D]` -> offsets `[B, N, 3, V]` (cm)."""
        h = torch.einsum("nkq,bq->bnk", self.A, self.code(c)) + self.a
        out = self.b + torch.einsum("bnk,nkcv->bncv", h, self.U)
        return out * self.support[None, :, None, :]

    def export_tensors(self) -> dict:
        """Support entries only: `U` `[K, 3, nnz]`, `b` `[3, nnz]`; `P`, `A`, `a` (and `p`, tanh)."""
        n, v = self.support.shape
        idx = self.support.reshape(-1).nonzero().squeeze(1)  # shape-major, vertex ascending
        k = self.config["rank"]
        u = self.U.detach().permute(1, 2, 0, 3).reshape(k, 3, n * v)[:, :, idx]
        b = self.b.detach().permute(1, 0, 2).reshape(3, n * v)[:, idx]
        out = {"P": self.P.detach(), "A": self.A.detach(), "a": self.a.detach(), "U": u, "b": b}
        if self.hidden:
            out["p"] = self.p.detach()
        return out


def support_of(pack: Pack) -> torch.Tensor:
    return pack.t["template_delta"].abs().sum(-1) > 0


def compact_loss(net: Compact, pack: Pack, subjects: list[int], input_noise: float = 0.0):
    """`input_noise` > 0 (training only): each identity coefficient gets N(0, input_noise²)
    added, the spread of what a real registration's misalignment and residue do to the fit."""
    t = pack.t
    c = t["identity_coeffs"][subjects]
    if input_noise > 0.0:
        c = c + input_noise * torch.randn_like(c)
    delta = net(c)
    solved = net.config.get("weights") == "solved"
    share = float(net.config.get("label_share", 0.0))
    total = rec_sum = reg_sum = mm_sum = 0.0
    count = 0
    for j, d in zip(subjects, delta.unbind(0)):  # unbind: one backward stack, not a zero-filled copy per subject
        ks = pack.scans_of(j)
        labels, target = pack.labels_of(j), t["target_cf"][ks]
        w = labels
        if solved:  # the evaluation's weights for the current shapes, from the labels
            n = d.shape[0]
            w = losses.solve_weights(t["template_cf"] + d.detach().reshape(n, -1), target, t["scan_labels"][ks])
        rec = losses.rec_per_scan(d, t["template_cf"], w, target)
        if share > 0.0:
            rec = (1.0 - share) * rec + share * losses.rec_per_scan(d, t["template_cf"], labels, target)
        reg = losses.reg(d, t["reg_gm"])
        total = total + rec.sum() + losses.OMEGA_REG * reg * len(ks)
        rec_sum += float(rec.detach().sum())
        reg_sum += float(reg.detach()) * len(ks)
        with torch.no_grad():
            mm_sum += float(losses.rec_mm_per_scan(d.detach(), t["template_cf"], w, target).sum())
        count += len(ks)
    return total / count, {"rec": rec_sum / count, "reg": reg_sum / count, "rec_mm": mm_sum / count}


def truth_loss(net: Compact, truth, rows: torch.Tensor, input_noise: float = 0.0) -> torch.Tensor:
    """The direct target: mean over the subjects `rows` of `truth` (`data.TruthShapes`) of
    `Σ_i Σ_x |ΔS_i(x) − (B_ij − S_i)(x)|_1 / V` on the shapes' support (outside it both are
    zero): each shape's error counts like one scan's L_rec. What the scans alone leave open —
    a combination corrective of two shapes always scanned together (`jawOpen` + `mouthClose`
    in E19) can be put in either shape or in a third the weight solve turns on — the truth
    settles."""
    c = truth.coeffs[rows]
    if input_noise > 0.0:
        c = c + input_noise * torch.randn_like(c)
    d = net(c)  # [B, N, 3, V]
    b, n, _, v = d.shape
    on = d.permute(0, 2, 1, 3).reshape(b, 3, n * v)[:, :, truth.support_index]
    return (on - truth.offsets[rows]).abs().sum(dim=(1, 2)).mean() / v
