"""The texture networks (docs/design.md#texture-networks; docs/texture-nets.md), in PyTorch
for training; rust/nets/src/texture.rs builds the same layers from the config stored in
each exported file and reads these state-dict names.

- `TextureNet` (pix2pixHD-style): 3x3 head conv, 4x4 stride-2 convs down, instance-norm
  residual blocks, transposed 4x4 stride-2 convs up, the head's features added back (a long
  skip), 3x3 output conv times `out_scale`.
  Network 1 (`albedo`): [neutral albedo 3, neutral geometry 3, expression offset 3] (+ the
  offset's strain 3 with `strain_features`) -> albedo offset (added to the neutral albedo).
  Network 2 (`detail`): the same 9 + network 1's albedo 3 (+ strain 3) -> specular,
  low-frequency displacement, high-frequency displacement (summed).
- `SuperRes`: 2x up-scaler, nearest-neighbour up plus a learned residual.
- `Discriminator`: pix2pixHD's multi-scale PatchGAN (LSGAN, feature matching), optional
  (`--adv-weight`).

Training (`python -m facerig_train textures`) reads the pack of `facerig-usd texture-nets
data` (channel-first f16 maps at the training resolution; subjects/ only, never truth/).
"""

from __future__ import annotations

import argparse
import json
import math
import shlex
import signal
import time
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from . import export
from .model import ResBlock

FILES = {"albedo": "texture_albedo.safetensors", "detail": "texture_detail.safetensors", "super_res": "texture_sr.safetensors"}
MANIFEST = "texture_nets.json"
TRAIN, TEST = 0, 1


def default_config(role: str, resolution: int, channels=(16, 32, 64), res_blocks: int = 4, strain_features: bool = False) -> dict:
    io = {"albedo": (9, 3, 0.1), "detail": (12, 3, 1.0), "super_res": (5, 5, 0.1)}[role]
    extra = {"strain_features": True} if strain_features else {}
    return {
        **extra,
        "kind": "super_res" if role == "super_res" else "texture_net",
        "role": role,
        "in_channels": io[0] + (STRAIN_CHANNELS if strain_features else 0),
        "out_channels": io[1],
        "channels": list(channels),
        "res_blocks": res_blocks,
        "geometry_scale": 0.1,
        "offset_scale": 1.0,
        "out_scale": io[2],
        "resolution": resolution,
    }


def _he(module):
    for m in module.modules():
        if isinstance(m, (nn.Conv2d, nn.ConvTranspose2d)):
            nn.init.kaiming_normal_(m.weight, nonlinearity="relu", mode="fan_in" if isinstance(m, nn.Conv2d) else "fan_out")
            nn.init.zeros_(m.bias)


