"""Run-time blend of 55 blendshapes: Rust (facerig-textures) against the same equation in
NumPy, measured in one run, as tables (docs/dynamic-textures.md, docs/performance.md).

    .venv/bin/python scripts/bench_blend.py [1024 4096]

The Rust example rasterizes the template's real influence maps and prints each shape's
bounding box; NumPy blends the same boxes (random values), in the same factored form
(a = Σ α_i Î_i over each shape's rows, then T = T_N + a_c ΔT_C + a_s ΔT_S), float32, and
skips shapes at weight 0 as the Rust blend does. Two weight cases:

- dense: every weight 0.5 (every shape's influence is read);
- sparse: an animation's frames, here three expressions' true weights (5–10 of 55 not 0),
  blended in turn, so each blend also undoes what the last one wrote.

Rust runs each blend twice over, into fresh memory (`Blender::blend`, what NumPy does too)
and into one output kept across blends (`Blender::blend_into`); the three runs alternate,
so all see the same load.
"""
import json
import os
import subprocess
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# True blendshape weights (non-zero ones) of three FACS expressions of the validation
# set's subject S0002 (validation/, truth-shape weights.json): E01 AU1+AU2, E04 AU6+AU12,
# E19 AU27+mouthClose. What one frame of a face animation looks like: a few shapes on.
SPARSE_FRAMES = [
    {"browInnerUp_L": 1.0, "browInnerUp_R": 1.0, "browOuterUp_L": 0.992, "browOuterUp_R": 1.0, "eyeBlink_R": 0.158,
     "jawOpen": 0.077, "mouthPress_R": 0.3, "mouthRollLower": 0.221},
    {"browDown_R": 0.226, "cheekPuff_L": 0.069, "cheekSquint_L": 0.989, "cheekSquint_R": 1.0, "eyeBlink_R": 0.112,
     "eyeLookOut_L": 0.075, "eyeWide_L": 0.222, "jawOpen": 0.264, "mouthSmile_L": 0.928, "mouthSmile_R": 0.998},
    {"jawOpen": 1.0, "mouthClose": 0.9, "mouthPucker": 0.241, "mouthSmile_L": 0.192, "noseSneer_L": 0.146},
]


class NumpyBlend:
    """The same factored blend over the same bounding boxes, float32 (random values)."""

    def __init__(self, res, extents):
        rng = np.random.default_rng(1)
        maps = [tuple(rng.random((res, res, ch), dtype=np.float32) for _ in range(3)) for ch in (3, 1, 1)]
        self.maps = [(n, c - n, s - n) for n, c, s in maps]
        self.shapes = [(r0, c0, rng.random((r1 - r0, c1 - c0, 2), dtype=np.float32)) for r0, r1, c0, c1 in extents]
        self.res = res

    def run_ms(self, weights):
        t = time.perf_counter()
        acc = np.zeros((self.res, self.res, 2), dtype=np.float32)
        for (r0, c0, data), w in zip(self.shapes, weights):
            if w != 0:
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
    load0 = os.getloadavg()[0]

    def rust_ms(how, weights):
        proc.stdin.write(f"{how} {','.join(repr(float(w)) for w in weights)}\n")
        proc.stdin.flush()
        return float(proc.stdout.readline())

    rows, layouts = [], []
    for _ in resolutions:
        r = json.loads(proc.stdout.readline())
        res, names = r["resolution"], r["names"]
        layouts.append((res, r["layout"]))
        numpy = NumpyBlend(res, r["extents"])
        cases = {
            "dense (all 0.5)": [[0.5] * len(names)],
            "sparse (3 frames in turn)": [[f.get(n, 0.0) for n in names] for f in SPARSE_FRAMES],
        }
        for case, frames in cases.items():
            times = {"fresh": [], "reuse": [], "numpy": []}
            for i in range(runs):  # alternate, so all see the same load
                w = frames[i % len(frames)]
                times["fresh"].append(rust_ms("fresh", w))
                times["reuse"].append(rust_ms("reuse", w))
                times["numpy"].append(numpy.run_ms(np.array(w, dtype=np.float32)))
            rows.append((res, case, times))
        del numpy
        proc.stdin.write("next\n")
        proc.stdin.flush()
    proc.wait()
    load1 = os.getloadavg()[0]
    threads = r["threads"]
    print(f"load average (1 min) {load0:.1f} at the start, {load1:.1f} at the end; Rust {threads} threads, NumPy 1; {runs} runs each")
    print()
    print("| resolution | weights | Rust fresh ms | Rust reused ms | NumPy ms | NumPy / Rust fresh (range) | NumPy / Rust reused (range) |")
    print("|---|---|---:|---:|---:|---:|---:|")
    for res, case, t in rows:
        cells = []
        for how in ("fresh", "reuse"):
            ratios = sorted(n / x for n, x in zip(t["numpy"], t[how]))
            cells.append(f"{median(t['numpy']) / median(t[how]):.1f}× ({ratios[0]:.1f}–{ratios[-1]:.1f}×)")
        print(f"| {res} | {case} | {median(t['fresh']):.1f} | {median(t['reuse']):.1f} | {median(t['numpy']):.1f} | {cells[0]} | {cells[1]} |")
    print()
    print("| resolution | box texels / map | codes read / map texel | non-zero codes / map texel | non-zero texels / map | texels touched | shapes per touched texel (mean, 90th pct, max) | map bytes / texel |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    for res, lay in layouts:
        n, h = lay["texels"], lay["histogram"]
        touched = lay["touched_texels"]
        mean = sum(k * c for k, c in enumerate(h)) / max(touched, 1)
        cum, p90 = 0, 0
        for k, c in enumerate(h[1:], 1):
            cum += c
            if cum >= 0.9 * touched:
                p90 = k
                break
        kmax = max(k for k, c in enumerate(h) if c)
        storage = "/".join(lay["map_storage"])
        print(f"| {res} | {lay['box_texels'] / n:.2f} | {lay['patch_codes'] / n:.2f} | {lay['nonzero_codes'] / n:.2f} | {lay['nonzero_texels'] / n:.2f} "
              f"| {touched / n:.2f} | {mean:.1f}, {p90}, {kmax} | {lay['map_bytes_per_texel']} ({storage}) |")


def median(values):
    v = sorted(values)
    return v[len(v) // 2]


if __name__ == "__main__":
    main()
