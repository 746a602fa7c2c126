"""What a user sees in Blender (bpy 5.0.1, Cycles on the CPU, small images, 16-24 samples,
seed 7): tests/blender_render.py imports the rig through the facerig.blender add-on in the
Blender environment and measures; these tests read what it wrote.

- the first opaque surface on the rays from the front camera through both iris centres is
  the iris (through the clear cornea), on the default rig and on a real-scan rig (james);
- the eyes' openings are not dominated by dark pixels; the lashes are strands;
- the teeth show at jawOpen (and not at the neutral);
- the add-on's dynamic skin changes the albedo where a compressing shape's influence is,
  by the formula, and nowhere else;
- the contact sheet (neutral + 3 expressions) matches the golden one under FLIP.

Set FACERIG_UPDATE_GOLDEN=1 to rewrite tests/data/golden/blender_{sheet,eyes}.png (look at them first).
"""

import json
import os
import shutil
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import BLENDER_PYTHON, REPO, run

GOLDEN = REPO / "tests" / "data" / "golden"
# Mean FLIP (0 = identical, 1 = opposite) against the golden images. With the seed fixed the
# same build renders them bit for bit (FLIP 0.0); measured on the default rig: another seed
# (noise alone) 0.015 on the sheet and 0.024 on the eyes; the sclera made opaque (the eyes
# as before this work) 0.003 on the sheet (its eyes are a few pixels) and 0.014 on the
# eyes. So the sheet's bar catches changes of the face, expressions, camera or light, and
# the eyes' bar a change of the eyes; another CPU's floating point must stay below both.
FLIP_MAX = {"sheet": 0.01, "eyes": 0.005}


