"""Inference time per stage: the Rust networks (the example `bench_inference`: the
project's convolutions, `rust/nets/src/conv.rs`, and candle's own layers) against the same
networks in PyTorch on the CPU, interleaved in one run, as ratios.

    python -m facerig_train bench --models models [--runs 20] [--threads 2] [--rust-old OLD_BENCH_INFERENCE]

`--rust-old` also runs an older build of the example (e.g. a previous commit's) in the
same interleaved rounds, for a before/after column.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import time
from pathlib import Path

import torch

from . import export
from .data import REPO
from .train import FILES


def _time(fn, runs):
    for _ in range(3):
        fn()
    out = []
    for _ in range(runs):
        t = time.perf_counter()
        fn()
        out.append((time.perf_counter() - t) * 1000)
    return statistics.median(out)


def torch_times(models: Path, runs: int) -> dict:
    res = {}
    with torch.inference_mode():
        est = export.load(models / FILES["estimation"])
        r = est.config["resolution"]
        x = 0.3 * torch.randn(1, 3, r, r)
        res["estimation_ms"] = _time(lambda: est(x), runs)
        init = est(x)
        if (models / FILES["tuning"]).exists():
            ft = export.load(models / FILES["tuning"])
            res["tuning_ms"] = _time(lambda: ft(x, init), runs)
        if (models / FILES["single"]).exists():
            single = export.load(models / FILES["single"])
            res["single_ms"] = _time(lambda: single(x), runs)
        if (models / FILES["weights"]).exists():
            bwp = export.load(models / FILES["weights"])
            rb = bwp.config["resolution"]
            s = torch.zeros(1, 3, rb, rb)
            res["weights_ms"] = _time(lambda: bwp(s), runs)
    return res


def main(argv):
    p = argparse.ArgumentParser(prog="python -m facerig_train bench")
    p.add_argument("--models", type=Path, default=REPO / "models")
    p.add_argument("--runs", type=int, default=20)
    p.add_argument("--threads", type=int, default=2, help="threads for both (torch and candle/rayon)")
    p.add_argument("--rust", default=str(REPO / "target/release/examples/bench_inference"),
                   help="the bench_inference example (cargo build --release --ignore-rust-version -p facerig-nets --examples)")
    p.add_argument("--rust-old", default=None, help="an older bench_inference build, run in the same rounds")
    p.add_argument("--rounds", type=int, default=2, help="interleaved rounds (the best median of each is kept)")
    p.add_argument("--json", type=Path, default=None, help="also write the results here")
    a = p.parse_args(argv)
    torch.set_num_threads(a.threads)
    env = dict(__import__("os").environ, RAYON_NUM_THREADS=str(a.threads))

    def rust(binary):
        out = subprocess.run([binary, str(a.models), str(a.runs)], check=True, capture_output=True, text=True, env=env).stdout
        return json.loads(out.strip().splitlines()[-1])

    # Interleave: Rust, (old Rust,) PyTorch, per round; keep the best median of each.
    candle_runs, old_runs, torch_runs = [], [], []
    load = [__import__("os").getloadavg()[0]]
    for _ in range(a.rounds):
        candle_runs.append(rust(a.rust))
        if a.rust_old:
            old_runs.append(rust(a.rust_old))
        torch_runs.append(torch_times(a.models, a.runs))
        load.append(__import__("os").getloadavg()[0])
    rows = []
    for key, label in (("estimation_ms", "Estimation Stage generator"), ("tuning_ms", "Tuning Stage generator"),
                       ("single_ms", "single-branch generator"), ("weights_ms", "blending weight predictor")):
        if key not in torch_runs[0]:
            continue
        t = min(r[key] for r in torch_runs)
        c = min(r["phases"][key] for r in candle_runs if key in r["phases"])
        n = min((r["native"][key] for r in candle_runs if key in r.get("native", {})), default=None)
        o = min((r["phases"][key] for r in old_runs if key in r["phases"]), default=None)
        rows.append({"network": label, "pytorch_ms": round(t, 2), "rust_ms": round(c, 2),
                     "candle_layers_ms": round(n, 2) if n is not None else None,
                     "old_ms": round(o, 2) if o is not None else None, "rust_over_pytorch": round(c / t, 2)})
    print(f"threads {a.threads}, batch 1, best of {a.rounds} medians of {a.runs} runs, "
          f"load average {min(load):.1f}-{max(load):.1f}")
    old = " | old build (ms) | old / new" if a.rust_old else ""
    print(f"| network | PyTorch (ms) | Rust (ms) | candle's layers (ms){old} | Rust / PyTorch |")
    print("|---|---|---|---|" + ("---|---|" if a.rust_old else "") + "---|")
    fmt = lambda v: "" if v is None else f"{v:.2f}"
    for r in rows:
        o = f" | {fmt(r['old_ms'])} | {fmt(r['old_ms'] / r['rust_ms'] if r['old_ms'] else None)}" if a.rust_old else ""
        print(f"| {r['network']} | {r['pytorch_ms']:.2f} | {r['rust_ms']:.2f} | {fmt(r['candle_layers_ms'])}{o} | {r['rust_over_pytorch']:.2f} |")
    if a.json:
        a.json.write_text(json.dumps({"threads": a.threads, "runs": a.runs, "load": load, "rows": rows}, indent=2) + "\n")
