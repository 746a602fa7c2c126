"""Training of the blendshape networks: the Estimation Stage (generator, FACS labels as
weights), the Tuning Stage (residual generator + Blending Weight Predictor) and the
single-branch ablation. Resumable checkpoints, seeds, validation on the test split (CSV),
a loss-curve PNG, safetensors export for candle."""

from __future__ import annotations

import csv
import json
import math
import random
import time
from dataclasses import dataclass, field
from pathlib import Path

import torch
from tqdm import tqdm

from . import export, losses
from . import model as M
from .data import Pack

TRAIN, TEST = 0, 1

# Shipped file names (models/), read by rust/nets.
FILES = {
    "estimation": "blendshape_estimation.safetensors",
    "tuning": "blendshape_tuning.safetensors",
    "weights": "blending_weights.safetensors",
    "single": "blendshape_estimation_single.safetensors",
    "compact": "blendshape_compact.safetensors",
}


@dataclass
class StageOptions:
    iterations: int
    lr: float = 1e-4
    batch: int = 4
    seed: int = 0
    val_every: int = 100
    checkpoint_every: int = 200
    max_minutes: float | None = None
    resume: bool = True
    bwp_warmup: int = 0  # tuning: iterations training the weight predictor alone
    optimizer: str = "rmsprop"
    momentum: float = 0.0
    weight_decay: float = 0.0
    # The rate falls from `lr` to `lr_final` along a half cosine over the stage's iterations
    # (None: `lr` throughout), so that one run within a time budget ends at a low rate
    # instead of being resumed at a lower one by hand.
    lr_final: float | None = None
    log: list = field(default_factory=list)


def scheduled_lr(o: StageOptions, iteration: int) -> float:
    """The rate of the step after `iteration` steps (see `StageOptions.lr_final`)."""
    if o.lr_final is None:
        return o.lr
    done = min(iteration / max(o.iterations, 1), 1.0)
    return o.lr_final + (o.lr - o.lr_final) * 0.5 * (1.0 + math.cos(math.pi * done))


def pick_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


class Batches:
    """Shuffled epochs of training subjects, `batch` at a time, from a seeded stream."""

    def __init__(self, subjects: list[int], batch: int, seed: int):
        self.subjects, self.batch, self.rng = list(subjects), batch, random.Random(seed)
        self.queue: list[int] = []

    def next(self) -> list[int]:
        out = []
        while len(out) < self.batch:
            if not self.queue:
                self.queue = self.subjects[:]
                self.rng.shuffle(self.queue)
            out.append(self.queue.pop())
        return out

    def state(self):
        return {"queue": self.queue, "rng": self.rng.getstate()}

    def restore(self, s):
        self.queue = list(s["queue"])
        st = s["rng"]
        self.rng.setstate((st[0], tuple(st[1]), st[2]))


# ---------------------------------------------------------------- losses per batch


def estimation_loss(net, pack: Pack, subjects: list[int]):
    t = pack.t
    x = t["neutral_image"][subjects]
    delta = losses.sample(net(x), pack.sampling_matrix())
    total = rec_sum = reg_sum = mm_sum = 0.0
    count = 0
    for j, d in zip(subjects, delta.unbind(0)):  # unbind: one backward stack, not a zero-filled copy per subject
        ks = pack.scans_of(j)
        w, target = pack.labels_of(j), t["target_cf"][ks]
        rec = losses.rec_per_scan(d, t["template_cf"], w, target)
        reg = losses.reg(d, t["reg_gm"])
        total = total + rec.sum() + losses.OMEGA_REG * reg * len(ks)
        rec_sum += float(rec.detach().sum())
        reg_sum += float(reg.detach()) * len(ks)
        with torch.no_grad():
            mm_sum += float(losses.rec_mm_per_scan(d.detach(), t["template_cf"], w, target).sum())
        count += len(ks)
    return total / count, {"rec": rec_sum / count, "reg": reg_sum / count, "rec_mm": mm_sum / count}


