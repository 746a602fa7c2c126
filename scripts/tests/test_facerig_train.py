"""Tests of the training package (scripts/facerig_train). They need torch (.venv-train, see
scripts/train-env.sh) and skip cleanly without it, except under CI=true (scripts/test.sh makes
it), where a missing torch fails. The main suite (tests/) does not collect them.
  .venv-train/bin/python -m pytest scripts/tests -q
"""

from __future__ import annotations

import math
import os

import pytest

if os.environ.get("CI") == "true":  # scripts/test.sh makes .venv-train: missing torch is a failure
    import safetensors  # noqa: F401
    import torch
else:
    torch = pytest.importorskip("torch")
    pytest.importorskip("safetensors")

from facerig_train import compact as C  # noqa: E402
from facerig_train import export, losses  # noqa: E402
from facerig_train import model as M  # noqa: E402
from facerig_train import train as T  # noqa: E402
from facerig_train.data import Pack  # noqa: E402

N, R, V, S, D = 5, 16, 40, 8, 6


def tiny_pack(seed=0) -> Pack:
    """A hand-made database: 8 subjects whose true offsets are a fixed linear function of
    their neutral image, 6 scans each with 0/1 labels."""
    g = torch.Generator().manual_seed(seed)
    template = 0.5 * torch.randn(N, V, 3, generator=g)
    template[4] = 0  # a shape that does not move the region (like the pupils)
    template[0, :10] = 0  # static vertices of shape 0
    neutral = 0.3 * torch.randn(S, 3, R, R, generator=g)
    coeffs = torch.randn(S, D, generator=g)
    index = torch.randint(0, R * R, (V, 4), generator=g)
    weight = torch.rand(V, 4, generator=g)
    weight = weight / weight.sum(1, keepdim=True)
    proj = 0.2 * torch.randn(N, V, 3, 3 * R * R, generator=g) / math.sqrt(3 * R * R)
    true = torch.einsum("nvcq,sq->snvc", proj, neutral.reshape(S, -1)) * (template.abs().sum(-1, keepdim=True) > 0)
    labels, offsets, subj = [], [], []
    for j in range(S):
        for k in range(6):
            lab = (torch.rand(N, generator=g) < 0.4).float()
            lab[k % 4] = 1
            labels.append(lab)
            offsets.append(torch.einsum("n,nvc->vc", lab, template + true[j]))
            subj.append(j)
    motion = template.norm(dim=-1)
    tot = motion.sum(1)
    gw = torch.where(tot > 0, tot[tot > 0].min() / tot.clamp_min(1e-12), torch.zeros_like(tot))
    lam = torch.stack([m[m > 0].min() if (m > 0).any() else torch.tensor(0.0) for m in motion])
    mw = torch.where(motion > 0, lam[:, None] / motion.clamp_min(1e-12), torch.full_like(motion, 4.0))
    mw[tot == 0] = 0
    t = {
        "neutral_image": neutral, "identity_coeffs": coeffs,
        "subject_split": torch.tensor([0] * 6 + [1] * 2, dtype=torch.uint8),
        "scan_subject": torch.tensor(subj), "scan_expression": torch.zeros(len(subj), dtype=torch.long),
        "scan_labels": torch.stack(labels), "scan_offset": torch.stack(offsets),
        "scan_image": 0.1 * torch.randn(len(subj), 3, R, R, generator=g),
        "template_delta": template, "reg_g": gw, "reg_m": mw,
        "shape_active": (tot > 0).to(torch.uint8), "branch_a": torch.tensor([0, 2]), "branch_b": torch.tensor([1, 3, 4]),
        "sample_index": index, "sample_weight": weight,
    }
    meta = {"version": 1, "resolution": R, "bwp_resolution": R, "shape_names": [f"s{i}" for i in range(N)],
            "face_vertices": [0, V], "subjects": [f"S{j}" for j in range(S)]}
    return Pack(meta, t)


