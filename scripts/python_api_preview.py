#!/usr/bin/env python3
"""Example of the `facerig` Python API: generate a rig from a neutral and render a
preview PNG of three expressions beside the neutral.

    .venv/bin/python scripts/python_api_preview.py [NEUTRAL.obj|.ply] --out out/preview.png
        [--rig-out out/preview-rig] [--blendshapes learned-compact]

Without NEUTRAL it rigs the sampled identity the CLI rigs by default (seed 7). The
renderer is a painter's-algorithm software rasterizer (NumPy for the geometry, Pillow to
fill the triangles): front orthographic view, back faces culled, flat Lambert shading.
"""

import argparse
import time
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

import facerig

# Three expressions, as {blendshape: weight} (ICT-FaceKit names).
EXPRESSIONS = {
    "neutral": {},
    "smile": {"mouthSmile_L": 1.0, "mouthSmile_R": 1.0, "cheekSquint_L": 0.5, "cheekSquint_R": 0.5},
    "jaw open": {"jawOpen": 0.8, "browInnerUp_L": 0.6, "browInnerUp_R": 0.6},
    "blink + pucker": {"eyeBlink_L": 1.0, "eyeBlink_R": 1.0, "mouthPucker": 1.0},
}


def render(points: np.ndarray, triangles: np.ndarray, size: int, frame) -> Image.Image:
    """Front view (looking down -z, y up) of the triangles, shaded by their normals."""
    (cx, cy), half = frame
    p = points[triangles]  # (T, 3 corners, xyz)
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    length = np.linalg.norm(n, axis=1)
    keep = (n[:, 2] > 0) & (length > 0)  # facing the camera (counter-clockwise corners)
    p, n = p[keep], n[keep] / length[keep, None]
    light = np.array([0.3, 0.4, 1.0]) / np.linalg.norm([0.3, 0.4, 1.0])
    shade = 0.15 + 0.85 * np.clip(n @ light, 0.0, 1.0)
    order = np.argsort(p[:, :, 2].mean(axis=1))  # far to near
    xy = np.empty(p.shape[:2] + (2,))
    xy[..., 0] = (p[..., 0] - cx) / half * (size / 2) + size / 2
    xy[..., 1] = size / 2 - (p[..., 1] - cy) / half * (size / 2)
    image = Image.new("RGB", (size, size), (40, 44, 52))
    draw = ImageDraw.Draw(image)
    skin = np.array([236, 200, 178])
    for t in order:
        colour = tuple(int(c) for c in skin * shade[t])
        draw.polygon([tuple(c) for c in xy[t]], fill=colour)
    return image


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("neutral", nargs="?", help="neutral scan in ICT-FaceKit topology (default: sampled identity, seed 7)")
    ap.add_argument("--out", default="out/preview.png", help="preview PNG")
    ap.add_argument("--rig-out", help="also write the rig folder here (as facerig-usd generate --out)")
    ap.add_argument("--blendshapes", default="learned-compact", choices=facerig.BLENDSHAPE_METHODS)
    ap.add_argument("--size", type=int, default=384, help="pixels per view")
    a = ap.parse_args()

    t0 = time.perf_counter()
    template = facerig.Template.load()
    neutral = facerig.read_mesh(a.neutral) if a.neutral else None
    rig = facerig.generate(neutral, template=template, blendshapes=a.blendshapes, out=a.rig_out, force=bool(a.rig_out))
    t1 = time.perf_counter()
    weights = np.zeros((len(EXPRESSIONS), len(rig.blendshape_names)), np.float32)
    for k, expression in enumerate(EXPRESSIONS.values()):
        for name, w in expression.items():
            weights[k, rig.blendshape_names.index(name)] = w
    posed = rig.evaluate(weights)  # (4, N, 3)

    # The face and the head, not the eyes' inner shells or the mouth interior.
    tri = template.neutral.triangles()
    face = rig.neutral[:, 2] > np.percentile(rig.neutral[:, 2], 35)
    tri = tri[face[tri].all(axis=1)]
    # One frame for every view: the neutral's face, with a margin.
    lo, hi = rig.neutral[face].min(axis=0), rig.neutral[face].max(axis=0)
    frame = ((lo[:2] + hi[:2]) / 2, 0.55 * (hi[:2] - lo[:2]).max())
    views = [render(p, tri, a.size, frame) for p in posed]
    sheet = Image.new("RGB", (a.size * len(views), a.size + 28), (20, 22, 26))
    draw = ImageDraw.Draw(sheet)
    for k, (name, view) in enumerate(zip(EXPRESSIONS, views)):
        sheet.paste(view, (k * a.size, 28))
        draw.text((k * a.size + 8, 8), name, fill=(230, 230, 230))
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    sheet.save(a.out)
    t2 = time.perf_counter()
    print(f"{a.out}: {rig!r}; generate {t1 - t0:.1f} s, evaluate + render {t2 - t1:.1f} s")


if __name__ == "__main__":
    main()