def tuning_loss(gen, bwp, pack: Pack, subjects: list[int], initial: torch.Tensor, initial_delta: torch.Tensor):
    t = pack.t
    x = t["neutral_image"][subjects]
    delta = losses.sample(gen(x, initial[subjects]), pack.sampling_matrix())
    total = rec_sum = anchor_sum = mm_sum = 0.0
    count = 0
    for j, d in zip(subjects, delta.unbind(0)):  # unbind: one backward stack, not a zero-filled copy per subject
        ks = pack.scans_of(j)
        w = bwp(t["scan_image"][ks])
        target = t["target_cf"][ks]
        rec = losses.rec_per_scan(d, t["template_cf"], w, target)
        anchor = losses.tuning_anchor(d, initial_delta[j])
        total = total + rec.sum() + losses.OMEGA_FT * anchor * len(ks)
        rec_sum += float(rec.detach().sum())
        anchor_sum += float(anchor.detach()) * len(ks)
        with torch.no_grad():
            mm_sum += float(losses.rec_mm_per_scan(d.detach(), t["template_cf"], w.detach(), target).sum())
        count += len(ks)
    return total / count, {"rec": rec_sum / count, "anchor": anchor_sum / count, "rec_mm": mm_sum / count}


def evaluate(fn, subjects: list[int], pack: Pack, chunk: int = 4):
    """Scan-weighted mean of a batch loss over `subjects` (no gradients)."""
    tot, stats, n = 0.0, {}, 0
    with torch.no_grad():
        for i in range(0, len(subjects), chunk):
            part = subjects[i:i + chunk]
            loss, s = fn(part)
            k = sum(len(pack.scans_of(j)) for j in part)
            tot += float(loss) * k
            for key, v in s.items():
                stats[key] = stats.get(key, 0.0) + v * k
            n += k
    return tot / n, {k: v / n for k, v in stats.items()}


# ---------------------------------------------------------------- the loop


class CsvLog:
    def __init__(self, path: Path, fields: list[str], append: bool):
        self.path, self.fields = path, fields
        if not (append and path.exists()):
            with path.open("w", newline="") as f:
                csv.writer(f).writerow(fields)

    def write(self, row: dict):
        with self.path.open("a", newline="") as f:
            csv.writer(f).writerow([row.get(k, "") for k in self.fields])


