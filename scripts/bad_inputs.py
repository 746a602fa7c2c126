#!/usr/bin/env python3
"""Damaged inputs through the CLI, as a new user would try them: each case is run with a
timeout and judged — a clean error (`error: ` naming the file), a non-zero exit, no panic
or abort, under 5 s of refusal, nothing left beside --out — and printed as a Markdown table
(docs/reliability.md keeps the last one).

    python3 scripts/bad_inputs.py [--bin target/release/facerig-usd] [--only SUBSTRING] [--json OUT]

The template cache cases work on a copy of the cache in a temporary FACERIG_CACHE_DIR, never
on the user's. A case marked `ok` expects success (exit 0): clamped weights, a repaired cache.
"""

import argparse
import json
import os
import shutil
import struct
import subprocess
import sys
import tempfile
import time
import zlib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def png(width, height, channels, rows=None):
    """A minimal 8-bit PNG (colour type by channel count)."""
    ctype = {1: 0, 2: 4, 3: 2, 4: 6}[channels]
    raw = b"".join(b"\0" + bytes((x * 37 + y * 11 + c) % 256 for x in range(width) for c in range(channels)) for y in range(height))
    def chunk(t, d):
        return struct.pack(">I", len(d)) + t + d + struct.pack(">I", zlib.crc32(t + d) & 0xFFFFFFFF)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, 8, ctype, 0, 0, 0)) + chunk(b"IDAT", zlib.compress(raw)) + chunk(b"IEND", b"")


def exr_float_rgb(width, height, values):
    """A minimal uncompressed scanline EXR, 32-bit float B, G, R channels."""
    def attr(name, typ, data):
        return name.encode() + b"\0" + typ.encode() + b"\0" + struct.pack("<i", len(data)) + data
    chl = b"".join(c.encode() + b"\0" + struct.pack("<iBBBBii", 2, 0, 0, 0, 0, 1, 1) for c in "BGR") + b"\0"
    box = struct.pack("<iiii", 0, 0, width - 1, height - 1)
    header = (b"\x76\x2f\x31\x01" + struct.pack("<i", 2) + attr("channels", "chlist", chl) + attr("compression", "compression", b"\0")
              + attr("dataWindow", "box2i", box) + attr("displayWindow", "box2i", box) + attr("lineOrder", "lineOrder", b"\0")
              + attr("pixelAspectRatio", "float", struct.pack("<f", 1)) + attr("screenWindowCenter", "v2f", struct.pack("<ff", 0, 0))
              + attr("screenWindowWidth", "float", struct.pack("<f", 1)) + b"\0")
    line_size = width * 3 * 4
    table_at = len(header)
    first = table_at + 8 * height
    offsets = b"".join(struct.pack("<Q", first + y * (8 + line_size)) for y in range(height))
    body = b""
    for y in range(height):
        row = b""
        for c in range(3):  # B, G, R planes
            row += b"".join(struct.pack("<f", values(x, y, 2 - c)) for x in range(width))
        body += struct.pack("<ii", y, len(row)) + row
    return header + offsets + body


