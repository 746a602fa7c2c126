"""Where a real scan's annotated eye and mouth corners sit against the scan's own features
(docs/real-scans.md, "Left on demoFace"): close-ups of the scan's albedo with the
annotation, the registered landmarks and the detector's points drawn on; the scan's
bilateral symmetry plane and how far each set's left/right pairs are off it; and the two
albedo corner definitions that were measured against the annotations (the sclera's medial
end for the inner eye corners, the lip colour's lateral ends for the mouth corners).

Reads what `register --check-landmarks` wrote (report.json: `landmarkCheck`,
`detection.landmarks`, `outputFromScan`); everything is in the output frame, mm.

  .venv/bin/python scripts/landmark_corners.py --scan S.obj --albedo A.png \
      --report REG/report.json --out DIR [--name demoface]

Needs numpy, pillow and scipy (.venv after scripts/validation-setup.sh).
"""
import argparse
import json
import os

import numpy as np
from PIL import Image, ImageDraw
from scipy import ndimage
from scipy.optimize import linear_sum_assignment
from scipy.spatial import cKDTree

# iBUG 68 groups as the landmark check sets them (landmarks::set_matched_errors), no jaw.
GROUPS = {"brows": range(17, 27), "nose": range(27, 36), "eyes": range(36, 48), "mouth": range(48, 68)}
# Left/right partners (subject's right first).
PAIRS = [(17, 26), (18, 25), (19, 24), (20, 23), (21, 22), (31, 35), (32, 34), (36, 45), (37, 44), (38, 43), (39, 42),
         (40, 47), (41, 46), (48, 54), (49, 53), (50, 52), (59, 55), (58, 56), (60, 64), (61, 63), (67, 65)]
GREEN, RED, BLUE, YELLOW = (0, 255, 0), (255, 40, 40), (70, 140, 255), (255, 230, 0)


def load_obj(path):
    """Vertices, texture coordinates and the triangles' vertex and UV indices (fans)."""
    v, vt, f = [], [], []
    with open(path, errors="replace") as fh:
        for line in fh:
            if line.startswith("v "):
                v.append([float(x) for x in line.split()[1:4]])
            elif line.startswith("vt "):
                vt.append([float(x) for x in line.split()[1:3]])
            elif line.startswith("f "):
                idx = [p.split("/") for p in line.split()[1:]]
                for k in range(1, len(idx) - 1):
                    f.append([(int(t[0]) - 1, int(t[1]) - 1 if len(t) > 1 and t[1] else -1) for t in (idx[0], idx[k], idx[k + 1])])
    f = np.array(f)
    return np.array(v), (np.array(vt) if vt else None), f[:, :, 0], f[:, :, 1]