def curves(csv_path: Path, title: str, series, ylabel: str):
    """A log-scale figure of the CSV columns `series` ((column, label) pairs) against the
    iteration: (pyplot, figure, axes, rows), for the caller to finish and save."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = list(csv.DictReader(csv_path.open()))
    fig, ax = plt.subplots(figsize=(7, 4))
    for key, label in series:
        pts = [(int(r["iteration"]), float(r[key])) for r in rows if r.get(key)]
        if pts:
            ax.plot(*zip(*pts), label=label)
    ax.set_xlabel("iteration")
    ax.set_ylabel(ylabel)
    ax.set_yscale("log")
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    return plt, fig, ax, rows


def plot(csv_path: Path, png: Path, title: str):
    plt, fig, ax, rows = curves(csv_path, title, (("train_loss", "train loss (running)"), ("val_loss", "validation loss (test split)")),
                                "loss (cm, per vertex)")
    it = [int(r["iteration"]) for r in rows]
    ax2 = ax.twinx()
    pts = [(i, float(r["val_rec_mm"])) for i, r in zip(it, rows) if r.get("val_rec_mm")]
    if pts:
        ax2.plot(*zip(*pts), "g--", label="validation reconstruction (mm)")
        ax2.set_ylabel("mm")
    lines = ax.get_legend_handles_labels()[0] + ax2.get_legend_handles_labels()[0]
    labels = ax.get_legend_handles_labels()[1] + ax2.get_legend_handles_labels()[1]
    ax.legend(lines, labels, fontsize=8)
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)


def run_loop(name: str, work: Path, modules: dict, opt_params, step_fn, val_fn, pack: Pack, o: StageOptions,
             trainable_fn=None, train_subjects: list[int] | None = None) -> dict:
    """Generic resumable loop. `step_fn(subjects, iteration)` -> (loss, stats);
    `val_fn()` -> (loss, stats), or None for no validation (a pack whose every subject is
    training data). `train_subjects`: default the pack's training split. Returns a summary."""
    work.mkdir(parents=True, exist_ok=True)
    ckpt = work / "checkpoint.pt"
    torch.manual_seed(o.seed)
    if o.optimizer == "rmsprop":
        optim = torch.optim.RMSprop(opt_params, lr=o.lr, momentum=o.momentum)
    # Fused: one pass over each parameter per step. The compact stage's 15 M parameters took
    # 0.33 s a step in the per-tensor loop (a sixth of the step on one thread), 0.02–0.04 fused.
    elif o.optimizer == "adam":
        optim = torch.optim.Adam(opt_params, lr=o.lr, fused=True)
    elif o.optimizer == "adamw":
        optim = torch.optim.AdamW(opt_params, lr=o.lr, weight_decay=o.weight_decay, fused=True)
    else:
        raise ValueError(f"unknown optimizer {o.optimizer}")
    batches = Batches(pack.subjects(TRAIN) if train_subjects is None else train_subjects, o.batch, o.seed)
    start, elapsed, running = 0, 0.0, None
    if o.resume and ckpt.exists():
        state = torch.load(ckpt, map_location="cpu", weights_only=False)
        for k, m in modules.items():
            m.load_state_dict(state["modules"][k])
        optim.load_state_dict(state["optim"])
        # The checkpoint's optimizer state carries the rate it ran at; the command's rate
        # wins, so a resume can continue at a lower one (a decayed fine-tune).
        saved_lr = {g["lr"] for g in optim.param_groups}
        if saved_lr != {o.lr}:
            print(f"{name}: learning rate {', '.join(f'{r:g}' for r in sorted(saved_lr))} -> {o.lr:g} from iteration {state['iteration']}")
        for g in optim.param_groups:
            g["lr"] = o.lr
        batches.restore(state["batches"])
        torch.set_rng_state(state["torch_rng"])
        start, elapsed, running = state["iteration"], state["elapsed"], state.get("running")
        print(f"{name}: resuming at iteration {start} ({elapsed / 60:.1f} min so far)")
    log = CsvLog(work / "log.csv", ["iteration", "elapsed_s", "train_loss", "train_rec_mm", "val_loss", "val_rec_mm"], append=start > 0)

    def save_ckpt(it):
        tmp = ckpt.with_suffix(".tmp")
        torch.save({"iteration": it, "elapsed": elapsed, "running": running,
                    "modules": {k: m.state_dict() for k, m in modules.items()}, "optim": optim.state_dict(),
                    "batches": batches.state(), "torch_rng": torch.get_rng_state()}, tmp)
        tmp.replace(ckpt)

    # SIGTERM (and SIGINT, which background jobs ignore) stop the loop with a checkpoint.
    import signal

    def _stop(signum, frame):
        raise KeyboardInterrupt

    old_term = signal.signal(signal.SIGTERM, _stop)
    it = start
    stopped = "iterations"
    t_last = time.time()
    bar = tqdm(total=o.iterations, initial=start, desc=name, dynamic_ncols=True, mininterval=2.0)
    val = None
    try:
        while it < o.iterations:
            if o.max_minutes is not None and elapsed > o.max_minutes * 60:
                stopped = "time"
                break
            for m in modules.values():
                m.train()
            subjects = batches.next()
            loss, stats = step_fn(subjects, it)
            optim.zero_grad(set_to_none=True)
            loss.backward()
            if o.lr_final is not None:
                for g in optim.param_groups:
                    g["lr"] = scheduled_lr(o, it)
            optim.step()
            it += 1
            now = time.time()
            elapsed += now - t_last
            t_last = now
            lv = float(loss.detach())
            running = lv if running is None else 0.98 * running + 0.02 * lv
            bar.update(1)
            bar.set_postfix(loss=f"{running:.4f}", mm=f"{stats['rec_mm']:.3f}")
            row = None
            if val_fn is not None and (it % o.val_every == 0 or it == o.iterations):
                for m in modules.values():
                    m.eval()
                vl, vs = val_fn()
                val = (vl, vs)
                row = {"iteration": it, "elapsed_s": f"{elapsed:.1f}", "train_loss": f"{running:.6f}",
                       "train_rec_mm": f"{stats['rec_mm']:.5f}", "val_loss": f"{vl:.6f}", "val_rec_mm": f"{vs['rec_mm']:.5f}"}
                bar.write(f"{name} {it}: train {running:.5f} ({stats['rec_mm']:.4f} mm), test {vl:.5f} ({vs['rec_mm']:.4f} mm)")
                t_last = time.time()  # validation time is not training time
            elif it % 10 == 0:
                row = {"iteration": it, "elapsed_s": f"{elapsed:.1f}", "train_loss": f"{running:.6f}", "train_rec_mm": f"{stats['rec_mm']:.5f}"}
            if row:
                log.write(row)
            if it % o.checkpoint_every == 0:
                save_ckpt(it)
    except KeyboardInterrupt:
        stopped = "interrupted"
        bar.write(f"{name}: interrupted at iteration {it}; checkpoint saved, rerun to resume")
    finally:
        signal.signal(signal.SIGTERM, old_term)
        bar.close()
        save_ckpt(it)
    plot(work / "log.csv", work / "loss.png", f"{name}")
    if stopped == "interrupted":
        raise KeyboardInterrupt(f"{name} interrupted at iteration {it}")
    summary = {"stage": name, "iterations": it, "train_seconds": round(elapsed, 1), "stopped": stopped,
               "lr": o.lr, **({"lr_final": o.lr_final, "lr_schedule": "cosine"} if o.lr_final is not None else {}), "batch": o.batch, "seed": o.seed, "optimizer": o.optimizer, "momentum": o.momentum,
               "final_running_loss": running}
    if val:
        summary["val_loss"] = val[0]
        summary["val_rec_mm"] = val[1]["rec_mm"]
    return summary


