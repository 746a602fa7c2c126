"""Run by the Blender environment's Python (bpy 5.0.1): imports a rig through the
facerig.blender add-on and measures what a user sees, for test_blender_render.py.

    .venv-blender/bin/python tests/blender_render.py JOB.json OUT_DIR

JOB: {"rig": path, "what": [...]} with any of
- "eyes": rays from the front camera through each iris centre (the centroid of the iris's
  pupil rim): the materials they pass, skipping what is clear where they pass (the sclera's
  cornea, the lash cards between strands, the occlusion film, read from the very textures
  Blender shows), and the first opaque one; a close-up render of the eyes (Cycles) with
  the iris-centre pixels and the dark share of each eye's opening;
- "teeth": a grid of rays over the mouth at the neutral and at jawOpen, the share whose
  first opaque surface is Teeth or GumsTongue; a render at jawOpen;
- "sheet": the contact sheet, neutral + 3 expressions, one PNG each and one sheet;
- "skin": for the dynamic skin, Cycles bakes of the add-on's albedo (emission, UV space)
  with every weight 0 and with `shape` at 1, as float arrays.
Writes OUT_DIR/result.json (+ PNGs, .npy).
"""

import json
import math
import os
import sys
import time

import bpy
import mathutils
import numpy as np
from mathutils import Vector
from mathutils.geometry import barycentric_transform

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "rust", "python", "python"))
import facerig.blender as fb  # noqa: E402

SEED = 7
EXPRESSIONS = {
    "neutral": {},
    "jawOpen": {"jawOpen": 1.0},
    "smile": {"mouthSmileLeft": 1.0, "mouthSmileRight": 1.0, "cheekSquintLeft": 0.5, "cheekSquintRight": 0.5},
    "surprise": {"browInnerUp": 1.0, "browOuterUpLeft": 1.0, "browOuterUpRight": 1.0, "eyeWideLeft": 1.0,
                 "eyeWideRight": 1.0, "jawOpen": 0.35},
}


def frame():
    """The Face's frame in world space: centre, forward (USD +Z), up (USD +Y), scale (world
    units per rig cm)."""
    face = bpy.data.objects["Face"]
    m = face.matrix_world
    r = m.to_3x3()
    pts = [m @ Vector(c) for c in face.bound_box]
    lo = Vector([min(p[i] for p in pts) for i in range(3)])
    hi = Vector([max(p[i] for p in pts) for i in range(3)])
    return (lo + hi) / 2, (r @ Vector((0, 0, 1))).normalized(), (r @ Vector((0, 1, 0))).normalized(), (r @ Vector((1, 0, 0))).length


def setup_scene(res_x, res_y, samples=16):
    scene = bpy.context.scene
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = samples
    scene.cycles.seed = SEED
    scene.cycles.use_denoising = False
    scene.cycles.use_adaptive_sampling = False
    scene.cycles.max_bounces = 6
    scene.cycles.transparent_max_bounces = 16
    scene.render.resolution_x, scene.render.resolution_y = res_x, res_y
    scene.render.resolution_percentage = 100
    scene.render.image_settings.file_format = "PNG"
    scene.render.image_settings.color_mode = "RGB"
    scene.view_settings.view_transform = "Standard"
    scene.render.threads_mode = "FIXED"
    scene.render.threads = 2
    world = bpy.data.worlds.new("facerig_world") if scene.world is None else scene.world
    scene.world = world
    world.use_nodes = True
    world.node_tree.nodes["Background"].inputs["Color"].default_value = (0.25, 0.25, 0.27, 1)
    world.node_tree.nodes["Background"].inputs["Strength"].default_value = 1.0
    centre, fwd, up, s = frame()
    if "facerig_key" not in bpy.data.objects:
        # A sun from the front, above and to the face's right, soft; scale-free.
        light = bpy.data.lights.new("facerig_key", "SUN")
        light.energy = 3.0
        light.angle = math.radians(15)
        key = bpy.data.objects.new("facerig_key", light)
        scene.collection.objects.link(key)
        toward = (fwd * 1.0 + up * 0.45 - fwd.cross(up) * 0.35).normalized()
        key.matrix_world = look_matrix(centre + toward, toward, up)
    return scene