class Scan:
    """The scan in the registration's output frame (mm), with its albedo."""

    def __init__(self, scan, albedo, report):
        self.report = json.load(open(report))
        m = np.array(self.report["outputFromScan"]["matrix"])
        self.m = m
        v, self.vt, self.f, self.ft = load_obj(scan)
        self.v = (v @ m[:3, :3].T + m[:3, 3]) * 10.0
        self.tex = np.asarray(Image.open(albedo).convert("RGB"), np.float32) / 255.0
        lc = self.report["landmarkCheck"]
        self.annotated = {i: np.array(p) * 10.0 for i, p in lc["referenceCm"]}
        self.registered = np.array(lc["predictedCm"]) * 10.0
        self.detected = {i: (m[:3, :3] @ np.array(p) + m[:3, 3]) * 10.0 for i, p in enumerate(self.report["detection"]["landmarks"]) if p is not None}

    def render(self, center, half, ppm):
        """Orthographic view along −Z of the square center ± half (mm) at ppm pixels per mm:
        (albedo RGB, facing shade, depth; depth −inf where no scan)."""
        w = int(round(2 * half * ppm))
        rgb = np.zeros((w, w, 3), np.float32)
        shade = np.zeros((w, w), np.float32)
        zb = np.full((w, w), -np.inf, np.float32)
        p = np.stack([(self.v[:, 0] - (center[0] - half)) * ppm, ((center[1] + half) - self.v[:, 1]) * ppm], 1)
        tri = p[self.f]
        near = ((tri[:, :, 0] > -1) & (tri[:, :, 0] < w + 1) & (tri[:, :, 1] > -1) & (tri[:, :, 1] < w + 1)).any(1)
        n = np.cross(self.v[self.f[:, 1]] - self.v[self.f[:, 0]], self.v[self.f[:, 2]] - self.v[self.f[:, 0]])
        n /= np.linalg.norm(n, axis=1, keepdims=True) + 1e-12
        th, tw = self.tex.shape[:2]
        for t in np.nonzero(near)[0]:
            a, b, c = tri[t]
            x0, x1 = max(0, int(np.floor(min(a[0], b[0], c[0])))), min(w - 1, int(np.ceil(max(a[0], b[0], c[0]))))
            y0, y1 = max(0, int(np.floor(min(a[1], b[1], c[1])))), min(w - 1, int(np.ceil(max(a[1], b[1], c[1]))))
            d = (b[1] - c[1]) * (a[0] - c[0]) + (c[0] - b[0]) * (a[1] - c[1])
            if x1 < x0 or y1 < y0 or abs(d) < 1e-12:
                continue
            xs, ys = np.meshgrid(np.arange(x0, x1 + 1) + 0.5, np.arange(y0, y1 + 1) + 0.5)
            l0 = ((b[1] - c[1]) * (xs - c[0]) + (c[0] - b[0]) * (ys - c[1])) / d
            l1 = ((c[1] - a[1]) * (xs - c[0]) + (a[0] - c[0]) * (ys - c[1])) / d
            l2 = 1 - l0 - l1
            inside = (l0 >= 0) & (l1 >= 0) & (l2 >= 0)
            z = l0 * self.v[self.f[t, 0], 2] + l1 * self.v[self.f[t, 1], 2] + l2 * self.v[self.f[t, 2], 2]
            yy, xx = ys.astype(int), xs.astype(int)
            front = inside & (z > zb[yy, xx])
            if not front.any():
                continue
            yy, xx = yy[front], xx[front]
            zb[yy, xx] = z[front]
            shade[yy, xx] = max(0.0, 0.8 * n[t, 2] + 0.2 * n[t, 1])
            if self.vt is not None and self.ft[t, 0] >= 0:
                uv = sum(l[front][:, None] * self.vt[self.ft[t, k]] for k, l in enumerate((l0, l1, l2)))
                rgb[yy, xx] = self.tex[np.clip(((1 - uv[:, 1]) * th).astype(int), 0, th - 1), np.clip((uv[:, 0] * tw).astype(int), 0, tw - 1)]
        return rgb, shade, zb


def symmetry_plane(scan):
    """The face's bilateral symmetry plane (unit normal towards the subject's left, a point
    on it): the scan within 7 cm of the registered nasion, mirrored in x and aligned back
    onto itself by rigid ICP (the closest 80 % of pairs); the plane is the reflection's."""
    c = scan.registered[27]
    pts = scan.v[(np.linalg.norm(scan.v - c, axis=1) < 70) & (scan.v[:, 2] > scan.registered[0][2] - 10)]
    tree = cKDTree(pts)
    s = np.diag([-1.0, 1.0, 1.0])
    r, t = np.eye(3), np.zeros(3)
    for _ in range(40):
        q = pts @ s.T @ r.T + t
        d, j = tree.query(q)
        keep = d < np.percentile(d, 80)
        a, b = q[keep], pts[j[keep]]
        ca, cb = a.mean(0), b.mean(0)
        u, _, wt = np.linalg.svd((a - ca).T @ (b - cb))
        dr = wt.T @ np.diag([1, 1, np.sign(np.linalg.det(wt.T @ u.T))]) @ u.T
        r, t = dr @ r, dr @ (t - ca) + cb
    rs = r @ s
    w, vec = np.linalg.eig(rs)
    normal = np.real(vec[:, np.argmin(np.abs(w + 1))])
    normal = normal / np.linalg.norm(normal) * np.sign(normal[0])
    point = np.linalg.lstsq(rs - np.eye(3), -t, rcond=None)[0]
    return normal, point


def set_matched(predicted, reference):
    """Per group: the mean of the minimum-cost assignment of the reference's points to the
    group's predicted points; and the count-weighted mean over the groups (no jaw)."""
    groups, every = {}, []
    for g, ids in GROUPS.items():
        ref = [i for i in ids if i in reference]
        if not ref:
            continue
        cost = np.array([[np.linalg.norm(predicted[j] - reference[i]) for j in ids] for i in ref])
        r, c = linear_sum_assignment(cost)
        groups[g] = round(float(cost[r, c].mean()), 2)
        every += list(cost[r, c])
    return groups, round(float(np.mean(every)), 2)


