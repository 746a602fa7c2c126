"""The training pack written by `facerig-usd train-data` (rust/nets/src/pack.rs): every
tensor the networks train on, read from a capture database's `subjects/` only (neutrals,
FACS scans, FACS labels; never `truth/`)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

import torch
from safetensors import safe_open

REPO = Path(__file__).resolve().parents[2]


@dataclass
class Pack:
    meta: dict
    t: dict  # name -> tensor

    @property
    def shapes(self) -> int:
        return len(self.meta["shape_names"])

    @property
    def resolution(self) -> int:
        return self.meta["resolution"]

    @property
    def vertices(self) -> int:
        return self.t["template_delta"].shape[1]

    def subjects(self, split: int) -> list[int]:
        return [j for j, s in enumerate(self.t["subject_split"].tolist()) if s == split]

    def scans_of(self, j: int) -> torch.Tensor:
        return self._scans[j]

    def branches(self) -> tuple[list[int], list[int]]:
        return self.t["branch_a"].tolist(), self.t["branch_b"].tolist()

    def active(self) -> list[bool]:
        return [bool(a) for a in self.t["shape_active"].tolist()]

    def __post_init__(self):
        subj = self.t["scan_subject"]
        n = self.t["neutral_image"].shape[0]
        order = torch.argsort(subj, stable=True)
        counts = torch.bincount(subj, minlength=n).tolist()
        self._scans = list(torch.split(order, counts))
        for name in ("scan_image",):
            if self.t[name].dtype != torch.float32:
                self.t[name] = self.t[name].float()
        self.t["reg_gm"] = self.t["reg_g"][:, None] * self.t["reg_m"]
        # Channel-first per-vertex layouts for the losses: [K, 3V] and [N, 3V].
        k, v, _ = self.t["scan_offset"].shape
        self.t["target_cf"] = self.t.pop("scan_offset").transpose(1, 2).reshape(k, 3 * v).contiguous()
        n = self.t["template_delta"].shape[0]
        self.t["template_cf"] = self.t["template_delta"].transpose(1, 2).reshape(n, 3 * v).contiguous()
        self._matrix = None
        self._labels = None

    def labels_of(self, j: int) -> torch.Tensor:
        """The FACS labels of subject j's scans as a sparse `[K, N]` matrix (cached)."""
        if self._labels is None:
            self._labels = {}
        if j not in self._labels:
            self._labels[j] = self.t["scan_labels"][self._scans[j]].to_sparse()
        return self._labels[j]

    def sampling_matrix(self) -> torch.Tensor:
        if self._matrix is None or self._matrix.device != self.t["sample_index"].device:
            from .losses import sampling_matrix

            self._matrix = sampling_matrix(self.t["sample_index"], self.t["sample_weight"], self.resolution)
        return self._matrix

    def to(self, device) -> "Pack":
        self.t = {k: v.to(device) for k, v in self.t.items()}
        self._scans = [s.to(device) for s in self._scans]
        self._matrix = None
        self._labels = None
        return self


def load_pack(path: str | os.PathLike) -> Pack:
    tensors = {}
    with safe_open(str(path), "pt") as f:
        meta = json.loads(f.metadata()["facerig_pack"])
        for k in f.keys():
            tensors[k] = f.get_tensor(k)
    if meta.get("version") != 1:
        raise ValueError(f"{path}: pack version {meta.get('version')} (this package reads 1)")
    return Pack(meta, tensors)


def facerig_binary() -> str:
    """`$FACERIG_USD`, else the release build beside this repository, else `facerig-usd` on PATH."""
    env = os.environ.get("FACERIG_USD")
    if env:
        return env
    local = REPO / "target" / "release" / "facerig-usd"
    if local.exists():
        return str(local)
    found = shutil.which("facerig-usd")
    if found:
        return found
    raise FileNotFoundError(
        "facerig-usd not found: build it (cargo build --release --ignore-rust-version -p facerig-cli), "
        "put it on PATH, or set FACERIG_USD"
    )


def make_pack(dataset: str, out: Path, resolution: int, bwp_resolution: int, max_subjects: int | None = None) -> Path:
    """Runs `facerig-usd train-data` (the Rust exporter) unless `out` exists."""
    if out.exists():
        return out
    out.parent.mkdir(parents=True, exist_ok=True)
    cmd = [facerig_binary(), "train-data", "--dataset", str(dataset), "--res", str(resolution),
           "--bwp-res", str(bwp_resolution), "--out", str(out)]
    if max_subjects:
        cmd += ["--subjects", str(max_subjects)]
    subprocess.run(cmd, check=True)
    return out


