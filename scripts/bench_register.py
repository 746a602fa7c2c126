"""Benchmark: `facerig-usd register` on a real 107,843-triangle scan (MeshMonk's demoFace,
fetched by scripts/fetch-real-scans.sh), end to end as a user runs it, in each
configuration; prints a Markdown table of the median wall time over the repeats and
each stage's share (from report.json). The target (docs/real-scans.md): < 15 s with
the defaults on this 2-core machine.

    python3 scripts/bench_register.py [--repeats 3] [--data out/real-scans-data]
"""

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BIN = os.path.join(ROOT, "target", "release", "facerig-usd")

CONFIGS = [
    ("geometry only, no albedo", ["--detect-landmarks", "off"]),
    ("landmark detector, no albedo", []),
    ("defaults: detector + albedo (1024²)", ["ALBEDO"]),
]


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--bin", default=BIN, help="the facerig-usd binary (default: target/release)")
    ap.add_argument("--data", default=os.path.join(ROOT, "out", "real-scans-data"))
    a = ap.parse_args()
    scan = os.path.join(a.data, "meshmonk", "demo", "demoFace.obj")
    albedo = os.path.join(a.data, "meshmonk", "demo", "demoFace.png")
    if not os.path.exists(scan):
        sys.exit(f"error: {scan} is missing: bash scripts/fetch-real-scans.sh")
    print(f"load average before: {os.getloadavg()[0]:.2f} (2 cores)", file=sys.stderr)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name, extra in CONFIGS:
            args = [x for x in extra if x != "ALBEDO"] + (["--albedo", albedo] if "ALBEDO" in extra else [])
            walls, stages = [], []
            for k in range(a.repeats):
                out = os.path.join(tmp, f"r{k}")
                t = time.time()
                p = subprocess.run([a.bin, "register", "--scan", scan, "--out", out, "--force"] + args, capture_output=True, text=True)
                walls.append(time.time() - t)
                if p.returncode != 0:
                    sys.exit(f"error: {name}: {p.stderr.strip().splitlines()[-1]}")
                r = json.load(open(os.path.join(out, "report.json")))
                s = {x["stage"]: x["seconds"] for x in r["stages"]}
                s["detection"] = r["detection"].get("seconds", 0.0)
                s["albedo"] = r.get("albedo", {}).get("transfer", {}).get("seconds", 0.0)
                stages.append(s)
            med = statistics.median(walls)
            keys = ["detection", "initialization", "identity fit", "non-rigid ICP", "Laplacian detail", "albedo"]
            split = ", ".join(f"{k} {statistics.median(s.get(k, 0.0) for s in stages):.1f}" for k in keys)
            rows.append(f"| {name} | {med:.1f} | {min(walls):.1f} | {max(walls):.1f} | {split} |")
    print("| configuration | median wall (s) | min | max | stages (median s) |")
    print("|---|---|---|---|---|")
    print("\n".join(rows))
    print(f"load average after: {os.getloadavg()[0]:.2f}", file=sys.stderr)


if __name__ == "__main__":
    main()
