"""Run by the Blender environment's Python (bpy 5.0.1): imports a rig with
bpy.ops.wm.usd_import and dumps what Blender made of it to an .npz for
test_blender.py, which compares it with pxr in the main environment.

    .venv-blender/bin/python tests/blender_dump.py RIG.usdc OUT.npz
"""

import json
import sys

import bpy
import numpy as np


def fcurves(action):
    """Every F-curve of an action (Blender 5 layered actions, or legacy ones)."""
    out = list(getattr(action, "fcurves", []) or [])
    for layer in getattr(action, "layers", []):
        for strip in layer.strips:
            for bag in strip.channelbags:
                out.extend(bag.fcurves)
    return out


def main(rig, out):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    result = bpy.ops.wm.usd_import(filepath=rig)
    arrays = {}
    meta = {"result": sorted(result), "meshes": {}, "actions": {}, "armatures": [], "images": []}
    for obj in bpy.data.objects:
        if obj.type == "ARMATURE":
            meta["armatures"].append({"name": obj.name, "bones": [b.name for b in obj.data.bones]})
        if obj.type != "MESH":
            continue
        mesh = obj.data
        n = len(mesh.vertices)
        co = np.empty(n * 3, dtype=np.float32)
        mesh.vertices.foreach_get("co", co)
        arrays[f"{obj.name}/rest"] = co.reshape(-1, 3)
        keys = []
        sk = mesh.shape_keys
        if sk is not None:
            for kb in sk.key_blocks[1:]:  # [0] is the basis
                data = np.empty(n * 3, dtype=np.float32)
                kb.data.foreach_get("co", data)
                arrays[f"{obj.name}/key/{kb.name}"] = data.reshape(-1, 3)
                keys.append(kb.name)
        action = sk.animation_data.action if sk is not None and sk.animation_data else None
        meta["meshes"][obj.name] = {
            "vertices": n,
            "faces": len(mesh.polygons),
            "shape_keys": keys,
            "action": action.name if action else None,
            "uv_layers": list(mesh.uv_layers.keys()),
            "materials": [m.name for m in mesh.materials if m],
            "modifiers": [m.type for m in obj.modifiers],
        }
    for action in bpy.data.actions:
        curves = fcurves(action)
        meta["actions"][action.name] = {
            "frame_range": list(action.frame_range),
            "curves": {fc.data_path + f"[{fc.array_index}]": len(fc.keyframe_points) for fc in curves},
            # Shape-key weights sampled at each shape's peak frame, for the FACS tour check.
            "samples": {
                fc.data_path: [fc.evaluate(f) for f in (0.0, 5.0, 15.0, 265.0, 545.0)]
                for fc in curves
                if fc.data_path.startswith("key_blocks")
            },
        }
    meta["images"] = [{"name": i.name, "size": list(i.size), "filepath": i.filepath} for i in bpy.data.images]
    arrays["__meta__"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    np.savez(out, **arrays)


if __name__ == "__main__":
    main(sys.argv[-2], sys.argv[-1])
