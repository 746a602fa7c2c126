"""Shared fixtures: the release binary (built once per session; a no-op when up to date)
and rigs generated into temporary folders. FaceRigAPI's plugin folder is put on
PXR_PLUGINPATH_NAME before pxr is imported, as a pipeline would."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
SCHEMA_DIR = REPO / "usd_schema"
os.environ["PXR_PLUGINPATH_NAME"] = os.pathsep.join(
    p for p in [str(SCHEMA_DIR), os.environ.get("PXR_PLUGINPATH_NAME", "")] if p
)
BINARY = REPO / "target" / "release" / "facerig-usd"
BLENDER_PYTHON = REPO / ".venv-blender" / "bin" / "python"
# scripts/test.sh makes every environment the tests need: under CI=true a missing one fails.
CI = os.environ.get("CI") == "true"


def require_blender():
    """Skips without the Blender environment, except under CI=true, where it fails."""
    if BLENDER_PYTHON.exists():
        return
    why = f"no Blender environment ({BLENDER_PYTHON}): run `bash scripts/python-env.sh`"
    if CI:
        pytest.fail(f"CI=true and {why}", pytrace=False)
    pytest.skip(why)
# The subject every shared rig is made from (a sampled identity: no scan file needed).
SUBJECT = ["--seed", "7", "--sigma", "1.0"]


@pytest.fixture(scope="session")
def binary():
    # --workspace, as scripts/test.sh builds: a `-p` build unifies other features and
    # rebuilds half the dependency graph (the example below cost 4.7 min that way).
    if os.environ.get("FACERIG_SKIP_CARGO_BUILD") != "1":
        subprocess.run(
            ["cargo", "build", "--release", "--locked", "--ignore-rust-version", "--quiet", "--workspace"],
            cwd=REPO,
            check=True,
        )
    assert BINARY.exists(), f"{BINARY} missing"
    return BINARY


# No CLI call of these tests takes a minute; one that runs ten has hung, and fails naming
# itself instead of holding CI until its time is up.
CLI_LIMIT_S = 600


def run(binary, *args, check=True):
    """Runs the CLI; returns the CompletedProcess (text)."""
    try:
        p = subprocess.run([str(binary), *map(str, args)], capture_output=True, text=True, timeout=CLI_LIMIT_S)
    except subprocess.TimeoutExpired as e:
        stderr = e.stderr.decode(errors="replace") if isinstance(e.stderr, bytes) else e.stderr or ""
        raise AssertionError(f"facerig-usd {' '.join(map(str, args))} did not finish in {CLI_LIMIT_S} s:\n{stderr}") from None
    if check and p.returncode != 0:
        raise AssertionError(f"facerig-usd {' '.join(map(str, args))} failed ({p.returncode}):\n{p.stderr}")
    return p


@pytest.fixture(scope="session")
def albedo_png(tmp_path_factory):
    """A 256² sRGB face-tile albedo with structure (so a wrong UV mapping would show)."""
    from PIL import Image
    import numpy as np

    n = 256
    u, v = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n))
    rgb = np.stack([0.55 + 0.3 * u, 0.4 + 0.2 * v, 0.35 + 0.1 * u * v], axis=-1)
    path = tmp_path_factory.mktemp("albedo") / "face_albedo.png"
    Image.fromarray((rgb * 255).astype("uint8"), "RGB").save(path)
    return path


def _generate(binary, out, fmt, albedo=None, subject=SUBJECT):
    args = ["generate", *subject, "--out", out, "--format", fmt]
    if albedo is not None:
        args += ["--albedo", albedo]
    p = run(binary, *args)
    rig = Path(p.stdout.strip())
    assert rig == Path(out) / f"rig.{fmt}", p.stdout
    return rig


@pytest.fixture(scope="session")
def rig_usdc(binary, tmp_path_factory, albedo_png):
    return _generate(binary, tmp_path_factory.mktemp("rig") / "usdc", "usdc", albedo_png)


@pytest.fixture(scope="session")
def rig_usda(binary, tmp_path_factory, albedo_png):
    return _generate(binary, tmp_path_factory.mktemp("rig") / "usda", "usda", albedo_png)


@pytest.fixture(scope="session")
def rig_usdz(binary, tmp_path_factory, albedo_png):
    return _generate(binary, tmp_path_factory.mktemp("rig") / "usdz", "usdz", albedo_png)


@pytest.fixture(scope="session")
def rig_grey(binary, tmp_path_factory):
    """No albedo: neutral grey tiles."""
    return _generate(binary, tmp_path_factory.mktemp("rig") / "grey", "usdc")


def report(rig):
    return json.loads((Path(rig).parent / "report.json").read_text())


def skel_deformed(stage, weights_by_name):
    """UsdSkel BlendShapeQuery deformed points (before skinning) per mesh path, for a
    {blendshape name: weight} map; weights are remapped to each mesh's own order."""
    import numpy as np
    from pxr import Usd, UsdSkel, Vt

    root = UsdSkel.Root(stage.GetPrimAtPath("/FaceRig"))
    anim = UsdSkel.Animation(stage.GetPrimAtPath("/FaceRig/Skel/Anim"))
    names = list(anim.GetBlendShapesAttr().Get())
    w = Vt.FloatArray([float(weights_by_name.get(n, 0.0)) for n in names])
    cache = UsdSkel.Cache()
    cache.Populate(root, Usd.PrimDefaultPredicate)
    out = {}
    for binding in cache.ComputeSkelBindings(root, Usd.PrimDefaultPredicate):
        for sq in binding.GetSkinningTargets():
            prim = sq.GetPrim()
            points = Vt.Vec3fArray(prim.GetAttribute("points").Get())
            if sq.HasBlendShapes():
                bsq = UsdSkel.BlendShapeQuery(UsdSkel.BindingAPI(prim))
                wm = sq.GetBlendShapeMapper().Remap(w)
                assert len(wm) == bsq.GetNumBlendShapes()
                sub_w, bs_idx, sub_idx = bsq.ComputeSubShapeWeights(wm)
                ok = bsq.ComputeDeformedPoints(
                    sub_w, bs_idx, sub_idx, bsq.ComputeBlendShapePointIndices(), bsq.ComputeSubShapePointOffsets(), points
                )
                assert ok, prim.GetPath()
            out[str(prim.GetPath())] = np.array(points, dtype=np.float32)
    return out


