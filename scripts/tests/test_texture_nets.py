"""Tests of the texture networks' training (scripts/facerig_train/texture.py). Need torch
(.venv-train); skip without it, except under CI=true (scripts/test.sh makes it), where it fails.
  .venv-train/bin/python -m pytest scripts/tests -q
"""

from __future__ import annotations

import json
import os
from types import SimpleNamespace

import pytest

if os.environ.get("CI") == "true":  # scripts/test.sh makes .venv-train: missing torch is a failure
    import safetensors  # noqa: F401
    import torch
else:
    torch = pytest.importorskip("torch")
    pytest.importorskip("safetensors")

from facerig_train import export  # noqa: E402
from facerig_train import texture as X  # noqa: E402

R = 32


def tiny_pack(path, seed=0):
    """4 subjects (3 train, 1 test), 3 expressions each; the expression albedo reddens
    where the offset's x component is positive (a learnable, local rule)."""
    from safetensors.torch import save_file

    g = torch.Generator().manual_seed(seed)
    s, k = 4, 12
    albedo = 0.3 + 0.2 * torch.rand(s, 3, R, R, generator=g)
    offset = 0.5 * torch.randn(k, 3, R, R, generator=g)
    es = torch.arange(k) // 3
    red = torch.relu(offset[:, :1]) * torch.tensor([0.1, -0.03, -0.03]).view(1, 3, 1, 1)
    t = {
        "neutral_albedo": albedo.half(), "neutral_specular": torch.full((s, 1, R, R), 0.3).half(),
        "neutral_displacement": torch.zeros(s, 1, R, R).half(), "neutral_geometry": torch.randn(s, 3, R, R, generator=g).half(),
        "expr_offset": offset.half(), "expr_albedo": (albedo[es] + red).half(),
        "expr_specular": (0.3 + 0.1 * offset[:, 1:2]).half(), "expr_displacement": (0.2 * offset[:, 2:3]).half(),
        "expr_subject": es, "subject_split": torch.tensor([0, 0, 0, 1], dtype=torch.uint8),
        "coverage": torch.ones(R, R, dtype=torch.uint8),
    }
    save_file({k: v.contiguous() for k, v in t.items()}, str(path),
              metadata={"facerig_texture_pack": json.dumps({"resolution": R, "subjects": ["a", "b", "c", "d"], "source_resolution": R})})
    return path


def args(tmp_path, **kw):
    a = dict(pack=str(tmp_path / "pack.safetensors"), out=str(tmp_path / "models"), work=str(tmp_path / "work"), iterations=30,
             max_minutes=None, lr=2e-3, batch=4, crop=16, channels="8,16", res_blocks=1, albedo_weight=4.0, adv_weight=0.0,
             val_every=15, val_crops=4, checkpoint_every=10, seed=0, threads=1, fresh=True, dtype="float32", delta_weight=4.0,
             change_loss="l1", absolute_weight=1.0, strain_features=False)
    a.update(kw)
    return SimpleNamespace(**a)


def test_shapes_and_ranges():
    for role in ("albedo", "detail"):
        net = X.TextureNet(X.default_config(role, 64, (4, 8, 8), 1))
        x = torch.rand(2, net.config["in_channels"], 18, 22)
        assert net(x).shape == (2, 3, 18, 22)  # padded to a multiple of 4 and cropped back
    albedo = X.TextureNet(X.default_config("albedo", 64))
    assert float(albedo(torch.rand(1, 9, 16, 16)).abs().max()) == 0.0  # starts at the neutral albedo
    sr = X.SuperRes(X.default_config("super_res", 64, (6,), 1))
    assert sr(torch.rand(1, 5, 8, 10)).shape == (1, 5, 16, 20)


