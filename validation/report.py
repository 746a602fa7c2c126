"""report.md beside results.json: summary table, per-image table, side-by-side strips
(reference and each configuration over their FLIP heatmaps), Table 2 and its checks."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np


def _strip(out, subject, expression, view, configs):
    """One PNG: renders on top (reference first), FLIP heatmaps below, labelled."""
    from PIL import Image, ImageDraw

    d = out / "images" / subject / expression
    tags = ["reference"] + [c.replace("/", "_") for c in configs]
    tops = [Image.open(d / f"{view}_{t}.png").convert("RGB") for t in tags]
    w, h = tops[0].size
    sheet = Image.new("RGB", (w * len(tags), 2 * h + 16), (255, 255, 255))
    draw = ImageDraw.Draw(sheet)
    for i, (t, im) in enumerate(zip(tags, tops)):
        sheet.paste(im, (i * w, 16))
        draw.text((i * w + 4, 2), t.replace("_static", " static").replace("_dynamic", " dynamic"), fill=(0, 0, 0))
        if t != "reference":
            sheet.paste(Image.open(d / f"{view}_{t}_flip.png").convert("RGB"), (i * w, 16 + h))
    path = out / "images" / f"{subject}_{expression}_{view}.png"
    sheet.save(path)
    return path.relative_to(out)


def summary(rows):
    by = defaultdict(list)
    for r in rows:
        by[(r["config"], r["view"])].append(r)
    out = []
    for (config, view), rs in sorted(by.items()):
        out.append({"config": config, "view": view, "n": len(rs),
                    "psnr": float(np.mean([r["psnr"] for r in rs])), "ssim": float(np.mean([r["ssim"] for r in rs])),
                    "flip": float(np.mean([r["flip"] for r in rs])), "flip_worst": float(max(r["flip"] for r in rs))})
    return out


def write_report(out, results, cfg, evaluation):
    out = Path(out)
    rows = results["rows"]
    configs = []
    for r in rows:
        if r["config"] not in configs:
            configs.append(r["config"])
    L = ["# Render validation", "",
         f"Config `{results['config']}`; dataset `{results['dataset']}`; Mitsuba variant `{results['variant']}`; "
         f"{results['res']}² px, {results['spp']} spp, seed {results['seed']}; views {', '.join(results['views'])}.",
         "Metrics on sRGB renders inside the union of both silhouettes; reference = the true expression mesh with "
         "the true expression maps, rendered identically.", ""]
    verdict = "**PASS**" if not results["failures"] else f"**FAIL** ({len(results['failures'])} thresholds crossed)"
    L += [f"Result: {verdict}", ""]
    if results["failures"]:
        L += ["| failure |", "|---|"] + [f"| {f} |" for f in results["failures"]] + [""]
    L += ["## Summary (mean over subjects and expressions)", "",
          "| configuration | view | images | PSNR (dB) | SSIM | FLIP | worst FLIP |", "|---|---|---|---|---|---|---|"]
    for s in summary(rows):
        L.append(f"| {s['config']} | {s['view']} | {s['n']} | {s['psnr']:.2f} | {s['ssim']:.4f} | {s['flip']:.4f} | "
                 f"{s['flip_worst']:.4f} |")
    L += ["", "## Per expression and view", "",
          "| subject | expression | view | configuration | PSNR | SSIM | FLIP | thresholds |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        L.append(f"| {r['subject']} | {r['expression']} | {r['view']} | {r['config']} | {r['psnr']:.2f} | "
                 f"{r['ssim']:.4f} | {r['flip']:.4f} | {'; '.join(r['failures']) or 'ok'} |")
    # Render times per view (the render call only; scene build excluded).
    tv = defaultdict(list)
    for t in results["timings"]:
        for v in results["views"]:
            if v in t:
                tv[v].append(t[v])
    L += ["", "## Render times", "", "| view | renders | mean (s) | max (s) |", "|---|---|---|---|"]
    for v, ts in tv.items():
        L.append(f"| {v} | {len(ts)} | {np.mean(ts):.2f} | {max(ts):.2f} |")
    L += ["", f"Render stage {results['render_stage_s']:.1f} s; whole run {results['total_s']:.1f} s.", ""]
    L += ["## Side by side", "", "Top: reference, then each configuration; bottom: FLIP error (magma, 0 → 1).", ""]
    seen = set()
    for r in rows:
        key = (r["subject"], r["expression"], r["view"])
        if key in seen:
            continue
        seen.add(key)
        p = _strip(out, *key, configs)
        L += [f"**{' '.join(key)}**", "", f"![{' '.join(key)}]({p})", ""]
    if evaluation:
        L += ["## Table 2 (`facerig-usd eval`)", "", f"{evaluation['seconds']:.1f} s.", ""]
        L += [line.replace("# Reconstruction", "### Reconstruction") for line in evaluation["markdown"].splitlines()]
        L += ["", "| split | check | value | |", "|---|---|---|---|"]
        for c in evaluation["checks"]:
            v = c["value"]
            vs = ", ".join(f"{x:.3f}" for x in v) if isinstance(v, list) else f"{v:.3f}"
            L.append(f"| {c['split']} | {c['what']} | {vs} | {'ok' if c['ok'] else 'FAIL'} |")
    (out / "report.md").write_text("\n".join(L) + "\n")
