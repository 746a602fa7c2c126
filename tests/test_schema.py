"""FaceRigAPI: a codeless applied API schema (usd_schema/, made by usdGenSchema), known to
USD through PXR_PLUGINPATH_NAME (conftest sets it), applied on /FaceRig."""

import subprocess
import sys

from pxr import Usd, UsdSkel

from conftest import REPO, SCHEMA_DIR


def test_generated_files_are_up_to_date():
    p = subprocess.run(["bash", str(REPO / "scripts" / "gen-schema.sh"), "--check"], capture_output=True, text=True)
    assert p.returncode == 0, p.stdout + p.stderr


def test_registered_as_an_applied_api_schema():
    t = Usd.SchemaRegistry.GetTypeFromSchemaTypeName("FaceRigAPI")
    assert not t.isUnknown, f"FaceRigAPI not registered (PXR_PLUGINPATH_NAME={SCHEMA_DIR})"
    assert Usd.SchemaRegistry.IsAppliedAPISchema(t)
    assert not Usd.SchemaRegistry.IsMultipleApplyAPISchema(t)
    definition = Usd.SchemaRegistry().FindAppliedAPIPrimDefinition("FaceRigAPI")
    assert set(definition.GetPropertyNames()) >= {
        "faceRig:templateId", "faceRig:generator", "faceRig:generatorVersion", "faceRig:blendShapeOrder",
    }


def test_attributes_resolve_on_the_rig(rig_usdc):
    stage = Usd.Stage.Open(str(rig_usdc))
    prim = stage.GetPrimAtPath("/FaceRig")
    assert prim.HasAPI("FaceRigAPI")
    names = prim.GetPrimDefinition().GetPropertyNames()
    assert "faceRig:templateId" in names  # the schema's properties are part of the prim now
    layer = stage.GetRootLayer().customLayerData
    assert prim.GetAttribute("faceRig:templateId").Get() == layer["inputs"]["template"]
    assert prim.GetAttribute("faceRig:generator").Get() == "facerig-usd"
    assert prim.GetAttribute("faceRig:generatorVersion").Get() == layer["version"]
    assert prim.GetAttribute("faceRig:blendshapeMethod").Get() == "learned-compact"  # generate's default
    order = list(prim.GetAttribute("faceRig:blendShapeOrder").Get())
    anim = UsdSkel.Animation(stage.GetPrimAtPath("/FaceRig/Skel/Anim"))
    assert order == list(anim.GetBlendShapesAttr().Get()) and len(order) == 55
    # Authored with the schema's own type and custom = false.
    attr = prim.GetAttribute("faceRig:templateId")
    assert not attr.IsCustom() and str(attr.GetTypeName()) == "string"


def test_unknown_without_the_plugin(rig_usdc):
    code = (
        "import sys\nfrom pxr import Usd\n"
        "print(Usd.SchemaRegistry.GetTypeFromSchemaTypeName('FaceRigAPI').isUnknown)\n"
        "s = Usd.Stage.Open(sys.argv[1])\np = s.GetPrimAtPath('/FaceRig')\n"
        "print(p.GetAttribute('faceRig:templateId').Get() is not None)\n"
    )
    env = {k: v for k, v in __import__("os").environ.items() if k != "PXR_PLUGINPATH_NAME"}
    p = subprocess.run([sys.executable, "-c", code, str(rig_usdc)], capture_output=True, text=True, env=env, check=True)
    assert p.stdout.split() == ["True", "True"]  # unregistered, but the values are still there
