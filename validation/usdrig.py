"""Reading a facerig-usd rig with usd-core: the skin meshes' points for a weight vector
(through UsdSkel, as a renderer would), their UVs and the Skin materials' textures.

Everything here is plain NumPy out of pxr; nothing knows about Mitsuba."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
# FaceRigAPI's plugin, so its attributes resolve as schema attributes (they read without it too).
os.environ["PXR_PLUGINPATH_NAME"] = os.pathsep.join(
    p for p in [str(REPO / "usd_schema"), os.environ.get("PXR_PLUGINPATH_NAME", "")] if p
)

from pxr import Sdf, Usd, UsdGeom, UsdShade, UsdSkel, Vt  # noqa: E402

# The skin parts (docs/usd.md): Face on tile 1001 with material Skin, the others on 1002 with
# SkinHead; they take the per-tile maps (the rig's, or the database's true ones).
SKIN_PARTS = ("Face", "HeadNeck", "MouthSocket", "EyeSocketLeft", "EyeSocketRight")
# The rest of the head a user sees: eyeballs (Sclera and Iris, by GeomSubset), lashes,
# teeth, gums and tongue. The database has no maps for them, so rig and reference both
# render them with the rig's own materials (its generated eye textures); only their
# geometry differs. The films over the eye (LacrimalFluid, EyeBlend, EyeOcclusion: constant
# or soft opacity) are left out: the direct integrator does not see through a partly
# transparent surface (a `mask` BSDF renders black behind it).
OTHER_PARTS = ("EyeballLeft", "EyeballRight", "EyelashesLeft", "EyelashesRight", "Teeth", "GumsTongue")


@dataclass
class Part:
    """One USD mesh: points (cm), polygons, faceVarying UVs (values and per face-vertex
    indices) and the material it is bound to."""

    name: str
    points: np.ndarray  # (N, 3) float32
    counts: np.ndarray  # faceVertexCounts
    indices: np.ndarray  # faceVertexIndices
    uv: np.ndarray  # (K, 2) float32 primvars:st values
    uv_indices: np.ndarray  # one per face-vertex
    left_handed: bool
    material: str  # material prim path ("" when bound per GeomSubset)
    tile: int = 0  # UDIM tile of its UVs (1001, 1002); every part lies in one tile
    # Material per face where GeomSubsets bind them (the eyeballs: Sclera, Iris): a material
    # path per face; None when the whole mesh has `material`.
    face_material: np.ndarray | None = None
    # The materials of a part outside SKIN_PARTS: material path → Look.
    looks: dict = field(default_factory=dict)

    def with_points(self, points):
        return Part(self.name, np.asarray(points, np.float32), self.counts, self.indices, self.uv,
                    self.uv_indices, self.left_handed, self.material, self.tile, self.face_material, self.looks)


@dataclass
class Look:
    """A UsdPreviewSurface as the renderer takes it: diffuse colour (a texture path, sRGB, or
    linear RGB), roughness, metallic, clearcoat; and the alpha test: where the opacity
    texture's channel is below the threshold (opacityThreshold, else 0.5) nothing is there."""

    diffuse: object
    roughness: float = 0.5
    metallic: float = 0.0
    clearcoat: float = 0.0
    clearcoat_roughness: float = 0.01
    opacity: Path | None = None
    opacity_channel: int = 0
    opacity_threshold: float = 0.5


@dataclass
class SkinTextures:
    """Absolute paths of one tile's maps; None where the rig has none (see docs/validation.md:
    the SkinHead material carries only albedo)."""

    albedo: Path | None = None
    specular: Path | None = None
    displacement: Path | None = None
    displacement_scale: float = 0.1  # mm in the file → scene units (cm), from the material
    roughness: float = 0.5


@dataclass
class Rig:
    path: Path
    stage: Usd.Stage
    names: list  # blendshape order of the animation
    parts: dict = field(default_factory=dict)  # name → Part at rest
    textures: dict = field(default_factory=dict)  # tile → SkinTextures (static: the neutral maps)
    method: str = ""

    @property
    def folder(self):
        return self.path.parent


def _tile_of(uv, where):
    tiles = np.unique(np.floor(uv[:, 0]).astype(int))
    if len(tiles) != 1 or np.floor(uv[:, 1]).min() < 0 or uv[:, 1].max() > 1:
        raise ValueError(f"{where}: UVs span tiles {sorted(set(tiles))}; expected one unit tile")
    return 1001 + int(tiles[0])


def _asset_path(attr_value, layer_dir):
    if attr_value is None:
        return None
    p = attr_value.resolvedPath or attr_value.path
    p = Path(p)
    return p if p.is_absolute() else (layer_dir / p).resolve()


