"""Run-time blend of 55 blendshapes: Rust (facerig-textures) against the same equation in
NumPy, measured in one run, as a table (docs/dynamic-textures.md).

    .venv/bin/python scripts/bench_blend.py [1024 4096]

The Rust example rasterizes the template's real influence maps and prints each shape's
bounding box; NumPy blends the same boxes (random values), in the same factored form
(a = Σ α_i Î_i over each shape's rows, then T = T_N + a_c ΔT_C + a_s ΔT_S), float32.
"""
import json
import os
import subprocess
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


class NumpyBlend:
    """The same factored blend over the same bounding boxes, float32 (random values)."""

    def __init__(self, res, extents):
        rng = np.random.default_rng(1)
        maps = [tuple(rng.random((res, res, ch), dtype=np.float32) for _ in range(3)) for ch in (3, 1, 1)]
        self.maps = [(n, c - n, s - n) for n, c, s in maps]
        self.shapes = [(r0, c0, rng.random((r1 - r0, c1 - c0, 2), dtype=np.float32)) for r0, r1, c0, c1 in extents]
        self.weights = np.full(len(self.shapes), 0.5, dtype=np.float32)
        self.res = res

    def run_ms(self):
        t = time.perf_counter()
        acc = np.zeros((self.res, self.res, 2), dtype=np.float32)
        for (r0, c0, data), w in zip(self.shapes, self.weights):
            acc[r0:r0 + data.shape[0], c0:c0 + data.shape[1]] += w * data
        out = [n + acc[..., 0:1] * dc + acc[..., 1:2] * ds for n, dc, ds in self.maps]
        ms = (time.perf_counter() - t) * 1e3
        del out
        return ms


def main():
    resolutions = sys.argv[1:] or ["1024", "4096"]
    runs = int(os.environ.get("RUNS", "7"))
    subprocess.run(["cargo", "build", "--quiet", "--release", "--locked", "--ignore-rust-version", "-p", "facerig-textures",
                    "--example", "blend_bench"], cwd=ROOT, check=True)
    exe = os.path.join(ROOT, "target", "release", "examples", "blend_bench")
    proc = subprocess.Popen([exe, *resolutions], cwd=ROOT, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    rows = []
    for _ in resolutions:
        r = json.loads(proc.stdout.readline())
        res = r["resolution"]
        held = sum((r1 - r0) * (c1 - c0) for r0, r1, c0, c1 in r["extents"])
        numpy = NumpyBlend(res, r["extents"])
        rust_ms, numpy_ms = [], []
        for _ in range(runs):  # alternate, so both see the same load
            proc.stdin.write("blend\n")
            proc.stdin.flush()
            rust_ms.append(float(proc.stdout.readline()))
            numpy_ms.append(numpy.run_ms())
        del numpy
        proc.stdin.write("next\n")
        proc.stdin.flush()
        ratios = sorted(n / r for n, r in zip(numpy_ms, rust_ms))
        rows.append((res, r["shapes"], held / (res * res * len(r["extents"])), median(rust_ms), median(numpy_ms),
                     ratios[0], ratios[-1], r["threads"]))
    proc.wait()
    print(f"| resolution | shapes | texels held (share of 55 full maps) | Rust ms ({rows[0][7]} threads) | NumPy ms | NumPy / Rust (median) | range over {runs} pairs |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for res, n, share, rust, npy, lo, hi, _ in rows:
        print(f"| {res} | {n} | {share:.2f} | {rust:.1f} | {npy:.1f} | {npy / rust:.1f}× | {lo:.1f}–{hi:.1f}× |")


def median(values):
    v = sorted(values)
    return v[len(v) // 2]


if __name__ == "__main__":
    main()
