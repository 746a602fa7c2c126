"""Mitsuba 3 scenes of skin meshes and their textures: meshes from arrays, a principled BSDF
(albedo, specular map, normal map from displacement), fixed lights and two cameras.

Variant: llvm_ad_rgb (the CPU JIT, 3–4× faster than scalar_rgb here). drjit 1.5 needs LLVM
19 for it (Debian's libllvm19; 14 is refused, 15/16 abort at the first render), found
through DRJIT_LIBLLVM_PATH, which `init()` sets when unset. scalar_rgb is the fallback when
no LLVM 19 library exists (renders then differ from the llvm ones: the variant is
recorded in every result)."""

from __future__ import annotations

import functools
import glob
import hashlib
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

_LLVM_GLOBS = ["/usr/lib/x86_64-linux-gnu/libLLVM-19.so*", "/usr/lib/x86_64-linux-gnu/libLLVM.so.19*",
               "/usr/lib/llvm-19/lib/libLLVM*.so*", "/usr/lib/aarch64-linux-gnu/libLLVM-19.so*"]

mi = None
VARIANT = None


def llvm19_path():
    for g in _LLVM_GLOBS:
        hits = sorted(glob.glob(g))
        if hits:
            return hits[0]
    return None


def init(variant=None):
    """Imports mitsuba with the variant (default: llvm_ad_rgb when LLVM 19 is found, else
    scalar_rgb). Never calls dr.set_thread_count(1): EXR reads hang after it."""
    global mi, VARIANT
    if mi is not None and (variant is None or variant == VARIANT):
        return mi
    if variant is None:
        variant = os.environ.get("VALIDATION_VARIANT")
    if variant in (None, "", "llvm_ad_rgb"):
        path = os.environ.get("DRJIT_LIBLLVM_PATH") or llvm19_path()
        if path:
            os.environ["DRJIT_LIBLLVM_PATH"] = path
            variant = "llvm_ad_rgb"
        elif variant == "llvm_ad_rgb":
            raise RuntimeError("llvm_ad_rgb needs LLVM 19 (bash scripts/validation-setup.sh installs libllvm19)")
        else:
            variant = "scalar_rgb"
    import mitsuba

    mitsuba.set_variant(variant)
    mi, VARIANT = mitsuba, variant
    return mi


# ---------------------------------------------------------------- meshes


@dataclass
class TriMesh:
    """Render-ready arrays: vertices after merging identical (point, UV) pairs, triangles,
    UVs in the tile's own unit square with v flipped (Mitsuba's bitmap row 0 is v = 0; USD's
    is v = 1), smooth normals, and for each vertex the USD point it came from."""

    name: str
    positions: np.ndarray  # (M, 3) float32
    normals: np.ndarray  # (M, 3) float32
    uv: np.ndarray  # (M, 2) float32
    faces: np.ndarray  # (T, 3) uint32
    source_point: np.ndarray  # (M,) index into the USD points
    tile: int
    uv_handedness: float  # +1: cross(n, dp/du) points along +v (USD); -1: along −v
    # Parts outside the skin: each triangle's material path (usdrig.Part.face_material or
    # its one material) and the Looks by path; None / {} on skin parts (per-tile maps).
    tri_material: np.ndarray | None = None
    looks: dict | None = None


def triangulate(part):
    """Fan triangles (face-vertex slots), in USD's winding made counter-clockwise: USD's
    rightHanded orientation and Mitsuba's front face agree; leftHanded meshes are flipped."""
    counts = part.counts
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    tris = []
    for k in range(3, int(counts.max()) + 1):
        sel = starts[counts >= k]
        tris.append(np.stack([sel, sel + k - 2, sel + k - 1], 1))
    tri = np.concatenate(tris) if tris else np.zeros((0, 3), np.int64)
    if part.left_handed:
        tri = tri[:, [0, 2, 1]]
    return tri


def triangle_faces(part):
    """The polygon each of triangulate(part)'s triangles comes from (the same order)."""
    counts = part.counts
    return np.concatenate([np.flatnonzero(counts >= k) for k in range(3, int(counts.max()) + 1)]) \
        if len(counts) else np.zeros(0, np.int64)