def _texture_inputs(material):
    """{PreviewSurface input name: (file path asset, UsdUVTexture shader)} for the material's
    UsdPreviewSurface terminal, plus its constant inputs."""
    out, consts = {}, {}
    src = material.ComputeSurfaceSource()[0]
    if not src or src.GetIdAttr().Get() != "UsdPreviewSurface":
        raise ValueError(f"{material.GetPath()}: surface terminal is not a UsdPreviewSurface")
    for inp in src.GetInputs():
        if inp.HasConnectedSource():
            info = inp.GetConnectedSources()[0][0]
            shader = UsdShade.Shader(info.source.GetPrim())
            if shader.GetIdAttr().Get() == "UsdUVTexture":
                out[inp.GetBaseName()] = shader
        elif inp.Get() is not None:
            consts[inp.GetBaseName()] = inp.Get()
    return out, consts


def open_rig(path) -> Rig:
    path = Path(path)
    if path.is_dir():
        path = next((path / f"rig.{e}" for e in ("usdc", "usda", "usdz") if (path / f"rig.{e}").exists()), path)
    stage = Usd.Stage.Open(str(path))
    if stage is None:
        raise ValueError(f"{path}: not a USD stage")
    anim = UsdSkel.Animation(stage.GetPrimAtPath("/FaceRig/Skel/Anim"))
    rig = Rig(path=path, stage=stage, names=list(anim.GetBlendShapesAttr().Get()))
    m = stage.GetPrimAtPath("/FaceRig").GetAttribute("faceRig:blendshapeMethod")
    rig.method = m.Get() if m and m.Get() else ""
    for name in SKIN_PARTS + OTHER_PARTS:
        prim = stage.GetPrimAtPath(f"/FaceRig/{name}")
        if not prim:
            raise ValueError(f"{path}: no /FaceRig/{name}")
        mesh = UsdGeom.Mesh(prim)
        st = UsdGeom.PrimvarsAPI(prim).GetPrimvar("st")
        if st.GetInterpolation() != UsdGeom.Tokens.faceVarying:
            raise ValueError(f"{prim.GetPath()}: primvars:st is {st.GetInterpolation()}, expected faceVarying")
        indices = np.array(mesh.GetFaceVertexIndicesAttr().Get(), np.int64)
        uv_idx = np.array(st.GetIndices(), np.int64) if st.IsIndexed() else np.arange(len(indices))
        mat = UsdShade.MaterialBindingAPI(prim).ComputeBoundMaterial()[0]
        part = Part(
            name=name,
            points=np.array(mesh.GetPointsAttr().Get(), np.float32),
            counts=np.array(mesh.GetFaceVertexCountsAttr().Get(), np.int64),
            indices=indices,
            uv=np.array(st.Get(), np.float32),
            uv_indices=uv_idx,
            left_handed=mesh.GetOrientationAttr().Get() == UsdGeom.Tokens.leftHanded,
            material=str(mat.GetPath()) if mat else "",
        )
        part.tile = _tile_of(part.uv, prim.GetPath())
        if name in OTHER_PARTS:
            _read_looks(part, prim, path.parent)
        rig.parts[name] = part
    rig.textures = _static_textures(rig)
    return rig


def _read_looks(part, prim, layer_dir):
    """The part's materials (the mesh's, or per face from its GeomSubsets) as Looks."""
    subsets = UsdGeom.Subset.GetAllGeomSubsets(UsdGeom.Imageable(prim))
    bound = [(s, UsdShade.MaterialBindingAPI(s.GetPrim()).ComputeBoundMaterial()[0]) for s in subsets]
    bound = [(s, m) for s, m in bound if m]
    materials = []
    if bound:
        per_face = np.full(len(part.counts), "", dtype=object)
        for s, m in bound:
            per_face[np.array(s.GetIndicesAttr().Get(), np.int64)] = str(m.GetPath())
            materials.append(m)
        if (per_face == "").any():
            raise ValueError(f"{prim.GetPath()}: {(per_face == '').sum()} faces in no material subset")
        part.face_material = per_face
    elif part.material:
        materials.append(UsdShade.Material(prim.GetStage().GetPrimAtPath(part.material)))
    else:
        raise ValueError(f"{prim.GetPath()}: no material")
    for m in materials:
        part.looks[str(m.GetPath())] = _look(m, layer_dir)


def _look(material, layer_dir):
    tex, consts = _texture_inputs(material)
    if "diffuseColor" in tex:
        diffuse = _asset_path(tex["diffuseColor"].GetInput("file").Get(), layer_dir)
    else:
        diffuse = tuple(float(x) for x in consts.get("diffuseColor", (0.18, 0.18, 0.18)))
    look = Look(diffuse, roughness=float(consts.get("roughness", 0.5)), metallic=float(consts.get("metallic", 0.0)),
                clearcoat=float(consts.get("clearcoat", 0.0)),
                clearcoat_roughness=float(consts.get("clearcoatRoughness", 0.01)))
    if "opacity" in tex:
        sh = tex["opacity"]
        look.opacity = _asset_path(sh.GetInput("file").Get(), layer_dir)
        src = material.ComputeSurfaceSource()[0].GetInput("opacity").GetConnectedSources()[0][0]
        look.opacity_channel = {"r": 0, "g": 1, "b": 2, "a": 3}[str(src.sourceName)]
        look.opacity_threshold = float(consts.get("opacityThreshold", 0.0)) or 0.5
    return look


