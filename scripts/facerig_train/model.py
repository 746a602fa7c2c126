"""The blendshape networks (docs/design.md#blendshape-networks), in PyTorch for training.

The Rust crate `facerig-nets` (candle) builds the same networks from the config stored in
each exported safetensors file and loads these state-dict names directly, so keep the two
in step (the golden fixture, `python -m facerig_train fixture`, checks they agree).

- `Encoder`: identity encoder (strided 4x4 convolutions, ReLU, instance-norm residual
  blocks, then a fully connected identity code), after FUNIT's content encoder.
- `Decoder`: code -> fully connected 4x4 map -> instance-norm residual blocks -> transposed
  4x4 stride-2 convolutions (ReLU) -> offset images (3 channels per shape).
- `Generator`: encoder + one decoder per branch (two: the 14 shapes of largest template
  motion, the other 41; one for the single-branch ablation). With `residual=True` it is the
  Tuning Stage generator: it also takes the initial offsets and adds its output to them.
- `WeightPredictor`: the Blending Weight Predictor, an encoder and a fully connected head
  with sigmoid outputs, from an expression scan's offset geometry image.

Instance norm is `GroupNorm(C, C)` (identical to `InstanceNorm2d(affine=True)`), which
candle has.
"""

from __future__ import annotations

import json
import math

import torch
from torch import nn

EPS = 1e-5


def default_generator_config(shapes: int, branches: list[list[int]], active: list[bool], resolution: int = 64,
                             residual: bool = False, width: float = 1.0, masked: bool = True) -> dict:
    c = lambda n: max(4, int(round(n * width)))  # noqa: E731
    enc, dec = _stages([32, 64, 128, 128], resolution, front=True), _stages([128, 128, 64, 32], resolution, front=False)
    return {
        "kind": "generator",
        "resolution": resolution,
        "shapes": shapes,
        "branches": branches,
        "active": [bool(a) for a in active],
        "residual": residual,
        "masked": masked,
        "in_scale": 3.0,
        "out_scale": 0.1,
        "enc_channels": [c(x) for x in enc],
        "enc_res_blocks": 1,
        "code": c(128),
        "dec_channels": [c(x) for x in dec],
        "dec_res_blocks": 1,
    }


def default_bwp_config(shapes: int, resolution: int = 64, width: float = 1.0) -> dict:
    c = lambda n: max(4, int(round(n * width)))  # noqa: E731
    return {
        "kind": "weight_predictor",
        "resolution": resolution,
        "shapes": shapes,
        "in_scale": 1.0,
        "enc_channels": [c(x) for x in _stages([16, 32, 64, 64], resolution, front=True)],
        "hidden": c(256),
    }


