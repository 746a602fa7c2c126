"""python -m validation run [--config reduced|full|PATH] [--out DIR] [--dataset DB] [--binary PATH] [--fresh]
python -m validation render --rig RIG [--weights W.json] --out DIR [--res N --spp N --seed N]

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
    except (ValueError, RuntimeError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