def test_a_few_steps_lower_the_loss_and_resume(tmp_path):
    tiny_pack(tmp_path / "pack.safetensors")
    a = args(tmp_path)
    pack = X.TexturePack(tmp_path / "pack.safetensors")
    torch.manual_seed(0)
    net1 = X.TextureNet(X.default_config("albedo", R, (8, 16), 1))
    net2 = X.TextureNet(X.default_config("detail", R, (8, 16), 1))
    opt = torch.optim.Adam(list(net1.parameters()) + list(net2.parameters()), lr=2e-3)
    g = torch.Generator().manual_seed(1)
    fixed = pack.crops(pack.expressions(X.TRAIN)[:8], 16, g)
    before = X.step_losses(net1, net2, fixed)
    for _ in range(40):
        o = X.step_losses(net1, net2, pack.crops(pack.expressions(X.TRAIN), 16, g))
        opt.zero_grad()
        (4 * o["albedo"] + o["detail"]).backward()
        opt.step()
    after = X.step_losses(net1, net2, fixed)
    assert float(after["albedo"]) < float(before["albedo"])
    assert float(after["detail"]) < 0.7 * float(before["detail"])
    # The full loop: runs, logs, exports; a rerun resumes from the checkpoint.
    s = X.train(a, [])
    assert s["iterations"] == 30 and (tmp_path / "work" / "log.csv").exists() and (tmp_path / "work" / "loss.png").exists()
    s2 = X.train(args(tmp_path, iterations=40, fresh=False), [])
    assert s2["iterations"] == 40
    m = json.loads((tmp_path / "models" / X.MANIFEST).read_text())
    assert m["files"]["albedo"] == X.FILES["albedo"]
    # Network 2's fine-tune on its change runs from the export and re-exports it.
    f = X.finetune_detail(args(tmp_path, iterations=6, val_every=3, delta_weight=4.0), [])
    assert f["iterations"] == 6 and f["validation"]["val_delta_disp"] >= 0
    assert "detail_finetune" in json.loads((tmp_path / "models" / X.MANIFEST).read_text())
    f = X.finetune_detail(args(tmp_path, iterations=4, val_every=2, change_loss="rmse", absolute_weight=0.25), [])
    assert f["change_loss"] == "rmse" and f["absolute_weight"] == 0.25 and f["validation"]["val_delta_disp_neutral"] > 0
    # With --strain-features the fine-tune widens network 2 and exports the wider network.
    f = X.finetune_detail(args(tmp_path, iterations=2, val_every=2, strain_features=True), [])
    net2 = export.load(tmp_path / "models" / X.FILES["detail"])
    assert f["strain_features"] and net2.config["strain_features"] and net2.config["in_channels"] == 12 + X.STRAIN_CHANNELS
    manifest = json.loads((tmp_path / "models" / X.MANIFEST).read_text())
    assert [e["change_loss"] for e in manifest["detail_finetune_earlier"]] == ["l1", "rmse"]  # the runs before, kept
    # Network 1's fine-tune: widened the same way, its change RMSE falls on the test crops
    # (the tiny pack's reddening is a function of the offset), and its lineage is kept.
    albedo_before = export.load(tmp_path / "models" / X.FILES["albedo"])
    f1 = X.finetune_albedo(args(tmp_path, iterations=40, val_every=20, change_loss="rmse", strain_features=True), [])
    net1 = export.load(tmp_path / "models" / X.FILES["albedo"])
    assert f1["strain_features"] and net1.config["strain_features"] and net1.config["in_channels"] == 9 + X.STRAIN_CHANNELS
    assert f1["validation"]["val_change"] < f1["validation"]["val_change_neutral"] and f1["validation"]["val_gain_db"] > 0
    b = X.TexturePack(tmp_path / "pack.safetensors").crops(X.TexturePack(tmp_path / "pack.safetensors").expressions(X.TEST), 16, torch.Generator().manual_seed(5))
    with torch.no_grad():
        rmse = lambda net: float(X.masked_rmse(net(X.albedo_inputs(net.config, b)), b["albedo"] - b["albedo_n"], b["mask"]))  # noqa: E731
        assert rmse(net1) < rmse(albedo_before)
    f1 = X.finetune_albedo(args(tmp_path, iterations=2, val_every=2, change_loss="rmse", strain_features=True), [])
    assert len(json.loads((tmp_path / "models" / X.MANIFEST).read_text())["albedo_finetune_earlier"]) == 1
    # Network 2's fine-tune runs on top of the strain-fed network 1.
    assert X.finetune_detail(args(tmp_path, iterations=2, val_every=2), [])["iterations"] == 2
    # ... and from scratch: both networks built with them train, the discriminators sized to match.
    s3 = X.train(args(tmp_path, iterations=2, val_every=2, strain_features=True, adv_weight=0.1, crop=32), [])
    assert s3["iterations"] == 2
    assert export.load(tmp_path / "models" / X.FILES["albedo"]).config["in_channels"] == 9 + X.STRAIN_CHANNELS


