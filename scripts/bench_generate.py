"""Benchmark: the default `facerig-usd generate` (sampled identity, seed 7) end to end,
cold cache against warm cache, measured in one run (docs/performance.md). Prints a
Markdown table. The target (issue 27): ≤ 2 s with the template cache warm.

    python3 scripts/bench_generate.py [--repeats 3] [--bin PATH [--bin PATH …]]

With several --bin (e.g. a copy of an earlier build), each repeat runs every binary in
turn, so their rows compare side by side in one run.

Each repeat runs, in a fresh cache folder (FACERIG_CACHE_DIR):
  cold          no cache at all: the template parsed from its archive, assembly's
                template-side preparation measured, both caches written;
  no-assembly   the template cache warm, the assembly cache file removed (what a
                build that changed the assembly code pays once);
  warm          both caches warm (every later run).
The modes alternate inside each repeat so load from other users of the machine falls
on all of them alike; the table gives the median per mode and the rig bytes are
checked to be the same in every mode.
"""

import argparse
import glob
import hashlib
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
MODES = ["cold", "no-assembly", "warm"]


def rig_digest(out):
    """sha256 over the rig's files but report.json (which records timings)."""
    h = hashlib.sha256()
    for path in sorted(glob.glob(os.path.join(out, "**", "*"), recursive=True)):
        if os.path.isfile(path) and os.path.basename(path) != "report.json":
            h.update(os.path.relpath(path, out).encode())
            h.update(open(path, "rb").read())
    return h.hexdigest()


def generate(binary, cache, out):
    env = dict(os.environ, FACERIG_CACHE_DIR=cache)
    t0 = time.perf_counter()
    p = subprocess.run([binary, "generate", "--out", out, "--force"], capture_output=True, text=True, env=env)
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        sys.exit(f"error: generate failed ({p.returncode}):\n{p.stderr}")
    r = json.load(open(os.path.join(out, "report.json")))
    a = r["assembly"]
    return {
        "wall_s": wall,
        "template_s": r["timings"]["template_s"],
        "assembly_s": r["timings"]["assembly_s"],
        "prepare_s": a["timings"]["prepare_s"],
        "lips_s": a["timings"]["lips_s"],
        "checks_s": a["timings"]["checks_s"],
        "preparation": a.get("preparation", "?"),
        "digest": rig_digest(out),
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--bin", action="append", help="a facerig-usd binary, repeatable (default: target/release/facerig-usd)")
    args = ap.parse_args()
    bins = args.bin or [BIN]
    for b in bins:
        if not os.access(b, os.X_OK):
            sys.exit(f"error: {b}: not an executable (cargo build --release --ignore-rust-version -p facerig-cli)")
    rows = {(b, m): [] for b in bins for m in MODES}
    with tempfile.TemporaryDirectory(prefix="bench-generate-") as tmp:
        for k in range(args.repeats):
            for j, b in enumerate(bins):
                cache = os.path.join(tmp, f"cache{k}-{j}")
                out = os.path.join(tmp, "rig")
                for mode in MODES:
                    if mode == "no-assembly":
                        for f in glob.glob(os.path.join(cache, "assembly-*.safetensors")):
                            os.remove(f)
                    r = generate(b, cache, out)
                    rows[(b, mode)].append(r)
                    print(f"repeat {k + 1} {b} {mode}: {r['wall_s']:.2f} s ({r['preparation']})", file=sys.stderr)
                shutil.rmtree(cache)
    med = lambda key, field: statistics.median(r[field] for r in rows[key])
    print(f"`facerig-usd generate` defaults (seed 7), {os.cpu_count()} cores, load {os.getloadavg()[0]:.1f} at the end, median of {args.repeats}:\n")
    print("| binary | cache | end to end s | template s | assembly s | of which prepare s | lips s | checks s | preparation | vs first binary's warm |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    warm = med((bins[0], "warm"), "wall_s")
    for b in bins:
        for m in MODES:
            key = (b, m)
            print(
                f"| {os.path.basename(b)} | {m} | {med(key, 'wall_s'):.2f} | {med(key, 'template_s'):.2f} | {med(key, 'assembly_s'):.2f} | "
                f"{med(key, 'prepare_s'):.2f} | {med(key, 'lips_s'):.2f} | {med(key, 'checks_s'):.2f} | {rows[key][0]['preparation']} | "
                f"{med(key, 'wall_s') / warm:.2f}× |"
            )
    same = True
    for b in bins:
        digests = {r["digest"] for m in MODES for r in rows[(b, m)]}
        same &= len(digests) == 1
        print(f"\n{os.path.basename(b)}: rig bytes (every file but report.json) identical in every run: {'yes' if len(digests) == 1 else 'NO'} ({sorted(digests)[0][:16]}…)")
    if not same:
        sys.exit(1)


if __name__ == "__main__":
    main()