@dataclass
class TruthShapes:
    """The true personalized blendshapes of a synthetic database's *training* subjects, the
    compact variant's optional direct target (the paper trains on its subjects' personalized
    blendshapes; docs/blendshape-nets.md#truth-shapes). `coeffs` `[S, D]`: each subject's MAP
    identity fit from a pack of that database (the networks' input, exactly as inference
    computes it); `offsets` `[S, 3, E]`: `B_ij − S_i` on the E support entries of `support`
    (shape-major, vertex ascending; the truth moves only the template shape's support)."""
    subjects: list
    coeffs: torch.Tensor
    offsets: torch.Tensor
    support_index: torch.Tensor

    def to(self, device) -> "TruthShapes":
        return TruthShapes(self.subjects, self.coeffs.to(device), self.offsets.to(device), self.support_index.to(device))

    def without_shapes(self, names: list, skip: list, vertices: int) -> "TruthShapes":
        """The same target with the shapes whose name starts with one of the prefixes `skip` left out
        (their support entries dropped), so the truth term says nothing about them and the FACS
        term alone shapes them: where what the scans teach beyond the true shapes (the combination
        correctives of pairs that recur in every expression) is worth more than the truth.
        `names`: the pack's shape order; `vertices`: the face region's size (the entries' stride)."""
        unknown = [p for p in skip if not any(n.startswith(p) for n in names)]
        if unknown or not skip:
            raise TruthError(f"no shape name starts with {', '.join(unknown) or '(nothing)'}")
        drop = torch.tensor([any(n.startswith(p) for p in skip) for n in names], device=self.support_index.device)
        keep = ~drop[self.support_index // vertices]
        if not bool(keep.any()):
            raise TruthError(f"skipping {', '.join(skip)} leaves no shape in the truth term")
        return TruthShapes(self.subjects, self.coeffs, self.offsets[:, :, keep].contiguous(), self.support_index[keep])


def join_truth(parts: list) -> TruthShapes:
    """The truths of several synthetic databases as one target (more subjects for the direct
    loss: with 137 the network fits their idiosyncrasies, not only what identity predicts).
    Their support entries must agree (the same template, checked by `load_truth_shapes`)."""
    if not parts:
        raise TruthError("no truth pack")
    for t in parts[1:]:
        if not torch.equal(t.support_index, parts[0].support_index):
            raise TruthError("truth packs with different support entries")
    return TruthShapes([s for t in parts for s in t.subjects], torch.cat([t.coeffs for t in parts]),
                       torch.cat([t.offsets for t in parts]), parts[0].support_index)


class TruthError(ValueError):
    """A truth pack that cannot serve as the compact variant's direct target."""


def load_truth_shapes(pack_path: str | os.PathLike, train: Pack, support: torch.Tensor,
                      dataset: str | os.PathLike | None = None) -> TruthShapes:
    """Reads the identity coefficients and splits of the pack at `pack_path` (its other tensors
    stay on disk) and, for the subjects of its training split only, `truth/<id>/blendshapes.safetensors`
    of its database (`dataset`, default the pack's own `dataset` path): the test split's truth is never
    opened. `train` is the training pack: the template, shape order and face region must agree."""
    with safe_open(str(pack_path), "pt") as f:
        meta = json.loads(f.metadata()["facerig_pack"])
        coeffs = f.get_tensor("identity_coeffs").float()
        split = f.get_tensor("subject_split").tolist()
    for key in ("template_digest", "shape_names", "face_vertices", "population_version"):
        if meta.get(key) != train.meta.get(key):
            raise TruthError(f"{pack_path}: {key} differs from the training pack's")
    root = Path(dataset if dataset is not None else meta["dataset"]) / "truth"
    if not root.is_dir():
        raise TruthError(f"{root}: no truth/ folder (the direct target needs a synthetic database's truth)")
    names, (lo, hi) = meta["shape_names"], meta["face_vertices"]
    v = hi - lo
    idx = support.reshape(-1).nonzero().squeeze(1)
    template = train.t["template_delta"].permute(0, 2, 1).reshape(len(names), 3, v)  # [N, 3, V] cm
    rows, ids, offsets = [], [], []
    for j, (sid, s) in enumerate(zip(meta["subjects"], split)):
        if s != 0:  # TRAIN only
            continue
        path = root / sid / "blendshapes.safetensors"
        if not path.exists():
            raise TruthError(f"{path}: missing")
        full = torch.zeros(len(names), 3, v)
        with safe_open(str(path), "pt") as t:
            for i, name in enumerate(names):
                vi, dl = t.get_tensor(f"{name}.indices").long(), t.get_tensor(f"{name}.deltas").float()
                keep = (vi >= lo) & (vi < hi)
                full[i, :, vi[keep] - lo] = dl[keep].t()
        p = (full - template).permute(1, 0, 2).reshape(3, -1)  # [3, N*V]
        rows.append(j)
        ids.append(sid)
        offsets.append(p[:, idx])
    if not rows:
        raise TruthError(f"{pack_path}: no training-split subjects")
    return TruthShapes(ids, coeffs[rows], torch.stack(offsets), idx)