def look_matrix(location, backward, up):
    """A camera/light frame at location looking along -backward, with up as its image up."""
    z = backward.normalized()
    x = up.cross(z).normalized()
    y = z.cross(x)
    m = mathutils.Matrix((x, y, z)).transposed().to_4x4()
    m.translation = location
    return m


def camera(name, target, distance_cm, ortho_cm=None, lens=85):
    centre, fwd, up, s = frame()
    cam_data = bpy.data.cameras.new(name)
    if ortho_cm:
        cam_data.type = "ORTHO"
        cam_data.ortho_scale = ortho_cm * s
    else:
        cam_data.lens = lens
    cam_data.clip_start = 1 * s
    cam_data.clip_end = 500 * s
    cam = bpy.data.objects.new(name, cam_data)
    bpy.context.scene.collection.objects.link(cam)
    cam.matrix_world = look_matrix(target + fwd * distance_cm * s, fwd, up)
    bpy.context.scene.camera = cam
    bpy.context.view_layer.update()
    return cam


def render(path):
    t = time.time()
    bpy.context.scene.render.filepath = path
    bpy.ops.render.render(write_still=True)
    return time.time() - t


def read_png(path):
    img = bpy.data.images.load(path)
    w, h = img.size
    px = np.empty(w * h * 4, dtype=np.float32)
    img.pixels.foreach_get(px)
    bpy.data.images.remove(img)
    return px.reshape(h, w, 4)[::-1, :, :3]  # rows top to bottom, display (sRGB) values


def to_pixel(cam, point):
    from bpy_extras.object_utils import world_to_camera_view

    scene = bpy.context.scene
    v = world_to_camera_view(scene, cam, point)
    return v.x * scene.render.resolution_x, (1 - v.y) * scene.render.resolution_y


# ---------------------------------------------------------------- ray casting with alpha


def evaluated():
    return bpy.context.evaluated_depsgraph_get()


_image_cache = {}


def _image_array(img):
    if img.name not in _image_cache:
        w, h = img.size
        px = np.empty(w * h * img.channels, dtype=np.float32)
        img.pixels.foreach_get(px)
        _image_cache[img.name] = px.reshape(h, w, img.channels)
    return _image_cache[img.name]


def material_alpha(mat, uv):
    """The opacity the material shows at uv: the Principled BSDF's Alpha, evaluated through
    the nodes the importer made (image texture, Separate Color, the alpha test's Math
    nodes), the very images Blender renders."""
    bsdf = next((n for n in mat.node_tree.nodes if n.type == "BSDF_PRINCIPLED"), None)
    if bsdf is None:
        return 1.0
    return float(_value(bsdf.inputs["Alpha"], uv))


def _value(sock, uv):
    """A socket's value at uv: a float or an RGBA tuple."""
    if not sock.is_linked:
        v = sock.default_value
        return float(v) if isinstance(v, (int, float)) else tuple(v)
    link = sock.links[0]
    n, out = link.from_node, link.from_socket.name
    if n.type == "TEX_IMAGE":
        arr = _image_array(n.image)
        h, w, c = arr.shape
        x = min(int((uv[0] % 1.0) * w), w - 1)
        y = min(int((uv[1] % 1.0) * h), h - 1)
        px = arr[y, x]
        return float(px[3] if c == 4 else 1.0) if out == "Alpha" else tuple(float(v) for v in px[:3])
    if n.type == "SEPARATE_COLOR":
        col = _value(n.inputs[0], uv)
        return col[{"Red": 0, "Green": 1, "Blue": 2}[out]]
    if n.type == "MATH":
        a = _value(n.inputs[0], uv)
        b = _value(n.inputs[1], uv)
        ops = {"LESS_THAN": lambda: float(a < b), "GREATER_THAN": lambda: float(a > b), "SUBTRACT": lambda: a - b,
               "MULTIPLY": lambda: a * b, "ADD": lambda: a + b, "ROUND": lambda: float(round(a))}
        return ops[n.operation]()
    raise ValueError(f"{n.type} feeds {sock.name}: not evaluated")