def test_losses_by_hand():
    template = torch.tensor([[[1.0, 0, 0], [0, 0, 0]], [[0, 2.0, 0], [0, 0, 1.0]]])  # [N=2, V=2, 3]
    delta = torch.zeros(2, 3, 2)
    delta[0, 0, 0] = 0.5  # shape 0, x, vertex 0
    tcf = template.transpose(1, 2).reshape(2, 6)
    w = torch.tensor([[1.0, 0.0]])
    target = torch.zeros(1, 6)
    # pred for vertex 0: x = 1 + 0.5 = 1.5; everything else 0 -> L1 1.5 over V = 2.
    assert torch.allclose(losses.rec_per_scan(delta, tcf, w, target), torch.tensor([0.75]))
    assert torch.allclose(losses.rec_mm_per_scan(delta, tcf, w, target), torch.tensor([7.5]))
    gm = torch.tensor([[2.0, 4.0], [1.0, 1.0]])
    assert torch.allclose(losses.reg(delta, gm), torch.tensor(2.0 * 0.5 / 2))
    assert torch.allclose(losses.tuning_anchor(delta, torch.zeros_like(delta)), torch.tensor(0.25))


def test_sampling_matrix_matches_the_taps():
    p = tiny_pack()
    imgs = torch.randn(2, N, 3, R, R)
    got = losses.sample(imgs, p.sampling_matrix())
    idx, w = p.t["sample_index"], p.t["sample_weight"]
    flat = imgs.reshape(2, N, 3, R * R)
    want = (flat[..., idx] * w).sum(-1)
    assert got.shape == (2, N, 3, V)
    assert torch.allclose(got, want, atol=1e-6)


def test_network_output_shapes_and_inactive_shapes():
    cfg = M.default_generator_config(N, [[0, 2], [1, 3, 4]], [True, True, True, True, False], R, width=0.25)
    g = M.Generator(cfg)
    x = torch.randn(3, 3, R, R)
    y = g(x)
    assert y.shape == (3, N, 3, R, R)
    assert torch.all(y[:, 4] == 0)
    ft = T.tuning_from_estimation(g)
    assert torch.allclose(ft(x, y), y), "the tuning generator starts at the estimation offsets"
    bwp = M.WeightPredictor(M.default_bwp_config(N, R, width=0.25))
    w = bwp(torch.randn(7, 3, R, R))
    assert w.shape == (7, N) and torch.all((w > 0) & (w < 1))
    with pytest.raises(ValueError):
        M.Generator(dict(cfg, branches=[[0, 1], [1, 2, 3, 4]]))


def test_a_few_training_steps_lower_the_loss(tmp_path):
    p = tiny_pack()
    o = T.StageOptions(iterations=40, lr=1e-3, batch=4, seed=0, val_every=20, checkpoint_every=20)
    torch.manual_seed(0)
    cfg = M.default_generator_config(N, [[0, 2], [1, 3, 4]], p.active(), R, width=0.25)
    net = M.Generator(cfg)
    net.zero_output()
    before = T.estimation_loss(net, p, p.subjects(0))[0].detach()
    net, summary = T.train_estimation(p, tmp_path / "est", o, "cpu", width=0.25)
    after = T.estimation_loss(net, p, p.subjects(0))[0].detach()
    assert summary["iterations"] == 40
    assert float(after) < 0.97 * float(before), (float(before), float(after))
    assert (tmp_path / "est" / "log.csv").exists() and (tmp_path / "est" / "loss.png").exists()
    # Resuming a finished stage runs nothing more and gives the same network.
    again, s2 = T.train_estimation(p, tmp_path / "est", o, "cpu", width=0.25)
    assert s2["iterations"] == 40
    x = p.t["neutral_image"][:2]
    assert torch.allclose(again(x), net(x))


def test_tuning_stage_steps_lower_its_loss(tmp_path):
    p = tiny_pack()
    est_cfg = M.default_generator_config(N, [[0, 2], [1, 3, 4]], p.active(), R, width=0.25)
    torch.manual_seed(0)
    est = M.Generator(est_cfg).eval()
    o = T.StageOptions(iterations=30, lr=1e-3, batch=4, seed=1, val_every=30, checkpoint_every=30, bwp_warmup=10)
    gen, bwp, s = T.train_tuning(p, est, tmp_path / "ft", o, "cpu", width=0.25)
    log = (tmp_path / "ft" / "log.csv").read_text().splitlines()
    first = float(log[1].split(",")[2])
    assert s["final_running_loss"] < first