def smooth_normals(points, tri_points):
    """Area-weighted vertex normals, computed over `points` (an array where coincident
    copies, e.g. seam vertices shared by two parts, were already merged by the caller)."""
    p0, p1, p2 = (points[tri_points[:, i]].astype(np.float64) for i in range(3))
    fn = np.cross(p1 - p0, p2 - p0)
    n = np.zeros((len(points), 3))
    for i in range(3):
        np.add.at(n, tri_points[:, i], fn)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-20)
    return n


def to_trimeshes(parts):
    """Parts (usdrig.Part, already posed) → TriMesh per part. Normals are smooth across the
    parts: the seam copies coincide bit for bit with their originals (docs/usd.md), so
    positions are merged across all parts before averaging, and no seam shows."""
    all_pts = np.concatenate([p.points for p in parts])
    _, inverse = np.unique(all_pts.view(np.dtype((np.void, 12))).ravel(), return_inverse=True)
    inverse = inverse.ravel()
    offsets = np.cumsum([0] + [len(p.points) for p in parts])
    tris = [triangulate(p) for p in parts]
    merged_tris = np.concatenate([inverse[offsets[i] + p.indices[t]] for i, (p, t) in enumerate(zip(parts, tris))])
    uniq_pts = np.zeros((inverse.max() + 1, 3), np.float32)
    uniq_pts[inverse] = all_pts
    normals = smooth_normals(uniq_pts, merged_tris)
    out = []
    for i, (p, t) in enumerate(zip(parts, tris)):
        # Mitsuba vertices: one per distinct (point, UV value) pair of the face-vertex slots.
        pi = p.indices
        uvv = p.uv[p.uv_indices]
        key = np.empty(len(pi), dtype=[("p", "<i8"), ("u", "<u4"), ("v", "<u4")])
        key["p"] = pi
        key["u"] = uvv[:, 0].view(np.uint32)
        key["v"] = uvv[:, 1].view(np.uint32)
        uniq, first, slot_to_vertex = np.unique(key, return_index=True, return_inverse=True)
        slot_to_vertex = slot_to_vertex.ravel()
        src = pi[first]
        uv = uvv[first].astype(np.float64)
        uv[:, 0] -= p.tile - 1001
        uv[:, 1] = 1.0 - uv[:, 1]
        faces = slot_to_vertex[t].astype(np.uint32)
        tm = TriMesh(p.name, p.points[src].astype(np.float32), normals[inverse[offsets[i] + src]].astype(np.float32),
                     uv.astype(np.float32), faces, src, p.tile, 1.0)
        tm.uv_handedness = _uv_handedness(tm)
        if p.looks:
            tm.looks = p.looks
            tm.tri_material = (p.face_material[triangle_faces(p)] if p.face_material is not None
                               else np.full(len(faces), p.material, dtype=object))
        out.append(tm)
    return out


def submesh(tm, keep, name=None):
    """The triangles `keep` (a boolean per triangle) of a TriMesh, its vertices compacted."""
    faces = tm.faces[keep]
    used, inv = np.unique(faces.ravel(), return_inverse=True)
    return TriMesh(name or tm.name, tm.positions[used], tm.normals[used], tm.uv[used],
                   inv.reshape(-1, 3).astype(np.uint32), tm.source_point[used], tm.tile, tm.uv_handedness,
                   None if tm.tri_material is None else tm.tri_material[keep], tm.looks)


def _subdivision(n):
    """Barycentric weights of the n² sub-triangles of a triangle: (n², 3 corners, 3 weights)."""
    tris = []
    for i in range(n):
        for j in range(n - i):
            tris.append([(i, j), (i + 1, j), (i, j + 1)])
            if i + j < n - 1:
                tris.append([(i + 1, j), (i + 1, j + 1), (i, j + 1)])
    ij = np.array(tris, np.float64) / n
    return np.stack([1.0 - ij[..., 0] - ij[..., 1], ij[..., 0], ij[..., 1]], -1)


