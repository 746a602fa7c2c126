"""The dynamic (wrinkle) skin material (docs/dynamic-material.md): one Material with the
neutral UsdPreviewSurface and the MaterialX runtime blend, and skin.mtlx, the same network
as a MaterialX document. Each check runs on two rigs: `generate --dynamic-textures` on a
baked synthetic subject (53 face shapes in 27 influence textures) and
rust/usd/examples/dynamic_fixture.rs (all 55 shapes in 28; also the options generate lacks)."""

import json
import os
import re
import subprocess
import time
import zipfile
from collections import Counter
from pathlib import Path

import MaterialX as mx
import numpy as np
import pytest
from pxr import Sdf, Usd, UsdShade, UsdSkel, UsdValidation

from conftest import BLENDER_PYTHON, REPO, make_dynamic_rig, require_blender

SKIN = "/FaceRig/Looks/Skin"
GRAPH = "NG_skin_dynamic"
MAPS = ["albedo", "specular", "displacement"]


def mtlx_library():
    lib = mx.createDocument()
    mx.loadLibraries(mx.getDefaultDataLibraryFolders(), mx.getDefaultDataSearchPath(), lib)
    return lib


@pytest.fixture(scope="module")
def lib():
    return mtlx_library()


def read_mtlx(text, lib):
    doc = mx.createDocument()
    mx.readFromXmlString(doc, text)
    doc.importLibrary(lib)
    return doc


@pytest.fixture(scope="module", params=["generate", "example"])
def rig(request):
    return request.getfixturevalue("generated_dynamic_rig" if request.param == "generate" else "dynamic_rig")


@pytest.fixture(scope="module")
def mtlx_text(rig):
    return (rig.parent / "skin.mtlx").read_text()


@pytest.fixture(scope="module")
def stage(rig):
    return Usd.Stage.Open(str(rig))


def node_count(shapes, textures):
    """rust/usd/src/skin.rs node_count: a convert per weight, 4 per influence texture
    (image, combine2, multiply, add; no add for the first), texcoord, 2 dot products, 9 per map."""
    return shapes + 4 * textures - 1 + 1 + 2 + 9 * 3


def node_count_of(stage):
    f = facerig(stage)
    return node_count(len([s for s in f["shapes"] if s]), len(f["influence"]))


def facerig(stage):
    p = stage.GetPrimAtPath("/FaceRig")
    get = lambda n: p.GetAttribute(f"faceRig:{n}").Get()  # noqa: E731
    return {
        "maps": list(get("dynamicMaps")),
        "neutral": [os.path.normpath(a.path) for a in get("neutralMaps")],
        "compress": [os.path.normpath(a.path) for a in get("compressMaps")],
        "stretch": [os.path.normpath(a.path) for a in get("stretchMaps")],
        "influence": [os.path.normpath(a.path) for a in get("influenceMaps")],
        "shapes": list(get("influenceShapes")),
    }


# --- MaterialX document ------------------------------------------------------------------


def test_mtlx_validates_with_the_standard_libraries(mtlx_text, lib):
    t = time.perf_counter()
    ok, message = read_mtlx(mtlx_text, mtlx_library()).validate()
    elapsed = time.perf_counter() - t
    assert ok, message
    assert elapsed < 5, elapsed  # measured 0.16 s (load libraries + read + validate)


@pytest.mark.parametrize(
    "old, new, reason",
    [
        ('interfacename="bs_jawOpen"', 'interfacename="bs_nope"', "Interface name not found"),
        ('name="specular_partial" type="float" nodedef="ND_add_float"', 'name="specular_partial" type="float" nodedef="ND_add_color3"',
         "doesn't match declaration"),
        ('nodename="albedo_compress_term"', 'nodename="specular_compress_term"', "Mismatched types"),
    ],
)
def test_a_planted_error_fails_validation(mtlx_text, lib, old, new, reason):
    assert mtlx_text.count(old) >= 1, old
    ok, message = read_mtlx(mtlx_text.replace(old, new, 1), lib).validate()
    assert not ok and reason in message, message