def test_weights_save_and_load_to_the_same_outputs(tmp_path):
    cfg = M.default_generator_config(N, [[0, 2], [1, 3, 4]], [True] * N, R, width=0.25)
    torch.manual_seed(3)
    g = M.Generator(cfg).eval()
    x = torch.randn(2, 3, R, R)
    export.save(g, tmp_path / "g32.safetensors", torch.float32)
    assert torch.equal(export.load(tmp_path / "g32.safetensors")(x), g(x))
    export.save(g, tmp_path / "g16.safetensors", torch.float16)
    rounded = export.round_weights(g)
    assert torch.allclose(export.load(tmp_path / "g16.safetensors")(x), rounded(x), atol=1e-6)


def test_compact_variant_trains_and_exports_support_entries(tmp_path):
    p = tiny_pack()
    o = T.StageOptions(iterations=60, lr=1e-2, batch=4, seed=0, val_every=30, checkpoint_every=60, weight_decay=0.1)
    net, s = T.train_compact(p, tmp_path / "c", o, "cpu", rank=2, bottleneck=3)
    assert s["iterations"] == 60
    e = net.export_tensors()
    nnz = int(C.support_of(p).sum())
    assert e["U"].shape == (2, 3, nnz) and e["b"].shape == (3, nnz)
    d = net(p.t["identity_coeffs"][:1])[0]  # [N, 3, V]
    sup = C.support_of(p)
    flat = d.permute(1, 0, 2).reshape(3, -1)[:, sup.reshape(-1)]
    h = torch.einsum("nkq,q->nk", e["A"], e["P"] @ p.t["identity_coeffs"][0]) + e["a"]
    shape_of = sup.nonzero()[:, 0]
    rebuilt = e["b"] + torch.einsum("ke,kce->ce", h[shape_of].t(), e["U"])
    assert torch.allclose(flat, rebuilt, atol=1e-5)


def test_compact_tanh_code_trains_on_every_subject_and_exports_its_hidden_bias(tmp_path):
    p = tiny_pack()
    o = T.StageOptions(iterations=40, lr=1e-2, batch=4, seed=0, val_every=20, checkpoint_every=40, weight_decay=0.1)
    net, s = T.train_compact(p, tmp_path / "c", o, "cpu", rank=3, bottleneck=4, weights="solved", activation="tanh",
                             input_noise=0.1, train_all=True)
    assert s["iterations"] == 40 and s["train_subjects"] == 8 and "val_loss" not in s
    rows = (tmp_path / "c" / "log.csv").read_text().splitlines()
    assert all(r.split(",")[4] == "" for r in rows[1:])  # no validation column: every subject trained
    e = net.export_tensors()
    assert e["p"].shape == (4,) and float(e["p"].abs().sum()) > 0  # the hidden bias trained
    c = p.t["identity_coeffs"][:2]
    d = net(c)
    sup = C.support_of(p)
    shape_of = sup.nonzero()[:, 0]
    for b in range(2):
        h = torch.einsum("nkq,q->nk", e["A"], torch.tanh(e["P"] @ c[b] + e["p"])) + e["a"]
        rebuilt = e["b"] + torch.einsum("ke,kce->ce", h[shape_of].t(), e["U"])
        flat = d[b].permute(1, 0, 2).reshape(3, -1)[:, sup.reshape(-1)]
        assert torch.allclose(flat, rebuilt, atol=1e-5)
    # The code is not linear in the identity: g(2c) != 2 g(c) - g(0) in general.
    z = torch.zeros(1, c.shape[1])
    assert not torch.allclose(net.code(2 * c[:1]), 2 * net.code(c[:1]) - net.code(z), atol=1e-3)
    with pytest.raises(ValueError, match="activation"):
        C.default_config(p, 2, 3, "solved", 0.0, "relu")