class AlphaCut:
    """The surface of a TriMesh where an opacity texture (an (H, W) array, rows from v = 1
    down, as stored) is at least a threshold, as geometry: each triangle is cut into n²
    sub-triangles and those whose centre's texel is below the threshold dropped (triangles
    wholly above it are kept as they are). What an alpha test shows — the lashes as strands,
    the sclera open over the cornea — for an integrator that does not pass through masked
    surfaces (direct lighting: a `mask` BSDF renders black behind it) and with shadows that
    follow the strands. n = 24 gives sub-triangles under a texel of the 1024² lash mask.

    The cut depends on the triangles and UVs only. A rig's lash and eye cards keep their triangles and UVs in every
    pose, so one cut serves every pose of a run (`cut_for`); `apply` then interpolates only
    the pose's positions and normals, with the same operations as cutting afresh."""

    def __init__(self, tm, opacity, threshold, n):
        h, w = opacity.shape
        sub = _subdivision(n)  # (S, 3, 3)
        centre = sub.mean(1)  # (S, 3)
        f = tm.faces.astype(np.int64)
        uv = tm.uv.astype(np.float64)[f]  # (T, 3, 2); tm.uv is v-flipped: row = v·H
        cuv = np.einsum("sk,tkc->tsc", centre, uv)
        col = np.clip((cuv[..., 0] * w).astype(np.int64), 0, w - 1)
        row = np.clip((cuv[..., 1] * h).astype(np.int64), 0, h - 1)
        on = opacity[row, col] >= threshold  # (T, S)
        self.whole = on.all(1)
        mixed = np.flatnonzero(on.any(1) & ~self.whole)
        t_idx, s_idx = np.nonzero(on[mixed])
        self.t_idx = mixed[t_idx]
        self.wts = sub[s_idx]  # (K, 3 corners, 3 weights)
        self.corners = f[self.t_idx]  # (K, 3)
        # Each new vertex stands for the corner of its triangle it is nearest to.
        self.src = tm.source_point[self.corners[np.arange(len(self.t_idx))[:, None], self.wts.argmax(2)]].ravel()
        self.uv = self.interp(tm.uv).astype(np.float32)

    def interp(self, a):
        return np.einsum("kcw,kwd->kcd", self.wts, a.astype(np.float64)[self.corners]).reshape(-1, a.shape[1])

    def apply(self, tm):
        keep = submesh(tm, self.whole)
        nrm = self.interp(tm.normals)
        nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-20)
        k = len(keep.positions)
        faces = (k + np.arange(3 * len(self.t_idx))).reshape(-1, 3).astype(np.uint32)
        mats = None if tm.tri_material is None else np.concatenate([keep.tri_material, tm.tri_material[self.t_idx]])
        return TriMesh(tm.name, np.concatenate([keep.positions, self.interp(tm.positions).astype(np.float32)]),
                       np.concatenate([keep.normals, nrm.astype(np.float32)]),
                       np.concatenate([keep.uv, self.uv]),
                       np.concatenate([keep.faces, faces]), np.concatenate([keep.source_point, self.src]), tm.tile,
                       tm.uv_handedness, mats, tm.looks)


_CUTS: dict = {}


def cut_for(tm, opacity_path, channel, threshold, n=24):
    """The AlphaCut of a mesh's triangles and UVs against an opacity texture, made once per
    distinct (triangles, UVs, texture, threshold) in this process."""
    key = (hashlib.sha1(tm.faces.tobytes() + tm.uv.tobytes() + tm.source_point.tobytes()).hexdigest(),
           str(opacity_path), channel, float(threshold), n)
    if key not in _CUTS:
        _CUTS[key] = AlphaCut(tm, read_png(opacity_path)[..., channel], threshold, n)
    return _CUTS[key]


