"""Benchmark: the default `facerig-usd generate` (sampled identity, seed 7) end to end,
cold cache against warm cache, measured in one run (docs/performance.md). Prints a
Markdown table. The target (issue 27): ≤ 2 s with the template cache warm.

    python3 scripts/bench_generate.py [--repeats 3] [--bin PATH [--bin PATH …]] [--modes warm]

With several --bin (e.g. a copy of an earlier build), each repeat runs every binary in
turn, so their rows compare side by side in one run, and the binaries' rigs are compared
with each other too: the same bytes (every file but report.json) and the same report.json
but for its timings (how a speed-up is shown to change nothing).

Each repeat runs, in a fresh cache folder (FACERIG_CACHE_DIR):
  cold          no cache at all: the template parsed from its archive, assembly's
                template-side preparation measured, both caches written;
  no-assembly   the template cache warm, the assembly cache file removed (what a
                build that changed the assembly code pays once);
  warm          both caches warm (every later run).
The modes alternate inside each repeat so load from other users of the machine falls
on all of them alike; the table gives the median per mode and the rig bytes are
checked to be the same in every mode. `--modes warm` runs only the warm mode (after one
untimed run per repeat that fills the caches).

Columns: the report's stage timings; `prepare s` is assembly's template-side preparation,
which since the fifth round (docs/performance.md) runs beside the blendshape networks, so
it is inside `blendshapes s` there (before, inside `assembly s`); `cpu s` is the process'
user + system CPU time, the work done whatever the machine's other users leave of it
(wall seconds on a shared machine are not).
"""

import argparse
import glob
import hashlib
import json
import os
import resource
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


def report_digest(r):
    """sha256 of report.json without its timings (seconds differ from run to run)."""
    r = json.loads(json.dumps(r))
    r.pop("timings", None)
    r.get("assembly", {}).pop("timings", None)
    r.get("assembly", {}).pop("preparation", None)
    return hashlib.sha256(json.dumps(r, sort_keys=True).encode()).hexdigest()


def generate(binary, cache, out):
    env = dict(os.environ, FACERIG_CACHE_DIR=cache)
    u0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    p = subprocess.run([binary, "generate", "--out", out, "--force"], capture_output=True, text=True, env=env)
    wall = time.perf_counter() - t0
    u1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (u1.ru_utime + u1.ru_stime) - (u0.ru_utime + u0.ru_stime)
    if p.returncode != 0:
        sys.exit(f"error: generate failed ({p.returncode}):\n{p.stderr}")
    r = json.load(open(os.path.join(out, "report.json")))
    a = r["assembly"]
    return {
        "wall_s": wall,
        "cpu_s": cpu,
        "template_s": r["timings"]["template_s"],
        "assembly_s": r["timings"]["assembly_s"],
        "prepare_s": a["timings"]["prepare_s"],
        "lips_s": a["timings"]["lips_s"],
        "checks_s": a["timings"]["checks_s"],
        "blendshapes_s": r["timings"]["blendshapes_s"],
        "rig_s": r["timings"]["rig_s"],
        "usd_s": r["timings"]["usd_s"],
        "report": report_digest(r),
        "preparation": a.get("preparation", "?"),
        "digest": rig_digest(out),
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--bin", action="append", help="a facerig-usd binary, repeatable (default: target/release/facerig-usd)")
    ap.add_argument("--modes", default=",".join(MODES), help=f"comma-separated, of {', '.join(MODES)} (default: all)")
    args = ap.parse_args()
    modes = args.modes.split(",")
    if not modes or any(m not in MODES for m in modes):
        sys.exit(f"error: --modes {args.modes}: each must be one of {', '.join(MODES)}")
    bins = args.bin or [BIN]
    for b in bins:
        if not os.access(b, os.X_OK):
            sys.exit(f"error: {b}: not an executable (cargo build --release --ignore-rust-version -p facerig-cli)")
    rows = {(b, m): [] for b in bins for m in modes}
    load0 = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix="bench-generate-") as tmp:
        for k in range(args.repeats):
            for j, b in enumerate(bins):
                cache = os.path.join(tmp, f"cache{k}-{j}")
                out = os.path.join(tmp, "rig")
                if "cold" not in modes:
                    generate(b, cache, out)  # fills the caches, untimed
                for mode in modes:
                    if mode == "no-assembly":
                        for f in glob.glob(os.path.join(cache, "assembly-*.safetensors")):
                            os.remove(f)
                    r = generate(b, cache, out)
                    rows[(b, mode)].append(r)
                    print(f"repeat {k + 1} {b} {mode}: {r['wall_s']:.2f} s ({r['preparation']})", file=sys.stderr)
                shutil.rmtree(cache)
    med = lambda key, field: statistics.median(r[field] for r in rows[key])
    print(f"`facerig-usd generate` defaults (seed 7), {os.cpu_count()} cores, load {load0:.1f} at the start, {os.getloadavg()[0]:.1f} at the end, median of {args.repeats}:\n")
    print("| binary | cache | end to end s (min–max) | template s | blendshapes s | assembly s | prepare s | lips s | checks s | rig s | usd s | cpu s | preparation | vs first binary's |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for b in bins:
        for m in modes:
            key = (b, m)
            walls = [r["wall_s"] for r in rows[key]]
            print(
                f"| {os.path.basename(b)} | {m} | {med(key, 'wall_s'):.2f} ({min(walls):.2f}–{max(walls):.2f}) | {med(key, 'template_s'):.2f} | "
                f"{med(key, 'blendshapes_s'):.2f} | {med(key, 'assembly_s'):.2f} | {med(key, 'prepare_s'):.2f} | {med(key, 'lips_s'):.2f} | "
                f"{med(key, 'checks_s'):.2f} | {med(key, 'rig_s'):.2f} | {med(key, 'usd_s'):.2f} | {med(key, 'cpu_s'):.2f} | {rows[key][0]['preparation']} | "
                f"{med(key, 'wall_s') / med((bins[0], m), 'wall_s'):.2f}× |"
            )
    same = True
    for b in bins:
        digests = {r["digest"] for m in modes for r in rows[(b, m)]}
        same &= len(digests) == 1
        print(f"\n{os.path.basename(b)}: rig bytes (every file but report.json) identical in every run: {'yes' if len(digests) == 1 else 'NO'} ({sorted(digests)[0][:16]}…)")
    if len(bins) > 1:
        rigs = {r["digest"] for b in bins for m in modes for r in rows[(b, m)]}
        reports = {r["report"] for b in bins for m in modes for r in rows[(b, m)]}
        print(f"every binary: the same rig bytes: {'yes' if len(rigs) == 1 else 'NO'}; the same report.json but for timings: {'yes' if len(reports) == 1 else 'NO'}")
        same &= len(rigs) == 1 and len(reports) == 1
    if not same:
        sys.exit(1)


if __name__ == "__main__":
    main()