def test_compact_label_share_mixes_the_loss_at_the_labels_into_the_solved_one():
    p = tiny_pack()
    subjects = p.subjects(T.TRAIN)[:3]
    torch.manual_seed(0)
    net = C.Compact(C.default_config(p, 2, 3, "solved"), C.support_of(p))
    with torch.no_grad():  # shapes that fit the scans only with weights other than the labels
        net.b.normal_(0.0, 0.3)
    losses_at = {}
    for mode, share in [("solved", 0.0), ("labels", 0.0), ("solved", 1.0), ("solved", 0.25)]:
        net.config = C.default_config(p, 2, 3, mode, share)
        loss, _ = C.compact_loss(net, p, subjects)
        losses_at[(mode, share)] = float(loss.detach())
    solved, labels = losses_at[("solved", 0.0)], losses_at[("labels", 0.0)]
    assert solved < labels  # the solve fits better than the labels
    assert math.isclose(losses_at[("solved", 1.0)], labels, rel_tol=1e-5)
    # Both carry the same regulariser, so the mix is linear in the whole loss too.
    assert math.isclose(losses_at[("solved", 0.25)], 0.75 * solved + 0.25 * labels, rel_tol=1e-5), losses_at
    with pytest.raises(ValueError, match="weights 'solved'"):
        C.default_config(p, 2, 3, "labels", 0.5)
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        C.default_config(p, 2, 3, "solved", 1.5)


def test_a_resume_continues_at_the_commands_learning_rate(tmp_path):
    p = tiny_pack()
    o = T.StageOptions(iterations=20, lr=1e-2, batch=4, seed=0, val_every=20, checkpoint_every=20, weight_decay=0.1)
    T.train_compact(p, tmp_path / "c", o, "cpu", rank=2, bottleneck=3)
    saved = torch.load(tmp_path / "c" / "checkpoint.pt", weights_only=False)
    assert {g["lr"] for g in saved["optim"]["param_groups"]} == {1e-2}
    # The same stage resumed for 10 more steps at a tenth of the rate: the optimizer's state
    # (moments, step counts) carries over, the rate is the command's.
    lower = T.StageOptions(iterations=30, lr=1e-3, batch=4, seed=0, val_every=30, checkpoint_every=30, weight_decay=0.1)
    _, s = T.train_compact(p, tmp_path / "c", lower, "cpu", rank=2, bottleneck=3)
    assert s["iterations"] == 30
    resumed = torch.load(tmp_path / "c" / "checkpoint.pt", weights_only=False)
    assert {g["lr"] for g in resumed["optim"]["param_groups"]} == {1e-3}
    steps = [st["step"] for st in resumed["optim"]["state"].values()]
    assert all(float(x) == 30 for x in steps), steps


def test_a_cosine_schedule_falls_to_its_final_rate_and_a_resume_keeps_to_it(tmp_path):
    o = T.StageOptions(iterations=40, lr=1e-2, lr_final=1e-4, batch=4, seed=0, val_every=40, checkpoint_every=20, weight_decay=0.1)
    assert T.scheduled_lr(o, 0) == 1e-2 and T.scheduled_lr(o, 40) == pytest.approx(1e-4)
    assert T.scheduled_lr(o, 20) == pytest.approx((1e-2 + 1e-4) / 2)
    rates = [T.scheduled_lr(o, i) for i in range(41)]
    assert all(a > b for a, b in zip(rates, rates[1:])), "falls at every step"
    p = tiny_pack()
    # One uninterrupted run, and one stopped by its time limit after the first step and
    # resumed: the resumed steps run at the schedule's rates (not the command's
    # --compact-lr, the resume rule for a constant rate), so both end at the same weights.
    whole, _ = T.train_compact(p, tmp_path / "whole", o, "cpu", rank=2, bottleneck=3)
    T.train_compact(p, tmp_path / "c", T.StageOptions(**{**o.__dict__, "max_minutes": 1e-9}), "cpu", rank=2, bottleneck=3)
    assert torch.load(tmp_path / "c" / "checkpoint.pt", weights_only=False)["iteration"] == 1
    resumed, s = T.train_compact(p, tmp_path / "c", o, "cpu", rank=2, bottleneck=3)
    assert s["iterations"] == 40 and s["lr_schedule"] == "cosine" and s["lr_final"] == 1e-4
    done = torch.load(tmp_path / "c" / "checkpoint.pt", weights_only=False)
    assert [g["lr"] for g in done["optim"]["param_groups"]] == pytest.approx([T.scheduled_lr(o, 39)] * 2)
    for name, t in whole.export_tensors().items():
        assert torch.equal(t, resumed.export_tensors()[name]), name