def _uv_handedness(tm):
    """Sign of (n × dp/du) · dp/dv over the mesh, with u and v in USD's sense (v up), area
    weighted: Mitsuba's normalmap frame takes t = n × s, so a tile whose UVs are mirrored
    needs its normal map's green channel flipped."""
    f = tm.faces
    p = tm.positions.astype(np.float64)
    uv = tm.uv.astype(np.float64).copy()
    uv[:, 1] = 1.0 - uv[:, 1]
    e1, e2 = p[f[:, 1]] - p[f[:, 0]], p[f[:, 2]] - p[f[:, 0]]
    d1, d2 = uv[f[:, 1]] - uv[f[:, 0]], uv[f[:, 2]] - uv[f[:, 0]]
    det = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]
    return 1.0 if np.sum(np.sign(det) * np.linalg.norm(np.cross(e1, e2), axis=1)) >= 0 else -1.0


def cm_per_uv(meshes, tile):
    """World length per unit of UV on a tile (√ of surface area over UV area): converts a
    displacement map's texel spacing to millimetres."""
    area3, area2 = 0.0, 0.0
    for tm in meshes:
        if tm.tile != tile:
            continue
        f, p, uv = tm.faces, tm.positions.astype(np.float64), tm.uv.astype(np.float64)
        area3 += 0.5 * np.linalg.norm(np.cross(p[f[:, 1]] - p[f[:, 0]], p[f[:, 2]] - p[f[:, 0]]), axis=1).sum()
        d1, d2 = uv[f[:, 1]] - uv[f[:, 0]], uv[f[:, 2]] - uv[f[:, 0]]
        area2 += 0.5 * np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]).sum()
    return math.sqrt(area3 / area2)


def mi_mesh(tm, bsdf):
    m = init()
    props = m.Properties()
    props["bsdf"] = bsdf
    mesh = m.Mesh(tm.name, len(tm.positions), len(tm.faces), props=props, has_vertex_normals=True,
                  has_vertex_texcoords=True)
    params = m.traverse(mesh)
    # Each buffer takes the variant's own array type (scalar_rgb: drjit.scalar.ArrayXf, where
    # mi.Float is a Python float and refuses an array; llvm_ad_rgb: the JIT arrays).
    for key, values in (("vertex_positions", tm.positions), ("vertex_normals", tm.normals),
                        ("vertex_texcoords", tm.uv), ("faces", tm.faces)):
        params[key] = type(params[key])(values.ravel())
    params.update()
    return mesh


# ---------------------------------------------------------------- textures


def read_exr(path):
    """A one-channel (or first-channel) EXR as float32 (H, W), through Mitsuba's reader."""
    m = init()
    b = np.array(m.Bitmap(str(path)), dtype=np.float32)
    return b[..., 0] if b.ndim == 3 else b


def normal_map(disp_mm, cm_per_unit, handedness=1.0):
    """Tangent-space normals (encoded in [0, 1]) of the height field `disp_mm` (rows from the
    top, v = 1, as the maps are stored) over a tile of `cm_per_unit` cm per UV unit:
    n ∝ (−∂h/∂s, −∂h/∂t, 1) with s along +u and t along +v. Rows run towards −v, hence the
    sign of the row derivative."""
    h, w = disp_mm.shape
    du_mm = 10.0 * cm_per_unit / w
    dv_mm = 10.0 * cm_per_unit / h
    d_row, d_col = np.gradient(disp_mm.astype(np.float64))
    dh_ds = d_col / du_mm
    dh_dt = -d_row / dv_mm
    n = np.stack([-dh_ds, -dh_dt * handedness, np.ones_like(dh_ds)], -1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    return ((n + 1.0) * 0.5).astype(np.float32)


def skin_bsdf(albedo, specular, normals, roughness):
    """albedo: path of an sRGB PNG or an (H, W, 3) linear array; specular: (H, W) intensity in
    [0, 1] or a number; normals: encoded (H, W, 3) or None. The principled BSDF takes only a
    number for `specular`, so a map is a blend of two principled BSDFs (specular 0 and 1)
    weighted by it: linear in the intensity, which is what the map means."""
    m = init()

    def tex(x, raw):
        if isinstance(x, (str, Path)):
            return {"type": "bitmap", "filename": str(x), "raw": raw, "wrap_mode": "clamp"}
        return {"type": "bitmap", "bitmap": m.Bitmap(np.ascontiguousarray(x, np.float32)), "raw": raw,
                "wrap_mode": "clamp"}

    base = tex(albedo, False) if isinstance(albedo, (str, Path)) else tex(albedo, True)

    def principled(spec):
        return {"type": "principled", "base_color": base, "roughness": float(roughness), "metallic": 0.0,
                "specular": float(spec)}

    if isinstance(specular, np.ndarray):
        inner = {"type": "blendbsdf", "weight": tex(specular[..., None].repeat(3, -1) if specular.ndim == 2
                                                    else specular, True),
                 "bsdf_0": principled(0.0), "bsdf_1": principled(1.0)}
    else:
        inner = principled(float(specular))
    if normals is not None:
        inner = {"type": "normalmap", "normalmap": tex(normals, True), "bsdf": inner}
    return m.load_dict(inner)


def read_png(path):
    """A PNG as float32 in [0, 1], (H, W, C), as stored (no colour conversion)."""
    from PIL import Image

    a = np.asarray(Image.open(path), dtype=np.float32) / 255.0
    return a[..., None] if a.ndim == 2 else a


def srgb_to_linear(c):
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4).astype(np.float32)


