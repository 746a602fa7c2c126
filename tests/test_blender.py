"""Blender (bpy 5.0.1, its own environment and process) imports the rig as made: every
part mesh gets exactly the shape keys of the shapes that move it, each shape key matches
pxr's points, and the FACS tour imports as actions with keys."""

import json
import subprocess

import numpy as np
import pytest
from pxr import Usd, UsdGeom, UsdSkel

from conftest import BLENDER_PYTHON, CI, REPO, require_blender, skel_deformed

# Without .venv-blender: skipped, except under CI=true (scripts/test.sh makes it), where the
# fixture below fails every test.
pytestmark = pytest.mark.skipif(
    not BLENDER_PYTHON.exists() and not CI, reason="no Blender environment: run `bash scripts/python-env.sh`"
)


@pytest.fixture(autouse=True, scope="module")  # before the module-scoped import below
def _blender():
    require_blender()


def blender_import(rig, tmp_path):
    out = tmp_path / "blender.npz"
    p = subprocess.run(
        [str(BLENDER_PYTHON), str(REPO / "tests" / "blender_dump.py"), str(rig), str(out)],
        capture_output=True, text=True, timeout=600,
    )
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    data = np.load(out)
    meta = json.loads(bytes(data["__meta__"]).decode())
    return meta, data


@pytest.fixture(scope="module")
def imported(rig_usdc, tmp_path_factory):
    return blender_import(rig_usdc, tmp_path_factory.mktemp("blender"))


def test_import_finishes_with_every_part(imported, rig_usdc):
    meta, _ = imported
    assert meta["result"] == ["FINISHED"]
    stage = Usd.Stage.Open(str(rig_usdc))
    parts = [p for p in stage.GetPrimAtPath("/FaceRig").GetChildren() if p.IsA(UsdGeom.Mesh)]
    assert sorted(meta["meshes"]) == sorted(p.GetName() for p in parts)
    for p in parts:
        m = meta["meshes"][p.GetName()]
        assert m["vertices"] == len(UsdGeom.Mesh(p).GetPointsAttr().Get())
        assert m["uv_layers"] == ["st"]
        assert "ARMATURE" in m["modifiers"]
        assert m["materials"]
    assert meta["meshes"]["EyeballLeft"]["materials"] == ["Iris", "Sclera"]
    assert meta["meshes"]["Face"]["materials"] == ["Skin"]
    assert [a["bones"] for a in meta["armatures"]] == [["Root", "Head", "Eye_L", "Eye_R"]]
    assert {i["name"] for i in meta["images"]} >= {"albedo.1001.png", "albedo.1002.png"}


def test_shape_keys_are_exactly_the_shapes_that_move_each_mesh(imported, rig_usdc):
    meta, _ = imported
    stage = Usd.Stage.Open(str(rig_usdc))
    names = list(UsdSkel.Animation(stage.GetPrimAtPath("/FaceRig/Skel/Anim")).GetBlendShapesAttr().Get())
    union = set()
    for name, m in meta["meshes"].items():
        prim = stage.GetPrimAtPath(f"/FaceRig/{name}")
        expected = list(UsdSkel.BindingAPI(prim).GetBlendShapesAttr().Get() or [])
        assert m["shape_keys"] == expected, name
        union |= set(m["shape_keys"])
    assert union == set(names) and len(names) == 55


def test_each_shape_key_matches_pxr(imported, rig_usdc):
    meta, data = imported
    stage = Usd.Stage.Open(str(rig_usdc))
    names = list(UsdSkel.Animation(stage.GetPrimAtPath("/FaceRig/Skel/Anim")).GetBlendShapesAttr().Get())
    worst = 0.0
    rest = skel_deformed(stage, {})
    for name, m in meta["meshes"].items():
        path = f"/FaceRig/{name}"
        worst = max(worst, float(np.abs(data[f"{name}/rest"] - rest[path]).max()))
    for shape in names:
        pxr_points = skel_deformed(stage, {shape: 1.0})
        for name, m in meta["meshes"].items():
            if shape in m["shape_keys"]:
                diff = np.abs(data[f"{name}/key/{shape}"] - pxr_points[f"/FaceRig/{name}"]).max()
                worst = max(worst, float(diff))
    assert worst < 1e-5, f"max abs diff {worst} (mesh space, cm)"


def test_animation_imports_as_actions_with_keys(imported):
    meta, _ = imported
    actions = meta["actions"]
    for name, m in meta["meshes"].items():
        if not m["shape_keys"]:
            continue
        action = actions[m["action"]]
        curves = action["curves"]
        for key in m["shape_keys"]:
            assert curves[f'key_blocks["{key}"].value[0]'] >= 3, (name, key)
        assert action["frame_range"] == [0.0, 550.0]
    face = actions[meta["meshes"]["Face"]["action"]]["samples"]
    # Frames 5, 15, 265, 545 are the peaks of shapes 0, 1, 26 and 54 (10 frames each).
    assert face['key_blocks["browDown_L"].value'][:3] == pytest.approx([0.0, 1.0, 0.0])
    assert face['key_blocks["browDown_R"].value'][2] == pytest.approx(1.0)
    assert face['key_blocks["jawOpen"].value'][3] == pytest.approx(1.0)
    # The skeleton's eye rotations come in as an armature action.
    bone_curves = [c for a in actions.values() for c in a["curves"] if c.startswith('pose.bones["Eye_L"]')]
    assert bone_curves
