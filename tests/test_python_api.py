"""The `facerig` Python package (rust/python): NumPy round trips, generate through
Python equals the CLI's rig file byte for byte, errors as Python exceptions with the
CLI's messages, the GIL released during long calls, eval equals the CLI's eval.json.

scripts/python-api.sh builds and installs the package into .venv (scripts/test.sh runs
it before these tests)."""

import json
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import run

try:
    import facerig
except ImportError as e:  # a failure, not a skip: scripts/test.sh installs the package
    raise ImportError(f"{e}: build and install it with bash scripts/python-api.sh") from e

# The fastest method: these tests are about the binding, the methods have their own.
FAST = "template"


@pytest.fixture(scope="module")
def template():
    return facerig.Template.load()


@pytest.fixture(scope="module")
def sampled(binary, tmp_path_factory):
    """The CLI's sampled identity (seed 7) as an OBJ scan."""
    path = tmp_path_factory.mktemp("scan") / "neutral.obj"
    run(binary, "sample", "--seed", "7", "--out", path)
    return path


@pytest.fixture(scope="module")
def fast_rig(template):
    return facerig.generate(template.sample_identity(7), template=template, blendshapes=FAST)


def cli_error(binary, *args):
    p = run(binary, *args, check=False)
    assert p.returncode != 0
    assert p.stderr.startswith("error: "), p.stderr
    return p.stderr[len("error: "):].strip()


# ---------------------------------------------------------------- arrays


def test_template(template):
    assert template.vertex_count > 10000
    assert len(template.blendshape_names) == 55
    assert template.blendshape_names[-2:] == ["PupilDilate_L", "PupilDilate_R"]
    n = template.neutral
    assert n.positions.dtype == np.float32 and n.positions.shape == (template.vertex_count, 3)
    assert n.face_counts.sum() == len(n.face_indices)
    tri = n.triangles()
    assert tri.shape[1] == 3 and tri.max() < template.vertex_count
    # The default template is loaded once per process.
    assert facerig.Template.load().id == template.id


def test_sample_identity_is_the_clis(binary, template, sampled):
    mesh = template.sample_identity(7, 1.0)
    cli = facerig.read_mesh(sampled)
    assert mesh.positions.dtype == np.float32
    assert np.array_equal(mesh.positions, cli.positions)  # bit for bit: OBJ keeps f32 exactly
    assert mesh.source == "sampled identity (seed 7, sigma 1)"
    assert cli.source == str(sampled)
    assert not np.array_equal(template.sample_identity(8).positions, mesh.positions)


def test_mesh_keeps_the_array_and_round_trips(tmp_path):
    pts = np.random.default_rng(1).normal(size=(5, 3)).astype(np.float32)
    m = facerig.Mesh(pts, face_counts=[3, 4], face_indices=[0, 1, 2, 1, 2, 3, 4])
    # No copy in: the mesh's points are the caller's array.
    assert m.positions is pts or np.shares_memory(m.positions, pts)
    pts[0, 0] = 42.0
    assert m.positions[0, 0] == 42.0
    for ext in ("ply", "obj"):
        m.write(tmp_path / f"m.{ext}")
        back = facerig.read_mesh(tmp_path / f"m.{ext}")
        assert np.array_equal(back.positions, pts)
        assert list(back.face_counts) == [3, 4] and list(back.face_indices) == [0, 1, 2, 1, 2, 3, 4]
        # Out: the array is the mesh's own, not a copy made per access.
        assert np.shares_memory(back.positions, back.positions)
        assert back.positions.flags.c_contiguous


def test_dtype_and_shape_errors(template):
    with pytest.raises(TypeError, match="float32.*float64"):
        facerig.Mesh(np.zeros((4, 3)))
    with pytest.raises(facerig.InputError, match=r"shape \(N, 3\), got \[4, 2\]"):
        facerig.Mesh(np.zeros((4, 2), np.float32))
    with pytest.raises(TypeError, match="numpy.ndarray"):
        facerig.Mesh([[0.0, 0.0, 0.0]])
    with pytest.raises(ValueError, match="face_indices: vertex 9 is out of range"):
        facerig.Mesh(np.zeros((4, 3), np.float32), [3], [0, 1, 9])
    with pytest.raises(facerig.InputError, match=f"neutral: 10 points where the template has {template.vertex_count}"):
        facerig.generate(np.zeros((10, 3), np.float32), template=template)
    with pytest.raises(TypeError, match="neutral: expected a path, a facerig.Mesh"):
        facerig.generate(12, template=template)


