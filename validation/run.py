"""The validation run: synthetic subjects → rigs per method → Mitsuba renders of the rig and
of the true expression → metrics and thresholds → report; plus `facerig-usd eval`'s Table 2
figures against their thresholds."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import time
from pathlib import Path

import numpy as np

from . import metrics as M
from . import render as R
from . import scene as S
from .config import Config
from .dataset import Dataset, template_ids, template_parts
from .usdrig import REPO, open_rig, posed_parts

BINARY = REPO / "target" / "release" / "facerig-usd"


def log(msg):
    print(f"validation: {msg}", flush=True)


def cli(binary, *args):
    p = subprocess.run([str(binary), *map(str, args)], capture_output=True, text=True)
    if p.returncode != 0:
        raise RuntimeError(f"facerig-usd {' '.join(map(str, args))} failed ({p.returncode}):\n{p.stderr}")
    return p.stdout.strip()


def make_dataset(binary, cfg, out):
    """`facerig-usd synth` with the config's size; reused when it exists with the same
    settings (a stamp beside it)."""
    stamp = out.parent / f"{out.name}.settings.json"
    want = {"subjects": cfg.subjects or 2, "texture_res": cfg.texture_res, "seed": cfg.synth_seed}
    if out.exists() and stamp.exists() and json.loads(stamp.read_text()) == want:
        return out
    cli(binary, "synth", "--subjects", want["subjects"], "--seed", cfg.synth_seed, "--texture-res", cfg.texture_res,
        "--no-contact-sheet", "--out", out, "--force")
    stamp.write_text(json.dumps(want))
    return out


def subject_rigs(binary, ds, subject, cfg, work):
    """One rig per method, all with the subject's dynamic texture set (its neutral maps are the
    'static' textures, the same for every method)."""
    base = work / subject
    bake = base / "bake"
    if not (bake / "dynamic.json").exists():
        cli(binary, "textures", "bake", "--dataset", ds.root, "--subject", subject, "--out", bake)
    rigs = {}
    for m in cfg.methods:
        out = base / f"rig-{m}"
        cli(binary, "generate", "--scan", ds.subject_dir(subject) / "neutral.ply", "--albedo",
            ds.subject_dir(subject) / "textures" / "neutral" / "albedo.<UDIM>.png", "--dynamic-textures", bake,
            "--blendshapes", m, "--out", out, "--force")
        rigs[m] = open_rig(out)
    return rigs


def static_maps(rig):
    """The rig's own neutral maps per tile; a tile whose material has no specular map (the
    head's SkinHead carries albedo only) gets the face tile's mean specular intensity."""
    face_spec = R.read_exr(rig.textures[1001].specular) if rig.textures[1001].specular else None
    out = {}
    for tile, t in rig.textures.items():
        default = float(face_spec.mean()) if face_spec is not None else 0.5
        out[tile] = S.maps_from_files(t.albedo, t.specular, t.displacement, t.roughness, default)
    return out


def dynamic_maps(binary, rig, weights, out_dir):
    """`facerig-usd textures blend` for the weight vector: face-tile maps; the other tiles keep
    their static maps (the set covers 1001 only)."""
    w = out_dir / "weights.json"
    out_dir.mkdir(parents=True, exist_ok=True)
    w.write_text(json.dumps({k: float(v) for k, v in weights.items()}))
    blend = out_dir / "blend"
    cli(binary, "textures", "blend", "--rig", rig.folder, "--weights", w, "--out", blend)
    maps = static_maps(rig)
    r = maps[1001].roughness
    maps[1001] = S.maps_from_files(blend / "albedo.1001.png", blend / "specular.1001.exr",
                                   blend / "displacement.1001.exr", r)
    return maps


def reference_maps(ds, subject, expression, roughness):
    """The true expression maps on the face tile, the true neutral maps elsewhere."""
    out = {}
    for tile in ds.meta["textures"]["neutral_tiles"]:
        key = expression if tile in ds.meta["textures"]["expression_tiles"] else "neutral"
        out[tile] = S.maps_from_files(ds.texture(subject, key, "albedo", tile), ds.texture(subject, key, "specular", tile),
                                      ds.texture(subject, key, "displacement", tile), roughness)
    return out


def reference_parts(rig, ds, subject, expression, ids):
    """The rig's skin parts (topology, UVs) with the true expression's points: rendered through
    the same code as the rig, so only geometry and maps differ."""
    e = ds.expression_points(subject, expression)
    return {n: p.with_points(e[ids[n]]) for n, p in rig.parts.items()}


def to_u8(rgb):
    """A display image in [0, 1] as 8-bit, rounded."""
    return (np.clip(rgb, 0, 1) * 255 + 0.5).astype(np.uint8)


def save_png(path, rgb):
    from PIL import Image

    path.parent.mkdir(parents=True, exist_ok=True)
    # Level 1: these are review pictures, rewritten every run; on 60 of the reduced run's
    # pictures the default level 6 took 2.5x as long for files 3.6 % smaller.
    Image.fromarray(to_u8(rgb)).save(path, compress_level=1)


TRUTH_SHAPE = "truth-shape"


def labels(cfg):
    """Configurations: each method's rig with its static maps, the dynamic ones with blended
    maps, and 'truth-shape' — the reference geometry with the rig's static and dynamic maps.
    The last two isolate the textures: with the same geometry and seed every sample path is
    the reference's, so noise cancels and only the maps differ (a tight, sensitive check)."""
    out = [f"{m}/static" for m in cfg.methods]
    out += [f"{m}/dynamic" for m in cfg.dynamic if m in cfg.methods]
    out += [f"{TRUTH_SHAPE}/static"] + ([f"{TRUTH_SHAPE}/dynamic"] if cfg.dynamic else [])
    return out


