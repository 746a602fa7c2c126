"""Renders a rig (USD, imported as a user would: bpy.ops.wm.usd_import) or a mesh (OBJ)
in Blender's Cycles on the CPU: a front three-quarter view, small and fast, for the
docs' contact sheets (docs/real-scans.md).

    .venv-blender/bin/python scripts/render_blender.py RIG.usdc OUT.png \
        [--shapes neutral,jawOpen,mouthSmile_L+mouthSmile_R,eyeBlink_L+eyeBlink_R] \
        [--size 320] [--samples 24] [--albedo TEX.png] [--clay]

With --shapes, one image per entry is rendered side by side (a '+'-joined entry sets
several shape keys to 1; 'neutral' sets none). An OBJ is rendered as it is (with
--albedo as its base colour through its UVs, else a plain clay material). The camera
frames the face of a mesh in the template's frame (+Y up, face towards +Z; --matrix
places a raw scan there); --view front|three-quarter|side picks the angle.
"""

import argparse
import math
import os
import sys
import tempfile

import bpy
import numpy as np
from mathutils import Vector


def parse():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("input")
    p.add_argument("out")
    p.add_argument("--shapes", default="neutral")
    p.add_argument("--size", type=int, default=320)
    p.add_argument("--samples", type=int, default=24)
    p.add_argument("--albedo")
    p.add_argument("--view", default="three-quarter", choices=["front", "three-quarter", "side"])
    p.add_argument("--clay", action="store_true", help="a rig: a plain clay material on the skin instead of its textures (to judge the geometry)")
    p.add_argument("--matrix", help="a JSON file with a row-major 4×4 'matrix' (e.g. a registration report's outputFromScan) that places an OBJ in the template's frame")
    argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]
    return p.parse_args(argv)


def surface_material(albedo):
    """A Principled BSDF with ALBEDO (a PNG read through the mesh's UVs) as its base colour,
    or a plain clay colour without one."""
    mat = bpy.data.materials.new("scan")
    mat.use_nodes = True
    bsdf = mat.node_tree.nodes["Principled BSDF"]
    bsdf.inputs["Roughness"].default_value = 0.55
    if albedo:
        tex = mat.node_tree.nodes.new("ShaderNodeTexImage")
        tex.image = bpy.data.images.load(os.path.abspath(albedo))
        mat.node_tree.links.new(tex.outputs["Color"], bsdf.inputs["Base Color"])
    else:
        bsdf.inputs["Base Color"].default_value = (0.62, 0.52, 0.46, 1.0)
    return mat


def load(args):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    if args.input.endswith((".usd", ".usda", ".usdc", ".usdz")):
        bpy.ops.wm.usd_import(filepath=os.path.abspath(args.input))
        if args.clay:
            # The rig's own textures (albedo seams, stubble) hide the shape of the surface;
            # a plain material on the skin (the largest mesh) shows only its geometry. The
            # other parts keep theirs: the transparent ones (eye occlusion, tear lines)
            # would cast shadows on the face if made opaque.
            skin = max((o for o in bpy.data.objects if o.type == "MESH"), key=lambda o: len(o.data.vertices))
            skin.data.materials.clear()
            skin.data.materials.append(surface_material(None))
    else:
        bpy.ops.wm.obj_import(filepath=os.path.abspath(args.input), forward_axis="NEGATIVE_Z", up_axis="Y")
        mat = surface_material(args.albedo)
        if args.matrix:
            import json

            from mathutils import Matrix

            m = json.load(open(args.matrix))
            m = m.get("outputFromScan", m)["matrix"]
            # The mesh data keep the file's coordinates (Blender's +Y-up to +Z-up turn is the
            # object's transform), so the matrix applies to the data as it is.
            for obj in bpy.data.objects:
                if obj.type == "MESH":
                    obj.data.transform(Matrix(m))
        for obj in bpy.data.objects:
            if obj.type == "MESH":
                obj.data.materials.clear()
                obj.data.materials.append(mat)
                for poly in obj.data.polygons:
                    poly.use_smooth = True
    return [o for o in bpy.data.objects if o.type == "MESH"]