def test_rig_arrays(fast_rig, template):
    n, s = template.vertex_count, len(template.blendshape_names)
    neutral, deltas = fast_rig.neutral, fast_rig.deltas
    assert neutral.dtype == np.float32 and neutral.shape == (n, 3)
    assert deltas.dtype == np.float32 and deltas.shape == (s, n, 3)
    assert fast_rig.blendshape_names == template.blendshape_names
    # Cached and read-only: the same memory every time, not to be edited.
    assert fast_rig.deltas is deltas or np.shares_memory(fast_rig.deltas, deltas)
    assert not deltas.flags.writeable and not neutral.flags.writeable
    with pytest.raises(ValueError):
        neutral[0, 0] = 1.0
    jaw = fast_rig.blendshape_names.index("jawOpen")
    assert np.abs(deltas[jaw]).max() > 0.5  # cm: the jaw opens
    assert fast_rig.counts["blendshapes"] == s


def test_evaluate(fast_rig):
    s = len(fast_rig.blendshape_names)
    assert np.array_equal(fast_rig.evaluate(np.zeros(s, np.float32)), fast_rig.neutral)
    rng = np.random.default_rng(3)
    w = rng.uniform(0, 1, size=(4, s)).astype(np.float32)
    batch = fast_rig.evaluate(w)
    assert batch.shape == (4,) + fast_rig.neutral.shape and batch.dtype == np.float32
    want = fast_rig.neutral[None] + np.einsum("ks,snc->knc", w, fast_rig.deltas)
    assert np.abs(batch - want).max() < 1e-4
    jaw = fast_rig.blendshape_names.index("jawOpen")
    by_name = fast_rig.evaluate({"jawOpen": 0.5})
    assert np.abs(by_name - (fast_rig.neutral + 0.5 * fast_rig.deltas[jaw])).max() < 1e-5
    # Lists and float64 are converted.
    assert np.array_equal(fast_rig.evaluate([0.0] * s), fast_rig.neutral)
    with pytest.raises(facerig.InputError, match=f"weights: 3 weights, the rig has {s} blendshapes"):
        fast_rig.evaluate(np.zeros(3))
    with pytest.raises(facerig.InputError, match="no blendshape nope"):
        fast_rig.evaluate({"nope": 1.0})


# ---------------------------------------------------------------- bit equality with the CLI


def test_generate_scan_equals_the_cli(binary, sampled, albedo_png, tmp_path, template):
    """A scan path with an albedo and the default method: the output folder's rig file,
    and Rig.write_usd, are the CLI's bytes."""
    cli = tmp_path / "cli"
    run(binary, "generate", "--scan", sampled, "--albedo", albedo_png, "--format", "usda", "--out", cli)
    rig = facerig.generate(str(sampled), template=template, albedo=albedo_png, format="usda", out=tmp_path / "py")
    assert rig.method == "learned-compact"
    assert Path(rig.path) == tmp_path / "py" / "rig.usda"
    want = (cli / "rig.usda").read_bytes()
    assert (tmp_path / "py" / "rig.usda").read_bytes() == want
    assert sorted(p.name for p in (tmp_path / "py" / "textures").iterdir()) == sorted(
        p.name for p in (cli / "textures").iterdir()
    )
    (tmp_path / "alone").mkdir()
    rig.write_usd(tmp_path / "alone" / "rig.usda", format="usda")
    assert (tmp_path / "alone" / "rig.usda").read_bytes() == want
    report = json.loads((cli / "report.json").read_text())
    assert rig.inputs["digest"] == report["inputs"]["digest"]
    assert rig.inputs["scan"] == sampled.name


def test_generate_sampled_identity_equals_the_cli(rig_usda, albedo_png, tmp_path, template):
    """A sampled identity Mesh is recorded as the CLI's default subject (seed 7, no
    --scan): the same bytes as the shared CLI rig (conftest's rig_usda)."""
    rig = facerig.generate(template.sample_identity(7, 1.0), template=template, albedo=albedo_png)
    rig.write_usd(tmp_path / "rig.usda")
    assert (tmp_path / "rig.usda").read_bytes() == rig_usda.read_bytes()