def hit_uv(obj, face_index, location):
    mesh = obj.evaluated_get(evaluated()).data
    inv = obj.matrix_world.inverted()
    p = inv @ location
    uvl = mesh.uv_layers.active.data
    poly = mesh.polygons[face_index]
    loops = list(poly.loop_indices)
    best = None
    for k in range(1, len(loops) - 1):
        tri = [loops[0], loops[k], loops[k + 1]]
        co = [mesh.vertices[mesh.loops[li].vertex_index].co for li in tri]
        uvs = [Vector((*uvl[li].uv, 0)) for li in tri]
        q = barycentric_transform(p, *co, *uvs)
        # Inside the triangle: the closest one's barycentrics.
        d = mathutils.geometry.closest_point_on_tri(p, *co)
        dist = (d - p).length
        if best is None or dist < best[0]:
            best = (dist, q)
    return best[1].x, best[1].y


def trace(origin, target, max_hits=24):
    """Every surface along origin → target and beyond: (object, material, alpha)."""
    direction = (target - origin).normalized()
    hits = []
    o = origin.copy()
    eps = 1e-5 * (target - origin).length
    for _ in range(max_hits):
        ok, loc, _n, index, obj, _m = bpy.context.scene.ray_cast(evaluated(), o, direction)
        if not ok:
            break
        src = bpy.data.objects[obj.name]
        mesh = src.evaluated_get(evaluated()).data
        slot = mesh.polygons[index].material_index
        mat = src.material_slots[slot].material if src.material_slots else None
        uv = hit_uv(src, index, loc)
        alpha = material_alpha(mat, uv) if mat else 1.0
        hits.append({"object": src.name, "material": mat.name if mat else None, "alpha": round(alpha, 3),
                     "uv": [round(uv[0], 4), round(uv[1], 4)], "distance": (loc - origin).length})
        o = loc + direction * eps
    return hits


def first_opaque(hits, threshold=0.5):
    return next((h for h in hits if h["alpha"] >= threshold), None)


def iris_centres():
    """World position of each iris's centre: the centroid of its pupil rim (the iris
    loops within UV radius 0.12 of the disc's centre, the front)."""
    out = {}
    for name in ("EyeballLeft", "EyeballRight"):
        obj = bpy.data.objects[name]
        mesh = obj.evaluated_get(evaluated()).data
        slots = [i for i, s in enumerate(obj.material_slots) if s.material and s.material.name.startswith("Iris")]
        uvl = mesh.uv_layers.active.data
        pts = []
        for poly in mesh.polygons:
            if poly.material_index not in slots:
                continue
            for li in poly.loop_indices:
                u, v = uvl[li].uv
                if math.hypot(u - 0.5, v - 0.5) < 0.12:
                    pts.append(obj.matrix_world @ mesh.vertices[mesh.loops[li].vertex_index].co)
        out[name] = sum(pts, Vector()) / len(pts)
    return out


# ---------------------------------------------------------------- jobs