def blender_render(rig, out, what, **extra):
    job = out / "job.json"
    out.mkdir(parents=True, exist_ok=True)
    job.write_text(json.dumps({"rig": str(rig), "what": what, **extra}))
    t = time.time()
    p = subprocess.run([str(BLENDER_PYTHON), str(REPO / "tests" / "blender_render.py"), str(job), str(out)],
                       capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stdout[-4000:] + p.stderr[-4000:]
    result = json.loads((out / "result.json").read_text())
    result["wall_s"] = time.time() - t
    return result


@pytest.fixture(scope="module")
def default_render(rig_usdc, tmp_path_factory):
    out = tmp_path_factory.mktemp("blender_default")
    return out, blender_render(rig_usdc, out, ["eyes", "teeth", "sheet"])


@pytest.fixture(scope="module")
def real_rig(binary, tmp_path_factory):
    """A real scan's rig: james (menpo3d, BSD-3) as `facerig-usd register` registered it,
    its skin (rust/assembly/tests/data/james_skin.f32, the real-scan assembly test's) on the
    template's topology; generate rebuilds every other part from the skin (docs/assembly.md),
    so this is the rig `generate --scan james.obj` makes, without the registration's time."""
    base = tmp_path_factory.mktemp("james")
    template = base / "template.obj"
    run(binary, "sample", "--seed", "0", "--sigma", "0", "--out", template)
    skin = np.fromfile(REPO / "rust" / "assembly" / "tests" / "data" / "james_skin.f32", dtype="<f4").reshape(-1, 3)
    lines, k = [], 0
    for line in template.read_text().splitlines():
        if line.startswith("v ") and k < len(skin):
            line = "v {:.6f} {:.6f} {:.6f}".format(*skin[k])
            k += 1
        lines.append(line)
    assert k == len(skin) == 11248
    scan = base / "james_neutral.obj"
    scan.write_text("\n".join(lines) + "\n")
    p = run(binary, "generate", "--scan", scan, "--out", base / "rig")
    return Path(p.stdout.strip())


@pytest.fixture(scope="module")
def real_render(real_rig, tmp_path_factory):
    out = tmp_path_factory.mktemp("blender_james")
    return out, blender_render(real_rig, out, ["eyes"])


@pytest.fixture(scope="module")
def template_render(binary, tmp_path_factory):
    """The template's own rig (its neutral, its shapes): the reference for the eyes."""
    base = tmp_path_factory.mktemp("template")
    p = run(binary, "generate", "--sigma", "0", "--blendshapes", "template", "--out", base / "rig")
    out = tmp_path_factory.mktemp("blender_template")
    return out, blender_render(Path(p.stdout.strip()), out, ["eyes"])


@pytest.mark.parametrize("which,eye", [(w, e) for w in ("template", "default", "real") for e in ("EyeballLeft", "EyeballRight")])
def test_rays_through_the_iris_centres_hit_the_iris(which, eye, request):
    # The default rig's right lid rests 1.45 mm above its pupil's centre: the template's
    # drooping lashes hung across the pupil until assembly turned them up off it
    # (rust/assembly/src/lashes.rs).
    _, result = request.getfixturevalue({"template": "template_render", "default": "default_render", "real": "real_render"}[which])
    r = result["eyes"]["rays"][eye]
    first = r["first_opaque"]
    assert first is not None, r["hits"]
    # In front of it only clear things: the cornea (the sclera's clear centre), films.
    before = r["hits"][: r["hits"].index(first)]
    assert first["material"].startswith("Iris"), r["hits"]
    assert all(h["alpha"] < 0.5 for h in before), before
    assert any(h["material"].startswith("Sclera") for h in before), before


@pytest.mark.parametrize("which", ["template", "default", "real"])
def test_the_eyes_are_not_dark_slits(which, request):
    out, result = request.getfixturevalue(f"{which}_render")
    for eye, px in result["eyes"]["pixels"].items():
        # Enough of the eyeball is seen, and most of what is seen is not dark.
        assert px["eyeball_samples"] >= 20, (eye, px)
        assert px["dark_share_on_eyeball"] < 0.5, (eye, px)
        # The iris centre's pixel is the pupil or iris (dark), not the white of the eye.
        lum = np.dot(px["centre_rgb"], [0.2126, 0.7152, 0.0722])
        assert lum < 0.3, (eye, px)
    shutil.copy(out / "eyes.png", out / f"eyes_{which}.png")


def test_the_lashes_are_strands(default_render):
    lashes = default_render[1]["eyes"]["lashes"]
    for side, l in lashes.items():
        # Rays that cross a lash card: some hit a strand, most pass between strands (a
        # band, as before the mask, stops all of them).
        assert l["crossing"] >= 40, (side, l)
        assert 0.01 < l["opaque_share"] < 0.5, (side, l)


def test_the_teeth_show_at_jaw_open(default_render):
    # From eye level: at jawOpen the gums, tongue and the lower incisors' edges (the upper
    # teeth stay behind the upper lip, as on the template's own jawOpen); nothing of them
    # at the neutral.
    teeth = default_render[1]["teeth"]
    assert teeth["jawOpen"]["teeth_share"] > 0.05, teeth
    assert teeth["jawOpen"]["teeth"] >= 1, teeth
    assert teeth["neutral"]["teeth_share"] == 0, teeth


def read_image(path):
    import OpenImageIO as oiio

    # As stored: OIIO would otherwise premultiply a PNG's colour by its alpha, and the
    # influence maps pack data (another shape's stretch) in the alpha channel.
    config = oiio.ImageSpec()
    config.attribute("oiio:UnassociatedAlpha", 1)
    buf = oiio.ImageBuf(str(path), 0, 0, config)
    return buf.get_pixels(oiio.FLOAT)


def srgb_to_linear(c):
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


@pytest.fixture(scope="module")
def skin_render(generated_dynamic_rig, tmp_path_factory):
    from pxr import Usd

    stage = Usd.Stage.Open(str(generated_dynamic_rig))
    root = stage.GetPrimAtPath("/FaceRig")
    folder = generated_dynamic_rig.parent
    shapes = list(root.GetAttribute("faceRig:influenceShapes").Get())
    infl = [read_image(folder / a.path) for a in root.GetAttribute("faceRig:influenceMaps").Get()]
    # The shape with the most compression influence.
    best = max(range(len(shapes)), key=lambda i: float(infl[i // 2][:, :, 2 * (i % 2)].sum()) if shapes[i] else -1)
    shape = shapes[best]
    out = tmp_path_factory.mktemp("blender_skin")
    result = blender_render(generated_dynamic_rig, out, ["skin"], shape=shape)
    maps = [[read_image(folder / a.path) for a in root.GetAttribute(f"faceRig:{k}Maps").Get()][0]
            for k in ("neutral", "compress", "stretch")]
    ic = infl[best // 2][:, :, 2 * (best % 2)]
    is_ = infl[best // 2][:, :, 2 * (best % 2) + 1]
    return out, result, shape, maps, ic, is_


def resize(a, n):
    """Nearest-texel resampling of an (h, w, ...) array to n × n (texel centres)."""
    h, w = a.shape[:2]
    ys = ((np.arange(n) + 0.5) * h / n).astype(int)
    xs = ((np.arange(n) + 0.5) * w / n).astype(int)
    return a[ys][:, xs]


def test_the_dynamic_skin_changes_where_a_compressing_shape_is_on_and_nowhere_else(skin_render):
    out, result, shape, (tn, tc, ts), ic, is_ = skin_render
    assert result["dynamic_skin"]["drivers"] == len(result["dynamic_skin"]["weights"]) >= 40
    assert result["skin"]["weight_node"] == pytest.approx(1.0)  # the driver followed the shape key
    zero = np.load(out / "bake_zero.npy")[::-1]  # Blender's rows are bottom to top
    on = np.load(out / "bake_on.npy")[::-1]
    n = zero.shape[0]
    # At zero weights the bake is the neutral albedo (linear).
    neutral = resize(srgb_to_linear(tn[:, :, :3]), n)
    baked = zero.sum(-1) > 0  # texels the Face covers
    assert baked.mean() > 0.3
    assert np.abs(zero - neutral)[baked].mean() < 0.02
    # Where the shape has no influence (with a texel of margin for filtering), nothing changes.
    delta = np.abs(on - zero).max(-1)
    influence = resize(np.maximum(ic, is_), n)
    near = np.zeros_like(influence, dtype=bool)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            near |= np.roll(np.roll(influence > 0, dy, 0), dx, 1)
    assert (delta[baked & ~near] < 1e-4).all(), float(delta[baked & ~near].max())
    # Where it has, the change is the formula's: Ic (T_C - T_N) + Is (T_S - T_N).
    want = resize(ic[:, :, None] * (srgb_to_linear(tc[:, :, :3]) - srgb_to_linear(tn[:, :, :3]))
                  + is_[:, :, None] * (srgb_to_linear(ts[:, :, :3]) - srgb_to_linear(tn[:, :, :3])), n)
    m = baked & (influence > 0.05)
    assert m.sum() > 50, int(m.sum())
    got = (on - zero)[m]
    assert np.abs(got).max() > 1e-3
    corr = np.corrcoef(got.ravel(), want[m].ravel())[0, 1]
    assert corr > 0.9, corr
    assert np.abs(got - want[m]).mean() < 0.25 * np.abs(want[m]).mean() + 1e-3


@pytest.mark.parametrize("name", ["sheet", "eyes"])
def test_renders_match_the_golden_ones(name, default_render):
    """The contact sheet (neutral, jawOpen, smile, surprise) and the eyes' close-up."""
    out, result = default_render
    image, golden = out / f"{name}.png", GOLDEN / f"blender_{name}.png"
    if os.environ.get("FACERIG_UPDATE_GOLDEN") == "1":
        golden.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(image, golden)
    import flip_evaluator as flip

    assert golden.exists(), f"{golden}: no golden image (FACERIG_UPDATE_GOLDEN=1 writes it)"
    _, mean, _ = flip.evaluate(str(golden), str(image), "LDR")
    (out / f"flip_{name}.json").write_text(json.dumps({"mean": float(mean)}))
    assert mean < FLIP_MAX[name], mean