def test_mtlx_network_shape(mtlx_text, lib, stage, rig):
    doc = read_mtlx(mtlx_text, lib)
    ng = doc.getNodeGraph(GRAPH)
    f = facerig(stage)
    shapes = [s for s in f["shapes"] if s]
    textures = len(f["influence"])
    assert (len(shapes), textures) in [(55, 28), (53, 27)]  # example, generate
    assert sorted(i.getName() for i in ng.getInputs()) == sorted(f"bs_{s}" for s in shapes)
    assert all(i.getType() == "float" and i.getValue() == 0.0 for i in ng.getInputs())
    nodes = ng.getNodes()
    assert len(nodes) == node_count(len(shapes), textures) in (196, 190)  # 3.6 per shape
    images = [n for n in nodes if n.getCategory() == "image"]
    assert len(images) == textures + 9  # samplers
    for n in images:
        f_in = n.getInput("file")
        srgb = os.path.basename(f_in.getValueString()).startswith("albedo")
        assert f_in.getColorSpace() == ("srgb_texture" if srgb else "lin_rec709"), f_in.getValueString()
        assert (rig.parent / f_in.getValueString()).is_file()  # relative to skin.mtlx
    mat = doc.getNode("Skin")
    assert mat.getCategory() == "surfacematerial"
    assert mat.getInput("surfaceshader").getNodeName() == "SR_skin"
    assert mat.getInput("displacementshader").getNodeName() == "DS_skin"
    assert doc.getNode("DS_skin").getInputValue("scale") == pytest.approx(0.1)  # mm → cm


# --- the numbers: the graph computes the runtime blend -----------------------------------


def parse(value, type_):
    if type_ in ("float",):
        return np.array([float(value)])
    if type_ in ("integer",):
        return np.array([int(value)])
    return np.array([float(x) for x in value.split(",")])


def evaluate_graph(doc, images, weights):
    """Walks the MaterialX nodegraph with NumPy: images[file] is (N, channels) linear values,
    weights[name] a float; returns each graph output as (N, channels)."""
    ng = doc.getNodeGraph(GRAPH)
    interface = {i.getName(): i for i in ng.getInputs()}
    memo = {}

    def value(inp):
        if inp.getNodeName():
            return node(inp.getNodeName())
        if inp.getInterfaceName():
            name = inp.getInterfaceName()
            assert name in interface
            return np.array([weights[name]])
        return parse(inp.getValueString(), inp.getType())

    def node(name):
        if name in memo:
            return memo[name]
        n = ng.getNode(name)
        cat = n.getCategory()
        ins = {i.getName(): i for i in n.getInputs()}
        if cat == "texcoord":
            out = None
        elif cat == "image":
            f = ins["file"]
            out = images[(os.path.normpath(f.getValueString()), f.getColorSpace())]
        elif cat == "convert":
            assert n.getNodeDefString() == "ND_convert_float_vector2"
            out = np.concatenate([value(ins["in"])] * 2)  # float → vector2 replicates
        elif cat == "combine2":
            out = np.concatenate([value(ins["in1"]), value(ins["in2"])])
        elif cat in ("multiply", "add", "subtract", "dotproduct"):
            a, b = value(ins["in1"]), value(ins["in2"])
            if cat == "multiply":
                out = a * b  # vector × vector, and color3 × float (…FA) broadcasting
            elif cat == "add":
                out = a + b
            elif cat == "subtract":
                out = a - b
            else:
                out = (a * b).sum(axis=-1, keepdims=True)
        else:
            raise AssertionError(f"no evaluator for {cat} ({n.getNodeDefString()})")
        memo[name] = out
        return out

    return {o.getName(): node(o.getNodeName()) for o in ng.getOutputs()}


