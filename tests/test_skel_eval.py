"""UsdSkel's evaluation of the written rig equals the Rust evaluation of the in-memory
rig (`facerig-usd rig evaluate` rebuilds it from the same inputs and computes
points + Σ w offsets itself; it never reads the USD file)."""

import json

import numpy as np
import pytest
from pxr import Gf, Usd, UsdGeom, UsdSkel

from conftest import SUBJECT, run, skel_deformed


def test_blendshape_query_matches_rust(binary, rig_usdc, tmp_path):
    stage = Usd.Stage.Open(str(rig_usdc))
    names = list(UsdSkel.Animation(stage.GetPrimAtPath("/FaceRig/Skel/Anim")).GetBlendShapesAttr().Get())
    rng = np.random.default_rng(20240615)
    vectors = rng.random((5, len(names))).astype(np.float32)
    weights = tmp_path / "weights.json"
    weights.write_text(json.dumps([[float(x) for x in v] for v in vectors]))
    out = tmp_path / "points.json"
    run(binary, "rig", "evaluate", *SUBJECT, "--weights", weights, "--out", out)
    rust = json.loads(out.read_text())
    assert rust["blendshapes"] == names
    assert len(rust["meshes"]) == 17
    worst = 0.0
    for k, v in enumerate(vectors):
        pxr_points = skel_deformed(stage, dict(zip(names, v)))
        assert set(pxr_points) == {m["path"] for m in rust["meshes"]}
        for m in rust["meshes"]:
            ours = np.array(m["points"][k], dtype=np.float32)
            theirs = pxr_points[m["path"]]
            assert ours.shape == theirs.shape, m["path"]
            worst = max(worst, float(np.abs(ours - theirs).max()))
    assert worst < 1e-5, f"max abs diff {worst} cm"


def test_named_weights_are_accepted(binary, rig_usdc, tmp_path):
    weights = tmp_path / "w.json"
    weights.write_text(json.dumps([{"jawOpen": 1.0}]))
    out = tmp_path / "p.json"
    run(binary, "rig", "evaluate", *SUBJECT, "--weights", weights, "--out", out)
    rust = {m["name"]: np.array(m["points"][0]) for m in json.loads(out.read_text())["meshes"]}
    stage = Usd.Stage.Open(str(rig_usdc))
    pxr_points = skel_deformed(stage, {"jawOpen": 1.0})
    assert np.abs(rust["Teeth"] - pxr_points["/FaceRig/Teeth"]).max() < 1e-5
    rest = np.array(UsdGeom.Mesh(stage.GetPrimAtPath("/FaceRig/Teeth")).GetPointsAttr().Get())
    assert np.abs(rust["Teeth"] - rest).max() > 1.0  # jawOpen moves the lower teeth by cm


def test_point_indices_are_valid(rig_usdc):
    stage = Usd.Stage.Open(str(rig_usdc))
    checked = 0
    for prim in stage.Traverse():
        if not prim.IsA(UsdSkel.BlendShape):
            continue
        shape = UsdSkel.BlendShape(prim)
        n = len(UsdGeom.Mesh(prim.GetParent()).GetPointsAttr().Get())
        ok, why = shape.ValidatePointIndices(shape.GetPointIndicesAttr().Get(), n)
        assert ok, f"{prim.GetPath()}: {why}"
        checked += 1
    assert checked > 500


def test_facs_tour_ramps_each_shape(rig_usdc):
    stage = Usd.Stage.Open(str(rig_usdc))
    anim = UsdSkel.Animation(stage.GetPrimAtPath("/FaceRig/Skel/Anim"))
    names = list(anim.GetBlendShapesAttr().Get())
    attr = anim.GetBlendShapeWeightsAttr()
    for i in [0, 26, 54]:
        for frame, expected in [(10 * i, 0.0), (10 * i + 2.5, 0.5), (10 * i + 5, 1.0), (10 * i + 7.5, 0.5), (10 * i + 10, 0.0)]:
            w = np.array(attr.Get(frame))
            assert w[i] == pytest.approx(expected), (names[i], frame)
            assert np.all(np.delete(w, i) == 0)


def test_gaze_rotates_the_eyeballs(rig_usdc):
    """eyeLook* move only the lids; the eye joints turn the eyeballs about their centres."""
    stage = Usd.Stage.Open(str(rig_usdc))
    anim = UsdSkel.Animation(stage.GetPrimAtPath("/FaceRig/Skel/Anim"))
    names = list(anim.GetBlendShapesAttr().Get())
    root = UsdSkel.Root(stage.GetPrimAtPath("/FaceRig"))
    cache = UsdSkel.Cache()
    cache.Populate(root, Usd.PrimDefaultPredicate)
    skel = UsdSkel.Skeleton(stage.GetPrimAtPath("/FaceRig/Skel"))
    centre_l = np.array(skel.GetBindTransformsAttr().Get()[2].ExtractTranslation())
    sq = cache.GetSkelQuery(skel)
    eye = stage.GetPrimAtPath("/FaceRig/EyeballLeft")
    skinning = cache.GetSkinningQuery(eye)
    rest = np.array(UsdGeom.Mesh(eye).GetPointsAttr().Get())
    front = int(np.argmax(rest[:, 2]))  # the cornea apex looks along +Z at rest

    def skinned(frame):
        xf = sq.ComputeSkinningTransforms(frame)
        pts = UsdGeom.Mesh(eye).GetPointsAttr().Get()
        from pxr import Vt
        pts = Vt.Vec3fArray(pts)
        assert skinning.ComputeSkinnedPoints(xf, pts, frame)
        return np.array(pts)

    rest_frame = skinned(0.0)
    assert np.abs(rest_frame - rest).max() < 1e-4
    for shape, axis, sign in [("eyeLookUp_L", 1, +1), ("eyeLookDown_L", 1, -1)]:
        frame = 10 * names.index(shape) + 5
        p = skinned(float(frame))
        # Rigid: distances to the centre are kept; the apex moves up or down.
        assert np.allclose(np.linalg.norm(p - centre_l, axis=1), np.linalg.norm(rest - centre_l, axis=1), atol=1e-4)
        assert sign * (p[front, axis] - rest[front, axis]) > 0.3, shape
    # Looking out turns the left eye away from the midline.
    frame = 10 * names.index("eyeLookOut_L") + 5
    p = skinned(float(frame))
    assert np.sign(p[front, 0] - rest[front, 0]) == np.sign(centre_l[0])
    assert abs(p[front, 0] - rest[front, 0]) > 0.3