def world_bounds(objects):
    pts = []
    for o in objects:
        co = np.empty(len(o.data.vertices) * 3, dtype=np.float64)
        o.data.vertices.foreach_get("co", co)
        co = co.reshape(-1, 3)
        m = np.array(o.matrix_world)
        pts.append(co @ m[:3, :3].T + m[:3, 3])
    pts = np.concatenate(pts)
    return pts


def setup_scene(args, objects):
    scene = bpy.context.scene
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = args.samples
    scene.cycles.seed = 7
    scene.cycles.use_denoising = False
    scene.render.resolution_x = args.size
    scene.render.resolution_y = args.size
    scene.render.film_transparent = False
    world = bpy.data.worlds.new("world")
    world.use_nodes = True
    world.node_tree.nodes["Background"].inputs["Color"].default_value = (0.18, 0.19, 0.21, 1.0)
    world.node_tree.nodes["Background"].inputs["Strength"].default_value = 0.6
    scene.world = world
    pts = world_bounds(objects)
    # The skin (largest mesh) decides the framing: secondary parts sit inside it.
    skin = max(objects, key=lambda o: len(o.data.vertices))
    face = world_bounds([skin])
    # Blender's importers turn the template's +Y up to +Z, so its face looks along −Y.
    forward = np.array([0.0, -1.0, 0.0])
    depth = face @ forward
    front = face[depth > np.percentile(depth, 55)]
    lo, hi = front.min(0), front.max(0)
    centre = (lo + hi) / 2
    radius = float(np.linalg.norm(hi - lo)) / 2
    angle = {"front": 0.0, "three-quarter": 30.0, "side": 80.0}[args.view]
    a = math.radians(angle)
    direction = np.array([math.sin(a), -math.cos(a), 0.0])
    cam_data = bpy.data.cameras.new("camera")
    cam_data.lens = 85
    cam = bpy.data.objects.new("camera", cam_data)
    bpy.context.collection.objects.link(cam)
    sensor = cam_data.sensor_width
    distance = radius * 1.25 * cam_data.lens / (sensor / 2)
    cam.location = Vector(centre + direction * distance)
    look = Vector(centre) - cam.location
    cam.rotation_euler = look.to_track_quat("-Z", "Z").to_euler()
    cam_data.clip_start = distance * 0.01
    cam_data.clip_end = distance * 10
    scene.camera = cam
    # A key light above-left of the camera and a fill from the right.
    for name, energy, offset in [("key", 1.0, (-0.6, -0.6, 0.7)), ("fill", 0.35, (0.8, -0.5, 0.1))]:
        light = bpy.data.lights.new(name, "SUN")
        light.energy = 3.0 * energy
        obj = bpy.data.objects.new(name, light)
        bpy.context.collection.objects.link(obj)
        d = Vector(offset).normalized()
        obj.rotation_euler = (-d).to_track_quat("-Z", "Z").to_euler()
    return scene


def set_shapes(objects, entry):
    names = [] if entry == "neutral" else entry.split("+")
    for o in objects:
        keys = o.data.shape_keys
        if keys is None:
            continue
        # Imported rigs carry an animation; a still pose needs the keys' own values.
        if keys.animation_data:
            keys.animation_data.action = None
        for kb in keys.key_blocks[1:]:
            kb.value = 1.0 if kb.name in names else 0.0


def main():
    args = parse()
    objects = load(args)
    if not objects:
        sys.exit(f"error: {args.input}: no meshes imported")
    scene = setup_scene(args, objects)
    entries = args.shapes.split(",")
    tiles = []
    with tempfile.TemporaryDirectory() as tmp:
        for i, entry in enumerate(entries):
            set_shapes(objects, entry)
            scene.render.filepath = os.path.join(tmp, f"{i}.png")
            bpy.ops.render.render(write_still=True)
            img = bpy.data.images.load(scene.render.filepath)
            px = np.array(img.pixels[:], dtype=np.float32).reshape(args.size, args.size, 4)[::-1]
            tiles.append(px)
    sheet = np.concatenate(tiles, axis=1)
    h, w = sheet.shape[:2]
    out = bpy.data.images.new("sheet", w, h, alpha=True)
    out.pixels = sheet[::-1].ravel()
    out.filepath_raw = os.path.abspath(args.out)
    out.file_format = "PNG"
    out.save()
    print(f"wrote {args.out} ({len(entries)} views)")


if __name__ == "__main__":
    main()
