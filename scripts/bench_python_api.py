#!/usr/bin/env python3
"""Times of the facerig Python API's calls (docs/python-api.md), beside the CLI doing
the same job as a subprocess. Median of --repeat runs each.

    .venv/bin/python scripts/bench_python_api.py [--repeat 5]
"""

import argparse
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

import facerig

REPO = Path(__file__).resolve().parent.parent


def timed(f, repeat):
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        f()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=5)
    a = ap.parse_args()
    r = a.repeat
    tmp = Path(tempfile.mkdtemp())
    rows = []
    t0 = time.perf_counter()
    template = facerig.Template.load()
    rows.append(("Template.load() first (binary cache)", time.perf_counter() - t0))
    rows.append(("Template.load() again (process cache)", timed(facerig.Template.load, r)))
    rows.append(("sample_identity(7)", timed(lambda: template.sample_identity(7), r)))
    template.sample_identity(7).write(tmp / "n.obj")
    template.sample_identity(7).write(tmp / "n.ply")
    rows.append(("read_mesh(OBJ)", timed(lambda: facerig.read_mesh(tmp / "n.obj"), r)))
    rows.append(("read_mesh(PLY)", timed(lambda: facerig.read_mesh(tmp / "n.ply"), r)))
    mesh = template.sample_identity(7)
    for m in ("template", "learned-compact"):
        rows.append((f"generate(mesh, blendshapes={m!r}) in memory", timed(lambda: facerig.generate(mesh, template=template, blendshapes=m), r)))
    pts = mesh.positions * np.float32(1.01)
    rows.append(("generate(array, 'template') (through a PLY)", timed(lambda: facerig.generate(pts, template=template, blendshapes="template"), r)))
    rows.append(("generate(mesh, out=DIR) usdc, default method", timed(lambda: facerig.generate(mesh, template=template, out=tmp / "o", force=True), r)))
    cli = REPO / "target" / "release" / "facerig-usd"
    rows.append(("CLI generate --seed 7 --out DIR (subprocess)", timed(lambda: subprocess.run([cli, "generate", "--out", tmp / "c", "--force"], check=True, capture_output=True), r)))
    rig = facerig.generate(mesh, template=template)
    fresh = [facerig.generate(mesh, template=template, blendshapes="template") for _ in range(r)]
    rows.append(("Rig.deltas first access (55 × N × 3 dense)", timed(lambda: fresh.pop().deltas, r)))
    rig.deltas
    rows.append(("Rig.deltas cached", timed(lambda: rig.deltas, r)))
    w = np.zeros(55, np.float32)
    w[0] = 1
    rows.append(("Rig.evaluate((55,))", timed(lambda: rig.evaluate(w), r)))
    wk = np.random.default_rng(0).uniform(0, 1, (100, 55)).astype(np.float32)
    rows.append(("Rig.evaluate((100, 55))", timed(lambda: rig.evaluate(wk), r)))
    rows.append(("NumPy neutral + w @ deltas (100 vectors)", timed(lambda: rig.neutral + np.einsum("ks,snc->knc", wk, rig.deltas), r)))
    rows.append(("Rig.write_usd(rig.usdc)", timed(lambda: rig.write_usd(tmp / "rig.usdc"), r)))
    rows.append(("Rig.write_usd(rig.usda)", timed(lambda: rig.write_usd(tmp / "rig.usda"), r)))
    print(f"| call | median of {r} (s) |\n|---|---|")
    for name, t in rows:
        print(f"| {name} | {t:.4f} |")


if __name__ == "__main__":
    main()
