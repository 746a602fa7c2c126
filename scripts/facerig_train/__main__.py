"""`python -m facerig_train blendshapes --dataset DATASET --out models/` (see --help)."""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from pathlib import Path

import torch


def blendshapes(argv):
    from . import export
    from . import train as T
    from .data import load_pack, make_pack

    p = argparse.ArgumentParser(prog="python -m facerig_train blendshapes",
                                description="Train the blendshape networks (Estimation, Tuning, single-branch ablation) "
                                            "on a capture database and export them for candle.")
    p.add_argument("--dataset", required=True, help="capture database (subjects/ is read, never truth/)")
    p.add_argument("--out", default="models", help="where the safetensors and blendshapes.json go (default models/)")
    p.add_argument("--work", default=None, help="checkpoints, logs, loss curves, the pack (default out/train/)")
    p.add_argument("--pack", default=None, help="an existing training pack (else WORK/pack-R<res>.safetensors, made "
                                                "with facerig-usd train-data when missing)")
    p.add_argument("--res", type=int, default=64, help="geometry-image resolution (default 64)")
    p.add_argument("--bwp-res", type=int, default=64, help="weight predictor input resolution (default 64)")
    p.add_argument("--subjects", type=int, default=None, help="only the first N subjects (quick runs)")
    p.add_argument("--stages", default="estimation,tuning,single,compact",
                   help="comma list of estimation, tuning, single, compact (default all)")
    p.add_argument("--iterations", type=int, default=50000, help="Estimation Stage iterations (paper: 50k)")
    p.add_argument("--tuning-iterations", type=int, default=60000, help="Tuning Stage iterations (paper: 60k)")
    p.add_argument("--single-iterations", type=int, default=None, help="single-branch ablation (default = --iterations)")
    p.add_argument("--compact-iterations", type=int, default=1500, help="compact variant iterations")
    p.add_argument("--compact-rank", type=int, default=4, help="compact variant: components per shape")
    p.add_argument("--compact-bottleneck", type=int, default=32, help="compact variant: shared identity projection size")
    p.add_argument("--compact-weights", default="solved", choices=["labels", "solved"],
                   help="compact variant: FACS labels, or per-step bounded least-squares weights (default)")
    p.add_argument("--compact-label-share", type=float, default=0.0,
                   help="compact variant with solved weights: share of the reconstruction loss taken at the FACS "
                        "labels instead, so each shape keeps its meaning at the weights a rig is posed with (default 0)")
    p.add_argument("--compact-activation", default="linear", choices=["linear", "tanh"],
                   help="compact variant: shared identity code P c (linear) or tanh(P c + p), a hidden layer of "
                        "--compact-bottleneck units (default linear)")
    p.add_argument("--compact-input-noise", type=float, default=0.0,
                   help="compact variant: sd of Gaussian noise added to the identity coefficients in training (default 0)")
    p.add_argument("--compact-train-all", action="store_true",
                   help="compact variant: train on every subject of the pack, both splits, no validation (a training "
                        "database drawn with another seed than the one evaluated)")
    p.add_argument("--compact-truth", default=None, metavar="PACK[,PACK...]",
                   help="compact variant: also fit the true personalized blendshapes of the training-split subjects of "
                        "PACK's synthetic database (its identity coefficients; the truth from DATASET/truth/, the test "
                        "split's never read), the paper's training data; several packs (comma-separated) are joined; "
                        "docs/blendshape-nets.md#truth-shapes")
    p.add_argument("--compact-truth-dataset", default=None,
                   help="the database of --compact-truth (default the path recorded in that pack)")
    p.add_argument("--compact-truth-weight", type=float, default=1.0, help="compact variant: weight of the truth term (default 1)")
    p.add_argument("--compact-truth-skip", default=None, metavar="PREFIXES",
                   help="compact variant: comma-separated shape-name prefixes (e.g. mouth,jaw) left out of the truth "
                        "term, which the FACS term alone then shapes (default none)")
    p.add_argument("--compact-truth-batch", type=int, default=8, help="compact variant: truth subjects per step (default 8)")
    p.add_argument("--compact-lr", type=float, default=1e-3, help="compact variant: AdamW learning rate")
    p.add_argument("--compact-lr-final", type=float, default=None,
                   help="compact variant: the rate falls from --compact-lr to this along a half cosine over "
                        "--compact-iterations (default: a constant rate)")
    p.add_argument("--compact-weight-decay", type=float, default=0.1, help="compact variant: AdamW decay of the identity map")
    p.add_argument("--compact-batch", type=int, default=16, help="compact variant: subjects per batch")
    p.add_argument("--bwp-warmup", type=int, default=None,
                   help="tuning iterations that train the weight predictor alone (default 1/4 of the stage)")
    p.add_argument("--max-minutes", type=float, default=None, help="stop each stage after this much training time")
    p.add_argument("--tuning-max-minutes", type=float, default=None, help="the Tuning Stage's limit (default --max-minutes)")
    p.add_argument("--lr", type=float, default=1e-4, help="RMSProp learning rate (default 1e-4)")
    p.add_argument("--optimizer", default="rmsprop", choices=["rmsprop", "adam"], help="default rmsprop (the paper's)")
    p.add_argument("--momentum", type=float, default=0.0, help="RMSProp momentum (default 0)")
    p.add_argument("--batch", type=int, default=4, help="subjects per batch, each with all its FACS scans (default 4)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--width", type=float, default=1.0, help="channel width multiplier")
    p.add_argument("--val-every", type=int, default=100)
    p.add_argument("--checkpoint-every", type=int, default=200)
    p.add_argument("--fresh", action="store_true", help="ignore existing checkpoints (default: resume)")
    p.add_argument("--device", default="auto", help="auto (cuda if available), cpu, cuda, cuda:1 …")
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    p.add_argument("--dtype", default="float16", choices=["float16", "float32"], help="exported weight precision")
    a = p.parse_args(argv)

    if a.threads:
        torch.set_num_threads(a.threads)
    device = T.pick_device(a.device)
    out = Path(a.out)
    work = Path(a.work) if a.work else Path("out/train")
    work.mkdir(parents=True, exist_ok=True)
    pack_path = Path(a.pack) if a.pack else make_pack(a.dataset, work / f"pack-R{a.res}.safetensors", a.res, a.bwp_res, a.subjects)
    t0 = time.time()
    pack = load_pack(pack_path).to(device)
    if pack.resolution != a.res:
        sys.exit(f"{pack_path}: resolution {pack.resolution}, --res {a.res}")
    print(f"pack {pack_path}: {len(pack.meta['subjects'])} subjects ({len(pack.subjects(0))} train, {len(pack.subjects(1))} test), "
          f"{pack.t['scan_subject'].shape[0]} FACS scans, R {pack.resolution}, device {device}, loaded in {time.time() - t0:.1f} s")
    dtype = getattr(torch, a.dtype)
    stages = [s.strip() for s in a.stages.split(",") if s.strip()]
    command = "python -m facerig_train blendshapes " + " ".join(shlex.quote(x) for x in argv)
    base = dict(lr=a.lr, optimizer=a.optimizer, momentum=a.momentum, batch=a.batch, seed=a.seed, val_every=a.val_every, checkpoint_every=a.checkpoint_every,
                max_minutes=a.max_minutes, resume=not a.fresh)
    summaries = {}
    est = None
    if "estimation" in stages or "tuning" in stages:
        o = T.StageOptions(iterations=a.iterations, **base)
        est, s = T.train_estimation(pack, work / "estimation", o, device, width=a.width)
        summaries["estimation"] = s
        export.save(est, out / T.FILES["estimation"], dtype, s)
        print(json.dumps(s))
    if "tuning" in stages:
        warm = a.bwp_warmup if a.bwp_warmup is not None else a.tuning_iterations // 4
        o = T.StageOptions(iterations=a.tuning_iterations, bwp_warmup=warm,
                           **dict(base, seed=a.seed + 1, max_minutes=a.tuning_max_minutes or a.max_minutes))
        gen, bwp, s = T.train_tuning(pack, est, work / "tuning", o, device, width=a.width)
        summaries["tuning"] = s
        export.save(gen, out / T.FILES["tuning"], dtype, s)
        export.save(bwp, out / T.FILES["weights"], dtype, s)
        print(json.dumps(s))
    if "single" in stages:
        o = T.StageOptions(iterations=a.single_iterations or a.iterations, **base)
        net, s = T.train_estimation(pack, work / "single", o, device, single_branch=True, width=a.width)
        summaries["single"] = s
        export.save(net, out / T.FILES["single"], dtype, s)
        print(json.dumps(s))
    if "compact" in stages:
        if "identity_coeffs" not in pack.t:
            sys.exit(f"{pack_path}: no identity_coeffs (an older pack: make it again with facerig-usd train-data)")
        truth = None
        if a.compact_truth:
            from .compact import support_of
            from .data import TruthError, join_truth, load_truth_shapes

            try:
                packs = a.compact_truth.split(",")
                if a.compact_truth_dataset and len(packs) > 1:
                    raise TruthError("--compact-truth-dataset names the database of one truth pack, not of several")
                truth = join_truth([load_truth_shapes(t, pack, support_of(pack), a.compact_truth_dataset) for t in packs])
                if a.compact_truth_skip:
                    truth = truth.without_shapes(pack.meta["shape_names"], a.compact_truth_skip.split(","), pack.vertices)
            except TruthError as e:
                sys.exit(f"--compact-truth: {e}")
            print(f"truth shapes: {len(truth.subjects)} training-split subjects of {a.compact_truth}"
                  + (f", without the shapes {a.compact_truth_skip}*" if a.compact_truth_skip else ""))
        o = T.StageOptions(iterations=a.compact_iterations, **dict(base, lr=a.compact_lr, optimizer="adamw", batch=a.compact_batch,
                                                                    weight_decay=a.compact_weight_decay, lr_final=a.compact_lr_final))
        net, s = T.train_compact(pack, work / "compact", o, device, rank=a.compact_rank, bottleneck=a.compact_bottleneck,
                                 weights=a.compact_weights, label_share=a.compact_label_share, activation=a.compact_activation,
                                 input_noise=a.compact_input_noise, train_all=a.compact_train_all, truth=truth,
                                 truth_weight=a.compact_truth_weight, truth_batch=a.compact_truth_batch,
                                 truth_skip=a.compact_truth_skip.split(",") if a.compact_truth_skip else None)
        summaries["compact"] = s
        export.save_tensors(net.export_tensors(), net.config, out / T.FILES["compact"], dtype, s)
        print(json.dumps(s))
    T.write_manifest(out, pack, summaries, command)
    print(f"wrote {out}/ ({', '.join(summaries)}); logs and loss curves in {work}/")


def fixture(argv):
    from .fixture import main

    main(argv)


def bench(argv):
    from .bench import main

    main(argv)


def truth_gap(argv):
    from .truth_gap import main

    main(argv)


def textures(argv):
    from .texture import main

    main(argv)


COMMANDS = {"blendshapes": blendshapes, "fixture": fixture, "bench": bench, "textures": textures, "truth-gap": truth_gap}


def main():
    if len(sys.argv) < 2 or sys.argv[1] not in COMMANDS:
        sys.exit("usage: python -m facerig_train {blendshapes|fixture|bench|textures|truth-gap} [--help]")
    try:
        COMMANDS[sys.argv[1]](sys.argv[2:])
    except KeyboardInterrupt as e:
        sys.exit(f"{e or 'interrupted'}: checkpoint saved, nothing exported; rerun the same command to resume")


if __name__ == "__main__":
    main()
