"""python -m validation run [--config reduced|full|PATH] [--out DIR] [--dataset DB] [--binary PATH] [--fresh]
python -m validation render --rig RIG [--weights W.json] --out DIR [--res N --spp N --seed N]
python -m validation sheet --rig RIG --out SHEET.png [--shapes neutral,jawOpen,...] [--view front|three_quarter]

`run` exits 1 when a threshold is crossed (the report lists which), 2 on an error."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from . import config as C


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m validation")
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="renders + metrics + Table 2 checks against thresholds; writes report.md")
    r.add_argument("--config", default="reduced", help="reduced, full, or a TOML file (validation/configs/)")
    r.add_argument("--out", type=Path, default=Path("out/validation"))
    r.add_argument("--dataset", type=Path, help="an existing database with textures (default: make one in OUT/db)")
    r.add_argument("--binary", type=Path, help="facerig-usd (default: target/release/facerig-usd)")
    r.add_argument("--skip-eval", action="store_true", help="renders only")
    r.add_argument("--fresh", action="store_true",
                   help="render every case again (default: cases an interrupted run of the same settings, "
                        "binary and code finished, saved in OUT/cases/, are kept and re-judged)")
    r.add_argument("--res", type=int)
    r.add_argument("--spp", type=int)
    r.add_argument("--subjects", type=int)
    g = sub.add_parser("render", help="render one rig (its static maps) for a weight vector")
    g.add_argument("--rig", type=Path, required=True)
    g.add_argument("--weights", type=Path, help='JSON {"jawOpen": 0.7, ...} or an array in the rig order')
    g.add_argument("--out", type=Path, required=True)
    g.add_argument("--res", type=int, default=256)
    g.add_argument("--spp", type=int, default=16)
    g.add_argument("--seed", type=int, default=1)
    h = sub.add_parser("sheet", help="a contact sheet of one rig (its static maps) at several poses, side by side")
    h.add_argument("--rig", type=Path, required=True)
    h.add_argument("--shapes", default="neutral,jawOpen,mouthSmile_L+mouthSmile_R,browInnerUp_L+browInnerUp_R",
                   help="comma-separated poses; '+' joins shapes set to 1 together; 'neutral' sets none "
                        "(scripts/render_blender.py's syntax)")
    h.add_argument("--view", default="three_quarter", choices=["front", "three_quarter"])
    h.add_argument("--out", type=Path, required=True, help="the sheet (PNG)")
    h.add_argument("--res", type=int, default=384)
    h.add_argument("--spp", type=int, default=32)
    h.add_argument("--seed", type=int, default=1)
    a = ap.parse_args(argv)
    try:
        if a.cmd == "run":
            from .run import BINARY, main_run

            cfg = C.load(a.config)
            for k in ("res", "spp", "subjects"):
                if getattr(a, k) is not None:
                    setattr(cfg, k, getattr(a, k))
            res = main_run(cfg, a.out, a.dataset, a.binary or BINARY, a.skip_eval, a.fresh)
            print(a.out / "report.md")
            for f in res["failures"]:
                print(f"threshold crossed: {f}", file=sys.stderr)
            return 1 if res["failures"] else 0
        if a.cmd == "render":
            from . import render as R
            from . import scene as S
            from .run import save_png, static_maps
            from .usdrig import open_rig, posed_parts

            rig = open_rig(a.rig)
            w = json.loads(a.weights.read_text()) if a.weights else {}
            out = S.render_views(posed_parts(rig, w), static_maps(rig), S.rest_camera(rig.parts), list(R.VIEWS),
                                 a.res, a.spp, a.seed)
            for v, img in out.images.items():
                save_png(a.out / f"{v}.png", R.to_srgb(img)[0])
                print(f"{a.out / (v + '.png')} ({out.seconds[v]:.2f} s, {R.VARIANT})")
            return 0
        if a.cmd == "sheet":
            from PIL import Image, ImageDraw

            from . import render as R
            from . import scene as S
            from .run import static_maps, to_u8
            from .usdrig import open_rig, posed_parts

            rig = open_rig(a.rig)
            maps, camera = static_maps(rig), S.rest_camera(rig.parts)
            tiles = []
            for pose in a.shapes.split(","):
                weights = {} if pose == "neutral" else {name: 1.0 for name in pose.split("+")}
                img = S.render_views(posed_parts(rig, weights), maps, camera, [a.view], a.res, a.spp, a.seed)
                tile = Image.fromarray(to_u8(R.to_srgb(img.images[a.view])[0]))
                ImageDraw.Draw(tile).text((6, 4), pose, fill=(235, 235, 235))
                tiles.append(tile)
            sheet = Image.new("RGB", (a.res * len(tiles), a.res))
            for i, tile in enumerate(tiles):
                sheet.paste(tile, (i * a.res, 0))
            a.out.parent.mkdir(parents=True, exist_ok=True)
            sheet.save(a.out)
            print(f"{a.out} ({len(tiles)} poses, {a.res}², {a.spp} spp, Mitsuba {R.VARIANT})")
            return 0
    except (ValueError, RuntimeError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
