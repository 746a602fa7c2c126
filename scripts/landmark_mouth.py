"""Close-ups of a registered real scan's mouth with three landmark sets drawn on: the
annotation (green), the registered landmarks of one `register --check-landmarks` report
(red) and of another, e.g. an older build's (blue). The scan is ray-cast front on in the
registration's output frame (its albedo where it has one, else its shading), so what is
drawn is what an annotator clicks on (docs/real-scans.md, "The inner lips by iBUG's
convention").

  .venv/bin/python scripts/landmark_mouth.py --scan S.obj [--albedo A.png] \\
      --report NEW/report.json --before OLD/report.json --out PNG [--title TEXT]
"""
import argparse
import json

import numpy as np
from PIL import Image, ImageDraw

GREEN, RED, BLUE = (0, 220, 0), (255, 40, 40), (60, 130, 255)


def load_obj(path):
    v, vt, f, ft = [], [], [], []
    for line in open(path, errors="replace"):
        t = line.split()
        if not t:
            continue
        if t[0] == "v":
            v.append([float(x) for x in t[1:4]])
        elif t[0] == "vt":
            vt.append([float(x) for x in t[1:3]])
        elif t[0] == "f":
            c = [x.split("/") for x in t[1:]]
            for k in range(1, len(c) - 1):
                tri = [c[0], c[k], c[k + 1]]
                f.append([int(x[0]) - 1 for x in tri])
                ft.append([int(x[1]) - 1 if len(x) > 1 and x[1] else -1 for x in tri])
    return np.array(v), np.array(vt) if vt else None, np.array(f), np.array(ft)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scan", required=True)
    ap.add_argument("--albedo")
    ap.add_argument("--report", required=True)
    ap.add_argument("--before", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--title", default="")
    ap.add_argument("--px-per-mm", type=float, default=12.0)
    a = ap.parse_args()
    rep = json.load(open(a.report))
    check = rep["landmarkCheck"]
    m = np.array(rep["outputFromScan"]["matrix"])
    v, vt, f, ft = load_obj(a.scan)
    v = (v @ m[:3, :3].T + m[:3, 3]) * 10.0  # output frame, mm
    new = np.array(check["predictedCm"]) * 10.0
    old = np.array(json.load(open(a.before))["landmarkCheck"]["predictedCm"]) * 10.0
    ref = {i: np.array(p) * 10.0 for i, p in check["referenceCm"]}
    mouth = new[48:68]
    x0, x1 = mouth[:, 0].min() - 8, mouth[:, 0].max() + 8
    y0, y1 = mouth[:, 1].min() - 6, mouth[:, 1].max() + 6
    s = a.px_per_mm
    w, h = int((x1 - x0) * s), int((y1 - y0) * s)
    depth = np.full((h, w), -np.inf)
    color = np.zeros((h, w, 3))
    tex = np.asarray(Image.open(a.albedo).convert("RGB"), float) / 255.0 if a.albedo else None
    near = np.all((v[f][:, :, 0] > x0 - 2) & (v[f][:, :, 0] < x1 + 2) & (v[f][:, :, 1] > y0 - 2) & (v[f][:, :, 1] < y1 + 2), axis=1)
    for t in np.nonzero(near)[0]:
        p = v[f[t]]
        px = (p[:, 0] - x0) * s
        py = (y1 - p[:, 1]) * s
        n = np.cross(p[1] - p[0], p[2] - p[0])
        if np.linalg.norm(n) == 0:
            continue
        n = n / np.linalg.norm(n)
        lo_x, hi_x = max(int(px.min()), 0), min(int(px.max()) + 1, w)
        lo_y, hi_y = max(int(py.min()), 0), min(int(py.max()) + 1, h)
        if lo_x >= hi_x or lo_y >= hi_y:
            continue
        gx, gy = np.meshgrid(np.arange(lo_x, hi_x) + 0.5, np.arange(lo_y, hi_y) + 0.5)
        d = (px[1] - px[0]) * (py[2] - py[0]) - (px[2] - px[0]) * (py[1] - py[0])
        if abs(d) < 1e-12:
            continue
        b1 = ((gx - px[0]) * (py[2] - py[0]) - (px[2] - px[0]) * (gy - py[0])) / d
        b2 = ((px[1] - px[0]) * (gy - py[0]) - (gx - px[0]) * (py[1] - py[0])) / d
        b0 = 1 - b1 - b2
        inside = (b0 >= 0) & (b1 >= 0) & (b2 >= 0)
        z = b0 * p[0, 2] + b1 * p[1, 2] + b2 * p[2, 2]
        sub = depth[lo_y:hi_y, lo_x:hi_x]
        win = inside & (z > sub)
        if not win.any():
            continue
        sub[win] = z[win]
        if tex is not None and ft[t][0] >= 0:
            uv = b0[..., None] * vt[ft[t][0]] + b1[..., None] * vt[ft[t][1]] + b2[..., None] * vt[ft[t][2]]
            tx = np.clip((uv[..., 0] * tex.shape[1]).astype(int), 0, tex.shape[1] - 1)
            ty = np.clip(((1 - uv[..., 1]) * tex.shape[0]).astype(int), 0, tex.shape[0] - 1)
            c = tex[ty, tx]
        else:
            c = np.broadcast_to(0.08 + 0.92 * abs(n[2]), gx.shape)[..., None].repeat(3, -1)
        color[lo_y:hi_y, lo_x:hi_x][win] = c[win]
    img = Image.fromarray((np.clip(color, 0, 1) * 255).astype(np.uint8))
    draw = ImageDraw.Draw(img)

    def dot(p, col, r):
        x, y = (p[0] - x0) * s, (y1 - p[1]) * s
        draw.ellipse([x - r, y - r, x + r, y + r], outline=col, width=2)

    for i in range(48, 68):
        if i in ref:
            dot(ref[i], GREEN, 5)
        dot(old[i], BLUE, 4)
        dot(new[i], RED, 3)
    draw.line([(10, h - 12), (10 + 5 * s, h - 12)], fill=(255, 255, 255), width=3)
    draw.text((12, h - 30), "5 mm", fill=(255, 255, 255))
    if a.title:
        draw.text((10, 8), a.title, fill=(255, 255, 255))
    img.save(a.out)
    print(a.out, img.size)


if __name__ == "__main__":
    main()