# ---------------------------------------------------------------- stages


def train_estimation(pack: Pack, work: Path, o: StageOptions, device, single_branch: bool = False, width: float = 1.0):
    a, b = pack.branches()
    branches = [sorted(a + b)] if single_branch else [a, b]
    config = M.default_generator_config(pack.shapes, branches, pack.active(), pack.resolution, width=width)
    torch.manual_seed(o.seed)
    net = M.Generator(config).to(device)
    set_mask(net, pack)
    net.zero_output()  # start from the template shapes (offsets 0), not from noise
    test = pack.subjects(TEST)

    def step(subjects, it):
        return estimation_loss(net, pack, subjects)

    def val():
        return evaluate(lambda part: estimation_loss(net, pack, part), test, pack)

    summary = run_loop("estimation-single" if single_branch else "estimation", work, {"net": net}, net.parameters(), step, val, pack, o)
    summary["parameters"] = sum(p.numel() for p in net.parameters())
    return net.eval(), summary


def set_mask(net: M.Generator, pack: Pack):
    if net.config.get("masked"):
        t = pack.t
        with torch.no_grad():
            net.mask.copy_(M.support_mask(t["template_delta"].cpu(), t["sample_index"].cpu(), t["sample_weight"].cpu(), pack.resolution))


def initial_offsets(net, pack: Pack, chunk: int = 8):
    """The Estimation Stage's offset images `[S, N, 3, R, R]` and their vertex samples."""
    t = pack.t
    imgs, deltas = [], []
    with torch.no_grad():
        for i in range(0, t["neutral_image"].shape[0], chunk):
            im = net(t["neutral_image"][i:i + chunk])
            imgs.append(im)
            deltas.append(losses.sample(im, pack.sampling_matrix()))
    return torch.cat(imgs), torch.cat(deltas)


def tuning_from_estimation(est: M.Generator) -> M.Generator:
    """The Tuning Stage generator, initialized from the Estimation Stage's: same layers, the
    first convolution widened for the initial offsets (new inputs start at zero), the output
    layers zeroed so that training starts from the estimation offsets."""
    config = dict(est.config, residual=True)
    gen = M.Generator(config).to(next(est.parameters()).device)
    src = est.state_dict()
    dst = gen.state_dict()
    for k, v in src.items():
        if dst[k].shape == v.shape:
            dst[k] = v.clone()
        else:  # encoder.down.0.weight: [out, 3, 4, 4] -> [out, 3 + 3N, 4, 4]
            w = torch.zeros_like(dst[k])
            w[:, : v.shape[1]] = v
            dst[k] = w
    gen.load_state_dict(dst)
    gen.zero_output()
    return gen


def train_tuning(pack: Pack, est: M.Generator, work: Path, o: StageOptions, device, width: float = 1.0):
    initial, initial_delta = initial_offsets(est, pack)
    gen = tuning_from_estimation(est)
    torch.manual_seed(o.seed + 1)
    bwp = M.WeightPredictor(M.default_bwp_config(pack.shapes, pack.meta["bwp_resolution"], width=width)).to(device)
    with torch.no_grad():  # start with every weight near 0.05
        bwp.out.bias.fill_(math.log(0.05 / 0.95))
    test = pack.subjects(TEST)
    warm = o.bwp_warmup

    def step(subjects, it):
        for p in gen.parameters():
            p.requires_grad_(it >= warm)
        return tuning_loss(gen, bwp, pack, subjects, initial, initial_delta)

    def val():
        return evaluate(lambda part: tuning_loss(gen, bwp, pack, part, initial, initial_delta), test, pack)

    params = list(gen.parameters()) + list(bwp.parameters())
    summary = run_loop("tuning", work, {"gen": gen, "bwp": bwp}, params, step, val, pack, o)
    for p in gen.parameters():
        p.requires_grad_(True)
    summary["parameters"] = sum(p.numel() for p in gen.parameters())
    summary["bwp_parameters"] = sum(p.numel() for p in bwp.parameters())
    summary["bwp_warmup"] = warm
    return gen.eval(), bwp.eval(), summary


