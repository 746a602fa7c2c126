"""Run by the Blender environment's Python (bpy 5.0.1, whose USD 25.08 has usdMtlx and
MaterialX 1.39.3 node discovery, unlike usd-core): checks a dynamic-skin rig's MaterialX
network there and prints one JSON object for test_dynamic_material.py.

    .venv-blender/bin/python tests/blender_mtlx_check.py RIG SKIN.mtlx

- every registered validator on the rig (usd-core cannot resolve ND_* shader ids);
- the same validators on a copy with one planted error (an unknown nodedef), so a clean
  result is not a validator that sees nothing;
- skin.mtlx read by usdMtlx as a USD stage, compared with the rig's inline network, node by
  node and input by input (values and connections as GetValueProducingAttributes resolves them);
- bpy's USD import of the rig: what Blender builds for the Skin material.
"""

import json
import os
import sys
import time

import bpy

# bpy bundles pxr and MaterialX in its own site-packages, which it does not put on sys.path.
sys.path.append(
    os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(os.path.dirname(bpy.__file__)))),
                 "python", "lib", "python3.11", "site-packages")
)
from pxr import Sdf, Usd, UsdShade, UsdValidation  # noqa: E402


def validate(stage):
    validators = UsdValidation.ValidationRegistry().GetOrLoadAllValidators()
    errors = UsdValidation.ValidationContext(validators).Validate(stage)
    return len(validators), [f"{e.GetName()}: {e.GetMessage()}" for e in errors]


def resolved(attr, root):
    """What an input gets: ('value', v) or ('output', node relative to root, output type)."""
    sources = UsdShade.Input(attr).GetValueProducingAttributes() if UsdShade.Input.IsInput(attr) else []
    if not sources:
        return ["value", repr(attr.Get())]
    src = sources[0]
    if UsdShade.Output.IsOutput(src):
        return ["output", str(src.GetPrim().GetPath().MakeRelativePath(root)), str(src.GetTypeName())]
    v = src.Get()
    if isinstance(v, Sdf.AssetPath):
        # usdMtlx leaves out a colour space equal to the document's (lin_rec709).
        return ["asset", os.path.normpath(v.resolvedPath), src.GetColorSpace() or "lin_rec709"]
    return ["value", repr(v)]


def network(stage, material_path):
    """Every ND_* shader under the material: id and each authored input as resolved."""
    root = Sdf.Path(material_path)
    out = {}
    for p in Usd.PrimRange(stage.GetPrimAtPath(root)):
        if not p.IsA(UsdShade.Shader):
            continue
        sid = UsdShade.Shader(p).GetIdAttr().Get() or ""
        if not sid.startswith("ND_"):
            continue
        inputs = {i.GetBaseName(): resolved(i.GetAttr(), root) for i in UsdShade.Shader(p).GetInputs()}
        # usdMtlx connects every standard_surface input to a Material input, most without a
        # value: those are the nodedef's defaults, as an input not authored at all.
        inputs = {k: v for k, v in inputs.items() if v != ["value", "None"]}
        out[str(p.GetPath().MakeRelativePath(root))] = [sid, inputs]
    return out


def main(rig, mtlx):
    report = {}
    t = time.perf_counter()
    stage = Usd.Stage.Open(rig)
    report["validators"], report["findings"] = validate(stage)
    report["validate_s"] = time.perf_counter() - t

    planted = Usd.Stage.Open(rig)
    planted.SetEditTarget(planted.GetSessionLayer())
    ng = "/FaceRig/Looks/Skin/NG_skin_dynamic"
    UsdShade.Shader(planted.GetPrimAtPath(f"{ng}/compress_weight")).GetIdAttr().Set("ND_dotproduct_vector5")
    report["planted_findings"] = validate(planted)[1]

    ours = network(stage, "/FaceRig/Looks/Skin")
    theirs = network(Usd.Stage.Open(mtlx), "/MaterialX/Materials/Skin")
    report["inline_nodes"] = len(ours)
    report["mtlx_nodes"] = len(theirs)
    # The Material's own bs_* inputs end the inline chain; usdMtlx ends it at the graph's
    # inputs (defaults 0): both resolve to the value 0.0.
    report["differences"] = [
        {"node": k, "inline": ours.get(k), "mtlx": theirs.get(k)}
        for k in sorted(set(ours) | set(theirs)) if ours.get(k) != theirs.get(k)
    ][:10]

    bpy.ops.wm.read_factory_settings(use_empty=True)
    report["import"] = sorted(bpy.ops.wm.usd_import(filepath=rig))
    report["meshes"] = {
        o.name: [k.name for k in o.data.shape_keys.key_blocks[1:]] if o.data.shape_keys else []
        for o in bpy.data.objects if o.type == "MESH"
    }
    mat = bpy.data.materials["Skin"]
    report["skin_nodes"] = sorted(n.bl_idname for n in mat.node_tree.nodes)
    report["skin_images"] = sorted(
        [n.image.name, n.image.colorspace_settings.name] for n in mat.node_tree.nodes if getattr(n, "image", None)
    )
    report["skin_links"] = sorted(
        f"{l.from_node.bl_idname}.{l.from_socket.name}->{l.to_node.bl_idname}.{l.to_socket.name}"
        for l in mat.node_tree.links
    )
    disp = [n for n in mat.node_tree.nodes if n.bl_idname == "ShaderNodeDisplacement"]
    report["displacement_scale"] = disp[0].inputs["Scale"].default_value if disp else None
    print("BLENDER_MTLX_CHECK " + json.dumps(report))


if __name__ == "__main__":
    main(sys.argv[-2], sys.argv[-1])