def test_strain_features_measure_stretch_and_widening_keeps_the_network():
    """A sheet stretched 1.25x along x and 0.8x along y: ln lambda_u, ln lambda_v and their
    sum ln J; a zero offset gives zero strain; the widened network 2 (zero weights on the
    new channels) computes what it did before."""
    yy, xx = torch.meshgrid(torch.arange(6.0), torch.arange(7.0), indexing="ij")
    sheet = torch.stack([0.1 * xx, 0.1 * yy, torch.zeros_like(xx)])[None]
    offset = torch.stack([0.025 * xx, -0.02 * yy, torch.zeros_like(xx)])[None]
    f = X.strain_features(sheet, offset)
    u, v = torch.log(torch.tensor(1.25)), torch.log(torch.tensor(0.8))
    assert torch.allclose(f[0, 1], u.expand(6, 7), atol=1e-4) and torch.allclose(f[0, 2], v.expand(6, 7), atol=1e-4)
    assert torch.allclose(f[0, 0], (u + v).expand(6, 7), atol=1e-4)
    assert float(X.strain_features(sheet, torch.zeros_like(offset)).abs().max()) < 1e-6
    torch.manual_seed(0)
    net = X.TextureNet(X.default_config("detail", R, (4, 8), 1)).eval()
    x = torch.rand(1, 12, 16, 16)
    with torch.no_grad():
        before = net(x)
        wide = X.add_strain_features(net)
        assert wide.config["in_channels"] == 15 and wide.head.weight.shape[1] == 15
        assert torch.allclose(wide(torch.cat([x, torch.rand(1, 3, 16, 16)], 1)), before, atol=1e-6)


def test_rmse_change_loss_learns_the_mean_and_l1_the_median():
    """A wrinkle-like change whose sign the inputs do not fix (sharp furrows, broad low
    ridges, as the synthetic skin's profile): the RMSE loss moves a constant prediction to
    the mean, which lowers the RMSE; L1 moves it to the median, zero."""
    g = torch.Generator().manual_seed(3)
    s = torch.randn(1, 1, 64, 64, generator=g)
    target = torch.where(s > 0, -s.clamp(max=2) ** 1.3, 0.3 * (-s).clamp(max=2))
    mask = torch.ones_like(target)
    fitted = {}
    for name, loss in X.CHANGE_LOSSES.items():
        c = torch.zeros(1, requires_grad=True)
        opt = torch.optim.Adam([c], lr=0.02)
        for _ in range(600):
            opt.zero_grad()
            loss(c.expand_as(target), target, mask).backward()
            opt.step()
        fitted[name] = float(c)
    assert abs(fitted["rmse"] - float(target.mean())) < 0.02
    assert abs(fitted["l1"] - float(target.median())) < 0.02
    assert float(target.mean()) < -0.2
    rmse = lambda c: float(((target - c) ** 2).mean().sqrt())  # noqa: E731
    assert rmse(fitted["rmse"]) < rmse(0.0) < rmse(fitted["l1"]) + 1e-3


def test_adversarial_option_runs(tmp_path):
    tiny_pack(tmp_path / "pack.safetensors")
    s = X.train(args(tmp_path, iterations=4, adv_weight=0.1, val_every=2, crop=32), [])
    assert s["iterations"] == 4 and s["running"]["train_adv"] > 0


def test_save_load_identical_outputs(tmp_path):
    net = X.TextureNet(X.default_config("detail", R, (4, 8), 1))
    x = torch.rand(1, 12, 16, 16)
    p = export.save(net, tmp_path / "n.safetensors", torch.float32)
    back = export.load(p)
    with torch.no_grad():
        assert torch.equal(net.eval()(x), back(x))


def test_lanczos_matrix_matches_the_rust_resampler():
    # rust/nets/src/resample.rs: a 16-texel ramp up 2x gives 4.7698 at output column 10.
    m = X.lanczos_matrix(16, 32)
    ramp = torch.arange(16, dtype=torch.float32)
    assert abs(float(m[10] @ ramp) - 4.7698) < 1e-3
    assert torch.allclose(m.sum(1), torch.ones(32), atol=1e-5)
