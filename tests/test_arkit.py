"""An ARKit-named rig (docs/arkit.md) posed by ARKit-named weights poses as the ICT-named rig
posed by the ICT-named weights: in usd-core's UsdSkel and in Blender (through the
facerig.blender add-on). Both rigs are the dynamic fixture (rust/usd/examples/
dynamic_fixture.rs: the template rig with a dynamic skin), written with each name set."""

import json
import subprocess
import sys

import numpy as np
import pytest
from pxr import Usd, UsdSkel

from conftest import BLENDER_PYTHON, REPO, make_dynamic_rig, skel_deformed

# The installed package (scripts/python-api.sh), not the source tree: putting
# rust/python/python on this process's sys.path would shadow the wheel, whose native
# module the source tree lacks, for every test collected after this one.
from facerig import arkit  # noqa: E402

ARKIT_WEIGHTS = {"jawOpen": 0.6, "browInnerUp": 0.8, "cheekPuff": 0.5, "eyeBlinkLeft": 1.0, "mouthSmileRight": 0.7,
                 "tongueOut": 1.0}


@pytest.fixture(scope="module")
def rigs(dynamic_fixture_binary, tmp_path_factory):
    base = tmp_path_factory.mktemp("arkit")
    ict = make_dynamic_rig(dynamic_fixture_binary, base / "ict")
    ark = make_dynamic_rig(dynamic_fixture_binary, base / "arkit", "--shape-names", "arkit")
    return ict, ark


def names(rig):
    stage = Usd.Stage.Open(str(rig))
    return list(UsdSkel.Animation(stage.GetPrimAtPath("/FaceRig/Skel/Anim")).GetBlendShapesAttr().Get())


def test_the_arkit_rig_has_arkit_names(rigs):
    ict, ark = rigs
    n = names(ark)
    assert len(n) == 53 and set(n) - {"PupilDilate_L", "PupilDilate_R"} == set(arkit.ARKIT_NAMES) - {"tongueOut"}
    stage = Usd.Stage.Open(str(ark))
    root = stage.GetPrimAtPath("/FaceRig")
    assert list(root.GetAttribute("faceRig:blendShapeOrder").Get()) == n
    shapes = set(s for s in root.GetAttribute("faceRig:influenceShapes").Get() if s)
    assert "browInnerUp" in shapes and "browInnerUp_L" not in shapes
    skin = stage.GetPrimAtPath("/FaceRig/Looks/Skin")
    assert skin.GetAttribute("inputs:bs_browInnerUp") and not skin.GetAttribute("inputs:bs_browInnerUp_L")
    assert "bs_browInnerUp" in (ark.parent / "skin.mtlx").read_text()
    # The FACS tour over the 53 shapes.
    anim = UsdSkel.Animation(stage.GetPrimAtPath("/FaceRig/Skel/Anim"))
    assert len(anim.GetBlendShapeWeightsAttr().GetTimeSamples()) == 2 * 53 + 1


def test_arkit_weights_pose_the_arkit_rig_as_ict_weights_pose_the_ict_rig_in_usdskel(rigs):
    ict, ark = rigs
    on_ict = arkit.ict_weights(ARKIT_WEIGHTS, names(ict))
    assert on_ict["browInnerUp_L"] == on_ict["browInnerUp_R"] == 0.8 and "tongueOut" not in on_ict
    a = skel_deformed(Usd.Stage.Open(str(ark)), ARKIT_WEIGHTS)
    b = skel_deformed(Usd.Stage.Open(str(ict)), on_ict)
    assert a.keys() == b.keys()
    worst = max(float(np.abs(a[k] - b[k]).max()) for k in a)
    assert worst < 1e-5, worst
    moved = max(float(np.abs(b[k] - skel_deformed(Usd.Stage.Open(str(ict)), {})[k]).max()) for k in b)
    assert moved > 0.3  # cm: the pose is not the rest


def test_arkit_weights_pose_both_rigs_alike_in_blender(rigs, tmp_path):
    ict, ark = rigs
    script = tmp_path / "pose.py"
    script.write_text(f"""
import json, sys
import numpy as np
sys.path.insert(0, {str(REPO / 'rust' / 'python' / 'python')!r})
import bpy
import facerig.blender as fb
out = {{}}
for label, rig, weights in (("ict", {str(ict)!r}, json.loads(sys.argv[-2])), ("arkit", {str(ark)!r}, json.loads(sys.argv[-1]))):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    summary = fb.import_rig(rig)
    fb.set_weights(weights)
    dg = bpy.context.evaluated_depsgraph_get()
    face = bpy.data.objects["Face"].evaluated_get(dg)
    co = np.empty(len(face.data.vertices) * 3, dtype=np.float32)
    face.data.vertices.foreach_get("co", co)
    np.save({str(tmp_path)!r} + f"/{{label}}.npy", co)
    out[label] = summary["weights"]
print(json.dumps(out))
""")
    on_ict = arkit.ict_weights(ARKIT_WEIGHTS, names(ict))
    p = subprocess.run([str(BLENDER_PYTHON), str(script), json.dumps(on_ict), json.dumps(ARKIT_WEIGHTS)],
                       capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    weights = json.loads(p.stdout.strip().splitlines()[-1])
    assert "browInnerUp" in weights["arkit"] and "browInnerUp_L" in weights["ict"]
    a, b = np.load(tmp_path / "arkit.npy"), np.load(tmp_path / "ict.npy")
    assert a.shape == b.shape
    assert float(np.abs(a - b).max()) < 1e-5