def test_generate_array_equals_the_cli_on_its_ply(binary, template, tmp_path):
    """An edited array is rigged as the PLY scan Mesh.write makes of it."""
    mesh = template.sample_identity(7)
    mesh.positions[:] *= np.float32(1.02)  # in place: the mesh is no longer the sample
    assert mesh.source is None
    scan = tmp_path / "neutral.ply"
    facerig.Mesh(mesh.positions).write(scan)
    run(binary, "generate", "--scan", scan, "--blendshapes", FAST, "--format", "usdc", "--out", tmp_path / "cli")
    rig = facerig.generate(mesh.positions, template=template, blendshapes=FAST)
    rig.write_usd(tmp_path / "rig.usdc")
    assert (tmp_path / "rig.usdc").read_bytes() == (tmp_path / "cli" / "rig.usdc").read_bytes()
    assert rig.inputs["scan"] == "neutral.ply"


def test_generate_dynamic_textures_equals_the_cli(generated_dynamic_rig, tmp_path, template):
    """With a baked dynamic texture set (conftest: synth → textures bake → generate
    --dynamic-textures): the same rig file and skin.mtlx, the same texture files."""
    cli = generated_dynamic_rig.parent
    bake = cli.parent / "bake"
    rig = facerig.generate(None, template=template, dynamic_textures=bake, out=tmp_path / "py")
    py = Path(rig.path).parent
    assert Path(rig.path).read_bytes() == generated_dynamic_rig.read_bytes()
    assert (py / "skin.mtlx").read_bytes() == (cli / "skin.mtlx").read_bytes()
    files = lambda d: sorted(str(p.relative_to(d)) for p in d.rglob("*") if p.is_file() and p.name != "report.json")
    assert files(py) == files(cli)
    with pytest.raises(facerig.InputError, match="dynamic_textures needs out="):
        facerig.generate(None, template=template, dynamic_textures=bake)


def test_every_cli_method_is_accepted(binary):
    help_text = run(binary, "generate", "--help").stdout
    for m in facerig.BLENDSHAPE_METHODS:
        assert m in help_text
    assert set(facerig.BLENDSHAPE_METHODS) == {"template", "dt", "learned", "learned-estimation", "learned-compact"}


# ---------------------------------------------------------------- errors


def test_missing_file_is_file_error_with_the_clis_message(binary, tmp_path, template):
    missing = tmp_path / "missing.obj"
    with pytest.raises(facerig.FileError) as e:
        facerig.read_mesh(missing)
    assert isinstance(e.value, OSError) and isinstance(e.value, facerig.FacerigError)
    assert str(e.value) == cli_error(binary, "mesh", "info", missing)
    with pytest.raises(OSError) as e:
        facerig.generate(str(missing), template=template, blendshapes=FAST)
    assert str(e.value) == cli_error(binary, "generate", "--scan", missing, "--blendshapes", FAST, "--out", tmp_path / "o")


def test_broken_scan_is_input_error_with_the_clis_message(binary, tmp_path, template):
    bad = tmp_path / "broken.obj"
    bad.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 x\n")
    with pytest.raises(facerig.InputError) as e:
        facerig.read_mesh(bad)
    assert isinstance(e.value, ValueError)
    assert str(e.value) == cli_error(binary, "mesh", "info", bad)
    with pytest.raises(facerig.InputError) as e:
        facerig.generate(bad, template=template, blendshapes=FAST, out=tmp_path / "o")
    assert str(e.value) == cli_error(binary, "generate", "--scan", bad, "--blendshapes", FAST, "--out", tmp_path / "o")
    assert not (tmp_path / "o").exists()  # nothing partial left behind


def test_bad_options(template, tmp_path, albedo_png):
    with pytest.raises(facerig.InputError, match="unknown blendshapes method 'nope' \\(one of: template, dt"):
        facerig.generate(None, template=template, blendshapes="nope")
    with pytest.raises(facerig.InputError, match="unknown iris colour 'red'"):
        facerig.generate(None, template=template, iris="red")
    with pytest.raises(facerig.InputError, match="unknown USD format"):
        facerig.generate(None, template=template, format="fbx")
    with pytest.raises(facerig.InputError, match="seed and sigma"):
        facerig.generate(template.sample_identity(1), template=template, seed=3)
    with pytest.raises(facerig.FileError, match="albedo file not found"):
        facerig.generate(None, template=template, albedo=tmp_path / "none.png")
    rig = facerig.generate(None, template=template, blendshapes=FAST)
    with pytest.raises(facerig.InputError, match="does not match format 'usda'"):
        rig.write_usd(tmp_path / "rig.usdc", format="usda")
    with pytest.raises(facerig.InputError, match="unsupported USD format"):
        rig.write_usd(tmp_path / "rig.fbx")


