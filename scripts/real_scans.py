"""Real scans end to end, as a new user runs them: `register` (no landmarks, no units,
no axes) then `generate` (defaults) on every real scan, with the figures of
docs/real-scans.md: the scale and orientation found and how sure, the quality gate,
the landmark error against the scan's own annotations (set-matched within each iBUG
group), the assembly checks of the default rig, and the times. Optionally renders the
contact sheet (Blender Cycles): per scan the raw scan and its rig at the neutral,
jawOpen, both mouthSmile and both eyeBlink, stacked into OUT/real-scans.png.

    python3 scripts/real_scans.py [--out out/real-scans] [--only NAME] [--render]
        [--extra DIR]   # scans fetched by scripts/fetch-real-scans.sh (demoFace, flame-fitting's)
        [--bin PATH]    # another facerig-usd (an older build, for before/after tables)

Prints a Markdown table and writes OUT/summary.json. Needs target/release/facerig-usd
(and .venv-blender for --render). Scans: tests/data/real (README.md there says where
each came from and its licence).
"""

import argparse
import csv
import json
import os
import subprocess
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BIN = os.path.join(ROOT, "target", "release", "facerig-usd")
REAL = os.path.join(ROOT, "tests", "data", "real")

# name → (scan, albedo, landmarks or None, source and licence)
SCANS = {
    "james": ("james/james.obj", "james/james_albedo.png", "james/james.ljson", "menpo3d 0.8.6 (PyPI), BSD-3; MVS head, mm"),
    "lee_perry_smith": ("lee_perry_smith/LeePerrySmith.obj", "lee_perry_smith/LeePerrySmith_albedo.png", None, "three.js examples, CC BY 3.0 (Lee Perry-Smith / Infinite-Realities); head and shoulders, arbitrary units"),
    "fran": ("fran/fran_cut.obj", "fran/fran_cut.png", None, "VTK test data, BSD-3; laser face patch, metres, turned"),
}
EXTRA = {
    "demoface": ("meshmonk/demo/demoFace.obj", "meshmonk/demo/demoFace.png", "meshmonk/demo/DemoFaceLandmarks.csv", "meshmonk 0.3.0 (PyPI sdist), Apache-2.0; stereo bust, mm, 108k triangles"),
    # Untextured: no albedo (geometry only).
    "flame_scan": ("flame-fitting/scan.obj", None, "flame-fitting/scan_lmks.npy", "Rubikplayer/flame-fitting data/scan.obj (no licence file; fetched, not vendored); untextured head, metres, 94k triangles, 51 landmarks"),
}
# MeshMonk's 5 landmarks (endocanthions, pronasale, cheilions) as iBUG 68 indices.
DEMOFACE_IBUG = [39, 42, 30, 48, 54]


def landmarks_json(path, out_dir):
    """A landmark file the CLI reads: .ljson, .npy (flame-fitting's 51 points) as they
    are; MeshMonk's 5-point CSV, whose rows are not iBUG's order, as 68 with nulls."""
    if path.endswith(".csv"):
        rows = [[float(x) for x in r] for r in csv.reader(open(path)) if r]
        points = [None] * 68
        for i, p in zip(DEMOFACE_IBUG, rows):
            points[i] = p
        out = os.path.join(out_dir, "landmarks68.json")
        json.dump({"points": points}, open(out, "w"))
        return out
    return path


def run(cmd):
    t = time.time()
    p = subprocess.run(cmd, capture_output=True, text=True)
    return p, time.time() - t


def one(name, scan, albedo, lm, source, out, render):
    d = os.path.join(out, name)
    os.makedirs(d, exist_ok=True)
    row = {"scan": name, "source": source}
    ref = landmarks_json(lm, d) if lm else None
    cmd = [BIN, "register", "--scan", scan] + (["--albedo", albedo] if albedo else []) + ["--out", os.path.join(d, "reg"), "--force"]
    if ref:
        cmd += ["--check-landmarks", ref]
    p, secs = run(cmd)
    row["register_s"] = round(secs, 1)
    row["command"] = " ".join(os.path.relpath(c, ROOT) if os.path.exists(c) else c for c in cmd)
    if p.returncode != 0:
        row["status"] = "refused"
        row["reason"] = p.stderr.strip().splitlines()[-1]
        return row
    r = json.load(open(os.path.join(d, "reg", "report.json")))
    q = r["quality"]
    row.update(
        status="registered" if q["plausible"] else "implausible",
        scale=r["scale"]["source"],
        cm_per_unit=r["scale"]["cmPerUnit"],
        confidence=r["scale"]["confidence"],
        size=r["scale"]["sizeVsTemplate"],
        up=r["orientation"]["upAxis"],
        front=r["orientation"]["frontAxis"],
        margin=r["initialization"].get("runnerUpMargin"),
        detection=r["detection"]["status"],
        # Whether the registered eyes were kept or, less open than any face the model
        # knows (a membrane eye), replaced by the population's (docs/real-scans.md).
        eyes=r["detection"].get("eyes", ""),
        checks={c["name"]: round(c["value"], 3) for c in q["checks"]},
    )
    if "landmarkCheck" in r:
        row["landmarks_mm"] = {g["group"]: round(g["mean"], 2) for g in r["landmarkCheck"]["groupsMm"]}
        row["landmarks_mean_mm"] = round(r["landmarkCheck"]["meanWithoutJawMm"], 2)
    rig = os.path.join(d, "rig")
    albedo_args = ["--albedo", os.path.join(d, "reg", "albedo.png")] if albedo else []
    p, secs = run([BIN, "generate", "--scan", os.path.join(d, "reg", "neutral.obj")] + albedo_args + ["--out", rig, "--force"])
    row["generate_s"] = round(secs, 1)
    if p.returncode != 0:
        row["assembly"] = "generate failed: " + p.stderr.strip().splitlines()[-1]
        return row
    a = json.load(open(os.path.join(rig, "report.json")))["assembly"]["checks"]
    failed = [k for k, v in a.items() if isinstance(v, dict) and not v.get("pass", True)]
    row["assembly"] = "pass" if not failed else "fail: " + ", ".join(failed)
    if render:
        py = os.path.join(ROOT, ".venv-blender", "bin", "python")
        script = os.path.join(ROOT, "scripts", "render_blender.py")
        img = os.path.join(out, f"{name}-rig.png")
        subprocess.run([py, script, os.path.join(rig, "rig.usdc"), img, "--shapes", "neutral,jawOpen,mouthSmile_L+mouthSmile_R,eyeBlink_L+eyeBlink_R", "--size", "256", "--samples", "16", "--view", "front"], check=True, capture_output=True)
        raw = os.path.join(out, f"{name}-scan.png")
        # The raw scan, placed in the template's frame by the registration (to face the camera).
        subprocess.run([py, script, scan, raw] + (["--albedo", albedo] if albedo else []) + ["--matrix", os.path.join(d, "reg", "report.json"), "--view", "front", "--size", "256", "--samples", "16"], check=True, capture_output=True)
        row["pictures"] = [os.path.relpath(raw, out), os.path.relpath(img, out)]
    return row