def sclera_medial_ends(scan, ppm=20.0):
    """Prototype: the medial end of the largest bright, unsaturated blobs (the sclera on
    each side of the iris) inside each registered eye's outline grown by 2 mm, on the
    scan's surface."""
    out = {}
    for corner, ids, medial in ((39, range(36, 42), 1), (42, range(42, 48), -1)):
        c = scan.registered[list(ids)].mean(0)
        half = 20.0
        rgb, _, zb = scan.render(c, half, ppm)
        valid = np.isfinite(zb)
        hi, lo = rgb.max(2), rgb.min(2)
        white = valid & (lo > 1.05 * np.median(hi[valid])) & ((hi - lo) / (hi + 1e-6) < 0.25)
        box = np.zeros_like(white)
        xs = [(scan.registered[i][0] - (c[0] - half)) * ppm for i in ids]
        ys = [((c[1] + half) - scan.registered[i][1]) * ppm for i in ids]
        box[max(0, int(min(ys) - 2 * ppm)):int(max(ys) + 2 * ppm), max(0, int(min(xs) - 2 * ppm)):int(max(xs) + 2 * ppm)] = True
        lab, n = ndimage.label(white & box)
        sizes = ndimage.sum(np.ones_like(lab), lab, range(1, n + 1)) if n else []
        blobs = [k + 1 for k in np.argsort(-np.asarray(sizes))[:2] if sizes[k] > 0.5 * ppm * ppm]
        if not blobs:
            out[corner] = None  # no sclera seen (james: the fissure is dark)
            continue
        ends = []
        for k in blobs:
            yy, xx = np.nonzero(lab == k)
            j = np.argmax(xx * medial)
            ends.append((xx[j] + 0.5, yy[j] + 0.5))
        ex, ey = max(ends, key=lambda e: e[0] * medial)
        out[corner] = np.array([c[0] - half + ex / ppm, c[1] + half - ey / ppm, zb[int(ey), int(ex)]])
    return out


def lip_colour_ends(scan, ppm=10.0):
    """Prototype: the lateral ends of the lip colour: pixels redder ((R−G)/(R+G+B),
    smoothed 1 px) than halfway between the median inside the registered outer lip contour
    and the median of a skin ring 5–10 mm outside it, within 4 mm of the contour; the blob
    that holds most of the inside; each end's height the mean of its rows within 1 mm; depths from the scan's surface."""
    c = scan.registered[48:68].mean(0)
    half = 40.0
    rgb, _, zb = scan.render(c, half, ppm)
    valid = np.isfinite(zb)
    red = ndimage.gaussian_filter((rgb[..., 0] - rgb[..., 1]) / (rgb.sum(2) + 1e-6), 1.0)
    outline = [((scan.registered[i][0] - (c[0] - half)) * ppm, ((c[1] + half) - scan.registered[i][1]) * ppm) for i in range(48, 60)]
    mask = Image.new("L", (rgb.shape[1], rgb.shape[0]), 0)
    ImageDraw.Draw(mask).polygon(outline, fill=1)
    inside = (np.asarray(mask) > 0) & valid
    dist = ndimage.distance_transform_edt(~inside) / ppm
    ring = (dist > 5) & (dist < 10) & valid
    lips = (red > 0.5 * (np.median(red[inside]) + np.median(red[ring]))) & valid & (dist < 4)
    lab, _ = ndimage.label(lips)
    blob = lab == np.bincount(lab[inside & lips]).argmax()
    ys, xs = np.nonzero(blob)
    out = {}
    for corner, side in ((48, -1), (54, 1)):
        col = xs[np.argmax(xs * side)]
        row = int(ys[np.abs(xs - col) <= ppm].mean())
        out[corner] = np.array([c[0] - half + (col + 0.5) / ppm, c[1] + half - (row + 0.5) / ppm, zb[row, col]])
    return out


