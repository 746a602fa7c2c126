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


def numpy_blend(res, extents, runs):
    rng = np.random.default_rng(1)
    maps = [tuple(rng.random((res, res, ch), dtype=np.float32) for _ in range(3)) for ch in (3, 1, 1)]
    maps = [(n, c - n, s - n) for n, c, s in maps]
    shapes = [(r0, c0, rng.random((r1 - r0, c1 - c0, 2), dtype=np.float32)) for r0, r1, c0, c1 in extents]
    weights = np.full(len(shapes), 0.5, dtype=np.float32)
    times = []
    for _ in range(runs):
        t = time.perf_counter()
        acc = np.zeros((res, res, 2), dtype=np.float32)
        for (r0, c0, data), w in zip(shapes, weights):
            acc[r0:r0 + data.shape[0], c0:c0 + data.shape[1]] += w * data
        out = [n + acc[..., 0:1] * dc + acc[..., 1:2] * ds for n, dc, ds in maps]
        times.append((time.perf_counter() - t) * 1e3)
        del out
    times.sort()
    return times[len(times) // 2]


def main():
    resolutions = sys.argv[1:] or ["1024", "4096"]
    runs = int(os.environ.get("RUNS", "7"))
    cmd = ["cargo", "run", "--quiet", "--release", "--locked", "--ignore-rust-version", "-p", "facerig-textures",
           "--example", "blend_bench", "--", *resolutions]
    lines = subprocess.run(cmd, cwd=ROOT, check=True, capture_output=True, text=True, env={**os.environ, "RUNS": str(runs)}).stdout
    rows = []
    for line in lines.splitlines():
        r = json.loads(line)
        res = r["resolution"]
        held = sum((r1 - r0) * (c1 - c0) for r0, r1, c0, c1 in r["extents"])
        np_ms = numpy_blend(res, r["extents"], runs)
        rows.append((res, r["shapes"], held / (res * res * len(r["extents"])), r["median_ms"], np_ms, r["threads"]))
    print(f"| resolution | shapes | texels held (share of 55 full maps) | Rust ms ({rows[0][5]} threads) | NumPy ms | NumPy / Rust |")
    print("|---|---:|---:|---:|---:|---:|")
    for res, n, share, rust, npy, _ in rows:
        print(f"| {res} | {n} | {share:.2f} | {rust:.1f} | {npy:.1f} | {npy / rust:.1f}× |")


if __name__ == "__main__":
    main()