def _static_textures(rig):
    """The neutral maps per tile, read from the material each tile's parts are bound to:
    albedo (diffuseColor) and displacement from the UsdPreviewSurface; the specular map from
    FaceRigAPI's faceRig:neutralMaps (the PreviewSurface has no specular map; the dynamic
    MaterialX network has)."""
    layer_dir = rig.path.parent
    out = {}
    for part in rig.parts.values():
        if part.tile in out or part.name not in SKIN_PARTS:
            continue
        mat = UsdShade.Material(rig.stage.GetPrimAtPath(part.material))
        tex, consts = _texture_inputs(mat)
        t = SkinTextures(roughness=float(consts.get("roughness", 0.5)))
        if "diffuseColor" in tex:
            t.albedo = _asset_path(tex["diffuseColor"].GetInput("file").Get(), layer_dir)
        if "displacement" in tex:
            sh = tex["displacement"]
            t.displacement = _asset_path(sh.GetInput("file").Get(), layer_dir)
            scale = sh.GetInput("scale").Get() if sh.GetInput("scale") else None
            if scale is not None:
                t.displacement_scale = float(scale[0])
        out[part.tile] = t
    root = rig.stage.GetPrimAtPath("/FaceRig")
    maps = root.GetAttribute("faceRig:dynamicMaps")
    neutral = root.GetAttribute("faceRig:neutralMaps")
    if maps and maps.Get() and neutral and neutral.Get():
        for kind, asset in zip(maps.Get(), neutral.Get()):
            p = _asset_path(asset, layer_dir)
            tile = int(p.name.split(".")[-2])
            t = out.setdefault(tile, SkinTextures())
            if kind == "specular" and t.specular is None:
                t.specular = p
    return out


def weight_vector(rig, weights):
    """A {name: weight} map or a list in the rig's order → float32 array in the rig's order."""
    if isinstance(weights, dict):
        unknown = set(weights) - set(rig.names)
        if unknown:
            raise ValueError(f"{rig.path}: unknown blendshapes {sorted(unknown)}")
        return np.array([float(weights.get(n, 0.0)) for n in rig.names], np.float32)
    w = np.asarray(weights, np.float32)
    if w.shape != (len(rig.names),):
        raise ValueError(f"{rig.path}: {w.shape[0]} weights for {len(rig.names)} blendshapes")
    return w


def posed_parts(rig, weights):
    """Each skin part's points for a weight vector, as UsdSkel computes them: the blendshapes
    (BlendShapeQuery, weights remapped to the mesh's own order), then linear skinning with
    the skeleton's transforms at frame 0 (the FACS tour's rest pose: no gaze)."""
    w = Vt.FloatArray([float(x) for x in weight_vector(rig, weights)])
    root = UsdSkel.Root(rig.stage.GetPrimAtPath("/FaceRig"))
    cache = UsdSkel.Cache()
    cache.Populate(root, Usd.PrimDefaultPredicate)
    wanted = {f"/FaceRig/{n}": n for n in rig.parts}
    out = {}
    for binding in cache.ComputeSkelBindings(root, Usd.PrimDefaultPredicate):
        skel_query = cache.GetSkelQuery(binding.GetSkeleton())
        xforms = skel_query.ComputeSkinningTransforms(0.0)
        for sq in binding.GetSkinningTargets():
            path = str(sq.GetPrim().GetPath())
            if path not in wanted:
                continue
            prim = sq.GetPrim()
            points = Vt.Vec3fArray(UsdGeom.Mesh(prim).GetPointsAttr().Get())
            if sq.HasBlendShapes():
                bsq = UsdSkel.BlendShapeQuery(UsdSkel.BindingAPI(prim))
                wm = sq.GetBlendShapeMapper().Remap(w)
                sub_w, bs_idx, sub_idx = bsq.ComputeSubShapeWeights(wm)
                if not bsq.ComputeDeformedPoints(sub_w, bs_idx, sub_idx, bsq.ComputeBlendShapePointIndices(),
                                                 bsq.ComputeSubShapePointOffsets(), points):
                    raise RuntimeError(f"{path}: ComputeDeformedPoints failed")
            if not sq.ComputeSkinnedPoints(xforms, points, 0.0):
                raise RuntimeError(f"{path}: ComputeSkinnedPoints failed")
            out[wanted[path]] = rig.parts[wanted[path]].with_points(np.array(points, np.float32))
    missing = set(rig.parts) - set(out)
    if missing:
        raise ValueError(f"{rig.path}: skin parts without a skeleton binding: {sorted(missing)}")
    return out


def dynamic_set(rig):
    """textures/dynamic.json of a rig made with --dynamic-textures, or None."""
    p = rig.folder / "textures" / "dynamic.json"
    return json.loads(p.read_text()) if p.exists() else None
