"""The generated rig opens in Pixar's USD, passes every registered validator with zero
findings, and has the layout of docs/design.md#usd-stage. The validators do not
check blendshape bookkeeping, so that is checked here."""

import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from pxr import Sdf, Usd, UsdGeom, UsdShade, UsdSkel, UsdValidation

from conftest import REPO, report

EXPECTED_PARTS = [
    "Face", "HeadNeck", "MouthSocket", "EyeSocketLeft", "EyeSocketRight", "GumsTongue", "Teeth",
    "EyeballLeft", "EyeballRight", "LacrimalFluidLeft", "LacrimalFluidRight", "EyeBlendLeft",
    "EyeBlendRight", "EyeOcclusionLeft", "EyeOcclusionRight", "EyelashesLeft", "EyelashesRight",
]


def validate(stage):
    validators = UsdValidation.ValidationRegistry().GetOrLoadAllValidators()
    assert len(validators) >= 30
    errors = UsdValidation.ValidationContext(validators).Validate(stage)
    return [f"{e.GetName()}: {e.GetMessage()}" for e in errors]


@pytest.mark.parametrize("fixture", ["rig_usdc", "rig_usda", "rig_usdz", "rig_grey"])
def test_all_validators_report_nothing(fixture, request):
    stage = Usd.Stage.Open(str(request.getfixturevalue(fixture)))
    assert validate(stage) == []


def test_validators_pass_without_the_schema_plugin(rig_usdc):
    """A DCC without our plugin still gets a clean rig (FaceRigAPI is then just unknown)."""
    code = (
        "import sys\nfrom pxr import Usd, UsdValidation\n"
        "s = Usd.Stage.Open(sys.argv[1])\n"
        "v = UsdValidation.ValidationRegistry().GetOrLoadAllValidators()\n"
        "e = UsdValidation.ValidationContext(v).Validate(s)\n"
        "print(len(e)); [print(x.GetMessage()) for x in e]\n"
    )
    env = {k: v for k, v in __import__("os").environ.items() if k != "PXR_PLUGINPATH_NAME"}
    p = subprocess.run([sys.executable, "-c", code, str(rig_usdc)], capture_output=True, text=True, env=env, check=True)
    assert p.stdout.strip() == "0", p.stdout


def test_stage_metadata(rig_usdc):
    stage = Usd.Stage.Open(str(rig_usdc))
    assert stage.GetDefaultPrim().GetPath() == Sdf.Path("/FaceRig")
    assert UsdGeom.GetStageUpAxis(stage) == "Y"
    assert UsdGeom.GetStageMetersPerUnit(stage) == 0.01
    assert stage.GetTimeCodesPerSecond() == 24
    assert stage.GetStartTimeCode() == 0
    assert stage.GetEndTimeCode() == 550  # 55 shapes × 10 frames
    data = stage.GetRootLayer().customLayerData
    assert data["generator"] == "facerig-usd"
    assert data["version"]
    inputs = data["inputs"]
    assert inputs["blendshapes"] == "learned-compact"  # generate's default (docs/blendshape-nets.md)
    assert inputs["template"].startswith("ict-facekit-facexmodel@")
    assert len(inputs["digest"]) == 64
    assert inputs["digest"] == report(rig_usdc)["inputs"]["digest"]


def test_layout(rig_usdc):
    stage = Usd.Stage.Open(str(rig_usdc))
    root = stage.GetPrimAtPath("/FaceRig")
    assert root.IsA(UsdSkel.Root)
    assert Usd.ModelAPI(root).GetKind() == "component"
    assert "FaceRigAPI" in root.GetAppliedSchemas()
    skel = UsdSkel.Skeleton(stage.GetPrimAtPath("/FaceRig/Skel"))
    assert list(skel.GetJointsAttr().Get()) == ["Root", "Root/Head", "Root/Head/Eye_L", "Root/Head/Eye_R"]
    assert UsdSkel.BindingAPI(skel).GetAnimationSourceRel().GetTargets() == [Sdf.Path("/FaceRig/Skel/Anim")]
    anim = UsdSkel.Animation(stage.GetPrimAtPath("/FaceRig/Skel/Anim"))
    names = list(anim.GetBlendShapesAttr().Get())
    assert len(names) == 55 and names[-2:] == ["PupilDilate_L", "PupilDilate_R"]
    assert list(root.GetAttribute("faceRig:blendShapeOrder").Get()) == names
    # Every prim is defined (no `over` ancestors that Traverse() would skip).
    assert all(p.IsDefined() for p in stage.TraverseAll())
    meshes = [p for p in root.GetChildren() if p.IsA(UsdGeom.Mesh)]
    assert [m.GetName() for m in meshes] == EXPECTED_PARTS
    assert stage.GetPrimAtPath("/FaceRig/Looks").IsA(UsdGeom.Scope)


