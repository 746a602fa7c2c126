"""Benchmark: `facerig-usd generate --texture-networks` at 1K on a real scan, end to end,
one or more binaries side by side in one run (docs/performance.md). Prints a Markdown
table. The target (issue 27): ≤ 20 s at 1K.

    python3 scripts/bench_texture_networks.py [--repeats 3] [--res 1024] [--bin PATH …] [--models DIR]

The scan is the vendored james (tests/data/real/james, menpo3d, BSD-3), registered once
with the first binary (untimed); each repeat then runs every binary in turn on that
registration and its albedo, with the template cache warm and the same networks
(`--models`, default the checkout's models/, given to every binary by FACERIG_MODELS), so
the rows compare side by side. The rigs of the binaries are compared file by file: the
files that differ are listed (an output change shows here, not only a speed-up).
"""

import argparse
import glob
import hashlib
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BIN = os.path.join(ROOT, "target", "release", "facerig-usd")
JAMES = os.path.join(ROOT, "tests", "data", "real", "james")


def file_digests(out):
    """Each rig file's sha256 but report.json's (it records timings)."""
    d = {}
    for path in sorted(glob.glob(os.path.join(out, "**", "*"), recursive=True)):
        if os.path.isfile(path) and os.path.basename(path) != "report.json":
            d[os.path.relpath(path, out)] = hashlib.sha256(open(path, "rb").read()).hexdigest()
    return d


def run(cmd, env):
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    p = subprocess.run(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if p.returncode != 0:
        sys.exit(f"{' '.join(cmd)} failed ({p.returncode}):\n{p.stderr[-2000:]}")
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--res", type=int, default=1024, help="--texture-res (default 1024)")
    ap.add_argument("--bin", action="append", help="a facerig-usd binary, repeatable (default: target/release/facerig-usd)")
    ap.add_argument("--models", default=os.path.join(ROOT, "models"), help="the networks every binary uses (FACERIG_MODELS)")
    a = ap.parse_args()
    bins = a.bin or [BIN]
    env = dict(os.environ, FACERIG_MODELS=os.path.abspath(a.models))
    with tempfile.TemporaryDirectory(prefix="bench-texnets-") as tmp:
        reg = os.path.join(tmp, "reg")
        run([bins[0], "register", "--scan", os.path.join(JAMES, "james.obj"), "--albedo", os.path.join(JAMES, "james_albedo.png"),
             "--out", reg], env)
        rows = {b: [] for b in bins}
        digests = {}
        load0 = os.getloadavg()[0]
        for rep in range(a.repeats):
            for k, b in enumerate(bins):
                out = os.path.join(tmp, f"rig-{k}-{rep}")
                wall, cpu = run([b, "generate", "--scan", os.path.join(reg, "neutral.obj"), "--albedo", os.path.join(reg, "albedo.<UDIM>.png"),
                                 "--texture-networks", "--texture-res", str(a.res), "--out", out], env)
                t = json.load(open(os.path.join(out, "report.json")))["timings"]
                rows[b].append((wall, t["texture_networks_s"], t["total_s"], cpu))
                digests.setdefault(b, file_digests(out))
                print(f"repeat {rep + 1}/{a.repeats} {b}: {wall:.2f} s (texture stage {t['texture_networks_s']:.2f} s, cpu {cpu:.1f} s)",
                      file=sys.stderr)
        load1 = os.getloadavg()[0]
    base = statistics.median(r[0] for r in rows[bins[0]])
    print(f"generate --texture-networks --texture-res {a.res}, james (vendored), {a.repeats} repeats, "
          f"load average {load0:.1f} at the start, {load1:.1f} at the end\n")
    print("| binary | end to end s, median (min–max) | texture stage s | cpu s | vs first |")
    print("|---|---|---|---|---|")
    for b in bins:
        w = [r[0] for r in rows[b]]
        print(f"| `{b}` | {statistics.median(w):.2f} ({min(w):.2f}–{max(w):.2f}) | {statistics.median(r[1] for r in rows[b]):.2f} | "
              f"{statistics.median(r[3] for r in rows[b]):.1f} | {statistics.median(w) / base:.2f}× |")
    first = digests[bins[0]]
    for b in bins[1:]:
        other = digests[b]
        differ = sorted(f for f in set(first) | set(other) if first.get(f) != other.get(f))
        print(f"\nrig files of `{b}` against the first: {len(first) - len(differ)} of {len(first)} the same bytes"
              + (f"; differ: {', '.join(differ)}" if differ else ""))


if __name__ == "__main__":
    main()