def _stages(base: list[int], resolution: int, front: bool) -> list[int]:
    """Per-stage channels for `resolution` from the R = 64 list: stages are added (halving)
    or dropped at the full-resolution end."""
    n = _downs(resolution)
    out = list(base)
    while len(out) < n:
        out = [max(4, out[0] // 2)] + out if front else out + [max(4, out[-1] // 2)]
    return out[len(out) - n:] if front else out[:n]


def _downs(resolution: int, start: int = 4) -> int:
    n = int(round(math.log2(resolution / start)))
    if start * 2**n != resolution:
        raise ValueError(f"resolution {resolution} is not {start} times a power of two")
    return n


class ResBlock(nn.Module):
    """x + IN(conv3(ReLU(IN(conv3(x)))))."""

    def __init__(self, ch: int):
        super().__init__()
        self.conv1 = nn.Conv2d(ch, ch, 3, 1, 1)
        self.norm1 = nn.GroupNorm(ch, ch, eps=EPS)
        self.conv2 = nn.Conv2d(ch, ch, 3, 1, 1)
        self.norm2 = nn.GroupNorm(ch, ch, eps=EPS)

    def forward(self, x):
        h = torch.relu(self.norm1(self.conv1(x)))
        return x + self.norm2(self.conv2(h))


class Encoder(nn.Module):
    """`[B, in, R, R]` -> `[B, code]`: strided 4x4 convolutions down to 4x4, residual blocks,
    a fully connected layer."""

    def __init__(self, in_channels: int, channels: list[int], res_blocks: int, code: int, resolution: int):
        super().__init__()
        if len(channels) != _downs(resolution):
            raise ValueError(f"{len(channels)} encoder stages for resolution {resolution} (need {_downs(resolution)})")
        self.down = nn.ModuleList()
        prev = in_channels
        for ch in channels:
            self.down.append(nn.Conv2d(prev, ch, 4, 2, 1))
            prev = ch
        self.res = nn.ModuleList([ResBlock(prev) for _ in range(res_blocks)])
        self.fc = nn.Linear(prev * 16, code)

    def forward(self, x):
        for conv in self.down:
            x = torch.relu(conv(x))
        for block in self.res:
            x = block(x)
        return torch.relu(self.fc(x.flatten(1)))


class Decoder(nn.Module):
    """`[B, code]` -> `[B, out, R, R]`."""

    def __init__(self, code: int, channels: list[int], res_blocks: int, out_channels: int, resolution: int):
        super().__init__()
        if len(channels) != _downs(resolution):
            raise ValueError(f"{len(channels)} decoder stages for resolution {resolution} (need {_downs(resolution)})")
        self.start = channels[0]
        self.fc = nn.Linear(code, channels[0] * 16)
        self.res = nn.ModuleList([ResBlock(channels[0]) for _ in range(res_blocks)])
        self.up = nn.ModuleList()
        for a, b in zip(channels, channels[1:] + [out_channels]):
            self.up.append(nn.ConvTranspose2d(a, b, 4, 2, 1))

    def forward(self, z):
        x = torch.relu(self.fc(z)).view(z.shape[0], self.start, 4, 4)
        for block in self.res:
            x = block(x)
        for k, conv in enumerate(self.up):
            x = conv(x)
            if k + 1 < len(self.up):
                x = torch.relu(x)
        return x


class Generator(nn.Module):
    """Neutral identity-offset image `[B, 3, R, R]` (cm) -> offset images `[B, N, 3, R, R]`
    (cm, personalized minus template delta). With `residual`, `forward(x, initial)` takes the
    Estimation Stage's offsets and returns `initial + G(x, initial)`."""

    def __init__(self, config: dict):
        super().__init__()
        self.config = config
        n = config["shapes"]
        r = config["resolution"]
        extra = 3 * n if config["residual"] else 0
        self.encoder = Encoder(3 + extra, config["enc_channels"], config["enc_res_blocks"], config["code"], r)
        self.decoders = nn.ModuleList(
            [Decoder(config["code"], config["dec_channels"], config["dec_res_blocks"], 3 * len(b), r) for b in config["branches"]]
        )
        order = [i for b in config["branches"] for i in b]
        if sorted(order) != list(range(n)):
            raise ValueError("branches must partition the shapes")
        # Channel permutation from branch order back to shape order, and the active mask.
        inverse = [0] * n
        for pos, i in enumerate(order):
            inverse[i] = pos
        self.register_buffer("inverse", torch.tensor(inverse, dtype=torch.long), persistent=False)
        self.register_buffer("active", torch.tensor(config["active"], dtype=torch.float32).view(1, n, 1, 1, 1), persistent=False)
        if config.get("masked"):
            # 1 on the texels that sample a vertex the template shape moves (support_mask()).
            self.register_buffer("mask", torch.ones(n, r, r))
        init_weights(self)

    def forward(self, x, initial=None):
        c = self.config
        b, r = x.shape[0], c["resolution"]
        h = x * c["in_scale"]
        if c["residual"]:
            if initial is None:
                raise ValueError("the tuning generator needs the initial offsets")
            h = torch.cat([h, initial.reshape(b, -1, r, r) / c["out_scale"]], 1)
        code = self.encoder(h)
        parts = [d(code).view(b, -1, 3, r, r) for d in self.decoders]
        out = torch.cat(parts, 1)[:, self.inverse] * c["out_scale"] * self.active
        if c.get("masked"):
            out = out * self.mask[None, :, None]
        if c["residual"]:
            out = initial + out
        return out

    def zero_output(self):
        """Zero the last layer of every decoder (the tuning generator starts as the identity)."""
        for d in self.decoders:
            nn.init.zeros_(d.up[-1].weight)
            nn.init.zeros_(d.up[-1].bias)


class WeightPredictor(nn.Module):
    """Expression offset image `[B, 3, Rb, Rb]` (cm) -> blending weights `[B, N]` in (0, 1)."""

    def __init__(self, config: dict):
        super().__init__()
        self.config = config
        r = config["resolution"]
        self.encoder = Encoder(3, config["enc_channels"], 0, config["hidden"], r)
        self.hidden = nn.Linear(config["hidden"], config["hidden"])
        self.out = nn.Linear(config["hidden"], config["shapes"])
        init_weights(self)

    def forward(self, x):
        h = self.encoder(x * self.config["in_scale"])
        return torch.sigmoid(self.out(torch.relu(self.hidden(h))))


def support_mask(template_delta: torch.Tensor, index: torch.Tensor, weight: torch.Tensor, resolution: int) -> torch.Tensor:
    """`[N, R, R]`: 1 on every texel with a non-zero bilinear tap of a face vertex the
    template shape moves, else 0 (rust/nets computes the same from the same taps)."""
    n = template_delta.shape[0]
    moving = template_delta.abs().sum(-1) > 0  # [N, V]
    mask = torch.zeros(n, resolution * resolution)
    used = weight != 0  # [V, T]
    for i in range(n):
        v = moving[i].nonzero().squeeze(1)
        if len(v):
            mask[i, index[v][used[v]]] = 1.0
    return mask.view(n, resolution, resolution)


def init_weights(net: nn.Module):
    """He (Kaiming) initialization for ReLU networks, biases 0. For a transposed 4x4
    stride-2 convolution each output sums in_channels x 2 x 2 terms, which is its fan-in.
    (PyTorch's default, kaiming_uniform with a = sqrt(5), shrinks activations ~2.4x per
    ReLU layer: through this many layers the offsets would start ~1e-4 of their scale.)"""
    for m in net.modules():
        if isinstance(m, nn.Conv2d):
            fan_in = m.in_channels * m.kernel_size[0] * m.kernel_size[1]
        elif isinstance(m, nn.ConvTranspose2d):
            fan_in = m.in_channels * (m.kernel_size[0] // m.stride[0]) * (m.kernel_size[1] // m.stride[1])
        elif isinstance(m, nn.Linear):
            fan_in = m.in_features
        else:
            continue
        nn.init.normal_(m.weight, 0.0, math.sqrt(2.0 / fan_in))
        nn.init.zeros_(m.bias)


def build(config: dict) -> nn.Module:
    if config["kind"] == "generator":
        return Generator(config)
    if config["kind"] == "weight_predictor":
        return WeightPredictor(config)
    if config["kind"] in ("texture_net", "super_res"):
        from .texture import build as build_texture

        return build_texture(config)
    raise ValueError(f"unknown network kind {config['kind']!r}")


def config_json(config: dict) -> str:
    return json.dumps(config, sort_keys=True)
