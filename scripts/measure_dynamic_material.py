"""Measures the dynamic skin material of a rig folder (docs/dynamic-material.md):
network size, file sizes, MaterialX validation and shader generation times (pip
materialx), usd-core validation, and the same under Blender's USD (usdMtlx).

    .venv/bin/python scripts/measure_dynamic_material.py RIG_DIR [--runs 5]
"""

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
os.environ["PXR_PLUGINPATH_NAME"] = str(REPO / "usd_schema")

import MaterialX as mx  # noqa: E402
import MaterialX.PyMaterialXGenGlsl as glsl  # noqa: E402
import MaterialX.PyMaterialXGenOsl as osl  # noqa: E402
import MaterialX.PyMaterialXGenShader as gen  # noqa: E402
from pxr import Usd, UsdValidation  # noqa: E402


def median_time(f, runs):
    times = []
    for _ in range(runs):
        t = time.perf_counter()
        out = f()
        times.append(time.perf_counter() - t)
    return statistics.median(times), out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("rig_dir", type=Path)
    ap.add_argument("--runs", type=int, default=5)
    a = ap.parse_args()
    rig = next(a.rig_dir.glob("rig.usd*"))
    mtlx = a.rig_dir / "skin.mtlx"
    r = {"rig": str(rig), "rig_bytes": rig.stat().st_size, "mtlx_bytes": mtlx.stat().st_size}

    lib_s, lib = median_time(lambda: (lambda l: (mx.loadLibraries(mx.getDefaultDataLibraryFolders(),
                                                                  mx.getDefaultDataSearchPath(), l), l)[1])(
        mx.createDocument()), a.runs)

    def read_validate():
        doc = mx.createDocument()
        mx.readFromXmlFile(doc, str(mtlx))
        doc.importLibrary(lib)
        return doc, doc.validate()

    val_s, (doc, ok) = median_time(read_validate, a.runs)
    ng = doc.getNodeGraph("NG_skin_dynamic")
    r.update(mtlx_valid=ok[0], load_libraries_s=lib_s, read_validate_s=val_s, weights=len(ng.getInputs()),
             graph_nodes=len(ng.getNodes()), samplers=sum(n.getCategory() == "image" for n in ng.getNodes()))
    for name, g in (("glsl", glsl.GlslShaderGenerator.create()), ("osl", osl.OslShaderGenerator.create())):
        ctx = gen.GenContext(g)
        ctx.registerSourceCodeSearchPath(mx.getDefaultDataSearchPath())
        s, shader = median_time(lambda: g.generate("Skin", doc.getNode("Skin"), ctx), a.runs)
        r[f"{name}_generate_s"] = s
        r[f"{name}_pixel_source_bytes"] = len(shader.getSourceCode("pixel"))

    validators = UsdValidation.ValidationRegistry().GetOrLoadAllValidators()
    s, errors = median_time(lambda: UsdValidation.ValidationContext(validators).Validate(Usd.Stage.Open(str(rig))), a.runs)
    r.update(usd_core_validate_s=s, usd_core_validators=len(validators),
             usd_core_findings=dict(Counter(e.GetName() for e in errors)))

    blender = REPO / ".venv-blender" / "bin" / "python"
    if blender.exists():
        p = subprocess.run([str(blender), str(REPO / "tests" / "blender_mtlx_check.py"), str(rig), str(mtlx)],
                           capture_output=True, text=True, check=True)
        b = json.loads(next(l for l in p.stdout.splitlines() if l.startswith("BLENDER_MTLX_CHECK ")).split(" ", 1)[1])
        r.update(blender_validators=b["validators"], blender_findings=len(b["findings"]),
                 blender_validate_s=b["validate_s"], usdmtlx_differences=len(b["differences"]))
    json.dump(r, sys.stdout, indent=1)
    print()


if __name__ == "__main__":
    main()
