"""Benchmark: `facerig-usd register` on a real 107,843-triangle scan (MeshMonk's demoFace,
fetched by scripts/fetch-real-scans.sh), end to end as a user runs it, in each
configuration; prints a Markdown table of the median wall time over the repeats and
each stage's share (from report.json). The target (docs/real-scans.md): < 15 s with
the defaults on this 2-core machine.

    python3 scripts/bench_register.py [--repeats 3] [--data out/real-scans-data] [--only defaults]
        [--bin OLD_BINARY --bin NEW_BINARY] [--same]

With several `--bin`s the binaries take turns inside every repeat (old, new, old, new, …),
so that a shared machine's load falls on both alike, and the table gets each one's rows
and its median's ratio to the first binary's. `--same` first registers every real scan
(tests/data/real's three and demoFace, as scripts/real_scans.py runs them: albedo, and
--check-landmarks where there is an annotation) with every binary and compares what they
wrote: neutral.obj, the albedo tiles, masks and residual map byte for byte, and
report.json but for its seconds.
"""

import argparse
import filecmp
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BIN = os.path.join(ROOT, "target", "release", "facerig-usd")
sys.path.insert(0, os.path.join(ROOT, "scripts"))
import real_scans  # noqa: E402  (the scans, their files and the landmark reference reader)

CONFIGS = [
    ("geometry only, no albedo", "geometry", ["--detect-landmarks", "off"]),
    ("landmark detector, no albedo", "detector", []),
    ("defaults: detector + albedo (1024²)", "defaults", ["ALBEDO"]),
]
STAGES = ["detection", "initialization", "identity fit", "non-rigid ICP", "Laplacian detail", "albedo"]


def without_seconds(value):
    """report.json with every timing left out (the keys that name seconds)."""
    if isinstance(value, dict):
        return {k: without_seconds(v) for k, v in value.items() if "econds" not in k and k != "timings"}
    if isinstance(value, list):
        return [without_seconds(v) for v in value]
    return value