@functools.lru_cache(maxsize=64)
def linear_rgb(path):
    """A colour texture's RGB decoded from sRGB, contiguous; decoded once per file in a
    process (a rig's eye and tooth textures are read for every pose and view)."""
    return np.ascontiguousarray(srgb_to_linear(read_png(path)[..., :3]))


def look_bsdf(look):
    """A usdrig.Look as a principled BSDF: the diffuse texture's RGB decoded from sRGB (its
    alpha, where it has one, is the opacity and is applied as geometry: AlphaCut)."""
    m = init()
    if isinstance(look.diffuse, (str, Path)):
        base = {"type": "bitmap", "bitmap": m.Bitmap(linear_rgb(str(look.diffuse))), "raw": True, "wrap_mode": "clamp"}
    else:
        base = {"type": "rgb", "value": [float(x) for x in look.diffuse]}
    return m.load_dict({"type": "principled", "base_color": base, "roughness": float(look.roughness),
                        "metallic": float(look.metallic), "clearcoat": float(look.clearcoat),
                        "clearcoat_gloss": float(1.0 - look.clearcoat_roughness)})


def looked_meshes(tm):
    """A non-skin TriMesh split by material, each piece alpha-tested where its Look has an
    opacity texture: [(TriMesh, Look)]."""
    out = []
    for mat in sorted(set(tm.tri_material)):
        look = tm.looks[mat]
        piece = submesh(tm, tm.tri_material == mat, f"{tm.name}_{Path(mat).name}")
        if look.opacity is not None:
            piece = cut_for(piece, look.opacity, look.opacity_channel, look.opacity_threshold).apply(piece)
        if len(piece.faces):
            out.append((piece, look))
    return out


# ---------------------------------------------------------------- scene


VIEWS = {"front": 0.0, "three_quarter": 35.0}
# hide_emitters: camera rays that miss the head see nothing (alpha 0), so alpha is the mask.
INTEGRATORS = {"path": {"type": "path", "max_depth": 3, "hide_emitters": True},
               "direct": {"type": "direct", "hide_emitters": True}}
INTEGRATOR = "direct"  # direct lighting from the environment: enough for skin renders, 1.5× faster


def camera_frame(meshes):
    """Look-at target and distance from the Face part's extent (the same for a rig and its
    reference: both take the rest pose's Face points)."""
    face = next(t for t in meshes if t.name == "Face").positions
    lo, hi = face.min(0), face.max(0)
    centre = (lo + hi) / 2.0
    return centre, float(hi[1] - lo[1])