def truth_database(tmp_path, p: Pack, seed=1):
    """A truth pack of `p`'s template (identity coefficients, splits) and truth/<id>/blendshapes.safetensors
    for its training split only: the test split's files do not exist, so reading one would fail."""
    import json as _json

    from safetensors.torch import save_file

    g = torch.Generator().manual_seed(seed)
    support = C.support_of(p)
    split = p.t["subject_split"]
    true = {}
    for j, sid in enumerate(p.meta["subjects"]):
        full = p.t["template_delta"] + 0.1 * torch.randn(N, V, 3, generator=g) * support[:, :, None]
        true[sid] = full
        if int(split[j]) != T.TRAIN:
            continue
        tensors = {}
        for i, name in enumerate(p.meta["shape_names"]):
            idx = support[i].nonzero().squeeze(1)
            tensors[f"{name}.indices"] = idx.to(torch.int32)
            tensors[f"{name}.deltas"] = full[i, idx].contiguous()
        (tmp_path / "db" / "truth" / sid).mkdir(parents=True)
        save_file(tensors, str(tmp_path / "db" / "truth" / sid / "blendshapes.safetensors"))
    meta = {k: p.meta.get(k) for k in ("template_digest", "shape_names", "face_vertices", "population_version", "subjects")}
    meta["dataset"] = str(tmp_path / "db")
    save_file({"identity_coeffs": p.t["identity_coeffs"], "subject_split": split}, str(tmp_path / "truth.safetensors"),
              metadata={"facerig_pack": _json.dumps(meta)})
    return tmp_path / "truth.safetensors", true


def test_truth_shapes_read_the_training_split_only_and_the_direct_loss_is_their_l1(tmp_path):
    from facerig_train.data import TruthError, load_truth_shapes

    p = tiny_pack()
    path, true = truth_database(tmp_path, p)
    support = C.support_of(p)
    truth = load_truth_shapes(path, p, support)
    train_ids = [p.meta["subjects"][j] for j in p.subjects(T.TRAIN)]
    assert truth.subjects == train_ids  # the test split's truth files do not even exist
    assert torch.equal(truth.coeffs, p.t["identity_coeffs"][p.subjects(T.TRAIN)])
    sid = train_ids[2]
    want = (true[sid] - p.t["template_delta"]).permute(2, 0, 1).reshape(3, -1)[:, support.reshape(-1)]
    assert torch.allclose(truth.offsets[2], want, atol=1e-6)
    # Zero offsets (a fresh network: U = b = 0) -> the truth's own L1 per subject, / V.
    net = C.Compact(C.default_config(p, 2, 3, "solved", activation="tanh"), support)
    rows = torch.tensor([0, 2])
    by_hand = sum(float((true[train_ids[r]] - p.t["template_delta"]).abs().sum()) for r in rows.tolist()) / (2 * V)
    with torch.no_grad():
        assert math.isclose(float(C.truth_loss(net, truth, rows)), by_hand, rel_tol=1e-5)
    # A pack of another template is refused by name.
    other = tiny_pack()
    other.meta["template_digest"] = "another"
    with pytest.raises(TruthError, match="template_digest"):
        load_truth_shapes(path, other, support)
    with pytest.raises(TruthError, match="no truth"):
        load_truth_shapes(path, p, support, dataset=tmp_path / "nowhere")


