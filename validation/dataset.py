"""The synthetic capture database (docs/synth.md, docs/textures-synth.md), as far as the
references need it: scans, the truth's weights and blendshapes, the expression textures."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np

_PLY_TYPES = {"float": "f4", "float32": "f4", "double": "f8", "uchar": "u1", "uint8": "u1", "char": "i1",
              "short": "i2", "ushort": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4"}


def read_ply_points(path):
    """Vertex positions of a binary little-endian PLY (the database's scans: vertices only;
    a face element after the vertices is ignored)."""
    data = Path(path).read_bytes()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    header = data[:end].decode("ascii").splitlines()
    if header[0] != "ply" or "format binary_little_endian 1.0" not in header[1]:
        raise ValueError(f"{path}: not a binary little-endian PLY")
    count, props, in_vertex = 0, [], False
    for line in header[2:]:
        tok = line.split()
        if tok[0] == "element":
            in_vertex = tok[1] == "vertex"
            if in_vertex:
                count = int(tok[2])
        elif tok[0] == "property" and in_vertex:
            if tok[1] == "list":
                raise ValueError(f"{path}: list property in the vertex element")
            props.append((tok[2], "<" + _PLY_TYPES[tok[1]]))
    arr = np.frombuffer(data, dtype=np.dtype(props), count=count, offset=end)
    return np.stack([arr["x"], arr["y"], arr["z"]], axis=1).astype(np.float32)


def read_safetensors(path):
    data = Path(path).read_bytes()
    (n,) = struct.unpack("<Q", data[:8])
    header = json.loads(data[8:8 + n])
    dtypes = {"F32": "<f4", "F64": "<f8", "I64": "<i8", "I32": "<i4", "U32": "<u4", "F16": "<f2"}
    out = {}
    for k, v in header.items():
        if k == "__metadata__":
            continue
        a, b = v["data_offsets"]
        out[k] = np.frombuffer(data[8 + n + a:8 + n + b], dtype=dtypes[v["dtype"]]).reshape(v["shape"])
    return out


def kabsch(src, dst):
    """Rotation R and translation t minimising ‖R src + t − dst‖ (least squares)."""
    cs, cd = src.mean(0), dst.mean(0)
    h = (src - cs).T @ (dst - cd)
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(vt.T @ u.T))
    r = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    return r, cd - r @ cs


class Dataset:
    def __init__(self, root):
        self.root = Path(root)
        self.meta = json.loads((self.root / "dataset.json").read_text())
        self.names = self.meta["blendshape_names"]
        self._static = {}

    @property
    def subjects(self):
        return [s["id"] for s in self.meta["subjects"]]

    def has_textures(self):
        return bool(self.meta.get("textures"))

    def subject_dir(self, s):
        return self.root / "subjects" / s

    def neutral(self, s):
        return read_ply_points(self.subject_dir(s) / "neutral.ply")

    def expressions(self, s):
        """The subject's FACS scans in the dataset's expression order."""
        have = {p.stem for p in (self.subject_dir(s) / "facs").glob("*.ply")}
        return [e["name"] for e in self.meta["expressions"] if e["name"] in have]

    def truth(self, s):
        return json.loads((self.root / "truth" / s / "truth.json").read_text())

    def true_weights(self, s, expression):
        return dict(zip(self.names, self.truth(s)["facs"][expression]["weights"]))

    def static_vertices(self, s):
        """Vertices none of the subject's 55 true blendshapes moves (the back of the head):
        what a scan is rigidly aligned on."""
        if s not in self._static:
            bs = read_safetensors(self.root / "truth" / s / "blendshapes.safetensors")
            n = len(self.neutral(s))
            moved = np.zeros(n, bool)
            for k, v in bs.items():
                if k.endswith(".indices"):
                    moved[v.astype(np.int64)] = True
            self._static[s] = np.flatnonzero(~moved)
        return self._static[s]

    def expression_points(self, s, expression):
        """The true expression mesh in the neutral's frame: the FACS scan with its rigid
        misalignment undone (Kabsch on the static vertices; the scan's registration noise and
        the combination correctives stay: they are part of the true expression)."""
        scan = read_ply_points(self.subject_dir(s) / "facs" / f"{expression}.ply").astype(np.float64)
        neutral = self.neutral(s).astype(np.float64)
        idx = self.static_vertices(s)
        r, t = kabsch(scan[idx], neutral[idx])
        return (scan @ r.T + t).astype(np.float32)

    def texture(self, s, key, kind, tile):
        """A map's path: key 'neutral' or an expression name (tile 1001 only)."""
        ext = "png" if kind == "albedo" else "exr"
        sub = "neutral" if key == "neutral" else f"facs/{key}"
        return self.subject_dir(s) / "textures" / sub / f"{kind}.{tile}.{ext}"


def template_parts(binary):
    """{part name: (first, last) template vertex} from `facerig-usd template info --json`."""
    import subprocess

    p = subprocess.run([str(binary), "template", "info", "--json"], capture_output=True, text=True, check=True)
    return {q["name"]: tuple(q["vertices"]) for q in json.loads(p.stdout)["parts"]}


def template_ids(part_points_rest, neutral, own_range=None):
    """For each rig point, the database vertex it stands for. A part's mesh holds its own
    template vertex range in order, then copies of lower-part vertices its faces use
    (docs/usd.md); `own_range` (first, last) gives the first run. The copies, and without
    `own_range` every point, are found by exact position: they are skin (Face) vertices,
    which the rig takes bit for bit from the neutral scan. (Own points of the parts the
    assembly stage fits, e.g. the mouth and eye sockets, are not the scan's, so they cannot
    be matched by position.)"""
    n_own = 0 if own_range is None else own_range[1] - own_range[0] + 1
    if n_own > len(part_points_rest):
        raise ValueError(f"part has {len(part_points_rest)} points, fewer than its template range {own_range}")
    keys = np.ascontiguousarray(neutral).view(np.dtype((np.void, 12))).ravel()
    order = np.argsort(keys)
    sk = keys[order]
    q = np.ascontiguousarray(part_points_rest[n_own:].astype(np.float32)).view(np.dtype((np.void, 12))).ravel()
    pos = np.clip(np.searchsorted(sk, q), 0, len(sk) - 1)
    ok = sk[pos] == q
    if not ok.all():
        raise ValueError(f"{(~ok).sum()} rig points are not neutral-scan vertices (is the rig made from this scan?)")
    own = np.arange(n_own) + (own_range[0] if own_range else 0)
    return np.concatenate([own, order[pos]]).astype(np.int64)
