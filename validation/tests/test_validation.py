"""Render validation: real usd-core reads, real Mitsuba renders, a real synthetic subject.

    .venv/bin/python -m pytest validation/tests -q

One synthetic subject (256² textures, no performances) and its learned-compact rig with the
dynamic set are made once per session (about 5 s)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

from validation import config as C  # noqa: E402
from validation import metrics as M  # noqa: E402
from validation import render as R  # noqa: E402
from validation import scene as S  # noqa: E402
from validation.__main__ import main  # noqa: E402
from validation.dataset import Dataset, template_ids, template_parts  # noqa: E402
from validation.run import (BINARY, check_render, reference_maps, reference_parts, run_eval,  # noqa: E402
                            static_maps)
from validation.usdrig import open_rig, posed_parts  # noqa: E402

EXPR = "E04_AU6+AU12"


@pytest.fixture(scope="session")
def binary():
    if os.environ.get("FACERIG_SKIP_CARGO_BUILD") != "1":
        subprocess.run(["cargo", "build", "--release", "--locked", "--ignore-rust-version", "--quiet", "--workspace"],
                       cwd=REPO, check=True)
    assert BINARY.exists()
    return BINARY


def cli(binary, *args):
    p = subprocess.run([str(binary), *map(str, args)], capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    return p.stdout.strip()


@pytest.fixture(scope="session")
def subject(binary, tmp_path_factory):
    base = tmp_path_factory.mktemp("validation")
    db = base / "db"
    cli(binary, "synth", "--subjects", "1", "--performances", "0", "--texture-res", "256", "--no-contact-sheet",
        "--out", db)
    cli(binary, "textures", "bake", "--dataset", db, "--subject", "S0001", "--out", base / "bake")
    cli(binary, "generate", "--scan", db / "subjects/S0001/neutral.ply", "--albedo",
        db / "subjects/S0001/textures/neutral/albedo.<UDIM>.png", "--dynamic-textures", base / "bake",
        "--out", base / "rig")
    ds = Dataset(db)
    rig = open_rig(base / "rig")
    return ds, rig, base


def render_front(parts, maps, rig, res=256, spp=8):
    out = S.render_views(parts, maps, S.rest_camera(rig.parts), ["front"], res, spp, 1)
    return out.images["front"]


def test_same_rig_renders_identically(subject):
    ds, rig, _ = subject
    w = ds.true_weights("S0001", EXPR)
    a = render_front(posed_parts(rig, w), static_maps(rig), rig, res=96, spp=4)
    b = render_front(posed_parts(rig, w), static_maps(rig), rig, res=96, spp=4)
    assert a.shape == (96, 96, 4)
    assert a[..., 3].sum() > 0.2 * 96 * 96  # the head fills the frame
    assert np.array_equal(a, b)  # bitwise (box filter, fixed seed)


def test_conversion_keeps_positions_and_uvs(subject):
    """Mitsuba's vertex buffer holds exactly the UsdSkel-evaluated USD points; every face-vertex
    slot keeps its UV (moved into the unit tile, v flipped); triangles face outward."""
    ds, rig, _ = subject
    m = R.init()
    parts = posed_parts(rig, ds.true_weights("S0001", EXPR))
    meshes = R.to_trimeshes(list(parts.values()))
    bsdf = m.load_dict({"type": "diffuse"})
    for tm in meshes:
        part = parts[tm.name]
        params = m.traverse(R.mi_mesh(tm, bsdf))
        got = np.array(params["vertex_positions"], np.float32).reshape(-1, 3)
        assert np.array_equal(got, part.points[tm.source_point]), tm.name
        assert set(tm.source_point) == set(np.unique(part.indices)), tm.name  # every used point is there
        uv = np.array(params["vertex_texcoords"], np.float32).reshape(-1, 2)
        assert np.array_equal(np.array(params["faces"], np.uint32).reshape(-1, 3), tm.faces)
        # Slot by slot: (point, UV) of every face-vertex of the first triangle of each polygon.
        tri = R.triangulate(part)
        slots = tri[:, 0]
        verts = tm.faces[:, 0]
        assert np.array_equal(tm.source_point[verts], part.indices[slots])
        want = part.uv[part.uv_indices[slots]].astype(np.float64)
        assert np.allclose(uv[verts, 0], want[:, 0] - (part.tile - 1001), atol=1e-6)
        assert np.allclose(uv[verts, 1], 1.0 - want[:, 1], atol=1e-6)
    # Winding: most of the Face's triangle normals point away from the head's centre (lips,
    # nostrils and lids curl inwards: 84 % measured; the flipped winding gives 16 %).
    face = next(t for t in meshes if t.name == "Face")
    p = face.positions.astype(np.float64)
    f = face.faces
    n = np.cross(p[f[:, 1]] - p[f[:, 0]], p[f[:, 2]] - p[f[:, 0]])
    centre = np.concatenate([t.positions for t in meshes]).mean(0)
    outward = np.einsum("ij,ij->i", n, p[f].mean(1) - centre)
    assert (outward > 0).mean() > 0.75


def test_reference_mapping(subject, binary):
    """The reference takes the rig's topology with the true scan's points. Face and HeadNeck
    rest points are the neutral scan's bit for bit; every part maps to its own template range
    first, then to the Face vertices its seam copies stand for (equal positions)."""
    ds, rig, _ = subject
    neutral = ds.neutral("S0001")
    ranges = template_parts(binary)
    for name, part in rig.parts.items():
        ids = template_ids(part.points, neutral, ranges[name])
        a, b = ranges[name]
        assert np.array_equal(ids[: b - a + 1], np.arange(a, b + 1)), name
        assert np.array_equal(neutral[ids[b - a + 1:]], part.points[b - a + 1:]), name
        assert (ids[b - a + 1:] < a).all(), name  # copies are of lower parts
        if name in ("Face", "HeadNeck"):
            assert np.array_equal(neutral[ids], part.points), name
    with pytest.raises(ValueError):
        template_ids(rig.parts["Face"].points + 0.01, neutral)


def test_normal_map_from_displacement():
    flat = R.normal_map(np.zeros((8, 8)), 30.0)
    assert np.allclose(flat, [0.5, 0.5, 1.0])
    # Height rising along +u (columns): the normal tilts towards −u; along +v (up the image,
    # i.e. rising towards row 0): towards −v.
    ramp_u = R.normal_map(np.tile(np.arange(16.0), (16, 1)), 30.0)
    assert (ramp_u[..., 0] < 0.5).all() and np.allclose(ramp_u[..., 1], 0.5)
    ramp_v = R.normal_map(np.tile(np.arange(16.0)[::-1, None], (1, 16)), 30.0)
    assert (ramp_v[..., 1] < 0.5).all() and np.allclose(ramp_v[..., 0], 0.5)
    # Slope: 1 mm per texel over a 30 cm tile of 16 texels (18.75 mm per texel).
    n = ramp_u[4, 4] * 2 - 1
    assert n[0] / n[2] == pytest.approx(-1 / 18.75, rel=1e-6)


def test_thresholds_catch_a_wrong_texture_and_a_wrong_shape(subject, tmp_path):
    """With the CI config's thresholds (validation/configs/reduced.toml): the rig's own
    render passes; a wrong albedo (the sRGB face map read as linear data, the mistake of
    decoding a colour map with raw: True) fails; a wrong shape (jaw opened on top of the expression) fails."""
    from PIL import Image

    ds, rig, _ = subject
    cfg = C.load("reduced")
    w = ds.true_weights("S0001", EXPR)
    ranges = template_parts(BINARY)
    ids = {n: template_ids(p.points, ds.neutral("S0001"), ranges[n]) for n, p in rig.parts.items()}
    ref = R.to_srgb(render_front(reference_parts(rig, ds, "S0001", EXPR, ids),
                                 reference_maps(ds, "S0001", EXPR, 0.5), rig, cfg.res, cfg.spp))

    def verdict(parts, maps, config="learned-compact/static"):
        rgb, a = R.to_srgb(render_front(parts, maps, rig, cfg.res, cfg.spp))
        m, _ = M.compare(ref[0], ref[1], rgb, a)
        return m, check_render({"config": config, **m}, cfg)

    true_shape = reference_parts(rig, ds, "S0001", EXPR, ids)
    good_tex, fails = verdict(true_shape, static_maps(rig), "truth-shape/static")
    assert fails == [], good_tex
    good, fails = verdict(posed_parts(rig, w), static_maps(rig))
    assert fails == [], good
    wrong_tex = static_maps(rig)
    # An array is taken as linear values: the sRGB codes / 255 without decoding.
    wrong_tex[1001].albedo = np.asarray(Image.open(rig.textures[1001].albedo).convert("RGB"), np.float32) / 255.0
    m, fails = verdict(true_shape, wrong_tex, "truth-shape/static")
    print("good", good_tex, "wrong texture", m)
    assert fails, m
    assert m["flip"] > good_tex["flip"] * 1.5
    m, fails = verdict(posed_parts(rig, {**w, "jawOpen": 1.0}), static_maps(rig))
    print("wrong shape", m)
    assert fails, m
    assert m["flip"] > good["flip"] * 1.3


def test_run_exits_nonzero_when_a_threshold_is_crossed(subject, binary, tmp_path):
    """The whole command on the session's subject (one expression, 64², 2 spp): passes with
    lenient thresholds and writes the report; exits 1 naming the crossed one otherwise."""
    ds, _, _ = subject

    def run(thresholds):
        cfg = tmp_path / "c.toml"
        cfg.write_text(f"""[run]