def table(rows):
    lines = [
        "| scan | status | scale found | up / front | margin | identity σ | id-fit mm | coverage | landmark error, no jaw (mm) | assembly | register s |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        if r["status"] == "refused":
            lines.append(f"| {r['scan']} | refused: {r['reason']} | | | | | | | | | {r['register_s']} |")
            continue
        c = r["checks"]
        lm = f"{r['landmarks_mean_mm']} ({', '.join(f'{k} {v}' for k, v in r['landmarks_mm'].items() if k != 'jaw')})" if "landmarks_mm" in r else "no annotation"
        scale = f"{r['scale']}, {r['cm_per_unit']:.4g} cm/unit"
        margin = f"{r['margin']:.2f}" if r.get("margin") else "–"
        lines.append(
            f"| {r['scan']} | {r['status']} | {scale} | {r['up']} / {r['front']} | {margin} | {c.get('identity rms (σ)', 0):.2f} | {c.get('identity fit distance (mm)', 0):.2f} | {c.get('face coverage', 0):.2f} | {lm} | {r.get('assembly', '–')} | {r['register_s']} |"
        )
    return "\n".join(lines)


def contact_sheet(rows, out):
    """One row per rendered scan: its name, the raw scan, then the rig's strip."""
    from PIL import Image, ImageDraw

    strips = [(r["scan"], [Image.open(os.path.join(out, p)).convert("RGB") for p in r["pictures"]]) for r in rows if r.get("pictures")]
    if not strips:
        return None
    gap, label = 8, 14
    width = max(raw.width + gap + rig.width for _, (raw, rig) in strips)
    height = sum(label + max(raw.height, rig.height) + gap for _, (raw, rig) in strips)
    sheet = Image.new("RGB", (width, height), (40, 42, 46))
    draw = ImageDraw.Draw(sheet)
    y = 0
    for name, (raw, rig) in strips:
        draw.text((4, y + 1), name, fill=(230, 230, 230))
        sheet.paste(raw, (0, y + label))
        sheet.paste(rig, (raw.width + gap, y + label))
        y += label + max(raw.height, rig.height) + gap
    path = os.path.join(out, "real-scans.png")
    sheet.save(path)
    return path


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=os.path.join(ROOT, "out", "real-scans"))
    ap.add_argument("--only")
    ap.add_argument("--render", action="store_true")
    ap.add_argument("--extra", help="folder of scripts/fetch-real-scans.sh (adds demoFace and flame-fitting's scan)")
    ap.add_argument("--bin", help="the facerig-usd to run (default: this checkout's target/release)")
    a = ap.parse_args()
    global BIN
    if a.bin:
        BIN = os.path.abspath(a.bin)
    if not os.path.exists(BIN):
        sys.exit(f"error: {BIN} is missing: cargo build --release --ignore-rust-version --workspace")
    scans = {k: tuple(os.path.join(REAL, x) if x and i < 3 else x for i, x in enumerate(v)) for k, v in SCANS.items()}
    if a.extra:
        scans.update({k: tuple(os.path.join(a.extra, x) if x and i < 3 else x for i, x in enumerate(v)) for k, v in EXTRA.items()})
    rows = []
    for name, (scan, albedo, lm, source) in scans.items():
        if a.only and name != a.only:
            continue
        print(f"== {name}", file=sys.stderr)
        rows.append(one(name, scan, albedo, lm, source, a.out, a.render))
    json.dump(rows, open(os.path.join(a.out, "summary.json"), "w"), indent=1)
    print(table(rows))
    if a.render:
        sheet = contact_sheet(rows, a.out)
        if sheet:
            print(f"contact sheet: {sheet}", file=sys.stderr)


if __name__ == "__main__":
    main()