def write_manifest(out: Path, pack: Pack, summaries: dict, command: str):
    manifest_path = out / "blendshapes.json"
    manifest = json.loads(manifest_path.read_text()) if manifest_path.exists() else {}
    manifest.update({
        "format": 1,
        "resolution": pack.resolution,
        "bwp_resolution": pack.meta["bwp_resolution"],
        "shape_names": pack.meta["shape_names"],
        "branch_a": pack.meta["branch_a"],
        "branch_b": pack.meta["branch_b"],
        "dataset": {"path": pack.meta["dataset"], "seed": pack.meta["dataset_seed"], "subjects": len(pack.meta["subjects"]),
                    "train": len(pack.subjects(TRAIN)), "test": len(pack.subjects(TEST))},
        "template_digest": pack.meta["template_digest"],
        "files": FILES,
    })
    # Each stage keeps its own provenance: stages are trained by separate commands, and
    # possibly on another version of the synthetic population.
    for summary in summaries.values():
        summary["command"] = command
        summary["population_version"] = pack.meta.get("population_version")
    manifest.setdefault("stages", {}).update(summaries)
    manifest["command"] = command
    manifest_path.write_text(json.dumps(manifest, indent=2, sort_keys=True) + "\n")


def train_compact(pack: Pack, work: Path, o: StageOptions, device, rank: int = 4, bottleneck: int = 32, weights: str = "labels",
                  label_share: float = 0.0, activation: str = "linear", input_noise: float = 0.0, train_all: bool = False,
                  truth=None, truth_weight: float = 1.0, truth_batch: int = 8, truth_skip: list | None = None):
    """`train_all`: every subject of the pack trains (a database drawn with another seed than
    the evaluation's, both of its splits training data), and there is no validation.
    `truth` (`data.TruthShapes`): each step adds `truth_weight` × the direct loss on the true
    shapes of `truth_batch` of its subjects, drawn at random (`compact.truth_loss`); `truth_skip`, the
    shape-name prefixes left out of it (`TruthShapes.without_shapes`, done by the caller), is recorded."""
    from . import compact as C

    config = C.default_config(pack, rank, bottleneck, weights, label_share, activation)
    torch.manual_seed(o.seed)
    net = C.Compact(config, C.support_of(pack)).to(device)
    test = pack.subjects(TEST)

    if truth is not None:
        truth = truth.to(device)

    def step(subjects, it):
        loss, stats = C.compact_loss(net, pack, subjects, input_noise)
        if truth is not None:
            rows = torch.randint(len(truth.subjects), (truth_batch,), device=truth.coeffs.device)
            direct = C.truth_loss(net, truth, rows, input_noise)
            loss = loss + truth_weight * direct
            stats["truth"] = float(direct.detach())
        return loss, stats

    def val():
        return evaluate(lambda part: C.compact_loss(net, pack, part), test, pack, chunk=16)

    # Weight decay on the identity map only (P, A; not the hidden bias): the bases and the mean are data-rich.
    params = [{"params": [net.P, net.A], "weight_decay": o.weight_decay},
              {"params": [net.a, net.U, net.b] + ([net.p] if net.hidden else []), "weight_decay": 0.0}]
    every = sorted(pack.subjects(TRAIN) + test)
    summary = run_loop("compact", work, {"net": net}, params, step, None if train_all else val, pack, o,
                       train_subjects=every if train_all else None)
    summary["parameters"] = sum(p.numel() for p in net.export_tensors().values())
    summary["rank"] = rank
    summary["bottleneck"] = bottleneck
    summary["weights"] = weights
    summary["label_share"] = label_share
    summary["activation"] = activation
    summary["input_noise"] = input_noise
    summary["train_subjects"] = len(every) if train_all else len(pack.subjects(TRAIN))
    if truth is not None:
        summary["truth_subjects"] = len(truth.subjects)
        summary["truth_weight"] = truth_weight
        summary["truth_batch"] = truth_batch
        if truth_skip:
            summary["truth_skip"] = list(truth_skip)
    summary["weight_decay"] = o.weight_decay
    return net.eval(), summary