def test_meshes_bindings_and_blendshapes(rig_usdc):
    stage = Usd.Stage.Open(str(rig_usdc))
    names = list(UsdSkel.Animation(stage.GetPrimAtPath("/FaceRig/Skel/Anim")).GetBlendShapesAttr().Get())
    union = set()
    total_shapes = 0
    for part in EXPECTED_PARTS:
        prim = stage.GetPrimAtPath(f"/FaceRig/{part}")
        mesh = UsdGeom.Mesh(prim)
        points = mesh.GetPointsAttr().Get()
        counts = np.array(mesh.GetFaceVertexCountsAttr().Get())
        indices = np.array(mesh.GetFaceVertexIndicesAttr().Get())
        assert counts.sum() == len(indices) and indices.max() < len(points)
        # UVs: indexed faceVarying texCoord2f primvar `st`.
        st = UsdGeom.PrimvarsAPI(prim).GetPrimvar("st")
        assert st.GetInterpolation() == UsdGeom.Tokens.faceVarying
        assert st.IsIndexed() and len(st.GetIndices()) == len(indices)
        assert st.GetTypeName() == Sdf.ValueTypeNames.TexCoord2fArray
        # Skeleton binding, rigid to one joint.
        binding = UsdSkel.BindingAPI(prim)
        assert prim.HasAPI(UsdSkel.BindingAPI)
        assert binding.GetSkeletonRel().GetTargets() == [Sdf.Path("/FaceRig/Skel")]
        ji = binding.GetJointIndicesPrimvar()
        assert ji.GetInterpolation() == "constant" and ji.GetElementSize() == 1
        expected_joint = {"EyeballLeft": 2, "EyeballRight": 3}.get(part, 1)
        assert list(ji.Get()) == [expected_joint]
        # Material: direct binding, or materialBind subsets that partition the faces.
        subsets = UsdShade.MaterialBindingAPI(prim).GetMaterialBindSubsets()
        if subsets:
            faces = np.sort(np.concatenate([np.array(s.GetIndicesAttr().Get()) for s in subsets]))
            assert np.array_equal(faces, np.arange(len(counts)))
            for s in subsets:
                assert UsdShade.MaterialBindingAPI(s.GetPrim()).ComputeBoundMaterial()[0]
        else:
            assert prim.HasAPI(UsdShade.MaterialBindingAPI)
            assert UsdShade.MaterialBindingAPI(prim).ComputeBoundMaterial()[0]
        # Blendshapes: names, targets and children agree; no empty or mismatched shape.
        mesh_names = list(binding.GetBlendShapesAttr().Get() or [])
        targets = binding.GetBlendShapeTargetsRel().GetTargets()
        assert len(mesh_names) == len(targets)
        assert [t.name for t in targets] == mesh_names
        assert mesh_names == [n for n in names if n in mesh_names]  # project order
        for t in targets:
            shape = UsdSkel.BlendShape(stage.GetPrimAtPath(t))
            assert shape.GetPrim().GetParent() == prim
            offsets = shape.GetOffsetsAttr().Get()
            pi = shape.GetPointIndicesAttr().Get()
            assert len(offsets) > 0 and len(offsets) == len(pi)
            assert np.all(np.isfinite(np.array(offsets)))
        union |= set(mesh_names)
        total_shapes += len(mesh_names)
    assert union == set(names)
    assert total_shapes == report(rig_usdc)["counts"]["blendshape_prims"]


def test_materials(rig_usdc):
    stage = Usd.Stage.Open(str(rig_usdc))
    looks = stage.GetPrimAtPath("/FaceRig/Looks")
    materials = {p.GetName(): UsdShade.Material(p) for p in looks.GetChildren()}
    for name in ["Skin", "SkinHead", "Teeth", "Sclera", "Iris", "Lashes", "GumsTongue"]:
        assert name in materials
    for name, tile in [("Skin", "1001"), ("SkinHead", "1002")]:
        surface = materials[name].ComputeSurfaceSource()[0]
        assert surface.GetIdAttr().Get() == "UsdPreviewSurface"
        src = surface.GetInput("diffuseColor").GetConnectedSources()[0][0]
        tex = UsdShade.Shader(src.source.GetPrim())
        assert tex.GetIdAttr().Get() == "UsdUVTexture"
        file = tex.GetInput("file").Get()
        assert file.path == f"./textures/albedo.{tile}.png"
        assert Path(file.resolvedPath).is_file()
        reader = UsdShade.Shader(tex.GetInput("st").GetConnectedSources()[0][0].source.GetPrim())
        assert reader.GetIdAttr().Get() == "UsdPrimvarReader_float2"
        varname = reader.GetInput("varname")
        assert varname.GetTypeName() == Sdf.ValueTypeNames.String and varname.Get() == "st"
    bound = {p: UsdShade.MaterialBindingAPI(stage.GetPrimAtPath(f"/FaceRig/{p}")).ComputeBoundMaterial()[0].GetPath().name
             for p in ["Face", "HeadNeck", "Teeth", "EyelashesLeft"]}
    assert bound == {"Face": "Skin", "HeadNeck": "SkinHead", "Teeth": "Teeth", "EyelashesLeft": "Lashes"}