class TextureNet(nn.Module):
    def __init__(self, config: dict):
        super().__init__()
        self.config = dict(config)
        c = config["channels"]
        self.head = nn.Conv2d(config["in_channels"], c[0], 3, 1, 1)
        self.down = nn.ModuleList([nn.Conv2d(c[k - 1], c[k], 4, 2, 1) for k in range(1, len(c))])
        self.res = nn.ModuleList([ResBlock(c[-1]) for _ in range(config["res_blocks"])])
        self.up = nn.ModuleList([nn.ConvTranspose2d(c[k], c[k - 1], 4, 2, 1) for k in reversed(range(1, len(c)))])
        self.out = nn.Conv2d(c[0], config["out_channels"], 3, 1, 1)
        _he(self)
        if config["role"] == "albedo":  # starts at the neutral albedo
            nn.init.zeros_(self.out.weight)

    def forward(self, x):
        h, w = x.shape[-2:]
        m = 2 ** len(self.down)
        hp, wp = -(-h // m) * m, -(-w // m) * m
        if (hp, wp) != (h, w):
            x = F.pad(x, (0, wp - w, 0, hp - h))
        head = torch.relu(self.head(x))
        y = head
        for conv in self.down:
            y = torch.relu(conv(y))
        for block in self.res:
            y = block(y)
        for conv in self.up:
            y = torch.relu(conv(y))
        if len(self.up):
            y = y + head
        y = self.out(y) * self.config["out_scale"]
        return y[..., :h, :w]


class SuperRes(nn.Module):
    def __init__(self, config: dict):
        super().__init__()
        self.config = dict(config)
        c = config["channels"][0]
        self.head = nn.Conv2d(config["in_channels"], c, 3, 1, 1)
        self.res = nn.ModuleList([ResBlock(c) for _ in range(config["res_blocks"])])
        self.up = nn.ConvTranspose2d(c, c, 4, 2, 1)
        self.out = nn.Conv2d(c, config["out_channels"], 3, 1, 1)
        _he(self)
        nn.init.zeros_(self.out.weight)

    def forward(self, x):
        y = torch.relu(self.head(x))
        for block in self.res:
            y = block(y)
        y = torch.relu(self.up(y))
        return F.interpolate(x, scale_factor=2, mode="nearest") + self.out(y) * self.config["out_scale"]


def build(config: dict) -> nn.Module:
    return SuperRes(config) if config["kind"] == "super_res" else TextureNet(config)


class PatchD(nn.Module):
    """One PatchGAN (pix2pixHD's NLayerDiscriminator, small): returns every layer's features."""

    def __init__(self, c_in: int, ndf: int = 16, layers: int = 3):
        super().__init__()
        seq, c = [], c_in
        for k in range(layers):
            n = ndf * 2 ** k
            seq.append(nn.Sequential(nn.Conv2d(c, n, 4, 2, 1), nn.LeakyReLU(0.2)))
            c = n
        seq.append(nn.Conv2d(c, 1, 4, 1, 1))
        self.layers = nn.ModuleList(seq)

    def forward(self, x):
        feats = []
        for layer in self.layers:
            x = layer(x)
            feats.append(x)
        return feats


class Discriminator(nn.Module):
    """Multi-scale: the same PatchGAN at full and half resolution (conditional: input and output)."""

    def __init__(self, c_in: int, scales: int = 2, ndf: int = 16):
        super().__init__()
        self.ds = nn.ModuleList([PatchD(c_in, ndf) for _ in range(scales)])

    def forward(self, x):
        out = []
        for d in self.ds:
            out.append(d(x))
            x = F.avg_pool2d(x, 3, 2, 1, count_include_pad=False)
        return out


def gan_generator_loss(D, cond, fake, real, fm_weight=10.0):
    """pix2pixHD's generator side: LSGAN term + feature matching against the real pair."""
    with torch.no_grad():
        pr = D(torch.cat([cond, real], 1))
    pg = D(torch.cat([cond, fake], 1))
    g_adv = sum(((g[-1] - 1) ** 2).mean() for g in pg)
    fm = sum(F.l1_loss(g, r) for gs, rs in zip(pg, pr) for g, r in zip(gs[:-1], rs[:-1])) / max(1, len(pg) * (len(pg[0]) - 1))
    return g_adv + fm_weight * fm


def gan_discriminator_loss(D, cond, fake, real):
    pf = D(torch.cat([cond, fake.detach()], 1))
    pr = D(torch.cat([cond, real], 1))
    return sum((f[-1] ** 2).mean() + ((r[-1] - 1) ** 2).mean() for f, r in zip(pf, pr)) * 0.5


# ---------------------------------------------------------------- data


class TexturePack:
    def __init__(self, path: Path):
        from safetensors import safe_open

        with safe_open(str(path), "pt") as f:
            self.meta = json.loads(f.metadata()["facerig_texture_pack"])
            self.t = {k: f.get_tensor(k) for k in f.keys()}
        self.resolution = self.meta["resolution"]
        cov = self.t["coverage"] == 1
        self.covered = cov
        ys, xs = torch.nonzero(cov, as_tuple=True)
        self.covered_yx = torch.stack([ys, xs], 1)
        split = self.t["subject_split"].long()
        es = self.t["expr_subject"].long()
        self.expr_split = split[es]

    def expressions(self, split: int) -> list[int]:
        return torch.nonzero(self.expr_split == split).flatten().tolist()

    def crops(self, ks, size: int, g: torch.Generator, neutral_maps: bool = False):
        """Random crops (centred on covered texels) of expressions `ks`: inputs and targets
        (and, `neutral_maps`, the subject's neutral specular and displacement)."""
        r = self.resolution
        idx = torch.randint(0, self.covered_yx.shape[0], (len(ks),), generator=g)
        yx = self.covered_yx[idx]
        y0 = (yx[:, 0] - size // 2).clamp(0, r - size)
        x0 = (yx[:, 1] - size // 2).clamp(0, r - size)
        return self.gather(ks, y0.tolist(), x0.tolist(), size, neutral_maps)

    def gather(self, ks, y0s, x0s, size, neutral_maps: bool = False):
        t = self.t
        es = t["expr_subject"].long()
        per_subject = {"albedo_n": "neutral_albedo", "geometry": "neutral_geometry"}
        if neutral_maps:
            per_subject.update(specular_n="neutral_specular", displacement_n="neutral_displacement")
        per_expression = {"offset": "expr_offset", "albedo": "expr_albedo", "specular": "expr_specular", "displacement": "expr_displacement"}
        out = {k: [] for k in [*per_subject, *per_expression, "mask"]}
        for k, y0, x0 in zip(ks, y0s, x0s):
            s = int(es[k])
            sl = (slice(None), slice(y0, y0 + size), slice(x0, x0 + size))
            for key, name in per_subject.items():
                out[key].append(t[name][s][sl])
            for key, name in per_expression.items():
                out[key].append(t[name][k][sl])
            out["mask"].append(self.covered[y0:y0 + size, x0:x0 + size][None])
        return {k: torch.stack(v).float() for k, v in out.items()}


def inputs(cfg, b):
    return torch.cat([b["albedo_n"], b["geometry"] * cfg["geometry_scale"], b["offset"] * cfg["offset_scale"]], 1)


STRAIN_CHANNELS = 3
STRAIN_CLAMP = 1.0


def strain_features(geometry, offset):
    """The surface strain the offset makes, per texel, from the geometry images (cm):
    `ln J` (area ratio), `ln λ_u`, `ln λ_v` (stretch along the image's x and y), from the
    UV metric `M = [du·du, du·dv; du·dv, dv·dv]` of the neutral `G` and the expression
    `G + O`, with forward differences (the last column / row repeats the one before).
    Clamped to ±1. A deterministic layer, not learned: a small network trained for minutes
    on a CPU does not learn to differentiate its geometry input, and strain is what the
    skin's specular, pores and wrinkles respond to. `rust/nets/src/strain.rs` is the same."""
    def diffs(p):
        du = p[..., :, 1:] - p[..., :, :-1]
        du = torch.cat([du, du[..., :, -1:]], -1)
        dv = p[..., 1:, :] - p[..., :-1, :]
        dv = torch.cat([dv, dv[..., -1:, :]], -2)
        return du, dv

    def metric(p):
        du, dv = diffs(p)
        a, b, c = (du * du).sum(1, keepdim=True), (du * dv).sum(1, keepdim=True), (dv * dv).sum(1, keepdim=True)
        return a, c, (a * c - b * b).clamp_min(0)

    an, cn, dn = metric(geometry)
    ae, ce, de = metric(geometry + offset)
    eps, eps_det = 1e-6, 1e-10
    ln_j = 0.5 * torch.log((de + eps_det) / (dn + eps_det))
    ln_u = 0.5 * torch.log((ae + eps) / (an + eps))
    ln_v = 0.5 * torch.log((ce + eps) / (cn + eps))
    return torch.cat([ln_j, ln_u, ln_v], 1).clamp(-STRAIN_CLAMP, STRAIN_CLAMP)


def with_strain(cfg, b, xs):
    """`xs` concatenated, with the offset's strain last where the network takes it."""
    if cfg.get("strain_features"):
        xs = xs + [strain_features(b["geometry"], b["offset"])]
    return torch.cat(xs, 1)


def albedo_inputs(cfg, b):
    """Network 1's input: the 9 channels and (`strain_features`) the strain."""
    return with_strain(cfg, b, [inputs(cfg, b)])


def detail_inputs(cfg, b, albedo):
    """Network 2's input: network 1's 9 channels, its albedo, and (`strain_features`) the strain."""
    return with_strain(cfg, b, [inputs(cfg, b), albedo])


def add_strain_features(net):
    """Widens a network's head by the strain channels (its last inputs), their weights zero:
    the same function until training moves them."""
    if net.config.get("strain_features"):
        return net
    head = net.head
    wide = nn.Conv2d(head.in_channels + STRAIN_CHANNELS, head.out_channels, head.kernel_size, head.stride, head.padding)
    with torch.no_grad():
        wide.weight.zero_()
        wide.weight[:, : head.in_channels] = head.weight
        wide.bias.copy_(head.bias)
    net.head = wide
    net.config = dict(net.config, in_channels=head.in_channels + STRAIN_CHANNELS, strain_features=True)
    return net


def low_pass(d, k: int = 5):
    """The low-frequency displacement target: a k x k box blur."""
    return F.avg_pool2d(F.pad(d, (k // 2,) * 4, mode="replicate"), k, 1)


def masked_l1(a, b, mask):
    return ((a - b).abs() * mask).sum() / (mask.sum() * a.shape[1]).clamp_min(1)


def masked_rmse(a, b, mask):
    """Root of the masked mean square: its minimizer is the conditional *mean*, which is
    what RMSE and PSNR reward (masked L1's is the median, zero for a wrinkle pattern
    whose phase the inputs do not fix)."""
    return (((a - b) ** 2 * mask).sum() / (mask.sum() * a.shape[1]).clamp_min(1) + 1e-12).sqrt()


CHANGE_LOSSES = {"l1": masked_l1, "rmse": masked_rmse}
CHANGE_LOSS_LABELS = {"l1": "masked L1", "rmse": "masked RMSE"}  # the loss curves' y axis


def step_losses(net1, net2, b):
    """L1 losses of both networks on a batch (network 2 sees network 1's albedo, detached)."""
    x1 = albedo_inputs(net1.config, b)
    albedo = b["albedo_n"] + net1(x1)
    l1_albedo = masked_l1(albedo, b["albedo"], b["mask"])
    x2 = detail_inputs(net2.config, b, albedo.detach().clamp(0, 1))
    y = net2(x2)
    low = low_pass(b["displacement"])
    l1_detail = (masked_l1(y[:, :1], b["specular"], b["mask"]) + masked_l1(y[:, 1:2], low, b["mask"])
                 + masked_l1(y[:, 2:3], b["displacement"] - low, b["mask"]))
    return {"albedo": l1_albedo, "detail": l1_detail, "albedo_out": albedo, "detail_out": y, "x1": x1, "x2": x2}


def validation(net1, net2, pack: TexturePack, batches):
    net1.eval(), net2.eval()
    s = {"val_albedo": 0.0, "val_albedo_neutral": 0.0, "val_detail": 0.0, "val_disp_mm": 0.0}
    with torch.no_grad():
        for b in batches:
            o = step_losses(net1, net2, b)
            s["val_albedo"] += float(o["albedo"])
            s["val_albedo_neutral"] += float(masked_l1(b["albedo_n"], b["albedo"], b["mask"]))
            s["val_detail"] += float(o["detail"])
            s["val_disp_mm"] += float(masked_l1(o["detail_out"][:, 1:2] + o["detail_out"][:, 2:3], b["displacement"], b["mask"]))
    net1.train(), net2.train()
    return {k: v / len(batches) for k, v in s.items()}


def plot(csv_path: Path, png: Path, title: str, keys, ylabel: str = "masked L1"):
    from .train import curves

    plt, fig, ax, _ = curves(csv_path, title, [(k, k) for k in keys], ylabel)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(png, dpi=100)
    plt.close(fig)


def train(a, argv):
    from .train import CsvLog

    torch.manual_seed(a.seed)
    if a.threads:
        torch.set_num_threads(a.threads)
    pack = TexturePack(Path(a.pack))
    r = pack.resolution
    work = Path(a.work)
    work.mkdir(parents=True, exist_ok=True)
    ch = [int(c) for c in a.channels.split(",")]
    net1 = TextureNet(default_config("albedo", r, ch, a.res_blocks, strain_features=a.strain_features))
    net2 = TextureNet(default_config("detail", r, ch, a.res_blocks, strain_features=a.strain_features))
    params = list(net1.parameters()) + list(net2.parameters())
    opt = torch.optim.Adam(params, lr=a.lr, betas=(0.5, 0.999))
    D1 = D2 = opt_d = None
    if a.adv_weight > 0:
        D1, D2 = Discriminator(net1.config["in_channels"] + 3), Discriminator(net2.config["in_channels"] + 3)
        opt_d = torch.optim.Adam(list(D1.parameters()) + list(D2.parameters()), lr=a.lr, betas=(0.5, 0.999))
    train_ks, test_ks = pack.expressions(TRAIN), pack.expressions(TEST)
    gv = torch.Generator().manual_seed(12345)
    val_sets = []
    vk = [test_ks[i] for i in torch.randperm(len(test_ks), generator=gv)[: a.val_crops].tolist()]
    for i in range(0, len(vk), a.batch):
        val_sets.append(pack.crops(vk[i:i + a.batch], a.crop, gv))
    ckpt = work / "checkpoint.pt"
    g = torch.Generator().manual_seed(a.seed)
    it, elapsed = 0, 0.0
    running = {}
    if ckpt.exists() and not a.fresh:
        st = torch.load(ckpt, map_location="cpu", weights_only=False)
        net1.load_state_dict(st["net1"]), net2.load_state_dict(st["net2"]), opt.load_state_dict(st["opt"])
        if D1 is not None and "D1" in st:
            D1.load_state_dict(st["D1"]), D2.load_state_dict(st["D2"]), opt_d.load_state_dict(st["opt_d"])
        g.set_state(st["g"])
        it, elapsed, running = st["iteration"], st["elapsed"], st["running"]
        print(f"textures: resuming at iteration {it} ({elapsed / 60:.1f} min so far)")
    fields = ["iteration", "elapsed_s", "train_albedo", "train_detail", "train_adv", "val_albedo", "val_albedo_neutral", "val_detail", "val_disp_mm"]
    log = CsvLog(work / "log.csv", fields, append=it > 0)

    def save():
        tmp = ckpt.with_suffix(".tmp")
        st = {"iteration": it, "elapsed": elapsed, "running": running, "net1": net1.state_dict(), "net2": net2.state_dict(),
              "opt": opt.state_dict(), "g": g.get_state()}
        if D1 is not None:
            st.update(D1=D1.state_dict(), D2=D2.state_dict(), opt_d=opt_d.state_dict())
        torch.save(st, tmp)
        tmp.replace(ckpt)

    def _stop(signum, frame):
        raise KeyboardInterrupt

    old = signal.signal(signal.SIGTERM, _stop)
    from tqdm import tqdm

    bar = tqdm(total=a.iterations, initial=it, desc="textures", dynamic_ncols=True, mininterval=2.0)
    stopped = "iterations"
    t_last = time.time()
    val = None
    try:
        while it < a.iterations:
            if a.max_minutes is not None and elapsed > a.max_minutes * 60:
                stopped = "time"
                break
            ks = [train_ks[i] for i in torch.randint(0, len(train_ks), (a.batch,), generator=g).tolist()]
            b = pack.crops(ks, a.crop, g)
            o = step_losses(net1, net2, b)
            loss = o["albedo"] * a.albedo_weight + o["detail"]
            adv = torch.zeros(())
            if D1 is not None:
                real2 = torch.cat([b["specular"], low_pass(b["displacement"]), b["displacement"] - low_pass(b["displacement"])], 1)
                adv = (gan_generator_loss(D1, o["x1"], o["albedo_out"], b["albedo"])
                       + gan_generator_loss(D2, o["x2"], o["detail_out"], real2))
                loss = loss + a.adv_weight * adv
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            if D1 is not None:
                opt_d.zero_grad(set_to_none=True)
                (gan_discriminator_loss(D1, o["x1"], o["albedo_out"], b["albedo"])
                 + gan_discriminator_loss(D2, o["x2"], o["detail_out"], real2)).backward()
                opt_d.step()
            it += 1
            now = time.time()
            elapsed += now - t_last
            t_last = now
            for k, v in (("train_albedo", o["albedo"]), ("train_detail", o["detail"]), ("train_adv", adv)):
                v = float(v.detach())
                running[k] = v if k not in running else 0.98 * running[k] + 0.02 * v
            bar.update(1)
            bar.set_postfix(albedo=f"{running['train_albedo']:.4f}", detail=f"{running['train_detail']:.4f}")
            row = None
            if it % a.val_every == 0 or it == a.iterations:
                val = validation(net1, net2, pack, val_sets)
                row = {"iteration": it, "elapsed_s": f"{elapsed:.1f}", **{k: f"{v:.6f}" for k, v in running.items()}, **{k: f"{v:.6f}" for k, v in val.items()}}
                bar.write(f"textures {it}: train albedo {running['train_albedo']:.5f} detail {running['train_detail']:.5f}; test albedo "
                          f"{val['val_albedo']:.5f} (neutral {val['val_albedo_neutral']:.5f}) detail {val['val_detail']:.5f} disp {val['val_disp_mm']:.4f} mm")
                t_last = time.time()
            elif it % 10 == 0:
                row = {"iteration": it, "elapsed_s": f"{elapsed:.1f}", **{k: f"{v:.6f}" for k, v in running.items()}}
            if row:
                log.write(row)
            if it % a.checkpoint_every == 0:
                save()
    except KeyboardInterrupt:
        stopped = "interrupted"
    finally:
        signal.signal(signal.SIGTERM, old)
        bar.close()
        save()
    plot(work / "log.csv", work / "loss.png", "texture networks (masked L1)", ["train_albedo", "val_albedo", "val_albedo_neutral", "train_detail", "val_detail"])
    if stopped == "interrupted":
        raise KeyboardInterrupt(f"textures interrupted at iteration {it}")
    summary = {"iterations": it, "train_seconds": round(elapsed, 1), "stopped": stopped, "lr": a.lr, "batch": a.batch, "crop": a.crop,
               "seed": a.seed, "adv_weight": a.adv_weight, "optimizer": "adam(0.5, 0.999)", "running": running, "validation": val,
               "pack": {"resolution": r, "subjects": len(pack.meta["subjects"]), "train_expressions": len(train_ks),
                        "test_expressions": len(test_ks), "source_resolution": pack.meta.get("source_resolution")}}
    out = Path(a.out)
    dtype = getattr(torch, a.dtype)
    export.save(net1, out / FILES["albedo"], dtype, summary)
    export.save(net2, out / FILES["detail"], dtype, summary)
    command = "python -m facerig_train textures " + " ".join(shlex.quote(x) for x in argv)
    write_manifest(out, {"networks": summary, "command": command})
    return summary


def write_manifest(out: Path, update: dict):
    path = out / MANIFEST
    m = json.loads(path.read_text()) if path.exists() else {"format": "facerig-texture-nets", "version": 1, "upscaler": "lanczos3"}
    m.update(update)
    m["files"] = {k: v for k, v in FILES.items() if (out / v).exists()}
    path.write_text(json.dumps(m, indent=2, sort_keys=True) + "\n")


def train_super_res(a, argv):
    """2x super-resolution: low = box-downsampled true maps (the pack's), high = the 2x pack."""
    from .train import CsvLog

    torch.manual_seed(a.seed)
    if a.threads:
        torch.set_num_threads(a.threads)
    lo, hi = TexturePack(Path(a.pack)), TexturePack(Path(a.hi_pack))
    r = lo.resolution
    net = SuperRes(default_config("super_res", r, [a.sr_channels], a.sr_res_blocks))
    opt = torch.optim.Adam(net.parameters(), lr=a.lr, betas=(0.5, 0.999))
    work = Path(a.work)
    work.mkdir(parents=True, exist_ok=True)
    train_ks, test_ks = lo.expressions(TRAIN), lo.expressions(TEST)
    g = torch.Generator().manual_seed(a.seed)

    def maps(p, k, y0, x0, size):
        t = p.t
        sl = (slice(None), slice(y0, y0 + size), slice(x0, x0 + size))
        return torch.cat([t["expr_albedo"][k][sl], t["expr_specular"][k][sl], t["expr_displacement"][k][sl]], 0).float()

    def batch(ks, gen, size):
        xs, ys = [], []
        for k in ks:
            yx = lo.covered_yx[int(torch.randint(0, lo.covered_yx.shape[0], (1,), generator=gen))]
            y0 = int((yx[0] - size // 2).clamp(0, r - size))
            x0 = int((yx[1] - size // 2).clamp(0, r - size))
            xs.append(maps(lo, k, y0, x0, size))
            ys.append(maps(hi, k, 2 * y0, 2 * x0, 2 * size))
        return torch.stack(xs), torch.stack(ys)

    scale = torch.tensor([1, 1, 1, 1, 0.2]).view(1, 5, 1, 1)  # displacement (mm) weighted like albedo
    log = CsvLog(work / "log.csv", ["iteration", "elapsed_s", "train_l1", "val_l1", "val_l1_nearest"], append=False)
    gv = torch.Generator().manual_seed(999)
    val = [batch(test_ks[i:i + 8], gv, a.crop) for i in range(0, min(len(test_ks), 64), 8)]
    t0, it, running = time.time(), 0, None
    from tqdm import tqdm

    bar = tqdm(total=a.iterations, desc="super-res", dynamic_ncols=True, mininterval=2.0)
    while it < a.iterations and (a.max_minutes is None or time.time() - t0 < a.max_minutes * 60):
        ks = [train_ks[i] for i in torch.randint(0, len(train_ks), (a.batch,), generator=g).tolist()]
        x, y = batch(ks, g, a.crop)
        loss = ((net(x) - y).abs() * scale).mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        it += 1
        running = float(loss) if running is None else 0.98 * running + 0.02 * float(loss)
        bar.update(1)
        if it % a.val_every == 0:
            with torch.no_grad():
                vl = sum(float(((net(x) - y).abs() * scale).mean()) for x, y in val) / len(val)
                vn = sum(float(((F.interpolate(x, scale_factor=2, mode="nearest") - y).abs() * scale).mean()) for x, y in val) / len(val)
            log.write({"iteration": it, "elapsed_s": f"{time.time() - t0:.1f}", "train_l1": f"{running:.6f}", "val_l1": f"{vl:.6f}", "val_l1_nearest": f"{vn:.6f}"})
            bar.write(f"super-res {it}: train {running:.5f} test {vl:.5f} (nearest {vn:.5f})")
    bar.close()
    summary = {"iterations": it, "train_seconds": round(time.time() - t0, 1), "lr": a.lr, "batch": a.batch, "crop": a.crop}
    out = Path(a.out)
    export.save(net, out / FILES["super_res"], getattr(torch, a.dtype), summary)
    command = "python -m facerig_train textures " + " ".join(shlex.quote(x) for x in argv)
    write_manifest(out, {"super_res": summary, "super_res_command": command})
    return summary


def finetune_detail(a, argv):
    """Network 2, fine-tuned on what the pipeline uses of it: its *change*
    `G(e) - G(0)` (same subject, zero offset) against the true change `T_e - T_N`, plus its
    own L1 (`L_2`); network 1 fixed. Starts from the exported networks in --out."""
    from .train import CsvLog

    torch.manual_seed(a.seed + 7)
    if a.threads:
        torch.set_num_threads(a.threads)
    pack = TexturePack(Path(a.pack))
    out = Path(a.out)
    net1, net2 = export.load(out / FILES["albedo"]), export.load(out / FILES["detail"])
    if a.strain_features:
        net2 = add_strain_features(net2)
    net1.eval()
    net2.train()
    opt = torch.optim.Adam(net2.parameters(), lr=a.lr, betas=(0.5, 0.999))
    train_ks, test_ks = pack.expressions(TRAIN), pack.expressions(TEST)
    gv = torch.Generator().manual_seed(12345)
    vk = [test_ks[i] for i in torch.randperm(len(test_ks), generator=gv)[: a.val_crops].tolist()]
    change_loss = CHANGE_LOSSES[a.change_loss]

    def losses(b, ks):
        with torch.no_grad():
            a_e = (b["albedo_n"] + net1(albedo_inputs(net1.config, b))).clamp(0, 1)
            b0 = dict(b, offset=torch.zeros_like(b["offset"]))
            a_0 = (b["albedo_n"] + net1(albedo_inputs(net1.config, b0))).clamp(0, 1)
        y_e = net2(detail_inputs(net2.config, b, a_e))
        y_0 = net2(detail_inputs(net2.config, b0, a_0))
        low = low_pass(b["displacement"])
        l2 = (masked_l1(y_e[:, :1], b["specular"], b["mask"]) + masked_l1(y_e[:, 1:2], low, b["mask"])
              + masked_l1(y_e[:, 2:3], b["displacement"] - low, b["mask"]))
        d_spec = change_loss(y_e[:, :1] - y_0[:, :1], b["specular"] - b["specular_n"], b["mask"])
        d_disp = change_loss((y_e[:, 1:2] + y_e[:, 2:3]) - (y_0[:, 1:2] + y_0[:, 2:3]), b["displacement"] - b["displacement_n"], b["mask"])
        return l2, d_spec, d_disp

    def crops(ks, g):
        return pack.crops(ks, a.crop, g, neutral_maps=True)

    gv = torch.Generator().manual_seed(12345)
    val_sets = [crops(vk[i:i + a.batch], gv) for i in range(0, len(vk), a.batch)]
    work = Path(a.work)
    work.mkdir(parents=True, exist_ok=True)
    log = CsvLog(work / "log.csv", ["iteration", "elapsed_s", "train_l2", "train_delta_spec", "train_delta_disp", "val_l2", "val_delta_spec",
                                    "val_delta_disp", "val_delta_spec_neutral", "val_delta_disp_neutral"], append=False)
    g = torch.Generator().manual_seed(a.seed + 7)
    from tqdm import tqdm

    t0, it = time.time(), 0
    bar = tqdm(total=a.iterations, desc="detail fine-tune", dynamic_ncols=True, mininterval=2.0)
    val = None
    while it < a.iterations and (a.max_minutes is None or time.time() - t0 < a.max_minutes * 60):
        ks = [train_ks[i] for i in torch.randint(0, len(train_ks), (a.batch,), generator=g).tolist()]
        l2, ds, dd = losses(crops(ks, g), ks)
        loss = a.absolute_weight * l2 + a.delta_weight * (ds + dd)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        it += 1
        bar.update(1)
        row = None
        if it % a.val_every == 0 or it == a.iterations:
            net2.eval()
            with torch.no_grad():
                v = [losses(b, None) for b in val_sets]
                vn = [(float(change_loss(torch.zeros_like(b["specular"]), b["specular"] - b["specular_n"], b["mask"])),
                       float(change_loss(torch.zeros_like(b["displacement"]), b["displacement"] - b["displacement_n"], b["mask"]))) for b in val_sets]
            net2.train()
            m = lambda xs: sum(float(x) for x in xs) / len(xs)  # noqa: E731
            val = {"val_l2": m([x[0] for x in v]), "val_delta_spec": m([x[1] for x in v]), "val_delta_disp": m([x[2] for x in v]),
                   "val_delta_spec_neutral": m([x[0] for x in vn]), "val_delta_disp_neutral": m([x[1] for x in vn])}
            bar.write(f"detail fine-tune {it}: " + ", ".join(f"{k} {v:.5f}" for k, v in val.items()))
            row = {"iteration": it, "elapsed_s": f"{time.time() - t0:.1f}", "train_l2": f"{float(l2):.6f}", "train_delta_spec": f"{float(ds):.6f}",
                   "train_delta_disp": f"{float(dd):.6f}", **{k: f"{v:.6f}" for k, v in val.items()}}
        elif it % 10 == 0:
            row = {"iteration": it, "elapsed_s": f"{time.time() - t0:.1f}", "train_l2": f"{float(l2):.6f}", "train_delta_spec": f"{float(ds):.6f}",
                   "train_delta_disp": f"{float(dd):.6f}"}
        if row:
            log.write(row)
    bar.close()
    plot(work / "log.csv", work / "loss.png", "network 2 fine-tune (change vs the true change)", ["train_delta_spec", "val_delta_spec", "val_delta_spec_neutral",
                                                                                                "train_delta_disp", "val_delta_disp", "val_delta_disp_neutral"],
         ylabel=CHANGE_LOSS_LABELS[a.change_loss])
    summary = {"iterations": it, "train_seconds": round(time.time() - t0, 1), "lr": a.lr, "batch": a.batch, "crop": a.crop, "delta_weight": a.delta_weight,
               "change_loss": a.change_loss, "absolute_weight": a.absolute_weight,
               "strain_features": bool(net2.config.get("strain_features")), "validation": val, "command": "python -m facerig_train textures " + " ".join(shlex.quote(x) for x in argv)}
    save_finetune(out, "detail", net2, summary, a.dtype)
    return summary


def save_finetune(out: Path, role: str, net, summary: dict, dtype: str):
    """Exports a fine-tuned network and records its run in the manifest as `<role>_finetune`.
    A fine-tune continues the one before: the earlier runs stay, oldest first, in
    `<role>_finetune_earlier`, so the shipped weights' whole lineage is on record."""
    m = json.loads((out / MANIFEST).read_text())
    key = f"{role}_finetune"
    export.save(net, out / FILES[role], getattr(torch, dtype), dict(m.get("networks", {}), **{key: summary}))
    earlier = m.get(f"{key}_earlier", []) + ([m[key]] if key in m else [])
    write_manifest(out, {key: summary, f"{key}_earlier": earlier})


def finetune_albedo(a, argv):
    """Network 1, fine-tuned on its offset `ΔA` against the true change `A_true - A_N` with
    --change-loss (rmse: the conditional mean, what the PSNR measures; l1 is L_1 itself,
    since `A_N + ΔA - A_true = ΔA - (A_true - A_N)`); --strain-features widens its head by
    zero weights first. Network 2 is left as it is. Starts from the export in --out."""
    from .train import CsvLog

    torch.manual_seed(a.seed + 11)
    if a.threads:
        torch.set_num_threads(a.threads)
    pack = TexturePack(Path(a.pack))
    out = Path(a.out)
    net1 = export.load(out / FILES["albedo"])
    if a.strain_features:
        net1 = add_strain_features(net1)
    net1.train()
    opt = torch.optim.Adam(net1.parameters(), lr=a.lr, betas=(0.5, 0.999))
    train_ks, test_ks = pack.expressions(TRAIN), pack.expressions(TEST)
    change_loss = CHANGE_LOSSES[a.change_loss]

    def loss(b):
        return change_loss(net1(albedo_inputs(net1.config, b)), b["albedo"] - b["albedo_n"], b["mask"])

    gv = torch.Generator().manual_seed(12345)
    vk = [test_ks[i] for i in torch.randperm(len(test_ks), generator=gv)[: a.val_crops].tolist()]
    val_sets = [pack.crops(vk[i:i + a.batch], a.crop, gv) for i in range(0, len(vk), a.batch)]
    work = Path(a.work)
    work.mkdir(parents=True, exist_ok=True)
    log = CsvLog(work / "log.csv", ["iteration", "elapsed_s", "train_change", "val_change", "val_change_neutral", "val_gain_db"], append=False)
    g = torch.Generator().manual_seed(a.seed + 11)
    from tqdm import tqdm

    t0, it, val = time.time(), 0, None
    bar = tqdm(total=a.iterations, desc="albedo fine-tune", dynamic_ncols=True, mininterval=2.0)
    while it < a.iterations and (a.max_minutes is None or time.time() - t0 < a.max_minutes * 60):
        ks = [train_ks[i] for i in torch.randint(0, len(train_ks), (a.batch,), generator=g).tolist()]
        l = loss(pack.crops(ks, a.crop, g))
        opt.zero_grad(set_to_none=True)
        l.backward()
        opt.step()
        it += 1
        bar.update(1)
        row = {"iteration": it, "elapsed_s": f"{time.time() - t0:.1f}", "train_change": f"{float(l):.6f}"} if it % 10 == 0 else None
        if it % a.val_every == 0 or it == a.iterations:
            net1.eval()
            with torch.no_grad():
                v = sum(float(loss(b)) for b in val_sets) / len(val_sets)
                vn = sum(float(change_loss(torch.zeros_like(b["albedo"]), b["albedo"] - b["albedo_n"], b["mask"])) for b in val_sets) / len(val_sets)
            net1.train()
            # The gain over the neutral albedo, in dB when the loss is the RMSE: the target's measure on crops.
            val = {"val_change": v, "val_change_neutral": vn, "val_gain_db": 20 * math.log10(vn / max(v, 1e-12))}
            bar.write(f"albedo fine-tune {it}: " + ", ".join(f"{k} {x:.5f}" for k, x in val.items()))
            row = {"iteration": it, "elapsed_s": f"{time.time() - t0:.1f}", "train_change": f"{float(l):.6f}", **{k: f"{x:.6f}" for k, x in val.items()}}
        if row:
            log.write(row)
    bar.close()
    plot(work / "log.csv", work / "loss.png", "network 1 fine-tune (albedo change vs the true change)", ["train_change", "val_change", "val_change_neutral"],
         ylabel=CHANGE_LOSS_LABELS[a.change_loss])
    summary = {"iterations": it, "train_seconds": round(time.time() - t0, 1), "lr": a.lr, "batch": a.batch, "crop": a.crop, "change_loss": a.change_loss,
               "strain_features": bool(net1.config.get("strain_features")), "validation": val,
               "command": "python -m facerig_train textures " + " ".join(shlex.quote(x) for x in argv)}
    save_finetune(out, "albedo", net1, summary, a.dtype)
    return summary


def lanczos_matrix(src: int, dst: int) -> torch.Tensor:
    """`[dst, src]` Lanczos-3 resampling matrix, the taps of rust/nets/src/resample.rs
    (texel centres aligned, kernel widened when shrinking, edge taps folded onto the border)."""
    scale = src / dst
    support, stretch = 3.0 * max(scale, 1.0), max(scale, 1.0)
    m = torch.zeros(dst, src, dtype=torch.float64)
    for i in range(dst):
        c = (i + 0.5) * scale - 0.5
        lo, hi = math.floor(c - support), math.ceil(c + support)
        js = torch.arange(lo, hi + 1, dtype=torch.float64)
        x = (js - c) / stretch
        px = math.pi * x
        w = torch.where(x.abs() < 1e-9, torch.ones_like(x), 3 * torch.sin(px) * torch.sin(px / 3) / (px * px).clamp_min(1e-30))
        w = torch.where(x.abs() >= 3, torch.zeros_like(w), w)
        w = w / w.sum()
        for j, wj in zip(js.long().clamp(0, src - 1).tolist(), w.tolist()):
            m[i, j] += wj
    return m.float()


def compare_upscalers(a):
    """PSNR of 2x up-scaling on the test split's true expression maps (low: the 2x box-filtered
    pack, high: the full-resolution pack): nearest, bilinear, Lanczos-3, the network."""
    lo, hi = TexturePack(Path(a.pack)), TexturePack(Path(a.hi_pack))
    net = export.load(Path(a.out) / FILES["super_res"])
    r = lo.resolution
    L = lanczos_matrix(r, 2 * r)
    mask = hi.covered.float()
    keys = [("albedo", "expr_albedo", slice(0, 3), 1.0), ("specular", "expr_specular", slice(3, 4), 1.0), ("displacement", "expr_displacement", slice(4, 5), 1.0)]
    se = {m: {k[0]: 0.0 for k in keys} for m in ("nearest", "bilinear", "lanczos3", "super_res")}
    n = {k[0]: 0.0 for k in keys}
    ks = lo.expressions(TEST)[: a.val_crops]
    with torch.no_grad():
        for k in ks:
            x = torch.cat([lo.t[name][k] for _, name, _, _ in keys], 0).float()[None]
            y = torch.cat([hi.t[name][k] for _, name, _, _ in keys], 0).float()[None]
            ups = {"nearest": F.interpolate(x, scale_factor=2, mode="nearest"),
                   "bilinear": F.interpolate(x, scale_factor=2, mode="bilinear", align_corners=False),
                   "lanczos3": torch.einsum("ij,bcjk,lk->bcil", L, x, L), "super_res": net(x)}
            for m, u in ups.items():
                for name, _, sl, _ in keys:
                    se[m][name] += float((((u[:, sl] - y[:, sl]) ** 2) * mask).sum())
            for name, _, sl, _ in keys:
                n[name] += float(mask.sum()) * (sl.stop - sl.start)
    out = {m: {name: 20 * math.log10(1.0 / math.sqrt(v / n[name])) for name, v in d.items()} for m, d in se.items()}
    out["expressions"] = len(ks)
    return out


# ---------------------------------------------------------------- golden fixture


def fixture(out: Path):
    """Small texture networks with random weights and norms, fixed inputs, PyTorch outputs."""
    from safetensors.torch import save_file

    from .fixture import _randomize_norms

    torch.manual_seed(0)
    g = torch.Generator().manual_seed(3)
    nets = {
        "albedo": TextureNet(default_config("albedo", 16, (4, 8, 8), 1, strain_features=True)),
        "detail": TextureNet(default_config("detail", 16, (4, 8, 8), 1, strain_features=True)),
        "super_res": SuperRes(default_config("super_res", 16, (6,), 1)),
    }
    tensors, meta = {}, {}
    for name, net in nets.items():
        with torch.no_grad():
            for p in net.parameters():
                p.add_(0.1 * torch.randn(p.shape, generator=g))
        _randomize_norms(net, g)
        net.eval()
        for k, v in net.state_dict().items():
            tensors[f"{name}.{k}"] = v
        meta[f"config.{name}"] = json.dumps(net.config, sort_keys=True)
    x1 = torch.rand(2, 9 + STRAIN_CHANNELS, 16, 16, generator=g)
    x2 = torch.rand(2, 12 + STRAIN_CHANNELS, 18, 14, generator=g)  # not a multiple of 4: padded and cropped
    # A curved sheet (cm) and an offset that stretches and shears it (within the clamp).
    yy, xx = torch.meshgrid(torch.linspace(-1, 1, 11), torch.linspace(-1, 1, 13), indexing="ij")
    sheet = torch.stack([2 * xx, 2 * yy, 0.5 * (xx ** 2 + yy ** 2)])[None]
    strain_offset = 0.3 * torch.rand(1, 3, 11, 13, generator=g) * torch.stack([xx, yy, xx * yy])[None] + 0.02 * torch.randn(1, 3, 11, 13, generator=g)
    tensors.update({"input.strain_geometry": sheet, "input.strain_offset": strain_offset, "output.strain": strain_features(sheet, strain_offset)})
    xs = torch.rand(1, 5, 10, 12, generator=g)
    # The whole cascade as `TextureNetworks::predict` runs it (scales, strain, clamps).
    yy, xx = torch.meshgrid(torch.linspace(-1, 1, 12), torch.linspace(-1, 1, 12), indexing="ij")
    b = {"albedo_n": 0.3 + 0.4 * torch.rand(1, 3, 12, 12, generator=g), "geometry": torch.stack([6 * xx, 6 * yy, 1.5 * (xx ** 2 + yy ** 2)])[None]}
    b["offset"] = 0.4 * torch.stack([xx * yy, -yy, xx])[None] + 0.02 * torch.randn(1, 3, 12, 12, generator=g)
    with torch.no_grad():
        a_e = (b["albedo_n"] + nets["albedo"](albedo_inputs(nets["albedo"].config, b))).clamp(0, 1)
        y = nets["detail"](detail_inputs(nets["detail"].config, b, a_e))
    tensors.update({"input.cascade_albedo": b["albedo_n"], "input.cascade_geometry": b["geometry"], "input.cascade_offset": b["offset"],
                    "output.cascade_albedo": a_e, "output.cascade_specular": y[:, :1].clamp(0, 1), "output.cascade_displacement": y[:, 1:2] + y[:, 2:3]})
    with torch.no_grad():
        tensors.update({"input.albedo": x1, "output.albedo": nets["albedo"](x1), "input.detail": x2,
                        "output.detail": nets["detail"](x2), "input.super_res": xs, "output.super_res": nets["super_res"](xs)})
    out.parent.mkdir(parents=True, exist_ok=True)
    save_file({k: v.contiguous().float() for k, v in tensors.items()}, str(out), metadata=meta)
    print(f"wrote {out} ({out.stat().st_size} bytes)")


def main(argv):
    p = argparse.ArgumentParser(prog="python -m facerig_train textures",
                                description="Train the texture networks (network 1 albedo, network 2 specular + displacement) "
                                            "or the 2x super-resolution network on a texture pack (facerig-usd texture-nets data).")
    p.add_argument("--pack", required=False, help="texture pack (facerig-usd texture-nets data)")
    p.add_argument("--hi-pack", default=None, help="--super-res: the same subjects at 2x resolution")
    p.add_argument("--out", default="models")
    p.add_argument("--work", default="out/texture-train")
    p.add_argument("--super-res", action="store_true", help="train the up-scaler instead")
    p.add_argument("--finetune-detail", action="store_true", help="fine-tune the exported network 2 in --out on its change "
                                                                  "G(e) - G(0) against the true change (network 1 fixed)")
    p.add_argument("--finetune-albedo", action="store_true", help="fine-tune the exported network 1 in --out on its offset against "
                                                                  "the true albedo change with --change-loss (network 2 untouched)")
    p.add_argument("--delta-weight", type=float, default=4.0, help="--finetune-detail: weight of the change terms")
    p.add_argument("--change-loss", choices=sorted(CHANGE_LOSSES), default="l1",
                   help="--finetune-detail / --finetune-albedo: loss of the change terms (rmse: the conditional mean, what PSNR measures; "
                        "l1: the median)")
    p.add_argument("--absolute-weight", type=float, default=1.0, help="--finetune-detail: weight of network 2's own L1 on the absolute maps")
    p.add_argument("--strain-features", action="store_true",
                   help="the networks also see the offset's strain (ln J, ln stretch along u and v; strain_features); "
                        "with --finetune-detail or --finetune-albedo, widens that exported network's head by zero weights first")
    p.add_argument("--compare-upscalers", action="store_true", help="PSNR of nearest, bilinear, Lanczos-3 and the network "
                                                                    "on --val-crops test expressions of --pack / --hi-pack")
    p.add_argument("--fixture", type=Path, default=None, help="write the golden parity fixture here and exit")
    p.add_argument("--iterations", type=int, default=20000)
    p.add_argument("--max-minutes", type=float, default=None)
    p.add_argument("--lr", type=float, default=2e-4)
    p.add_argument("--batch", type=int, default=8)
    p.add_argument("--crop", type=int, default=64)
    p.add_argument("--channels", default="16,32,64")
    p.add_argument("--res-blocks", type=int, default=4)
    p.add_argument("--sr-channels", type=int, default=24)
    p.add_argument("--sr-res-blocks", type=int, default=2)
    p.add_argument("--albedo-weight", type=float, default=4.0, help="weight of network 1's L1 (albedo offsets are small)")
    p.add_argument("--adv-weight", type=float, default=0.0, help="pix2pixHD adversarial + feature-matching weight (0: L1 only)")
    p.add_argument("--val-every", type=int, default=200)
    p.add_argument("--val-crops", type=int, default=64)
    p.add_argument("--checkpoint-every", type=int, default=200)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--fresh", action="store_true")
    p.add_argument("--dtype", default="float16", choices=["float16", "float32"])
    a = p.parse_args(argv)
    if a.fixture:
        fixture(a.fixture)
        return
    if not a.pack:
        p.error("--pack is required")
    if a.compare_upscalers:
        res = compare_upscalers(a)
        write_manifest(Path(a.out), {"upscaler_psnr_db": res})
        print(json.dumps(res, indent=1))
        return
    if a.finetune_detail:
        print(json.dumps(finetune_detail(a, argv)))
        return
    if a.finetune_albedo:
        print(json.dumps(finetune_albedo(a, argv)))
        return
    s = train_super_res(a, argv) if a.super_res else train(a, argv)
    print(json.dumps(s))
