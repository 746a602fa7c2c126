"""Run configuration and thresholds (TOML; validation/configs/*.toml)."""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from pathlib import Path

CONFIGS = Path(__file__).resolve().parent / "configs"


@dataclass
class Config:
    subjects: int = 2  # 0: all of the database
    expressions: list = field(default_factory=list)  # FACS names; empty: all of each subject's
    synth_seed: int = 1
    texture_res: int = 256
    res: int = 256
    spp: int = 16
    seed: int = 1
    views: list = field(default_factory=lambda: ["front", "three_quarter"])
    methods: list = field(default_factory=lambda: ["template", "dt", "learned-compact"])
    dynamic: list = field(default_factory=lambda: ["learned-compact"])
    eval_methods: list = field(default_factory=lambda: ["template", "dt", "truth", "learned-compact"])
    eval_splits: list = field(default_factory=list)  # empty: every split present
    render_thresholds: dict = field(default_factory=dict)  # "method/static|dynamic" → {psnr_min, ...}
    eval_thresholds: dict = field(default_factory=dict)  # method → {facs_mm_max, performance_mm_max}
    eval_order: list = field(default_factory=list)  # [["truth", "<", "template"], ...] on facs_mm
    path: Path | None = None


def load(path) -> Config:
    p = Path(path)
    if not p.exists() and (CONFIGS / f"{path}.toml").exists():
        p = CONFIGS / f"{path}.toml"
    raw = tomllib.loads(p.read_text())
    run = raw.get("run", {})
    cfg = Config(path=p)
    for k, v in run.items():
        if not hasattr(cfg, k):
            raise ValueError(f"{p}: [run] has no setting {k!r}")
        setattr(cfg, k, v)
    ev = raw.get("eval", {})
    if "methods" in ev:
        cfg.eval_methods = ev["methods"]
    if "splits" in ev:
        cfg.eval_splits = ev["splits"]
    th = raw.get("thresholds", {})
    cfg.render_thresholds = th.get("render", {})
    cfg.eval_thresholds = th.get("eval", {})
    cfg.eval_order = th.get("eval_order", [])
    known = {"psnr_min", "ssim_min", "flip_max"}
    for label, t in cfg.render_thresholds.items():
        bad = set(t) - known
        if bad:
            raise ValueError(f"{p}: thresholds.render.{label}: unknown {sorted(bad)} (known: {sorted(known)})")
    return cfg