def test_albedo_is_copied_and_grey_without_one(rig_usdc, rig_grey, albedo_png):
    from PIL import Image

    tex = Path(rig_usdc).parent / "textures"
    assert (tex / "albedo.1001.png").read_bytes() == Path(albedo_png).read_bytes()
    head = np.array(Image.open(tex / "albedo.1002.png"))
    face = np.array(Image.open(albedo_png)).reshape(-1, 3).mean(axis=0)
    assert np.abs(head.reshape(-1, 3).mean(axis=0) - face).max() <= 1.0  # the face tile's mean colour
    grey = Path(rig_grey).parent / "textures"
    for tile in ["1001", "1002"]:
        px = np.array(Image.open(grey / f"albedo.{tile}.png")).reshape(-1, 3)
        assert np.all(px == px[0]) and px[0][0] == px[0][1] == px[0][2]


def test_usdz_packs_the_textures(rig_usdz):
    with zipfile.ZipFile(rig_usdz) as z:
        names = z.namelist()
    assert names[0].endswith(".usdc")
    assert "textures/albedo.1001.png" in names and "textures/albedo.1002.png" in names
    stage = Usd.Stage.Open(str(rig_usdz))
    assert len([p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)]) == 17


def test_formats_hold_the_same_rig(rig_usdc, rig_usda, rig_usdz):
    stages = [Usd.Stage.Open(str(p)) for p in (rig_usdc, rig_usda, rig_usdz)]
    for path in ["/FaceRig/Face", "/FaceRig/Face/jawOpen", "/FaceRig/Teeth/jawOpen"]:
        vals = []
        for s in stages:
            prim = s.GetPrimAtPath(path)
            attr = prim.GetAttribute("points") if prim.IsA(UsdGeom.Mesh) else prim.GetAttribute("offsets")
            vals.append(np.array(attr.Get()))
        assert all(np.array_equal(vals[0], v) for v in vals[1:])  # usda floats read back bit-exact


def test_same_inputs_same_bytes(binary, tmp_path, albedo_png, rig_usdc):
    """Two processes, the same inputs: the session's rig (conftest) and one made again."""
    from conftest import _generate

    a = rig_usdc
    b = _generate(binary, tmp_path / "b", "usdc", albedo_png)
    assert a.read_bytes() == b.read_bytes()
    for tile in ["1001", "1002"]:
        assert (a.parent / f"textures/albedo.{tile}.png").read_bytes() == (b.parent / f"textures/albedo.{tile}.png").read_bytes()


def test_seams_stay_closed(rig_usdc):
    """Boundary copies carry the same offsets as their originals: in any pose, a copy
    sits exactly where the vertex it copies does."""
    from conftest import skel_deformed

    stage = Usd.Stage.Open(str(rig_usdc))
    names = list(UsdSkel.Animation(stage.GetPrimAtPath("/FaceRig/Skel/Anim")).GetBlendShapesAttr().Get())
    rng = np.random.default_rng(3)
    pts = skel_deformed(stage, dict(zip(names, rng.random(len(names)))))
    face = pts["/FaceRig/Face"]
    # Copies in other meshes: find them by their rest position among the Face's points.
    rest_face = np.array(UsdGeom.Mesh(stage.GetPrimAtPath("/FaceRig/Face")).GetPointsAttr().Get())
    matched = 0
    for part in ["HeadNeck", "MouthSocket", "EyeSocketLeft", "EyeSocketRight"]:
        rest = np.array(UsdGeom.Mesh(stage.GetPrimAtPath(f"/FaceRig/{part}")).GetPointsAttr().Get())
        for k, p in enumerate(rest):
            hit = np.flatnonzero(np.all(rest_face == p, axis=1))
            if len(hit):
                matched += 1
                assert np.array_equal(pts[f"/FaceRig/{part}"][k], face[hit[0]])
    assert matched == report(rig_usdc)["counts"]["seam_copies"] == 362
