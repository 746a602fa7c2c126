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