def check_render(row, cfg):
    t = cfg.render_thresholds.get(row["config"], cfg.render_thresholds.get("*", {}))
    bad = []
    if "psnr_min" in t and row["psnr"] < t["psnr_min"]:
        bad.append(f"PSNR {row['psnr']:.2f} < {t['psnr_min']}")
    if "ssim_min" in t and row["ssim"] < t["ssim_min"]:
        bad.append(f"SSIM {row['ssim']:.4f} < {t['ssim_min']}")
    if "flip_max" in t and row["flip"] > t["flip_max"]:
        bad.append(f"FLIP {row['flip']:.4f} > {t['flip_max']}")
    return bad


def file_digest(path):
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def case_key(cfg: Config, ds: Dataset, binary):
    """What a case's rows depend on: the render settings, the database, the binary that
    made the rigs and this package's code. Thresholds are left out on purpose: a finished
    case is judged again under the current ones, so recalibrating them re-renders nothing."""
    code = hashlib.sha256()
    for f in sorted(Path(__file__).resolve().parent.glob("*.py")):
        code.update(f.name.encode() + f.read_bytes())
    settings = {"res": cfg.res, "spp": cfg.spp, "seed": cfg.seed, "views": cfg.views, "methods": cfg.methods,
                "dynamic": cfg.dynamic, "texture_res": cfg.texture_res, "variant": R.VARIANT,
                "dataset": str(Path(ds.root).resolve()), "dataset_meta": ds.meta,
                "binary": file_digest(binary), "code": code.hexdigest()}
    return hashlib.sha256(json.dumps(settings, sort_keys=True, default=str).encode()).hexdigest()


def case_file(out: Path, subject, expression):
    return out / "cases" / subject / f"{expression}.json"


def finished_case(path: Path, key):
    """A case's rows from an earlier, interrupted run with the same key, else None."""
    try:
        saved = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return saved if saved.get("key") == key else None