def test_graph_math_equals_the_formula(mtlx_text, lib, stage):
    doc = read_mtlx(mtlx_text, lib)
    f = facerig(stage)
    rng = np.random.default_rng(5)
    n = 64  # texels
    channels = {"albedo": 3, "specular": 1, "displacement": 1}
    images, arrays = {}, {}
    for k, kind in enumerate(f["maps"]):
        space = "srgb_texture" if kind == "albedo" else "lin_rec709"
        for role in ("neutral", "compress", "stretch"):
            a = rng.uniform(0, 1, (n, channels[kind]))
            images[(f[role][k], space)] = a
            arrays[(kind, role)] = a
    infl = {}
    for file in f["influence"]:
        infl[file] = rng.uniform(0, 1, (n, 4))
        images[(file, "lin_rec709")] = infl[file]
    shapes = [s for s in f["shapes"] if s]
    alpha = {s: float(w) for s, w in zip(shapes, rng.uniform(0, 1, len(shapes)))}
    got = evaluate_graph(doc, images, {f"bs_{s}": w for s, w in alpha.items()})

    for kind in MAPS:
        tn, tc, ts = (arrays[(kind, r)] for r in ("neutral", "compress", "stretch"))
        # T = T_N + Σ_i α_i [Ic_i (T_C − T_N) + Is_i (T_S − T_N)], term by term over shapes;
        # the channel pairs come from FaceRigAPI (influenceShapes[2k], [2k+1] → RG, BA of map k).
        want = tn.copy()
        for j, shape in enumerate(f["shapes"]):
            if not shape:
                continue
            m = infl[f["influence"][j // 2]]
            ic, is_ = m[:, 2 * (j % 2) : 2 * (j % 2) + 1], m[:, 2 * (j % 2) + 1 : 2 * (j % 2) + 2]
            want += alpha[shape] * (ic * (tc - tn) + is_ * (ts - tn))
        assert got[kind].shape == want.shape
        np.testing.assert_allclose(got[kind], want, rtol=0, atol=1e-12)
        assert np.abs(want - tn).max() > 0.1  # the weights matter
    zero = evaluate_graph(doc, images, {f"bs_{s}": 0.0 for s in shapes})
    for kind in MAPS:
        assert np.array_equal(zero[kind], arrays[(kind, "neutral")])


# --- shader generation: the weights are uniforms named by their interface path ------------


def test_glsl_and_osl_generate_with_weights_as_uniforms(mtlx_text, lib, stage):
    import MaterialX.PyMaterialXGenGlsl as glsl
    import MaterialX.PyMaterialXGenOsl as osl
    import MaterialX.PyMaterialXGenShader as gen

    doc = read_mtlx(mtlx_text, lib)
    names = {f"{GRAPH}/{i.getName()}" for i in doc.getNodeGraph(GRAPH).getInputs()}
    textures = len(facerig(stage)["influence"])
    for generator in (glsl.GlslShaderGenerator.create(), osl.OslShaderGenerator.create()):
        ctx = gen.GenContext(generator)
        ctx.registerSourceCodeSearchPath(mx.getDefaultDataSearchPath())
        shader = generator.generate("Skin", doc.getNode("Skin"), ctx)
        pixel = shader.getStage("pixel")
        paths = Counter()
        for block in pixel.getUniformBlocks().values():
            for i in range(block.size()):
                if "/bs_" in block[i].getPath():
                    paths[block[i].getPath()] += 1
                    assert block[i].getType().getName() == "float"
        assert set(paths) == names, generator.getTarget()
        # One uniform per weight (its weight_<shape> convert node is its only reader), and
        # in GLSL its variable is named after the shape.
        assert set(paths.values()) == {1}, generator.getTarget()
        if generator.getTarget() == "genglsl":
            variables = {block[i].getVariable(): block[i].getPath() for block in pixel.getUniformBlocks().values()
                         for i in range(block.size()) if "/bs_" in block[i].getPath()}
            assert variables == {f"weight_{p.split('/bs_')[1]}_in": p for p in names}
            samplers = re.findall(r"uniform sampler2D (\w+)", pixel.getSourceCode())
            # The material's textures, plus the generator's two environment maps.
            assert len([s for s in samplers if s.endswith("_file")]) == textures + 9
            assert sorted(s for s in samplers if not s.endswith("_file")) == ["u_envIrradiance", "u_envRadiance"]


# --- the USD Material ----------------------------------------------------------------------


def test_material_has_both_terminals(stage):
    mat = UsdShade.Material(stage.GetPrimAtPath(SKIN))
    preview = mat.ComputeSurfaceSource()[0]
    assert preview.GetIdAttr().Get() == "UsdPreviewSurface"
    surface = mat.ComputeSurfaceSource("mtlx")[0]
    assert surface.GetPath() == Sdf.Path(f"{SKIN}/SR_skin")
    assert surface.GetIdAttr().Get() == "ND_standard_surface_surfaceshader"
    disp = mat.ComputeDisplacementSource("mtlx")[0]
    assert disp.GetIdAttr().Get() == "ND_displacement_float"
    assert disp.GetInput("scale").Get() == pytest.approx(0.1)
    # The neutral maps on the PreviewSurface: albedo (sRGB) and displacement (raw, mm → cm).
    assert preview.GetInput("diffuseColor").GetConnectedSources()[0][0].source.GetPath() == Sdf.Path(f"{SKIN}/Albedo")
    d = UsdShade.Shader(stage.GetPrimAtPath(f"{SKIN}/Displacement"))
    assert d.GetInput("file").Get().path == "./textures/displacement.1001.exr"
    assert d.GetInput("sourceColorSpace").Get() == "raw"
    assert tuple(d.GetInput("scale").Get()) == pytest.approx((0.1,) * 4)
    assert mat.ComputeDisplacementSource()[0].GetPath() == preview.GetPath()
    # Every other material keeps only the PreviewSurface.
    for m in stage.GetPrimAtPath("/FaceRig/Looks").GetChildren():
        if m.GetName() != "Skin":
            assert not m.HasAttribute("outputs:mtlx:surface"), m.GetPath()
            assert not UsdShade.Material(m).GetDisplacementOutput().HasConnectedSource(), m.GetPath()


def test_weight_inputs_are_present_and_connected(stage):
    mat = UsdShade.Material(stage.GetPrimAtPath(SKIN))
    anim = UsdSkel.Animation(stage.GetPrimAtPath("/FaceRig/Skel/Anim"))
    names = list(anim.GetBlendShapesAttr().Get())
    inputs = {i.GetBaseName(): i for i in mat.GetInputs()}
    shapes = [s for s in facerig(stage)["shapes"] if s]
    assert sorted(inputs) == sorted(f"bs_{n}" for n in shapes)
    assert set(shapes) <= set(names) and len(shapes) >= 53  # generate leaves out the pupils
    for name, i in inputs.items():
        assert str(i.GetTypeName()) == "float" and i.Get() == 0.0
        assert not i.GetAttr().GetTimeSamples()  # not animated by default
    ng = UsdShade.NodeGraph(stage.GetPrimAtPath(f"{SKIN}/{GRAPH}"))
    for i in ng.GetInputs():
        src = i.GetConnectedSources()[0][0]
        assert src.source.GetPath() == Sdf.Path(SKIN) and src.sourceName == i.GetBaseName()
    # Each weight reaches the node that reads it: weight_<shape>.inputs:in resolves to the
    # Material's bs_<shape>, and each combine2 pair to a weight node or to zero.
    used = Counter()
    for p in Usd.PrimRange(ng.GetPrim()):
        sh = UsdShade.Shader(p)
        if not p.IsA(UsdShade.Shader):
            continue
        sid = sh.GetIdAttr().Get()
        if sid == "ND_convert_float_vector2":
            attrs = sh.GetInput("in").GetValueProducingAttributes()
            assert len(attrs) == 1 and attrs[0].GetPrim().GetPath() == Sdf.Path(SKIN)
            assert attrs[0].GetName() == f"inputs:bs_{p.GetName().removeprefix('weight_')}"
            used[attrs[0].GetName()] += 1
        elif sid == "ND_combine2_vector4VV":
            for i in sh.GetInputs():
                (a,) = i.GetValueProducingAttributes()
                if a.GetPrim() == p:
                    assert tuple(a.Get()) == (0.0, 0.0)  # an unused BA pair
                else:
                    assert a.GetPrim().GetName().startswith("weight_") and a.GetBaseName() == "out"
    assert used == Counter({i.GetFullName(): 1 for i in inputs.values()})


def test_every_connection_resolves(stage):
    n = 0
    for p in Usd.PrimRange(stage.GetPrimAtPath(SKIN)):
        for a in p.GetAttributes():
            for target in a.GetConnections():
                n += 1
                assert stage.GetAttributeAtPath(target).IsValid(), f"{a.GetPath()} → {target}"
    assert n > 300


def test_facerig_api_names_the_dynamic_assets(stage, rig):
    root = stage.GetPrimAtPath("/FaceRig")
    definition = Usd.SchemaRegistry().FindAppliedAPIPrimDefinition("FaceRigAPI")
    for prop in ("dynamicMaps", "neutralMaps", "compressMaps", "stretchMaps", "influenceMaps", "influenceShapes",
                 "dynamicMaterial"):
        assert f"faceRig:{prop}" in definition.GetPropertyNames(), prop
        assert not root.GetProperty(f"faceRig:{prop}").IsCustom()
    f = facerig(stage)
    assert f["maps"] == MAPS
    assert f["neutral"][0] == "textures/albedo.1001.png"
    assert len(f["shapes"]) == 2 * len(f["influence"])
    assert f["influence"][0] == "textures/influence_00.1001.png"
    names = list(UsdSkel.Animation(stage.GetPrimAtPath("/FaceRig/Skel/Anim")).GetBlendShapesAttr().Get())
    # Project order; an odd count leaves the last BA pair empty.
    shapes = [s for s in f["shapes"] if s]
    assert shapes == [n for n in names if n in shapes]
    assert f["shapes"][-1] == ("" if len(shapes) % 2 else shapes[-1])
    for kind in ("neutral", "compress", "stretch", "influence"):
        for file in f[kind]:
            assert (rig.parent / file).is_file(), file
    attr = root.GetAttribute("faceRig:influenceMaps")
    assert all(a.resolvedPath for a in attr.Get())
    assert root.GetRelationship("faceRig:dynamicMaterial").GetTargets() == [Sdf.Path(SKIN)]


def test_usd_core_validators_report_only_the_mtlx_shader_ids(stage):
    """usd-core has no MaterialX node discovery, so ShaderSdrCompliance cannot find the
    ND_* ids: exactly one MissingShaderIdInRegistry per inline MaterialX prim, nothing else.
    Under a MaterialX-aware USD (Blender's) the same rig has none (test_blender_usd_*)."""
    validators = UsdValidation.ValidationRegistry().GetOrLoadAllValidators()
    errors = UsdValidation.ValidationContext(validators).Validate(stage)
    nd = [p for p in Usd.PrimRange(stage.GetPrimAtPath(SKIN))
          if p.IsA(UsdShade.Shader) and UsdShade.Shader(p).GetIdAttr().Get().startswith("ND_")]
    assert len(nd) == node_count_of(stage) + 2  # + standard_surface, displacement
    assert Counter(e.GetName() for e in errors) == {"MissingShaderIdInRegistry": len(nd)}
    flagged = sorted(re.search(r"shader prim <([^>]+)>", e.GetMessage()).group(1) for e in errors)
    assert flagged == sorted(str(p.GetPath()) for p in nd)


def test_animated_weights_follow_the_skel_animation(dynamic_fixture_binary, tmp_path):
    rig = make_dynamic_rig(dynamic_fixture_binary, tmp_path / "anim", "--shapes", "3", "--animate-weights")
    stage = Usd.Stage.Open(str(rig))
    anim = UsdSkel.Animation(stage.GetPrimAtPath("/FaceRig/Skel/Anim"))
    names = list(anim.GetBlendShapesAttr().Get())
    weights = anim.GetBlendShapeWeightsAttr()
    times = weights.GetTimeSamples()
    mat = UsdShade.Material(stage.GetPrimAtPath(SKIN))
    inputs = {i.GetBaseName(): i for i in mat.GetInputs()}
    assert sorted(inputs) == sorted(f"bs_{n}" for n in names[:3])
    for k, name in enumerate(names[:3]):
        attr = inputs[f"bs_{name}"].GetAttr()
        assert attr.GetTimeSamples() == times
        for t in times:
            assert attr.Get(t) == weights.Get(t)[k]
        # The ramp of shape k peaks at frame 10k + 5 (the FACS tour).
        assert attr.Get(10 * k + 5) == 1.0 and attr.Get(10 * k + 15) == 0.0
    # The value a renderer reads through the graph is the animated one.
    weight = UsdShade.Shader(stage.GetPrimAtPath(f"{SKIN}/{GRAPH}/weight_{names[0]}"))
    src = weight.GetInput("in").GetValueProducingAttributes()[0]
    assert src.Get(5) == 1.0 and src.Get(0) == 0.0


def test_usdz_packs_every_dynamic_texture(dynamic_fixture_binary, tmp_path):
    rig = make_dynamic_rig(dynamic_fixture_binary, tmp_path / "z", "--format", "usdz", "--shapes", "5")
    names = set(zipfile.ZipFile(rig).namelist())
    f = facerig(Usd.Stage.Open(str(rig)))
    for kind in ("neutral", "compress", "stretch", "influence"):
        assert set(f[kind]) <= names, kind
    stage = Usd.Stage.Open(str(rig))
    errors = UsdValidation.ValidationContext(UsdValidation.ValidationRegistry().GetOrLoadAllValidators()).Validate(stage)
    assert {e.GetName() for e in errors} == {"MissingShaderIdInRegistry"}


def test_fixture_is_deterministic(dynamic_fixture_binary, tmp_path, dynamic_rig):
    rig = make_dynamic_rig(dynamic_fixture_binary, tmp_path / "again")
    assert rig.read_bytes() == dynamic_rig.read_bytes()
    assert (rig.parent / "skin.mtlx").read_bytes() == (dynamic_rig.parent / "skin.mtlx").read_bytes()


# --- Blender's USD (usdMtlx) and Blender's import ------------------------------------------


@pytest.fixture(scope="module")
def blender_check(rig):
    require_blender()  # a skip without .venv-blender, a failure under CI=true
    p = subprocess.run(
        [str(BLENDER_PYTHON), str(REPO / "tests" / "blender_mtlx_check.py"), str(rig), str(rig.parent / "skin.mtlx")],
        capture_output=True, text=True, timeout=600,
    )
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    line = next(l for l in p.stdout.splitlines() if l.startswith("BLENDER_MTLX_CHECK "))
    return json.loads(line.split(" ", 1)[1])


def test_blender_usd_validators_report_nothing(blender_check):
    assert blender_check["validators"] >= 20
    assert blender_check["findings"] == []
    # …and they are live: an unknown nodedef is reported.
    assert len(blender_check["planted_findings"]) == 1
    assert "ND_dotproduct_vector5" in blender_check["planted_findings"][0]


def test_usdmtlx_reads_skin_mtlx_as_the_inline_network(blender_check, stage):
    assert blender_check["inline_nodes"] == blender_check["mtlx_nodes"] == node_count_of(stage) + 2
    assert blender_check["differences"] == []


def test_blender_imports_the_neutral_preview_surface(blender_check, stage):
    assert blender_check["import"] == ["FINISHED"]
    # The rest of the import is as without a dynamic skin: every mesh, each with its shapes.
    meshes = {p.GetName(): list(UsdSkel.BindingAPI(p).GetBlendShapesAttr().Get() or [])
              for p in stage.GetPrimAtPath("/FaceRig").GetChildren() if p.GetTypeName() == "Mesh"}
    assert blender_check["meshes"] == meshes and len(meshes) == 17
    assert blender_check["skin_images"] == [["albedo.1001.png", "sRGB"], ["displacement.1001.exr", "Non-Color"]]
    assert "ShaderNodeTexImage.Color->ShaderNodeBsdfPrincipled.Base Color" in blender_check["skin_links"]
    assert "ShaderNodeDisplacement.Displacement->ShaderNodeOutputMaterial.Displacement" in blender_check["skin_links"]
    assert blender_check["displacement_scale"] == pytest.approx(0.1)
    # Nothing of the MaterialX network comes in (no influence or compress/stretch images).
    assert len(blender_check["skin_nodes"]) == 8


# --- generate ------------------------------------------------------------------------------


def test_generate_writes_and_reports_skin_mtlx(generated_dynamic_rig, rig_usdc):
    files = json.loads((generated_dynamic_rig.parent / "report.json").read_text())["files_bytes"]
    assert files["skin.mtlx"] == (generated_dynamic_rig.parent / "skin.mtlx").stat().st_size > 10_000
    # No dynamic skin: no MaterialX document and no MaterialX terminal.
    assert not (rig_usdc.parent / "skin.mtlx").exists()
    stage = Usd.Stage.Open(str(rig_usdc))
    assert not stage.GetPrimAtPath(SKIN).HasAttribute("outputs:mtlx:surface")
    assert not stage.GetPrimAtPath("/FaceRig").GetAttribute("faceRig:influenceMaps").HasAuthoredValue()