class Sweep:
    def __init__(self, binary, work, only):
        self.bin = str(binary)
        self.work = Path(work)
        self.only = only
        self.rows = []

    def run(self, group, name, args, expect_ok=False, env=None, timeout=60, out=None, check=None):
        if self.only and self.only not in name:
            return
        e = dict(os.environ)
        e.update(env or {})
        t0 = time.time()
        try:
            p = subprocess.run([self.bin, *map(str, args)], capture_output=True, text=True, timeout=timeout, env=e, stdin=subprocess.DEVNULL)
            code, stderr = p.returncode, p.stderr
        except subprocess.TimeoutExpired as x:
            code, stderr = "timeout", (x.stderr or b"").decode(errors="replace") if isinstance(x.stderr, bytes) else (x.stderr or "")
        secs = time.time() - t0
        lines = [l for l in stderr.splitlines() if l.startswith("error:")] or [l for l in stderr.splitlines() if l.startswith("warning:")]
        first = lines[0] if lines else (stderr.strip().splitlines() or [""])[-1]
        panic = "panicked" in stderr or "RUST_BACKTRACE" in stderr or code in (-6, -9, -11, 134, 137, 139)
        left = []
        if out is not None:
            parent = Path(out).parent
            left = sorted(p.name for p in parent.iterdir() if p.name.startswith(".facerig-")) if parent.is_dir() else []
        if expect_ok:
            good = code == 0 and not panic and not left
        else:
            good = code not in (0, "timeout") and not panic and any(l.startswith("error: ") for l in stderr.splitlines()) and not left and secs < 5
        if check is not None and good:
            good = check(stderr)
        self.rows.append({"group": group, "case": name, "exit": code, "seconds": round(secs, 2), "message": first[:220], "leftovers": left, "pass": good, "expect_ok": expect_ok})
        print(f"{'PASS' if good else 'FAIL'} {group}: {name} [{code}, {secs:.1f} s] {first[:160]}", file=sys.stderr)

    def table(self):
        out = ["| # | command | damaged input | exit | s | what it gets | verdict |", "|---|---|---|---|---|---|---|"]
        for i, r in enumerate(self.rows, 1):
            msg = r["message"].replace("|", "\\|").replace(str(self.work) + "/", "")
            verdict = ("ok" if r["pass"] else "**FAIL**") + (" (expected success)" if r["expect_ok"] else "")
            out.append(f"| {i} | {r['group']} | {r['case']} | {r['exit']} | {r['seconds']} | `{msg}` | {verdict} |")
        n = sum(r["pass"] for r in self.rows)
        out.append("")
        out.append(f"{n} passed, {len(self.rows) - n} failed")
        return "\n".join(out)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--bin", default=str(ROOT / "target/release/facerig-usd"))
    ap.add_argument("--only")
    ap.add_argument("--json")
    a = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="bad-inputs-"))
    s = Sweep(a.bin, work, a.only)
    w = work

    # A valid template-topology scan, and its vertex lines.
    scan = w / "scan.obj"
    subprocess.run([a.bin, "sample", "--seed", "3", "--out", str(scan)], check=True, capture_output=True)
    text = scan.read_text()
    lines = text.splitlines()
    vidx = [i for i, l in enumerate(lines) if l.startswith("v ")]

    def scaled(f, name):
        out = []
        for l in lines:
            if l.startswith("v "):
                x, y, z = (float(t) for t in l.split()[1:4])
                out.append("v %g %g %g" % f(x, y, z))
            else:
                out.append(l)
        p = w / name
        p.write_text("\n".join(out) + "\n")
        return p

    def one_vertex(value, name):
        out = list(lines)
        out[vidx[100]] = "v %s 0 0" % value
        p = w / name
        p.write_text("\n".join(out) + "\n")
        return p

    def f(name, data):
        p = w / name
        p.write_bytes(data if isinstance(data, bytes) else data.encode())
        return p

    # --- mesh readers (mesh info) ---
    mesh_cases = [
        ("empty .obj", f("empty.obj", b"")),
        ("random bytes as .obj", f("garbage.obj", os.urandom(4096))),
        ("a PNG renamed .obj", f("image.obj", png(4, 4, 3))),
        ("text that is not OBJ", f("prose.obj", "Dear user,\nthis is a letter, not a mesh.\n")),
        ("OBJ vertex 'nan'", f("nan.obj", "v nan 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")),
        ("OBJ vertex 1e30", f("huge.obj", "v 1e30 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")),
        ("OBJ bad vertex index 'x'", f("badidx.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 x\n")),
        ("OBJ face index out of range", f("range.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n")),
        ("OBJ face index 0", f("zero.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 0 1 2\n")),
        ("OBJ with a NUL byte", f("nul.obj", "v 0 0 0\nv 1 0\0 0\nv 0 1 0\nf 1 2 3\n")),
        ("OBJ vertex with 2 coordinates", f("short.obj", "v 0 0\n")),
        ("OBJ cut mid-file", f("cut.obj", text[: len(text) // 2].rsplit("\n", 1)[0] + "\nf 1 2 99999\n")),
        ("PLY header: 4e9 vertices (binary)", f("claim.ply", b"ply\nformat binary_little_endian 1.0\nelement vertex 4000000000\nproperty float x\nproperty float y\nproperty float z\nend_header\n" + b"\0" * 36)),
        ("PLY header: 4e9 faces", f("claimf.ply", b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nelement face 4000000000\nproperty list uchar int vertex_indices\nend_header\n" + b"\0" * 36)),
        ("PLY binary body truncated", f("trunc.ply", b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nend_header\n" + b"\0" * 20)),
        ("PLY ascii 'nan'", f("nan.ply", "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nend_header\nnan 0 0\n1 0 0\n0 1 0\n")),
        ("PLY ascii 1e30", f("big.ply", "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nend_header\n1e30 0 0\n1 0 0\n0 1 0\n")),
        ("PLY without end_header", f("nohead.ply", "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\n")),
        ("PLY unknown format", f("fmt.ply", "ply\nformat binary_middle_endian 1.0\nend_header\n")),
        ("PLY face index out of range", f("fidx.ply", "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 7\n")),
        ("STL without a facet", f("mesh.stl", "solid x\nendsolid x\n")),
        ("binary STL header: 4e9 triangles", f("claim.stl", bytes(80) + struct.pack("<I", 4_000_000_000) + bytes(50))),
        ("ASCII STL vertex 1e30", f("big.stl", "solid x\nfacet normal 0 0 1\nouter loop\nvertex 1e30 0 0\nvertex 1 0 0\nvertex 0 1 0\nendloop\nendfacet\nendsolid\n")),
        ("not a mesh extension (.off)", f("mesh.off", "OFF\n3 1 0\n")),
        ("a missing file", w / "missing.obj"),
    ]
    for name, path in mesh_cases:
        s.run("mesh info", name, ["mesh", "info", path])
    (w / "adir.obj").mkdir()
    s.run("mesh info", "a folder named .obj", ["mesh", "info", w / "adir.obj"])

    # --- generate on template-topology scans ---
    g = w / "g"
    g.mkdir()
    gen_cases = [
        ("one stray vertex at 1e4", one_vertex("1e4", "stray.obj")),
        ("scan ×1000", scaled(lambda x, y, z: (x * 1000, y * 1000, z * 1000), "x1000.obj")),
        ("all-zero scan", scaled(lambda x, y, z: (0, 0, 0), "zero.obj")),
        ("scan ×0.01", scaled(lambda x, y, z: (x * 0.01, y * 0.01, z * 0.01), "x001.obj")),
        ("scan in mm (×10)", scaled(lambda x, y, z: (x * 10, y * 10, z * 10), "mm.obj")),
        ("one vertex 1e30", one_vertex("1e30", "v1e30.obj")),
    ]
    for name, path in gen_cases:
        s.run("generate", name, ["generate", "--scan", path, "--out", g / "rig"], out=g / "rig")
    s.run("generate", "--albedo grayscale PNG", ["generate", "--albedo", f("gray.png", png(8, 8, 1)), "--out", g / "rig"], out=g / "rig")
    s.run("generate", "--albedo truncated PNG", ["generate", "--albedo", f("cut.png", png(64, 64, 3)[:80]), "--out", g / "rig"], out=g / "rig")
    s.run("generate", "--albedo text named .png", ["generate", "--albedo", f("text.png", "hello"), "--out", g / "rig"], out=g / "rig")
    s.run("generate", "--albedo missing", ["generate", "--albedo", w / "nope.png", "--out", g / "rig"], out=g / "rig")
    f("afile", "x")
    s.run("generate", "--out is a file", ["generate", "--out", w / "afile"])
    s.run("generate", "--out's parent is a file", ["generate", "--out", w / "afile" / "rig"])

    # --- register ---
    r = w / "r"
    r.mkdir()
    s.run("register", "scan with one coordinate 1e30", ["register", "--scan", one_vertex("1e30", "r1e30.obj"), "--out", r / "out"], out=r / "out")
    s.run("register", "scan of garbage bytes", ["register", "--scan", w / "garbage.obj", "--out", r / "out"], out=r / "out")
    s.run("register", "--albedo grayscale PNG", ["register", "--scan", scan, "--albedo", w / "gray.png", "--out", r / "out"], out=r / "out")
    nan_exr = f("nan.exr", exr_float_rgb(4, 4, lambda x, y, c: float("nan") if (x, y, c) == (2, 1, 0) else 0.5))
    s.run("register", "--albedo EXR with one NaN texel", ["register", "--scan", scan, "--albedo", nan_exr, "--out", r / "out"], out=r / "out",
          check=lambda e: "texel (2, 1)" in e)
    s.run("register", "--albedo EXR 1×1 claiming 65536² texels", ["register", "--scan", scan, "--albedo", f("claim.exr", exr_float_rgb(1, 1, lambda x, y, c: 0.5).replace(struct.pack("<iiii", 0, 0, 0, 0), struct.pack("<iiii", 0, 0, 65535, 65535))), "--out", r / "out"], out=r / "out")
    s.run("register", "--landmarks not JSON", ["register", "--scan", scan, "--landmarks", f("lm.json", "{ nope"), "--out", r / "out"], out=r / "out")
    s.run("register", "--landmarks with 10 points", ["register", "--scan", scan, "--landmarks", f("lm10.json", json.dumps([[0, 0, 0]] * 10)), "--out", r / "out"], out=r / "out")
    s.run("register", "--landmarks coordinate 1e300", ["register", "--scan", scan, "--landmarks", f("lm300.json", json.dumps([[1e300, 0, 0]] + [[0, 0, 0]] * 67)), "--out", r / "out"], out=r / "out")
    s.run("register", "--landmarks .pts of 2D points", ["register", "--scan", scan, "--landmarks", f("lm2d.pts", "version: 1\nn_points: 68\n{\n" + "10 20\n" * 68 + "}\n"), "--out", r / "out"], out=r / "out")
    s.run("register", "--landmarks .npy cut short", ["register", "--scan", scan, "--landmarks", f("lmcut.npy", b"\x93NUMPY\x01\x00v\x00{'descr': '<f8', 'fortran_order': False, 'shape': (68, 3), }" + b" " * 57 + b"\n" + bytes(64)), "--out", r / "out"], out=r / "out")
    s.run("register", "--landmarks: a scan's OBJ by mistake", ["register", "--scan", scan, "--landmarks", scan, "--out", r / "out"], out=r / "out")
    s.run("register", "--landmarks vertex id -1", ["register", "--scan", scan, "--landmarks", f("lmneg.json", json.dumps({"vertices": [-1] * 68})), "--out", r / "out"], out=r / "out")

    # --- rig evaluate ---
    e = w / "e"
    e.mkdir()
    weight_cases = [
        ("weight 1e30", [{"jawOpen": 1e30}], False),
        ("weight 1e300", [{"jawOpen": 1e300}], False),
        ("weight -5", [{"jawOpen": -5}], False),
        ("unknown weight name", [{"jawOpenn": 1}], False),
        ("a list of 3 weights", [[0, 0, 0]], False),
        ("a weight as a string", [{"jawOpen": "1"}], False),
        ("not a list of vectors", {"jawOpen": 1}, False),
    ]
    for name, doc, ok in weight_cases:
        s.run("rig evaluate", name, ["rig", "evaluate", "--weights", f(f"w{len(s.rows)}.json", json.dumps(doc)), "--out", e / "p.json"], out=e / "p.json")
    s.run("rig evaluate", "weights not JSON", ["rig", "evaluate", "--weights", f("wbad.json", "[[1, 2"), "--out", e / "p.json"], out=e / "p.json")
    s.run("rig evaluate", "weight 1e30 with --clamp-weights", ["rig", "evaluate", "--clamp-weights", "--weights", f("wclamp.json", json.dumps([{"jawOpen": 1e30}])), "--out", e / "p.json"],
          expect_ok=True, out=e / "p.json")

    # --- template and cache ---
    s.run("template info", "--template: random bytes .tar.xz", ["template", "info", "--no-cache", "--template", f("t.tar.xz", os.urandom(2048))])
    src = ROOT.parent / "shared/ict-facekit/FaceXModel.tar.xz"
    if src.is_file():
        cut = w / "cut.tar.xz"
        with open(src, "rb") as fi:
            cut.write_bytes(fi.read(3 << 20))
        s.run("template info", "--template: archive cut at 3 MB", ["template", "info", "--no-cache", "--template", cut], timeout=120)
    cache_home = Path(os.environ.get("FACERIG_CACHE_DIR", Path.home() / ".cache/facerig-usd"))
    caches = sorted(cache_home.glob("template-v4-*.safetensors"))
    if caches:
        for name, damage in [
            ("cache: two floats changed in place", lambda b: b[: len(b) - 8] + struct.pack("<ff", 0.67, 1.5)),
            ("cache: truncated to half", lambda b: b[: len(b) // 2]),
            ("cache: replaced by garbage", lambda b: os.urandom(4096)),
        ]:
            cd = w / ("cache-" + str(len(s.rows)))
            cd.mkdir()
            c = cd / caches[-1].name
            c.write_bytes(damage(caches[-1].read_bytes()))
            s.run("template info", name, ["template", "info"], expect_ok=True, env={"FACERIG_CACHE_DIR": str(cd)}, timeout=120,
                  check=lambda e, c=c: "warning:" in e and c.name in e and "broken template cache" in e)

    print(s.table())
    if a.json:
        Path(a.json).write_text(json.dumps(s.rows, indent=1))
    shutil.rmtree(work, ignore_errors=True)
    return 0 if all(r["pass"] for r in s.rows) else 1


if __name__ == "__main__":
    sys.exit(main())
