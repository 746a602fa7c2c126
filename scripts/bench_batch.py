"""Benchmark: `facerig-usd batch` throughput against running the same subjects one after
another with `facerig-usd generate` (each process with all cores: rayon inside the
subject), measured side by side in one run, alternating the modes per repeat so load
from other users of the machine falls on all of them alike. Prints a Markdown table
(docs/batch.md). The target (issue 28): batch within 1.2× of the sequential wall time.

    python3 scripts/bench_batch.py [--subjects 4] [--repeats 1] [--jobs 1,2] [--blendshapes learned-compact] [--bin PATH]

Subjects are sampled identities (seeds 1..N): no scan files needed, the real default
pipeline (network, assembly, USD).
"""

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BIN = os.path.join(ROOT, "target", "release", "facerig-usd")


def timed(cmd, check=True):
    t0 = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True)
    dt = time.perf_counter() - t0
    if check and p.returncode != 0:
        sys.exit(f"error: {' '.join(cmd)} failed ({p.returncode}):\n{p.stderr}")
    return dt


def main():
    global BIN
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--subjects", type=int, default=4)
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--jobs", default="1,2", help="batch --jobs values to measure (comma-separated)")
    ap.add_argument("--blendshapes", default="learned-compact")
    ap.add_argument("--bin", default=BIN, help="the facerig-usd binary [default: target/release/facerig-usd]")
    a = ap.parse_args()
    BIN = a.bin
    if not os.path.exists(BIN):
        sys.exit(f"error: {BIN} missing: cargo build --release --ignore-rust-version --workspace")
    jobs = [int(j) for j in a.jobs.split(",")]
    print(f"load average before: {os.getloadavg()[0]:.2f} ({os.cpu_count()} cores)", file=sys.stderr)
    times = {"sequential generate": []}
    for j in jobs:
        times[f"batch --jobs {j}"] = []
    with tempfile.TemporaryDirectory() as tmp:
        manifest = os.path.join(tmp, "cast.jsonl")
        with open(manifest, "w") as f:
            for s in range(1, a.subjects + 1):
                f.write(json.dumps({"id": f"s{s:03d}", "seed": s, "blendshapes": a.blendshapes}) + "\n")
        # Warm the template cache (not part of either mode's cost).
        timed([BIN, "template", "info"])
        for r in range(a.repeats):
            seq = os.path.join(tmp, f"seq{r}")
            t = 0.0
            for s in range(1, a.subjects + 1):
                t += timed([BIN, "generate", "--seed", str(s), "--blendshapes", a.blendshapes, "--out", os.path.join(seq, f"s{s:03d}")])
            times["sequential generate"].append(t)
            print(f"repeat {r + 1}: sequential {t:.1f} s", file=sys.stderr)
            for j in jobs:
                out = os.path.join(tmp, f"batch{r}-j{j}")
                dt = timed([BIN, "batch", manifest, "--out", out, "--jobs", str(j)])
                times[f"batch --jobs {j}"].append(dt)
                print(f"repeat {r + 1}: batch --jobs {j} {dt:.1f} s", file=sys.stderr)
                # The same rigs as generate, byte for byte.
                for s in range(1, a.subjects + 1):
                    name = f"s{s:03d}"
                    with open(os.path.join(seq, name, "rig.usdc"), "rb") as x, open(os.path.join(out, name, "rig.usdc"), "rb") as y:
                        if x.read() != y.read():
                            sys.exit(f"error: {name}: batch --jobs {j} rig differs from generate's")
                shutil.rmtree(out)
            shutil.rmtree(seq)
    print(f"load average after: {os.getloadavg()[0]:.2f}", file=sys.stderr)
    base = statistics.median(times["sequential generate"])
    print(f"\n{a.subjects} sampled subjects, --blendshapes {a.blendshapes}, {os.cpu_count()} cores, median of {a.repeats}\n")
    print("| mode | wall s | s / subject | × sequential |")
    print("|---|---:|---:|---:|")
    for mode, ts in times.items():
        m = statistics.median(ts)
        print(f"| {mode} | {m:.1f} | {m / a.subjects:.2f} | {m / base:.2f} |")


if __name__ == "__main__":
    main()