def test_texture_networks_and_registration_options_are_the_clis(binary, template, tmp_path, albedo_png):
    """The options Python gained with the pipeline: the same checks and messages as the
    CLI's flags, before any work (the texture networks' rig itself is the CLI's code:
    rust/cli/tests/texture_nets.rs runs it end to end)."""
    with pytest.raises(facerig.InputError, match="texture_networks needs out="):
        facerig.generate(None, template=template, albedo=albedo_png, texture_networks=True)
    out = tmp_path / "o"
    with pytest.raises(facerig.InputError) as e:
        facerig.generate(None, template=template, texture_networks=True, out=out)
    assert str(e.value) == cli_error(binary, "generate", "--texture-networks", "--out", out)
    assert "needs the face tile's albedo" in str(e.value) and not out.exists()
    with pytest.raises(facerig.InputError, match="--texture-res 32: must be 64–4096"):
        facerig.generate(None, template=template, albedo=albedo_png, texture_networks=True, texture_res=32, out=out)
    with pytest.raises(facerig.InputError, match="texture-res sets the --texture-networks maps' size"):
        facerig.generate(None, template=template, texture_res=128, out=out)
    with pytest.raises(facerig.InputError, match="--units is an option of a raw scan's registration: it needs --scan"):
        facerig.generate(None, template=template, units="mm")
    with pytest.raises(facerig.InputError, match="unknown axis \"sideways\""):
        facerig.generate(None, template=template, up="sideways")
    assert not out.exists()


# ---------------------------------------------------------------- GIL


def test_long_calls_release_the_gil(template):
    """Python threads keep running while generate works in Rust."""
    ticks = []
    done = threading.Event()

    def work():
        try:
            facerig.generate(None, template=template, blendshapes=FAST)
        finally:
            done.set()

    t = threading.Thread(target=work)
    start = time.perf_counter()
    t.start()
    while not done.is_set():
        ticks.append(time.perf_counter())
        time.sleep(0.005)
    t.join()
    took = time.perf_counter() - start
    assert took > 0.2, "generate too fast to tell"
    # With the GIL held for the whole call the loop would tick once or twice.
    assert len(ticks) > 10, (len(ticks), took)


# ---------------------------------------------------------------- eval


def test_eval_equals_the_clis_eval_json(binary, tmp_path, template):
    ds = tmp_path / "ds"
    run(binary, "synth", "--subjects", "3", "--performances", "1", "--no-contact-sheet", "--out", ds)
    run(binary, "eval", "--dataset", ds, "--methods", "template,truth", "--out", tmp_path / "eval")
    want = json.loads((tmp_path / "eval" / "eval.json").read_text())
    got = facerig.eval(ds, ["template", "truth"], template=template)
    for table in (want, got):  # timings differ run to run
        for rows in table.values():
            for row in rows.values():
                row.pop("seconds_per_subject")
    assert got == want
    assert got and all(set(rows) == {"template", "truth"} for rows in got.values())
    with pytest.raises(facerig.InputError, match="unknown method 'nope'"):
        facerig.eval(ds, ["nope"], template=template)
    with pytest.raises(facerig.InputError):
        facerig.eval(ds, ["template"], splits=["validation"], template=template)


# ---------------------------------------------------------------- example


def test_preview_example(sampled, tmp_path):
    """scripts/python_api_preview.py renders the neutral and three expressions, and the
    expressions differ from the neutral."""
    import subprocess
    import sys

    from PIL import Image

    from conftest import REPO

    out = tmp_path / "preview.png"
    p = subprocess.run(
        [sys.executable, REPO / "scripts" / "python_api_preview.py", sampled, "--out", out, "--size", "96",
         "--blendshapes", FAST],
        capture_output=True, text=True,
    )
    assert p.returncode == 0, p.stderr
    image = np.asarray(Image.open(out).convert("L"), dtype=np.float32)
    assert image.shape == (96 + 28, 4 * 96)
    panels = [image[28:, k * 96:(k + 1) * 96] for k in range(4)]
    assert panels[0].std() > 10  # a face, not an empty frame
    for k in (1, 2, 3):
        assert np.abs(panels[k] - panels[0]).mean() > 0.5, k