def save_case(path: Path, key, rows, timings):
    """Written whole or not at all (a run killed here leaves no half case to resume from)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps({"key": key, "rows": rows, "timings": timings}))
    os.replace(tmp, path)


def run_renders(cfg: Config, ds: Dataset, binary, out: Path, subjects=None):
    """Every (subject, expression, view): the reference and each configuration, metrics,
    pictures. Returns the result rows and timing records.

    Each finished (subject, expression) is saved under OUT/cases/ with the key of what it
    depends on (`case_key`); a run interrupted and started again with the same command
    skips the finished cases (their rows re-judged under the current thresholds), so the
    hours-long full configuration can be run in pieces."""
    work = out / "work"
    rows, timings = [], []
    subjects = subjects or ds.subjects[: cfg.subjects or None]
    key = case_key(cfg, ds, binary)
    plan = []
    for subject in subjects:
        exprs = cfg.expressions or ds.expressions(subject)
        plan.append((subject, [e for e in exprs if e in set(ds.expressions(subject))]))
    total = sum(len(e) for _, e in plan)
    done = 0
    for subject, exprs in plan:
        todo = []
        for expression in exprs:
            saved = finished_case(case_file(out, subject, expression), key)
            if saved is None:
                todo.append(expression)
                continue
            for row in saved["rows"]:
                row["failures"] = check_render(row, cfg)
            rows += saved["rows"]
            timings += saved["timings"]
            done += 1
        if len(todo) < len(exprs):
            log(f"{subject}: {len(exprs) - len(todo)} of {len(exprs)} cases finished earlier, kept")
        if not todo:
            continue
        t0 = time.perf_counter()
        rigs = subject_rigs(binary, ds, subject, cfg, work)
        log(f"{subject}: {len(rigs)} rigs in {time.perf_counter() - t0:.1f} s")
        first = rigs[cfg.methods[0]]
        neutral = ds.neutral(subject)
        ranges = template_parts(binary)
        ids = {n: template_ids(p.points, neutral, ranges[n]) for n, p in first.parts.items()}
        camera = S.rest_camera(first.parts)
        for expression in todo:
            case_rows, case_timings = [], []
            weights = ds.true_weights(subject, expression)
            ref_parts = reference_parts(first, ds, subject, expression, ids)
            ref = S.render_views(ref_parts,
                                 reference_maps(ds, subject, expression, first.textures[1001].roughness),
                                 camera, cfg.views, cfg.res, cfg.spp, cfg.seed)
            case_timings.append({"what": "reference", "subject": subject, "expression": expression, **ref.seconds})
            ref_disp = {v: R.to_srgb(img) for v, img in ref.images.items()}
            case_dir = out / "images" / subject / expression
            for v, (rgb, _) in ref_disp.items():
                save_png(case_dir / f"{v}_reference.png", rgb)
            for label in labels(cfg):
                method, tex = label.split("/")
                texture_rig = rigs[(cfg.dynamic or cfg.methods)[0]] if method == TRUTH_SHAPE else rigs[method]
                maps = static_maps(texture_rig) if tex == "static" else dynamic_maps(
                    binary, texture_rig, weights, work / subject / expression / method)
                parts = ref_parts if method == TRUTH_SHAPE else posed_parts(rigs[method], weights)
                rr = S.render_views(parts, maps, camera, cfg.views, cfg.res, cfg.spp, cfg.seed)
                case_timings.append({"what": label, "subject": subject, "expression": expression, **rr.seconds})
                for v, img in rr.images.items():
                    rgb, alpha = R.to_srgb(img)
                    m, err = M.compare(ref_disp[v][0], ref_disp[v][1], rgb, alpha)
                    tag = label.replace("/", "_")
                    save_png(case_dir / f"{v}_{tag}.png", rgb)
                    save_png(case_dir / f"{v}_{tag}_flip.png", M.magma(err))
                    row = {"subject": subject, "expression": expression, "view": v, "config": label, **m}
                    row["failures"] = check_render(row, cfg)
                    case_rows.append(row)
            save_case(case_file(out, subject, expression), key, case_rows, case_timings)
            rows += case_rows
            timings += case_timings
            done += 1
            log(f"[{done}/{total}] {subject} {expression}: " + ", ".join(
                f"{r['config']} {r['view']} FLIP {r['flip']:.4f}" for r in case_rows))
    return rows, timings


def run_eval(cfg: Config, ds: Dataset, binary, out: Path):
    """`facerig-usd eval` on the same database and the Table 2 figures against thresholds:
    per method and split an upper bound on the FACS (and performance) error, and orderings
    (e.g. truth < template) on the FACS error."""
    ev = out / "eval"
    args = ["eval", "--dataset", ds.root, "--methods", ",".join(cfg.eval_methods), "--out", ev]
    if cfg.eval_splits:
        args += ["--split", ",".join(cfg.eval_splits)]
    t0 = time.perf_counter()
    cli(binary, *args)
    seconds = time.perf_counter() - t0
    table = json.loads((ev / "eval.json").read_text())
    checks = []
    for split, methods in table.items():
        if not isinstance(methods, dict):
            continue
        for method, fig in methods.items():
            if not isinstance(fig, dict) or "facs_mm" not in fig:
                continue
            for key, bound in cfg.eval_thresholds.get(method, {}).items():
                figure = key.removesuffix("_max")
                value = fig.get(figure)
                if value is None or (figure == "performance_mm" and fig.get("performance_scans", 0) == 0):
                    continue
                checks.append({"split": split, "what": f"{method} {figure} ≤ {bound}", "value": value,
                               "ok": bool(value <= bound)})
        for a, op, b in cfg.eval_order:
            if a in methods and b in methods:
                va, vb = methods[a]["facs_mm"], methods[b]["facs_mm"]
                ok = va < vb if op == "<" else va > vb
                checks.append({"split": split, "what": f"facs_mm: {a} {op} {b}", "value": [va, vb], "ok": bool(ok)})
    return {"table": table, "checks": checks, "seconds": seconds, "markdown": (ev / "eval.md").read_text()}


def main_run(cfg: Config, out: Path, dataset=None, binary=BINARY, skip_eval=False, fresh=False):
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if fresh:
        shutil.rmtree(out / "cases", ignore_errors=True)
    t_all = time.perf_counter()
    if dataset is None:
        dataset = make_dataset(binary, cfg, out / "db")
    ds = Dataset(dataset)
    if not ds.has_textures():
        raise ValueError(f"{dataset}: no skin textures (make it with facerig-usd synth --texture-res N)")
    R.init()
    t0 = time.perf_counter()
    rows, timings = run_renders(cfg, ds, binary, out)
    render_s = time.perf_counter() - t0
    evaluation = None if skip_eval else run_eval(cfg, ds, binary, out)
    results = {
        "config": str(cfg.path) if cfg.path else None,
        "dataset": str(dataset),
        "variant": R.VARIANT,
        "res": cfg.res, "spp": cfg.spp, "seed": cfg.seed, "views": cfg.views,
        "rows": rows,
        "timings": timings,
        "render_stage_s": render_s,
        "eval": evaluation and {k: evaluation[k] for k in ("table", "checks", "seconds")},
        "total_s": time.perf_counter() - t_all,
    }
    failures = [f"{r['subject']} {r['expression']} {r['view']} {r['config']}: {f}" for r in rows for f in r["failures"]]
    if evaluation:
        failures += [f"eval {c['split']}: {c['what']} (value {c['value']})" for c in evaluation["checks"] if not c["ok"]]
    results["failures"] = failures
    (out / "results.json").write_text(json.dumps(results, indent=1))
    from .report import write_report

    write_report(out, results, cfg, evaluation)
    return results