def job_eyes(out):
    centre, fwd, up, s = frame()
    centres = iris_centres()
    mid = (centres["EyeballLeft"] + centres["EyeballRight"]) / 2
    setup_scene(320, 120, samples=24)
    cam = camera("eyes_cam", mid, 60, lens=135)
    result = {"rays": {}, "pixels": {}}
    for name, c in centres.items():
        hits = trace(cam.location, c)
        result["rays"][name] = {"hits": hits, "first_opaque": first_opaque(hits)}
    result["render_s"] = render(os.path.join(out, "eyes.png"))
    img = read_png(os.path.join(out, "eyes.png"))
    h, w, _ = img.shape
    lum = img @ np.array([0.2126, 0.7152, 0.0722])
    for name, c in centres.items():
        x, y = to_pixel(cam, c)
        xi, yi = int(round(x)), int(round(y))
        patch = img[max(yi - 1, 0):yi + 2, max(xi - 1, 0):xi + 2].reshape(-1, 3)
        # The eye's opening: the rays' first opaque surfaces on a grid over the eyeball's
        # box; the dark share over the pixels where that is the eyeball (sclera or iris).
        eye = bpy.data.objects[name]
        pts = [eye.matrix_world @ Vector(b) for b in eye.bound_box]
        px = [to_pixel(cam, p) for p in pts]
        x0, x1 = int(max(min(p[0] for p in px), 0)), int(min(max(p[0] for p in px), w - 1))
        y0, y1 = int(max(min(p[1] for p in px), 0)), int(min(max(p[1] for p in px), h - 1))
        eyeball, dark = 0, 0
        for yy in range(y0, y1 + 1, 2):
            for xx in range(x0, x1 + 1, 2):
                target = cam_ray_target(cam, xx + 0.5, yy + 0.5)
                f = first_opaque(trace(cam.location, target, max_hits=12))
                if f and f["object"] == name:
                    eyeball += 1
                    dark += lum[yy, xx] < 0.15
        # The opening as the camera sees it: every pixel whose first opaque surface is
        # skin-free (the eyeball, the lashes, the films).
        result["pixels"][name] = {
            "centre_px": [x, y],
            "centre_rgb": patch.mean(0).tolist(),
            "eyeball_samples": eyeball,
            "dark_share_on_eyeball": dark / max(eyeball, 1),
            "box_mean_lum": float(lum[y0:y1 + 1, x0:x1 + 1].mean()),
        }
    # The lashes: rays over each lash mesh's box; of those that cross a lash card, the
    # share that meets an opaque texel (a strand) rather than passing between strands.
    result["lashes"] = {}
    for name in ("EyelashesLeft", "EyelashesRight"):
        obj = bpy.data.objects[name]
        pts = [obj.matrix_world @ Vector(b) for b in obj.bound_box]
        px = [to_pixel(cam, p) for p in pts]
        x0, x1 = min(p[0] for p in px), max(p[0] for p in px)
        y0, y1 = min(p[1] for p in px), max(p[1] for p in px)
        crossing = opaque = 0
        for i in range(40):
            for j in range(20):
                x = x0 + (x1 - x0) * (i + 0.5) / 40
                y = y0 + (y1 - y0) * (j + 0.5) / 20
                hits = [h for h in trace(cam.location, cam_ray_target(cam, x, y), max_hits=12) if h["object"] == name]
                if hits:
                    crossing += 1
                    opaque += any(h["alpha"] >= 0.5 for h in hits)
        result["lashes"][name] = {"crossing": crossing, "opaque_share": opaque / max(crossing, 1)}
    return result


def cam_ray_target(cam, x, y):
    """A world point on the camera ray through pixel (x, y) (top-left origin)."""
    scene = bpy.context.scene
    frame_ = cam.data.view_frame(scene=scene)  # top-right, bottom-right, bottom-left, top-left
    tr, br, bl, tl = [cam.matrix_world @ v for v in frame_]
    u, v = x / scene.render.resolution_x, y / scene.render.resolution_y
    top = tl.lerp(tr, u)
    bottom = bl.lerp(br, u)
    p = top.lerp(bottom, v)
    if cam.data.type == "ORTHO":
        return p
    return cam.location + (p - cam.location) * 100


def job_teeth(out):
    centre, fwd, up, s = frame()
    teeth = bpy.data.objects["Teeth"]
    pts = [teeth.matrix_world @ Vector(b) for b in teeth.bound_box]
    mouth = sum(pts, Vector()) / 8
    setup_scene(200, 160, samples=16)
    # From eye level (8 cm above the mouth, 60 cm in front), as a person facing the face
    # sees it.
    cam = camera("mouth_cam", mouth, 60, lens=135)
    cam.matrix_world = look_matrix(mouth + fwd * 60 * s + up * 8 * s, (fwd * 60 + up * 8).normalized(), up)
    bpy.context.view_layer.update()
    result = {}
    for pose, weights in (("neutral", {}), ("jawOpen", {"jawOpen": 1.0})):
        fb.set_weights(weights)
        px = [to_pixel(cam, p) for p in pts]
        x0, x1 = min(p[0] for p in px), max(p[0] for p in px)
        y0, y1 = min(p[1] for p in px), max(p[1] for p in px) + 0.5 * (max(p[1] for p in px) - min(p[1] for p in px))
        counts = {}
        n = 0
        for i in range(32):
            for j in range(24):
                x = x0 + (x1 - x0) * (i + 0.5) / 32
                y = y0 + (y1 - y0) * (j + 0.5) / 24
                f = first_opaque(trace(cam.location, cam_ray_target(cam, x, y), max_hits=8))
                m = f["material"] if f else None
                counts[m] = counts.get(m, 0) + 1
                n += 1
        result[pose] = {"rays": n, "materials": counts, "teeth": counts.get("Teeth", 0),
                        "teeth_share": (counts.get("Teeth", 0) + counts.get("GumsTongue", 0)) / n}
        result[pose]["render_s"] = render(os.path.join(out, f"mouth_{pose}.png"))
    fb.set_weights({})
    return result