@pytest.fixture(scope="session")
def dynamic_fixture_binary():
    """rust/usd/examples/dynamic_fixture.rs: a rig with a dynamic skin and small valid
    texture files in the rig layout, with options `generate` does not have (all 55 shapes,
    --animate-weights, usdz)."""
    exe = REPO / "target" / "release" / "examples" / "dynamic_fixture"
    if os.environ.get("FACERIG_SKIP_CARGO_BUILD") != "1":
        subprocess.run(
            ["cargo", "build", "--release", "--locked", "--ignore-rust-version", "--quiet", "--workspace",
             "--example", "dynamic_fixture"],
            cwd=REPO,
            check=True,
        )
    assert exe.exists(), f"{exe} missing"
    return exe


def make_dynamic_rig(exe, out, *args):
    p = subprocess.run([str(exe), str(out), *map(str, args)], capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    return Path(p.stdout.strip())


@pytest.fixture(scope="session")
def dynamic_rig(dynamic_fixture_binary, tmp_path_factory):
    """All 55 blendshapes in 28 influence textures; usdc."""
    return make_dynamic_rig(dynamic_fixture_binary, tmp_path_factory.mktemp("dynamic") / "rig")


@pytest.fixture(scope="session")
def generated_dynamic_rig(binary, tmp_path_factory):
    """The real pipeline at a small size: one synthetic subject with 64² textures,
    `textures bake`, `generate --dynamic-textures` (about 3 s)."""
    base = tmp_path_factory.mktemp("pipeline")
    run(binary, "synth", "--subjects", "1", "--performances", "0", "--texture-res", "64", "--no-contact-sheet",
        "--out", base / "ds")
    run(binary, "textures", "bake", "--dataset", base / "ds", "--subject", "S0001", "--out", base / "bake")
    p = run(binary, "generate", "--dynamic-textures", base / "bake", "--out", base / "rig")
    return Path(p.stdout.strip())