def closeup(scan, center, half, ppm, extra, title):
    """The albedo around `center` with every set's points in the window drawn on."""
    rgb, _, _ = scan.render(center, half, ppm)
    im = Image.fromarray((np.clip(rgb, 0, 1) * 255).astype(np.uint8))
    dr = ImageDraw.Draw(im)

    def mark(p, colour, label):
        x, y = (p[0] - (center[0] - half)) * ppm, ((center[1] + half) - p[1]) * ppm
        if 0 <= x < im.width and 0 <= y < im.height:
            dr.ellipse([x - 4, y - 4, x + 4, y + 4], outline=colour, width=2)
            dr.text((x + 5, y - 12), label, fill=colour)

    for i in range(17, 68):
        mark(scan.registered[i], RED, str(i))
        if i in scan.detected:
            mark(scan.detected[i], BLUE, str(i))
    for i, p in scan.annotated.items():
        mark(p, GREEN, str(i))
    for i, p in extra.items():
        if p is not None:
            mark(p, YELLOW, str(i))
    dr.line([8, im.height - 10, 8 + 5 * ppm, im.height - 10], fill=(255, 255, 255), width=3)  # 5 mm
    dr.text((8, 6), title, fill=(255, 255, 255))
    return im


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scan", required=True)
    ap.add_argument("--albedo", required=True)
    ap.add_argument("--report", required=True, help="report.json of `register --check-landmarks`")
    ap.add_argument("--out", required=True)
    ap.add_argument("--name", default="scan")
    a = ap.parse_args()
    os.makedirs(a.out, exist_ok=True)
    scan = Scan(a.scan, a.albedo, a.report)
    normal, point = symmetry_plane(scan)

    def off(p):
        return round(float((p - point) @ normal), 2)

    def pair_offsets(points):
        return {f"{i}/{j}": off((points[i] + points[j]) / 2) for i, j in PAIRS if i in points and j in points and (i, j) in ((39, 42), (48, 54), (36, 45))}

    registered = dict(enumerate(scan.registered))
    # The annotation made symmetric about the scan's plane: each pair averaged with the
    # mirror image of its partner; midline points as annotated (a nose may be deviated).
    mirror = lambda p: p - 2 * ((p - point) @ normal) * normal
    symmetric = dict(scan.annotated)
    for i, j in PAIRS:
        if i in symmetric and j in symmetric:
            m = (scan.annotated[i] + mirror(scan.annotated[j])) / 2
            symmetric[i], symmetric[j] = m, mirror(m)
    sclera, lips = sclera_medial_ends(scan), lip_colour_ends(scan)

    def vs_annotation(points):
        return {str(i): (round(float(np.linalg.norm(p - scan.annotated[i])), 2) if i in scan.annotated else None) for i, p in points.items() if p is not None}

    summary = {
        "scan": a.name,
        "symmetryPlane": {"normal": normal.round(4).tolist(), "yawDeg": round(float(np.degrees(np.arctan2(normal[2], normal[0]))), 2)},
        "pairMidpointOffMm": {"annotated": pair_offsets(scan.annotated), "registered": pair_offsets(registered), "detected": pair_offsets(scan.detected)},
        "noseTipOffMm": {"annotated": off(scan.annotated[30]) if 30 in scan.annotated else None, "registered": off(scan.registered[30])},
        "setMatched": set_matched(scan.registered, scan.annotated),
        "setMatchedAgainstSymmetrizedAnnotation": set_matched(scan.registered, symmetric),
        "registeredVsAnnotation": vs_annotation({i: scan.registered[i] for i in (39, 42, 48, 54)}),
        "scleraMedialEnd": {"points": {str(k): (None if p is None else p.round(2).tolist()) for k, p in sclera.items()}, "vsAnnotation": vs_annotation(sclera), "note": "None: no sclera seen"},
        "lipColourEnd": {"points": {str(k): p.round(2).tolist() for k, p in lips.items()}, "vsAnnotation": vs_annotation(lips)},
    }
    # What each definition would give if the registered corner vertices lay exactly there.
    for key, points in (("scleraMedialEnd", sclera), ("lipColourEnd", lips)):
        moved = scan.registered.copy()
        for i, p in points.items():
            if p is not None:
                moved[i] = p
        summary[key]["setMatchedIfRegisteredThere"] = set_matched(moved, scan.annotated)
    json.dump(summary, open(os.path.join(a.out, f"{a.name}-corners.json"), "w"), indent=1)
    print(json.dumps(summary, indent=1))
    # One sheet: each eye's inner corner (16 mm, 40 px/mm) and the mouth (80 mm, 10 px/mm).
    tiles = []
    for corner, eye in ((39, sclera), (42, sclera)):
        c = scan.annotated.get(corner, scan.registered[corner])
        tiles.append(closeup(scan, c, 8.0, 40.0, {corner: eye.get(corner)}, f"{a.name} {corner}"))
    tiles.append(closeup(scan, scan.registered[48:68].mean(0), 40.0, 10.0, lips, f"{a.name} mouth"))
    size = 640
    sheet = Image.new("RGB", (size * len(tiles), size))
    for k, t in enumerate(tiles):
        sheet.paste(t.resize((size, size), Image.LANCZOS), (k * size, 0))
    sheet.save(os.path.join(a.out, f"{a.name}-corners.jpg"), quality=88)


if __name__ == "__main__":
    main()
