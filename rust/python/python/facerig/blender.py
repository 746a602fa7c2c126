"""facerig's Blender add-on: the rig's dynamic (wrinkle) skin in Blender's shader nodes.

Blender's USD import reads a rig's UsdPreviewSurface terminal only: the skin gets the
neutral albedo and displacement, and the compress/stretch maps and their ``bs_<shape>``
weights (the MaterialX terminal, docs/dynamic-material.md) do nothing. After the import,
this module builds the same blend in the Skin material's node tree,

    T = T_N + c (T_C - T_N) + s (T_S - T_N),    c = sum_i a_i Ic_i,   s = sum_i a_i Is_i

for the albedo (Base Color), the specular intensity (Specular IOR Level, 0.5 x the map: the
standard_surface specular weight 1 is Principled's 0.5) and the displacement (the imported
Displacement node), with one Value node ``bs_<shape>`` per weight driven by the Face mesh's
shape key of that name, so the wrinkle maps follow the shape keys (animation, sliders,
drivers of the user's own) exactly as the MaterialX network follows ``bs_<shape>``.

Run it inside Blender's Python (Blender >= 4.2, or the ``bpy`` wheel):

    python -m facerig.blender RIG.usdc [--out scene.blend] [--weights W.json]
    blender --background --python-expr "import facerig.blender as b; b.main(['RIG.usdc', '--out', 'x.blend'])"

``--weights`` poses the rig (ICT or ARKit names, facerig.arkit): the shape keys are set and
their imported animation removed. As an add-on (Preferences > Add-ons > Install from disk
with this file), File > Import > "facerig rig (USD + dynamic skin)" does the same import.
Pure Python: it needs Blender's bundled ``pxr`` but not facerig's native module.
"""

import argparse
import json
import os
import sys

import bpy

bl_info = {
    "name": "facerig: rig import with the dynamic skin",
    "author": "facerig-usd",
    "version": (0, 1, 0),
    "blender": (4, 2, 0),
    "location": "File > Import > facerig rig (USD + dynamic skin)",
    "description": "Imports a facerig-usd rig and drives its wrinkle maps by the shape keys",
    "category": "Import-Export",
}


def _pxr():
    """Blender's bundled pxr (its site-packages is not on sys.path in the bpy module)."""
    try:
        from pxr import Usd  # noqa: F401
    except ImportError:
        base = os.path.dirname(os.path.dirname(os.path.dirname(os.path.dirname(bpy.__file__))))
        for sub in ("python/lib/python3.11/site-packages",):
            path = os.path.join(base, sub)
            if os.path.isdir(path) and path not in sys.path:
                sys.path.append(path)
    from pxr import Usd

    return Usd


def read_dynamic_skin(rig_path):
    """FaceRigAPI's dynamic-skin description of a rig, or None when it has none:
    {material, maps: {albedo|specular|displacement: (neutral, compress, stretch)},
    influence: [(file, (shape_rg, shape_ba))]}, files as absolute paths."""
    Usd = _pxr()
    stage = Usd.Stage.Open(str(rig_path))
    root = stage.GetPrimAtPath("/FaceRig")
    kinds = root.GetAttribute("faceRig:dynamicMaps")
    if not kinds or not kinds.HasAuthoredValue():
        return None
    folder = os.path.dirname(os.path.abspath(str(rig_path)))

    def files(name):
        return [os.path.normpath(os.path.join(folder, a.path)) for a in root.GetAttribute(name).Get()]

    neutral, compress, stretch = files("faceRig:neutralMaps"), files("faceRig:compressMaps"), files("faceRig:stretchMaps")
    shapes = [s or None for s in root.GetAttribute("faceRig:influenceShapes").Get()]
    influence = files("faceRig:influenceMaps")
    targets = root.GetRelationship("faceRig:dynamicMaterial").GetTargets()
    return {
        "material": targets[0].name,
        "maps": {k: (n, c, s) for k, n, c, s in zip(kinds.Get(), neutral, compress, stretch)},
        "influence": [(f, (shapes[2 * k], shapes[2 * k + 1])) for k, f in enumerate(influence)],
    }


def _face_object(material_name):
    """The mesh whose shape keys drive the skin: the one the material is on (Face)."""
    for obj in bpy.data.objects:
        if obj.type == "MESH" and any(s.material and s.material.name == material_name for s in obj.material_slots):
            if obj.data.shape_keys is not None:
                return obj
    raise RuntimeError(f"no mesh with shape keys carries the material {material_name}")