def test_truth_term_without_some_shapes_is_the_l1_of_the_others_and_bad_prefixes_are_named(tmp_path):
    from facerig_train.data import TruthError, load_truth_shapes

    p = tiny_pack()
    p.meta["shape_names"] = ["mouthA", "jawB", "browC", "cheekD", "pupilE"]
    path, true = truth_database(tmp_path, p)
    support = C.support_of(p)
    truth = load_truth_shapes(path, p, support).without_shapes(p.meta["shape_names"], ["mouth", "jaw"], p.vertices)
    assert set((truth.support_index // V).tolist()) == {2, 3}  # browC, cheekD (pupilE has no support)
    net = C.Compact(C.default_config(p, 2, 3, "solved", activation="tanh"), support)
    rows = torch.tensor([1, 3])
    ids = [p.meta["subjects"][j] for j in p.subjects(T.TRAIN)]
    by_hand = sum(float((true[ids[r]][2:4] - p.t["template_delta"][2:4]).abs().sum()) for r in rows.tolist()) / (2 * V)
    with torch.no_grad():
        assert math.isclose(float(C.truth_loss(net, truth, rows)), by_hand, rel_tol=1e-5)
    full = load_truth_shapes(path, p, support)
    with pytest.raises(TruthError, match="nose"):
        full.without_shapes(p.meta["shape_names"], ["mouth", "nose"], p.vertices)
    with pytest.raises(TruthError, match="leaves no shape"):
        full.without_shapes(p.meta["shape_names"], ["mouth", "jaw", "brow", "cheek"], p.vertices)


def test_truth_packs_join_into_one_target_with_every_subject(tmp_path):
    from facerig_train.data import TruthError, join_truth, load_truth_shapes

    p = tiny_pack()
    support = C.support_of(p)
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    a = load_truth_shapes(truth_database(tmp_path / "a", p, seed=1)[0], p, support)
    b = load_truth_shapes(truth_database(tmp_path / "b", p, seed=2)[0], p, support)
    both = join_truth([a, b])
    assert len(both.subjects) == len(a.subjects) + len(b.subjects)
    assert torch.equal(both.offsets[len(a.subjects):], b.offsets) and torch.equal(both.coeffs[:len(a.subjects)], a.coeffs)
    assert not torch.equal(a.offsets, b.offsets)
    other = C.support_of(p).clone()
    other[0, -1] = False
    with pytest.raises(TruthError, match="different support"):
        join_truth([a, load_truth_shapes(tmp_path / "b" / "truth.safetensors", p, other)])
    with pytest.raises(TruthError, match="no truth pack"):
        join_truth([])


def test_compact_training_with_the_truth_term_moves_the_shapes_toward_the_truth(tmp_path):
    from facerig_train.data import load_truth_shapes

    p = tiny_pack()
    path, _ = truth_database(tmp_path, p)
    truth = load_truth_shapes(path, p, C.support_of(p))
    rows = torch.arange(len(truth.subjects))
    o = T.StageOptions(iterations=60, lr=1e-2, batch=4, seed=0, val_every=60, checkpoint_every=60, weight_decay=0.1)
    plain, _ = T.train_compact(p, tmp_path / "plain", o, "cpu", rank=2, bottleneck=3, weights="solved", activation="tanh")
    net, s = T.train_compact(p, tmp_path / "truth", o, "cpu", rank=2, bottleneck=3, weights="solved", activation="tanh",
                             truth=truth, truth_weight=1.0, truth_batch=4)
    assert s["truth_subjects"] == len(truth.subjects) and s["truth_weight"] == 1.0
    with torch.no_grad():
        assert float(C.truth_loss(net, truth, rows)) < 0.9 * float(C.truth_loss(plain, truth, rows))  # 0.83x measured


def test_truth_gap_reads_an_export_back_and_measures_the_template_at_one(tmp_path):
    from facerig_train import truth_gap as G
    from facerig_train.data import load_truth_shapes

    p = tiny_pack()
    support = C.support_of(p)
    torch.manual_seed(0)
    net = C.Compact(C.default_config(p, 2, 3, "solved", activation="tanh"), support)
    with torch.no_grad():
        net.U.normal_(0.0, 0.1)
        net.b.normal_(0.0, 0.1)
    export.save_tensors(net.export_tensors(), net.config, tmp_path / "m" / "blendshape_compact.safetensors", torch.float32)
    back = G.load_exported(tmp_path / "m" / "blendshape_compact.safetensors", support)
    c = p.t["identity_coeffs"][:3]
    assert torch.allclose(back(c), net(c), atol=1e-6)
    path, _ = truth_database(tmp_path, p)
    truth = load_truth_shapes(path, p, support)
    out, p2, e2, m2 = G.gap(C.Compact(net.config, support), truth)  # zero offsets: the template
    assert math.isclose(out["rms_ratio_network"], 1.0, rel_tol=1e-6) and math.isclose(out["l1_network"], out["l1_template"])
    out, p2, e2, m2 = G.gap(back, truth)
    assert out["rms_ratio_network"] != 1.0 and out["rms_ratio_mean_only"] != 1.0