def studio_envmap(width=128):
    """The fixed lighting: one lat-long environment (Mitsuba's envmap frame, +Y up) holding a
    soft key light upper left of the camera, a weaker fill on the right, a rim from behind
    and a dim uniform ambient. One importance-sampled emitter instead of several lights keeps
    noise low at a few spp: with separate emitters, each sample picks one light at random."""
    h = width // 2
    theta = (np.arange(h) + 0.5) / h * np.pi  # from +Y down
    phi = (np.arange(width) + 0.5) / width * 2 * np.pi
    th, ph = np.meshgrid(theta, phi, indexing="ij")
    # Mitsuba's envmap: direction = (sin θ sin φ, cos θ, −sin θ cos φ) (spherical_direction in its frame).
    d = np.stack([np.sin(th) * np.sin(ph), np.cos(th), -np.sin(th) * np.cos(ph)], -1)
    env = np.full((h, width, 3), 0.06, np.float32)
    for direction, radiance, size in [((-0.65, 0.45, 0.60), 20.0, 0.16), ((0.8, 0.1, 0.6), 3.0, 0.3),
                                      ((0.2, 0.4, -0.9), 3.0, 0.2)]:
        v = np.array(direction) / np.linalg.norm(direction)
        ang = np.arccos(np.clip(d @ v, -1, 1))
        env += (radiance * np.exp(-0.5 * (ang / size) ** 2))[..., None].astype(np.float32)
    return env


def sensor(target, height, view, res, spp, seed):
    """A perspective camera orbiting the target by the view's yaw; box reconstruction filter
    on the film, which makes renders bitwise repeatable."""
    m = init()
    yaw = math.radians(VIEWS[view])
    fov = 30.0
    dist = 0.48 * height / math.tan(math.radians(fov / 2))
    eye = [target[0] + dist * math.sin(yaw), target[1] + 0.05 * height, target[2] + dist * math.cos(yaw)]
    return {
        "type": "perspective",
        "fov": fov,
        "to_world": m.ScalarTransform4f().look_at(origin=eye, target=[float(x) for x in target], up=[0, 1, 0]),
        "sampler": {"type": "independent", "sample_count": spp, "seed": seed},
        "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"},
                 "pixel_format": "rgba"},
    }


def build_scene(meshes_bsdfs, target, height, views, res, spp, seed):
    """The fixed studio environment (studio_envmap), the meshes, and one sensor per view
    (`sensor`), in view order: the meshes and their acceleration structure are built once
    for every view (render(scene, ..., sensor=i)); each view's image is the one a scene with
    that sensor alone gives, bit for bit."""
    m = init()
    scene = {
        "type": "scene",
        "integrator": INTEGRATORS[INTEGRATOR],
        "light": {"type": "envmap", "bitmap": m.Bitmap(studio_envmap()), "scale": 1.0},
    }
    for i, view in enumerate(views):
        scene[f"sensor_{i}_{view}"] = sensor(target, height, view, res, spp, seed)
    for i, (tm, bsdf) in enumerate(meshes_bsdfs):
        scene[f"mesh_{i}_{tm.name}"] = mi_mesh(tm, bsdf)
    return m.load_dict(scene)


def render(scene, spp, seed, sensor=0):
    """Linear RGBA float32 (H, W, 4) of the scene's sensor number `sensor`."""
    m = init()
    img = m.render(scene, spp=spp, seed=seed, sensor=sensor)
    return np.array(img, dtype=np.float32)


BACKGROUND = 0.05  # linear grey the subject is composited over (the environment stays unseen)


def to_srgb(rgba):
    """Display image: linear → sRGB (IEC 61966-2-1) in [0, 1], over a fixed grey (the film's
    RGB is premultiplied by alpha, the environment hidden); alpha is the mask."""
    a = np.clip(rgba[..., 3:4], 0.0, 1.0)
    c = np.clip(rgba[..., :3] + BACKGROUND * (1.0 - a), 0.0, 1.0)
    s = np.where(c <= 0.0031308, 12.92 * c, 1.055 * np.power(c, 1 / 2.4) - 0.055)
    return s.astype(np.float32), rgba[..., 3]