def build_dynamic_skin(rig_path):
    """Builds the dynamic blend in the imported Skin material; returns a summary dict
    ({material, weights: [shape names], nodes, drivers}) or None for a rig without a
    dynamic skin."""
    skin = read_dynamic_skin(rig_path)
    if skin is None:
        return None
    mat = bpy.data.materials[skin["material"]]
    face = _face_object(mat.name)
    keys = face.data.shape_keys
    tree = mat.node_tree
    nodes, links = tree.nodes, tree.links
    bsdf = next(n for n in nodes if n.type == "BSDF_PRINCIPLED")
    x0 = -2400

    def node(kind, x, y, **props):
        n = nodes.new(kind)
        n.location = (x, y)
        for k, v in props.items():
            setattr(n, k, v)
        return n

    uv = node("ShaderNodeUVMap", x0 - 400, 0)
    uv.uv_map = "st" if "st" in face.data.uv_layers else face.data.uv_layers[0].name

    def image(path, colorspace, x, y, alpha_packed=False):
        img = bpy.data.images.load(path, check_existing=True)
        img.colorspace_settings.name = colorspace
        if alpha_packed:
            img.alpha_mode = "CHANNEL_PACKED"
        n = node("ShaderNodeTexImage", x, y, image=img, interpolation="Linear", extension="REPEAT")
        links.new(uv.outputs["UV"], n.inputs["Vector"])
        return n

    def math(op, a, b, c=None, x=0, y=0):
        n = node("ShaderNodeMath", x, y, operation=op)
        for i, v in enumerate((a, b, c)):
            if v is None:
                continue
            if isinstance(v, (int, float)):
                n.inputs[i].default_value = v
            else:
                links.new(v, n.inputs[i])
        return n.outputs[0]

    weights, drivers = {}, 0

    def weight(shape):
        nonlocal drivers
        if shape in weights:
            return weights[shape]
        n = node("ShaderNodeValue", x0 - 200, -200 * len(weights) - 2000)
        n.name = n.label = f"bs_{shape}"
        n.outputs[0].default_value = 0.0
        if shape in keys.key_blocks:
            fc = n.outputs[0].driver_add("default_value")
            fc.driver.type = "SUM"
            var = fc.driver.variables.new()
            var.name = "w"
            var.type = "SINGLE_PROP"
            var.targets[0].id_type = "KEY"
            var.targets[0].id = keys
            var.targets[0].data_path = f'key_blocks["{shape}"].value'
            drivers += 1
        weights[shape] = n.outputs[0]
        return weights[shape]

    # c = sum a_i Ic_i, s = sum a_i Is_i over the packed influence textures (RG, BA pairs).
    c = s = None
    for k, (path, pair) in enumerate(skin["influence"]):
        y = -300 * k
        tex = image(path, "Non-Color", x0, y, alpha_packed=True)
        sep = node("ShaderNodeSeparateColor", x0 + 300, y)
        links.new(tex.outputs["Color"], sep.inputs["Color"])
        channels = [(sep.outputs["Red"], sep.outputs["Green"]), (sep.outputs["Blue"], tex.outputs["Alpha"])]
        for (ic, is_), shape in zip(channels, pair):
            if shape is None:
                continue
            w = weight(shape)
            c = math("MULTIPLY", ic, w, x=x0 + 500, y=y) if c is None else math("MULTIPLY_ADD", ic, w, c, x=x0 + 500, y=y)
            s = math("MULTIPLY", is_, w, x=x0 + 700, y=y) if s is None else math("MULTIPLY_ADD", is_, w, s, x=x0 + 700, y=y)

    def blend(kind, colorspace, y):
        n_, c_, s_ = (image(p, colorspace, x0 + 1000, y - 300 * i) for i, p in enumerate(skin["maps"][kind]))
        if kind == "albedo":
            def vec(op, a, b, cc=None):
                v = node("ShaderNodeVectorMath", x0 + 1400, y, operation=op)
                for i, src in enumerate((a, b, cc)):
                    if src is not None:
                        links.new(src, v.inputs[i])
                return v.outputs[0]

            tn, tc, ts = n_.outputs["Color"], c_.outputs["Color"], s_.outputs["Color"]
            partial = vec("MULTIPLY_ADD", vec("SUBTRACT", tc, tn), c, tn)
            return vec("MULTIPLY_ADD", vec("SUBTRACT", ts, tn), s, partial)
        red = []
        for t in (n_, c_, s_):
            sep = node("ShaderNodeSeparateColor", x0 + 1250, y)
            links.new(t.outputs["Color"], sep.inputs["Color"])
            red.append(sep.outputs["Red"])
        tn, tc, ts = red
        partial = math("MULTIPLY_ADD", math("SUBTRACT", tc, tn, x=x0 + 1400, y=y), c, tn, x=x0 + 1600, y=y)
        return math("MULTIPLY_ADD", math("SUBTRACT", ts, tn, x=x0 + 1400, y=y), s, partial, x=x0 + 1800, y=y)

    albedo = blend("albedo", "sRGB", 1200)
    links.new(albedo, bsdf.inputs["Base Color"])
    specular = blend("specular", "Non-Color", 300)
    links.new(math("MULTIPLY", specular, 0.5, x=x0 + 2000, y=300), bsdf.inputs["Specular IOR Level"])
    displacement = blend("displacement", "Non-Color", -600)
    disp = next((n for n in nodes if n.type == "DISPLACEMENT"), None)
    if disp is None:
        out = next(n for n in nodes if n.type == "OUTPUT_MATERIAL")
        disp = node("ShaderNodeDisplacement", x0 + 2200, -600)
        disp.inputs["Midlevel"].default_value = 0.0
        disp.inputs["Scale"].default_value = 0.1
        links.new(disp.outputs["Displacement"], out.inputs["Displacement"])
    links.new(displacement, disp.inputs["Height"])
    # Reroute the graph's outputs onto named sockets a test or a user can find.
    for label, sock in (("facerig_albedo", albedo), ("facerig_specular", specular), ("facerig_displacement", displacement)):
        r = node("NodeReroute", x0 + 2300, 0)
        r.name = r.label = label
        links.new(sock, r.inputs[0])
    return {"material": mat.name, "object": face.name, "weights": list(weights), "drivers": drivers, "nodes": len(nodes)}