subjects = 1
expressions = ["{EXPR}"]
res = 64
spp = 2
views = ["front"]
methods = ["template"]
dynamic = []
[thresholds.render]
"*" = {thresholds}
""")
        out = tmp_path / "out"
        return main(["run", "--config", str(cfg), "--dataset", str(ds.root), "--out", str(out), "--skip-eval",
                     "--binary", str(binary)]), out

    rc, out = run("{ flip_max = 0.5, psnr_min = 10.0 }")
    assert rc == 0
    res = json.loads((out / "results.json").read_text())
    assert [r["config"] for r in res["rows"]] == ["template/static", "truth-shape/static"]
    assert res["failures"] == []
    assert (out / "report.md").read_text().count("PASS") == 1
    assert (out / "images" / f"S0001_{EXPR}_front.png").exists()
    rc, out = run("{ psnr_min = 80.0 }")
    assert rc == 1
    assert "PSNR" in json.loads((out / "results.json").read_text())["failures"][0]


def test_eval_checks(subject, binary, tmp_path):
    """facerig-usd eval's figures against bounds and orderings: the truth floor lies below
    the template on the FACS scans; an impossible bound is reported as crossed."""
    ds, _, _ = subject
    cfg = C.Config(eval_methods=["template", "truth"], eval_thresholds={"template": {"facs_mm_max": 5.0},
                                                                        "truth": {"facs_mm_max": 0.001}},
                   eval_order=[["truth", "<", "template"]])
    ev = run_eval(cfg, ds, binary, tmp_path)
    checks = {c["what"]: c for c in ev["checks"]}
    assert checks["facs_mm: truth < template"]["ok"]
    assert checks["template facs_mm ≤ 5.0"]["ok"]
    assert not checks["truth facs_mm ≤ 0.001"]["ok"]


def test_eyes_lashes_and_teeth_are_in_the_scene(subject):
    """The whole head: the eyeballs (Sclera and Iris by GeomSubset), lashes, teeth, gums and
    tongue are read with their materials; the alpha tests become geometry — the sclera open
    over the cornea, the lash cards cut to their strands (the kept share of each card's UV
    area is the mask's share, measured independently at random points); and they change the
    render where they are: a lighter eye region at the neutral (the white of the eye where the
    openings were dark holes), the mouth at jawOpen."""
    from validation.usdrig import OTHER_PARTS

    ds, rig, _ = subject
    assert set(OTHER_PARTS) <= set(rig.parts)
    eye = rig.parts["EyeballLeft"]
    assert sorted(Path(m).name for m in eye.looks) == ["Iris", "Sclera"]
    lash_look = next(iter(rig.parts["EyelashesLeft"].looks.values()))
    assert lash_look.opacity is not None and lash_look.opacity_threshold == pytest.approx(0.3)
    meshes = {tm.name: tm for tm in R.to_trimeshes(list(rig.parts.values()))}
    pieces = {p.name: (p, look) for p, look in R.looked_meshes(meshes["EyeballLeft"])}
    sclera, _ = pieces["EyeballLeft_Sclera"]
    rho = np.hypot(sclera.uv[:, 0] - 0.5, sclera.uv[:, 1] - 0.5)[sclera.faces].mean(1)
    assert rho.min() > 0.08, rho.min()  # the cornea (alpha 0 inside ρ 0.09) is open
    assert "EyeballLeft_Iris" in pieces

    def uv_area(tm):
        e1, e2 = tm.uv[tm.faces[:, 1]] - tm.uv[tm.faces[:, 0]], tm.uv[tm.faces[:, 2]] - tm.uv[tm.faces[:, 0]]
        return 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]).sum()

    lashes = meshes["EyelashesLeft"]
    (strands, _), = R.looked_meshes(lashes)
    kept = uv_area(strands) / uv_area(lashes)
    mask = R.read_png(lash_look.opacity)[..., 0]
    rng = np.random.default_rng(0)
    f = lashes.faces[rng.integers(0, len(lashes.faces), 20000)]
    b = rng.dirichlet([1, 1, 1], len(f))
    uv = np.einsum("tk,tkc->tc", b, lashes.uv[f])
    h, w = mask.shape
    want = (mask[np.clip((uv[:, 1] * h).astype(int), 0, h - 1), np.clip((uv[:, 0] * w).astype(int), 0, w - 1)] >= 0.3).mean()
    assert 0.01 < want < 0.5, want  # strands, not a band
    assert kept == pytest.approx(want, rel=0.15), (kept, want)

    def lum(parts, weights):
        rgb, _ = R.to_srgb(render_front(posed_parts(rig, weights) if parts is None else parts, static_maps(rig), rig,
                                        res=128, spp=4))
        return rgb @ np.array([0.2126, 0.7152, 0.0722])

    skin_only = {n: p for n, p in posed_parts(rig, {}).items() if n not in OTHER_PARTS}
    whole, bare = lum(None, {}), lum(skin_only, {})
    # The frame's rows: the eyes at ~25 % of its height, the mouth at ~50–60 %.
    eyes = slice(0, int(0.4 * 128))
    changed = np.abs(whole - bare)[eyes] > 0.05
    assert changed.sum() > 20, changed.sum()
    assert whole[eyes][changed].mean() > bare[eyes][changed].mean() + 0.1  # white eyes where dark holes were
    jaw = {"jawOpen": 1.0}
    skin_jaw = {n: p for n, p in posed_parts(rig, jaw).items() if n not in OTHER_PARTS}
    mouth = (np.abs(lum(None, jaw) - lum(skin_jaw, jaw)) > 0.05)[int(0.42 * 128):]
    assert mouth.sum() > 20, mouth.sum()  # teeth, gums and tongue in the open mouth


def test_an_interrupted_run_resumes_from_its_finished_cases(subject, binary, tmp_path, capsys):
    """Each finished case is saved with the key of its settings, binary and code: a second
    run of the same command keeps them (same rows, pictures not rewritten) and renders only
    what is missing; other settings or --fresh render again."""
    ds, _, _ = subject
    exprs = ["E01_AU1+AU2", EXPR]
    cfg = tmp_path / "c.toml"

    def write_config(spp):
        cfg.write_text(f"""[run]
subjects = 1
expressions = {json.dumps(exprs)}
res = 48
spp = {spp}
views = ["front"]
methods = ["template"]
dynamic = []
[thresholds.render]
"*" = {{ flip_max = 0.9 }}
""")

    out = tmp_path / "out"

    def run(*extra):
        capsys.readouterr()
        assert main(["run", "--config", str(cfg), "--dataset", str(ds.root), "--out", str(out), "--skip-eval",
                     "--binary", str(binary), *extra]) == 0
        return json.loads((out / "results.json").read_text())["rows"], capsys.readouterr().out

    write_config(2)
    first, _ = run()
    cases = {e: out / "cases" / "S0001" / f"{e}.json" for e in exprs}
    assert all(c.is_file() for c in cases.values())
    kept_picture = out / "images" / "S0001" / exprs[0] / "front_template_static.png"
    stamp = kept_picture.stat().st_mtime_ns
    cases[EXPR].unlink()  # as if the run had been killed during its second case
    again, log = run()
    assert "1 of 2 cases finished earlier, kept" in log
    assert again == first
    assert kept_picture.stat().st_mtime_ns == stamp
    assert cases[EXPR].is_file()

    write_config(3)  # other settings: nothing is kept
    other, log = run()
    assert "finished earlier" not in log
    assert kept_picture.stat().st_mtime_ns != stamp
    stamp = kept_picture.stat().st_mtime_ns
    _, log = run("--fresh")
    assert "finished earlier" not in log and kept_picture.stat().st_mtime_ns != stamp


def test_sheet_puts_each_pose_side_by_side(subject, tmp_path):
    """`python -m validation sheet`: one tile per pose, in order; the open jaw's tile differs
    from the neutral's around the mouth, and an unknown shape is an error naming it."""
    _, rig, base = subject
    out = tmp_path / "sheet.png"
    assert main(["sheet", "--rig", str(base / "rig"), "--shapes", "neutral,jawOpen", "--view", "front",
                 "--res", "64", "--spp", "2", "--out", str(out)]) == 0
    from PIL import Image

    sheet = np.asarray(Image.open(out), dtype=np.float32)
    assert sheet.shape == (64, 128, 3)
    neutral, jaw = sheet[16:, :64], sheet[16:, 64:]  # below the labels
    assert np.abs(neutral - jaw).mean() > 0.5
    assert main(["sheet", "--rig", str(base / "rig"), "--shapes", "jawOpenn", "--out", str(tmp_path / "x.png")]) == 2
    assert not (tmp_path / "x.png").exists()