def same_outputs(bins, data, tmp):
    """Every real scan registered by every binary; the first binary's files against each other's."""
    scans = {k: tuple(v and os.path.join(real_scans.REAL, v) for v in e[:3]) for k, e in real_scans.SCANS.items()}
    scans.update({k: tuple(v and os.path.join(data, v) for v in e[:3]) for k, e in real_scans.EXTRA.items()})
    ok = True
    for name, (scan, albedo, lm) in scans.items():
        if not os.path.exists(scan):
            sys.exit(f"error: {scan} is missing (demoFace: bash scripts/fetch-real-scans.sh)")
        outs = []
        # One landmark file for all binaries (its path is in the report).
        shared = os.path.join(tmp, f"same-{name}")
        os.makedirs(shared, exist_ok=True)
        ref = lm and real_scans.landmarks_json(lm, shared)
        for k, b in enumerate(bins):
            d = os.path.join(shared, str(k))
            os.makedirs(d, exist_ok=True)
            cmd = [b, "register", "--scan", scan, "--albedo", albedo, "--out", os.path.join(d, "reg"), "--force"]
            if ref:
                cmd += ["--check-landmarks", ref]
            p = subprocess.run(cmd, capture_output=True, text=True)
            if p.returncode != 0:
                sys.exit(f"error: {name} with {b}: {p.stderr.strip().splitlines()[-1]}")
            outs.append(os.path.join(d, "reg"))
        first = outs[0]
        files = sorted(f for f in os.listdir(first) if f != "report.json")
        r0 = json.load(open(os.path.join(first, "report.json")))
        lm0 = r0.get("landmarkCheck", {}).get("meanWithoutJawMm")
        for k, other in enumerate(outs[1:], 1):
            differ = [f for f in files if not filecmp.cmp(os.path.join(first, f), os.path.join(other, f), shallow=False)]
            differ += [f for f in sorted(os.listdir(other)) if f not in files and f != "report.json"]
            if without_seconds(json.load(open(os.path.join(other, "report.json")))) != without_seconds(r0):
                differ.append("report.json (but its seconds)")
            ok &= not differ
            verdict = "same" if not differ else "DIFFERENT: " + ", ".join(differ)
            extra = f"; landmark error {lm0:.2f} mm" if lm0 is not None else ""
            print(f"{name}: binary {k} vs 0: {verdict} ({len(files)} files + report.json; {r0['scale']['source']}, up {r0['orientation']['upAxis']}, front {r0['orientation']['frontAxis']}{extra})", file=sys.stderr)
    return ok


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--bin", action="append", help="a facerig-usd binary (default: target/release); several take turns")
    ap.add_argument("--data", default=os.path.join(ROOT, "out", "real-scans-data"))
    ap.add_argument("--only", choices=[c[1] for c in CONFIGS], action="append", help="configurations to run (default: all)")
    ap.add_argument("--same", action="store_true", help="first compare the binaries' outputs on every real scan")
    a = ap.parse_args()
    bins = a.bin or [BIN]
    scan = os.path.join(a.data, "meshmonk", "demo", "demoFace.obj")
    albedo = os.path.join(a.data, "meshmonk", "demo", "demoFace.png")
    if not os.path.exists(scan):
        sys.exit(f"error: {scan} is missing: bash scripts/fetch-real-scans.sh")
    print(f"load average before: {os.getloadavg()[0]:.2f} (2 cores)", file=sys.stderr)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        if a.same and len(bins) > 1 and not same_outputs(bins, a.data, tmp):
            sys.exit("error: the binaries' registrations differ")
        for name, key, extra in CONFIGS:
            if a.only and key not in a.only:
                continue
            args = [x for x in extra if x != "ALBEDO"] + (["--albedo", albedo] if "ALBEDO" in extra else [])
            walls = [[] for _ in bins]
            stages = [[] for _ in bins]
            for k in range(a.repeats):
                for b, binary in enumerate(bins):
                    out = os.path.join(tmp, f"r{k}-{b}")
                    t = time.time()
                    p = subprocess.run([binary, "register", "--scan", scan, "--out", out, "--force"] + args, capture_output=True, text=True)
                    walls[b].append(time.time() - t)
                    if p.returncode != 0:
                        sys.exit(f"error: {name}: {p.stderr.strip().splitlines()[-1]}")
                    r = json.load(open(os.path.join(out, "report.json")))
                    s = {x["stage"]: x["seconds"] for x in r["stages"]}
                    s["detection"] = r["detection"].get("seconds", 0.0)
                    s["albedo"] = r.get("albedo", {}).get("transfer", {}).get("seconds", 0.0)
                    stages[b].append(s)
                    print(f"  {name}, repeat {k}, binary {b}: {walls[b][-1]:.1f} s (load {os.getloadavg()[0]:.1f})", file=sys.stderr)
            base = statistics.median(walls[0])
            for b in range(len(bins)):
                med = statistics.median(walls[b])
                split = ", ".join(f"{k} {statistics.median(s.get(k, 0.0) for s in stages[b]):.1f}" for k in STAGES)
                label = name if len(bins) == 1 else f"{name} | {os.path.basename(bins[b])}"
                ratio = "" if len(bins) == 1 else f" {med / base:.2f}× |"
                rows.append(f"| {label} | {med:.1f} | {min(walls[b]):.1f} | {max(walls[b]):.1f} |{ratio} {split} |")
    if len(bins) == 1:
        print("| configuration | median wall (s) | min | max | stages (median s) |")
        print("|---|---|---|---|---|")
    else:
        print("| configuration | binary | median wall (s) | min | max | vs first | stages (median s) |")
        print("|---|---|---|---|---|---|---|")
    print("\n".join(rows))
    print(f"load average after: {os.getloadavg()[0]:.2f}", file=sys.stderr)


if __name__ == "__main__":
    main()
