#!/usr/bin/env python3
"""Benchmark of the USD rig writer: writing the full rig (usda and usdc) with facerig-usd
(openusd, Rust) against authoring the same rig through usd-core's Python API, plus pxr's
open times for each file. Prints a Markdown table; `--write docs/usd.md` also updates the
table in that file (between the BENCHMARK markers).

    .venv/bin/python scripts/bench_usd.py [--runs 5] [--write docs/usd.md] [--bin FACERIG_USD]

"Same rig": the pxr side re-authors, prim by prim and property by property, the stage our
writer produced (read into memory first, untimed): the same prims, types, API schemas,
values, time samples, connections, relationships and metadata, via Usd.Stage.CreateNew,
DefinePrim, CreateAttribute/Set and CreateRelationship/SetTargets, then Save.
"""

import argparse
import gc
import json
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
BINARY = REPO / "target" / "release" / "facerig-usd"
os.environ.setdefault("PXR_PLUGINPATH_NAME", str(REPO / "usd_schema"))

from pxr import Sdf, Usd, UsdValidation  # noqa: E402

MIB = 1024 * 1024


def median(xs):
    return statistics.median(xs)


def generate(out, fmt):
    t0 = time.perf_counter()
    p = subprocess.run([str(BINARY), "generate", "--out", str(out), "--format", fmt], capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        sys.exit(p.stderr)
    rep = json.loads((Path(out) / "report.json").read_text())
    t = rep["timings"]
    if "usd_author_s" not in t or "usd_save_s" not in t:
        sys.exit(f"{BINARY}: report.json has no usd_author_s / usd_save_s (a binary older than the split timings)")
    # The writer's author + save, what the pxr side does; usd_s also holds the generated
    # textures' PNG encoding and skin.mtlx, which have no counterpart there.
    return t["usd_author_s"] + t["usd_save_s"], t["usd_s"], wall, (Path(out) / f"rig.{fmt}").stat().st_size, rep


def open_time(path, read_all):
    """Seconds for Usd.Stage.Open (and, with read_all, reading every attribute value)."""
    assert Sdf.Layer.Find(str(path)) is None
    t0 = time.perf_counter()
    stage = Usd.Stage.Open(str(path))
    if read_all:
        for prim in stage.TraverseAll():
            for attr in prim.GetAttributes():
                attr.Get()
                if attr.GetNumTimeSamples():
                    for t in attr.GetTimeSamples():
                        attr.Get(t)
    dt = time.perf_counter() - t0
    del stage
    gc.collect()
    return dt


def capture(path):
    """Everything needed to author the stage again, as plain Python/Vt data."""
    layer = Sdf.Layer.FindOrOpen(str(path))
    stage = Usd.Stage.Open(layer)
    meta = {
        k: layer.pseudoRoot.GetInfo(k)
        for k in ["defaultPrim", "upAxis", "metersPerUnit", "timeCodesPerSecond", "framesPerSecond",
                  "startTimeCode", "endTimeCode", "customLayerData"]
    }
    prims = []
    for prim in stage.TraverseAll():
        spec = layer.GetPrimAtPath(prim.GetPath())
        attrs = []
        for a in prim.GetAuthoredAttributes():
            aspec = layer.GetAttributeAtPath(a.GetPath())
            samples = {t: a.Get(t) for t in a.GetTimeSamples()}
            attrs.append((
                a.GetName(), a.GetTypeName(), a.IsCustom(), aspec.variability,
                aspec.default if aspec.HasDefaultValue() else None, samples,
                list(aspec.connectionPathList.GetAddedOrExplicitItems()),
                {k: aspec.GetInfo(k) for k in ("interpolation", "elementSize") if aspec.HasInfo(k)},
            ))
        rels = [(r.GetName(), r.GetTargets()) for r in prim.GetAuthoredRelationships()]
        prims.append((prim.GetPath(), prim.GetTypeName(), list(spec.GetInfo("apiSchemas").prependedItems),
                      spec.GetInfo("kind") if spec.HasInfo("kind") else None, attrs, rels))
    return meta, prims


def author_pxr(captured, path):
    meta, prims = captured
    stage = Usd.Stage.CreateNew(str(path))
    root = stage.GetRootLayer()
    for k in ["upAxis", "metersPerUnit", "timeCodesPerSecond", "framesPerSecond", "startTimeCode", "endTimeCode"]:
        root.pseudoRoot.SetInfo(k, meta[k])
    root.customLayerData = meta["customLayerData"]
    stage.SetDefaultPrim(stage.DefinePrim(prims[0][0], prims[0][1]))
    for ppath, type_name, apis, kind, attrs, rels in prims:
        prim = stage.DefinePrim(ppath, type_name)
        for api in apis:
            prim.AddAppliedSchema(api)
        if kind:
            Usd.ModelAPI(prim).SetKind(kind)
        for name, tname, custom, variability, default, samples, conns, info in attrs:
            a = prim.CreateAttribute(name, tname, custom, variability)
            if default is not None:
                a.Set(default)
            for t, v in samples.items():
                a.Set(v, t)
            if conns:
                a.SetConnections(conns)
            for k, v in info.items():
                a.SetMetadata(k, v)
        for name, targets in rels:
            prim.CreateRelationship(name, False).SetTargets(targets)
    return stage


def author_and_save(captured, path):
    t0 = time.perf_counter()
    stage = author_pxr(captured, path)
    t1 = time.perf_counter()
    stage.Save()
    t2 = time.perf_counter()
    n = len(list(stage.TraverseAll()))
    del stage
    gc.collect()
    return t1 - t0, t2 - t1, n


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--write", type=Path, help="update the table in this Markdown file")
    ap.add_argument("--bin", type=Path, help="the facerig-usd binary (default: target/release/facerig-usd)")
    args = ap.parse_args()
    global BINARY
    BINARY = args.bin or BINARY
    if not BINARY.exists():
        sys.exit(f"{BINARY} missing: cargo build --release --ignore-rust-version")

    tmp = Path(tempfile.mkdtemp(prefix="bench-usd-"))
    rows = {}
    ours = {}
    for fmt in ["usdc", "usda"]:
        author_save, usd_s, walls, sizes = [], [], [], []
        for k in range(args.runs):
            a, u, w, s, rep = generate(tmp / f"ours-{fmt}-{k}", fmt)
            author_save.append(a), usd_s.append(u), walls.append(w), sizes.append(s)
        ours[fmt] = tmp / f"ours-{fmt}-0" / f"rig.{fmt}"
        rows[fmt] = {"rust_write_s": median(author_save), "rust_usd_s": median(usd_s),
                     "rust_generate_wall_s": median(walls), "rust_bytes": sizes[0]}
    counts = rep["counts"]

    captured = capture(ours["usdc"])
    pxr_dir = tmp / "pxr"  # beside a copy of the textures, so its asset paths resolve
    shutil.copytree(ours["usdc"].parent / "textures", pxr_dir / "textures")
    for fmt in ["usdc", "usda"]:
        author, save, prims = [], [], None
        for k in range(args.runs):
            a, s, prims = author_and_save(captured, pxr_dir / f"pxr-{fmt}-{k}.{fmt}")
            author.append(a), save.append(s)
        pxr_file = pxr_dir / f"pxr-{fmt}-0.{fmt}"
        rows[fmt].update(pxr_author_s=median(author), pxr_save_s=median(save), pxr_bytes=pxr_file.stat().st_size)
        rows[fmt]["pxr_prims"] = prims
        for who, path in [("rust", ours[fmt]), ("pxr", pxr_file)]:
            opens = [open_time(path, False) for _ in range(args.runs)]
            reads = [open_time(path, True) for _ in range(max(1, args.runs // 2))]
            rows[fmt][f"{who}_open_s"] = median(opens)
            rows[fmt][f"{who}_open_read_s"] = median(reads)

    # The pxr-authored rig is the same rig: same prims, and clean under the validators.
    ours_stage = Usd.Stage.Open(str(ours["usdc"]))
    theirs = Usd.Stage.Open(str(pxr_dir / "pxr-usdc-0.usdc"))
    same_prims = [str(p.GetPath()) for p in ours_stage.TraverseAll()] == [str(p.GetPath()) for p in theirs.TraverseAll()]
    v = UsdValidation.ValidationRegistry().GetOrLoadAllValidators()
    findings = len(UsdValidation.ValidationContext(v).Validate(theirs))

    def r(a, b):
        return f"{a / b:.2f}×"

    lines = [
        f"Rig: {counts['meshes']} meshes, {counts['points']:,} points, {counts['blendshape_prims']} sparse BlendShapes "
        f"({counts['offsets']:,} offsets), {counts['animation_samples']} animation samples, {counts['materials']} materials. "
        f"Median of {args.runs} runs; {platform.processor() or platform.machine()}, {os.cpu_count()} cores; "
        f"pxr = usd-core {'.'.join(map(str, Usd.GetVersion()[1:]))} Python API. pxr's copy has the same prims: {same_prims}; validator findings on it: {findings}.",
        "",
        "| | usdc | usda |",
        "|---|---:|---:|",
        "| facerig-usd: author + save (s) | {:.3f} | {:.3f} |".format(rows["usdc"]["rust_write_s"], rows["usda"]["rust_write_s"]),
        "| facerig-usd: whole write, with textures and skin.mtlx (`usd_s`) (s) | {:.3f} | {:.3f} |".format(
            rows["usdc"]["rust_usd_s"], rows["usda"]["rust_usd_s"]),
        "| pxr Python: author (s) | {:.3f} | {:.3f} |".format(rows["usdc"]["pxr_author_s"], rows["usda"]["pxr_author_s"]),
        "| pxr Python: save (s) | {:.3f} | {:.3f} |".format(rows["usdc"]["pxr_save_s"], rows["usda"]["pxr_save_s"]),
        "| pxr Python: author + save (s) | {:.3f} | {:.3f} |".format(
            rows["usdc"]["pxr_author_s"] + rows["usdc"]["pxr_save_s"], rows["usda"]["pxr_author_s"] + rows["usda"]["pxr_save_s"]),
        "| ratio facerig-usd / pxr (author + save) | {} | {} |".format(
            r(rows["usdc"]["rust_write_s"], rows["usdc"]["pxr_author_s"] + rows["usdc"]["pxr_save_s"]),
            r(rows["usda"]["rust_write_s"], rows["usda"]["pxr_author_s"] + rows["usda"]["pxr_save_s"])),
        "| facerig-usd generate, whole process (s) | {:.3f} | {:.3f} |".format(
            rows["usdc"]["rust_generate_wall_s"], rows["usda"]["rust_generate_wall_s"]),
        "| file size, facerig-usd (MiB) | {:.2f} | {:.2f} |".format(rows["usdc"]["rust_bytes"] / MIB, rows["usda"]["rust_bytes"] / MIB),
        "| file size, pxr (MiB) | {:.2f} | {:.2f} |".format(rows["usdc"]["pxr_bytes"] / MIB, rows["usda"]["pxr_bytes"] / MIB),
        "| size ratio facerig-usd / pxr | {} | {} |".format(
            r(rows["usdc"]["rust_bytes"], rows["usdc"]["pxr_bytes"]), r(rows["usda"]["rust_bytes"], rows["usda"]["pxr_bytes"])),
        "| pxr Usd.Stage.Open of facerig-usd's file (s) | {:.4f} | {:.4f} |".format(rows["usdc"]["rust_open_s"], rows["usda"]["rust_open_s"]),
        "| pxr Usd.Stage.Open of pxr's file (s) | {:.4f} | {:.4f} |".format(rows["usdc"]["pxr_open_s"], rows["usda"]["pxr_open_s"]),
        "| pxr open + read every value, facerig-usd's file (s) | {:.3f} | {:.3f} |".format(
            rows["usdc"]["rust_open_read_s"], rows["usda"]["rust_open_read_s"]),
        "| pxr open + read every value, pxr's file (s) | {:.3f} | {:.3f} |".format(
            rows["usdc"]["pxr_open_read_s"], rows["usda"]["pxr_open_read_s"]),
    ]
    table = "\n".join(lines)
    print(table)
    if args.write:
        text = args.write.read_text() if args.write.exists() else "<!-- BENCHMARK -->\n<!-- /BENCHMARK -->\n"
        start, end = "<!-- BENCHMARK -->", "<!-- /BENCHMARK -->"
        head, rest = text.split(start, 1)
        _, tail = rest.split(end, 1)
        args.write.write_text(f"{head}{start}\n{table}\n{end}{tail}")
    shutil.rmtree(tmp)


if __name__ == "__main__":
    main()