def job_sheet(out, size=(180, 220)):
    centre, fwd, up, s = frame()
    setup_scene(*size, samples=16)
    target = centre + up * 1.5 * s + fwd * 0
    camera("sheet_cam", target, 75, lens=85)
    times = {}
    for name, weights in EXPRESSIONS.items():
        fb.set_weights(weights)
        times[name] = render(os.path.join(out, f"sheet_{name}.png"))
    fb.set_weights({})
    imgs = [read_png(os.path.join(out, f"sheet_{n}.png")) for n in EXPRESSIONS]
    sheet = np.concatenate(imgs, axis=1)
    np.save(os.path.join(out, "sheet.npy"), sheet)
    save_png(sheet, os.path.join(out, "sheet.png"))
    return {"names": list(EXPRESSIONS), "render_s": times}


def save_png(arr, path):
    h, w, _ = arr.shape
    img = bpy.data.images.new("facerig_save", w, h, alpha=False)
    rgba = np.concatenate([arr[::-1], np.ones((h, w, 1), np.float32)], axis=2)
    img.pixels.foreach_set(rgba.ravel())
    img.filepath_raw = path
    img.file_format = "PNG"
    img.save()
    bpy.data.images.remove(img)


def job_skin(out, shape, res=128):
    """Bakes the add-on's albedo (the reroute facerig_albedo) as emission in UV space."""
    scene = setup_scene(64, 64, samples=1)
    scene.cycles.bake_type = "EMIT"
    face = bpy.data.objects["Face"]
    mat = next(s.material for s in face.material_slots if s.material and "facerig_albedo" in s.material.node_tree.nodes)
    nodes, links = mat.node_tree.nodes, mat.node_tree.links
    emit = nodes.new("ShaderNodeEmission")
    links.new(nodes["facerig_albedo"].outputs[0], emit.inputs["Color"])
    output = next(n for n in nodes if n.type == "OUTPUT_MATERIAL")
    links.new(emit.outputs[0], output.inputs["Surface"])
    img = bpy.data.images.new("facerig_bake", res, res, float_buffer=True)
    img.colorspace_settings.name = "Non-Color"
    target = nodes.new("ShaderNodeTexImage")
    target.image = img
    nodes.active = target
    for o in bpy.data.objects:
        o.select_set(False)
    face.select_set(True)
    bpy.context.view_layer.objects.active = face
    result = {}
    for label, weights in (("zero", {}), ("on", {shape: 1.0})):
        fb.set_weights(weights)
        t = time.time()
        bpy.ops.object.bake(type="EMIT", margin=0, use_clear=True)
        px = np.empty(res * res * 4, dtype=np.float32)
        img.pixels.foreach_get(px)
        np.save(os.path.join(out, f"bake_{label}.npy"), px.reshape(res, res, 4)[:, :, :3])
        result[label] = {"bake_s": time.time() - t}
    # The value nodes the drivers set, at the last pose.
    result["weight_node"] = nodes[f"bs_{shape}"].outputs[0].default_value
    return result


def main(job_path, out):
    global SEED
    job = json.load(open(job_path))
    SEED = job.get("seed", SEED)
    os.makedirs(out, exist_ok=True)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    t = time.time()
    summary = fb.import_rig(job["rig"])
    result = {"import_s": time.time() - t, "dynamic_skin": summary}
    for what in job["what"]:
        t = time.time()
        if what == "eyes":
            result["eyes"] = job_eyes(out)
        elif what == "teeth":
            result["teeth"] = job_teeth(out)
        elif what == "sheet":
            result["sheet"] = job_sheet(out)
        elif what == "skin":
            result["skin"] = job_skin(out, job["shape"])
        result[f"{what}_s"] = time.time() - t
    with open(os.path.join(out, "result.json"), "w") as f:
        json.dump(result, f, indent=1, default=str)


if __name__ == "__main__":
    main(sys.argv[-2], sys.argv[-1])