def shape_key_owners():
    """Every mesh object with shape keys."""
    return [o for o in bpy.data.objects if o.type == "MESH" and o.data.shape_keys is not None]


def set_weights(weights, clear_animation=True):
    """Poses every mesh's shape keys from {name: weight} by the rig's names, ICT names or
    ARKit names (facerig.arkit.ict_weights); keys not named go to 0. The imported animation
    of the shape keys is removed first (it would set them again on the next frame)."""
    from . import arkit

    owners = shape_key_owners()
    names = sorted({kb.name for o in owners for kb in o.data.shape_keys.key_blocks[1:]})
    values = arkit.ict_weights(weights, names)
    for o in owners:
        keys = o.data.shape_keys
        if clear_animation and keys.animation_data is not None:
            keys.animation_data.action = None
        for kb in keys.key_blocks[1:]:
            kb.value = values.get(kb.name, 0.0)
    bpy.context.view_layer.update()
    return values


def import_rig(rig_path):
    """bpy.ops.wm.usd_import of the rig, then the dynamic skin; returns build_dynamic_skin's
    summary (None for a rig without a dynamic skin)."""
    result = bpy.ops.wm.usd_import(filepath=str(rig_path))
    if "FINISHED" not in result:
        raise RuntimeError(f"{rig_path}: Blender's USD import failed ({result})")
    return build_dynamic_skin(rig_path)


class FACERIG_OT_import(bpy.types.Operator):
    """Import a facerig-usd rig with its dynamic skin driven by the shape keys"""

    bl_idname = "facerig.import_rig"
    bl_label = "facerig rig (USD + dynamic skin)"
    filepath: bpy.props.StringProperty(subtype="FILE_PATH")
    filter_glob: bpy.props.StringProperty(default="*.usd;*.usdc;*.usda;*.usdz", options={"HIDDEN"})

    def execute(self, context):
        summary = import_rig(self.filepath)
        self.report({"INFO"}, f"dynamic skin: {len(summary['weights'])} weights" if summary else "no dynamic skin")
        return {"FINISHED"}

    def invoke(self, context, event):
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}


def _menu(self, context):
    self.layout.operator(FACERIG_OT_import.bl_idname, text=FACERIG_OT_import.bl_label)


def register():
    bpy.utils.register_class(FACERIG_OT_import)
    bpy.types.TOPBAR_MT_file_import.append(_menu)


def unregister():
    bpy.types.TOPBAR_MT_file_import.remove(_menu)
    bpy.utils.unregister_class(FACERIG_OT_import)


def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m facerig.blender", description=__doc__.split("\n\n")[0])
    p.add_argument("rig", help="the rig (rig.usdc, .usda, .usdz)")
    p.add_argument("--out", help="save the scene as this .blend")
    p.add_argument("--weights", help="JSON {shape: weight} (ICT or ARKit names) to pose the shape keys")
    p.add_argument("--keep-scene", action="store_true", help="import into the current scene (default: an empty one)")
    a = p.parse_args(argv)
    if not a.keep_scene:
        bpy.ops.wm.read_factory_settings(use_empty=True)
    summary = import_rig(a.rig)
    if a.weights:
        with open(a.weights) as f:
            set_weights(json.load(f))
    if a.out:
        bpy.ops.wm.save_as_mainfile(filepath=os.path.abspath(a.out))
    print(json.dumps({"rig": a.rig, "dynamic_skin": summary, "out": a.out}))
    return summary


if __name__ == "__main__":
    main(sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:])
