import importlib
import json

import numpy as np
import pytest
import torch

import tsdl_torch as T
from tsdl_torch.quasimetric import IQE, MRN, L2Head, MLPHead, QuasimetricDistance
from tsdl_torch.quasimetric.heads import interval_union_length
from conftest import make_batch


def brute_union(x, y):
    iv = sorted((a, max(a, b)) for a, b in zip(x, y))
    total, cur = 0.0, -np.inf
    for s, e in iv:
        if e > cur:
            total += e - max(s, cur)
            cur = e
    return total


def test_interval_union_length_matches_brute_force():
    g = torch.Generator().manual_seed(0)
    x, y = torch.randn(50, 7, generator=g), torch.randn(50, 7, generator=g)
    got = interval_union_length(x, y)
    want = [brute_union(a.tolist(), b.tolist()) for a, b in zip(x, y)]
    np.testing.assert_allclose(got.numpy(), want, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("head", [IQE(32, 8, "maxmean"), IQE(32, 4, "sum"), MRN(32)])
def test_quasimetric_axioms_for_random_weights_and_inputs(head):
    g = torch.Generator().manual_seed(1)
    with torch.no_grad():
        for p in head.parameters():
            p.normal_(generator=g)
        x, y, z = (torch.randn(500, 32, generator=g) * 3 for _ in range(3))
        assert torch.all(head(x, x) == 0)
        dxy, dyz, dxz = head(x, y), head(y, z), head(x, z)
        assert torch.all(dxy >= 0)
        assert torch.all(dxz <= dxy + dyz + 1e-5)
        assert (head(x, y) - head(y, x)).abs().max() > 0.1  # asymmetric pairs exist
    assert head.quasimetric


def test_heads_broadcast_over_leading_axes():
    h = IQE(16, 4)
    x, y = torch.randn(3, 1, 16), torch.randn(1, 5, 16)
    out = h(x, y)
    assert out.shape == (3, 5)
    torch.testing.assert_close(out[2, 4], h(x[2, 0], y[0, 4]))
    for head in (MRN(16), MLPHead(16), L2Head(16)):
        assert head(x, y).shape == (3, 5)
    with pytest.raises(ValueError, match="expects latents of size 16"):
        h(torch.randn(4, 8), torch.randn(4, 8))
    with pytest.raises(ValueError, match="dim must be a multiple of component_size"):
        IQE(10, 4)
    assert "quasimetric=True" in repr(h) and "n_components=4" in repr(h)


def torch_sort_distance(m, x, y):
    """The model's IQE distance through torch's sort (the GPU path), as a reference."""
    h = m.head
    zx, zy = torch.broadcast_tensors(m.encode(x), m.encode(y))
    shape = (*zx.shape[:-1], h.n_components, h.component_size)
    return m.log_scale.exp() * h.reduce(interval_union_length(zx.reshape(shape), zy.reshape(shape)))


def test_numba_iqe_matches_torch():
    m = QuasimetricDistance(3, latent_dim=32, component_size=8)
    X = np.random.default_rng(0).normal(size=(40, 3))
    fast = m.pairwise(X, X[:25])  # CPU kernel (few pairs: the one-thread path)
    with torch.no_grad():
        t = torch.as_tensor(X, dtype=torch.float32)
        slow = torch_sort_distance(m, t[:, None], t[None, :25]).double().numpy()
        np.testing.assert_allclose(m(t[:, None], t[None, :25]).numpy(), slow, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(fast, slow, rtol=1e-4, atol=1e-5)
    from tsdl_torch.quasimetric import _kernels
    Y = np.random.default_rng(1).normal(size=(_kernels.SERIAL_PAIRS // 40 + 1, 3))
    fast = m.pairwise(X, Y)  # above the threshold: the parallel matrix kernel
    with torch.no_grad():
        slow = torch_sort_distance(m, t[:, None], torch.as_tensor(Y, dtype=torch.float32)[None])
    np.testing.assert_allclose(fast, slow.double().numpy(), rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_cpu_training_kernel_gives_torchs_values_and_gradients(dtype):
    """The CPU autograd kernel of the IQE components against torch's sort."""
    from tsdl_torch.quasimetric.heads import iqe_components
    g = torch.Generator().manual_seed(3)
    x = torch.randn(60, 24, generator=g, dtype=dtype)
    y = torch.randn(60, 24, generator=g, dtype=dtype)
    y[:5] = x[:5]  # d(x, x): every interval empty
    y[5:10, :8] = x[5:10, :8] + 1  # equal starts and ends
    w = torch.randn(60, 3, generator=g, dtype=dtype)
    grads = []
    for f in (lambda a, b: iqe_components(a, b, 8),
              lambda a, b: interval_union_length(a.reshape(60, 3, 8), b.reshape(60, 3, 8))):
        a, b = x.clone().requires_grad_(), y.clone().requires_grad_()
        c = f(a, b)
        (c * w).sum().backward()
        grads.append((c.detach(), a.grad, b.grad))
    for got, want in zip(*grads):
        torch.testing.assert_close(got, want)
    assert torch.all(grads[0][0][:5] == 0)


@pytest.mark.parametrize("backend", ["auto", "torch"])
def test_iqe_gradient_at_ties_matches_one_sided_differences(backend):
    """Integer-valued latents tie often (starts with starts, empty intervals with real ones);
    wherever the left and right finite differences of a component length agree, the gradient
    of both paths (the numba kernel and torch's sort) must be that derivative."""
    from tsdl_torch.quasimetric.heads import iqe_components
    # the reproducer: x = [0, 0], y = [-1, 1]; [0, 0] is empty and must not start the union
    x = torch.tensor([[0.0, 0.0]], dtype=torch.float64, requires_grad=True)
    y = torch.tensor([[-1.0, 1.0]], dtype=torch.float64, requires_grad=True)
    iqe_components(x, y, 2, backend).sum().backward()
    assert x.grad.tolist() == [[0.0, -1.0]] and y.grad.tolist() == [[0.0, 1.0]]

    g = torch.Generator().manual_seed(0)
    m, n = 4, 400
    X = torch.randint(-2, 3, (n, 2 * m), generator=g).double()
    Y = torch.randint(-2, 3, (n, 2 * m), generator=g).double()

    def lengths(a, b):
        return iqe_components(a, b, m, backend).sum(-1)  # coordinate j feeds one component

    a, b = X.clone().requires_grad_(), Y.clone().requires_grad_()
    lengths(a, b).sum().backward()
    h = 1e-3  # the lengths are piecewise linear with breakpoints at integers
    checked = 0
    for which, grad in ((0, a.grad), (1, b.grad)):
        for j in range(2 * m):
            step = torch.zeros_like(X)
            step[:, j] = h
            args = [X, Y]
            up = list(args)
            up[which] = args[which] + step
            down = list(args)
            down[which] = args[which] - step
            base = lengths(X, Y)
            right = (lengths(*up) - base) / h
            left = (base - lengths(*down)) / h
            agree = (right - left).abs() < 1e-9
            torch.testing.assert_close(grad[agree, j], right[agree], rtol=0, atol=1e-9)
            checked += int(agree.sum())
    assert checked > 0.6 * 2 * n * 2 * m  # most coordinates are checked, ties included


def one_way_chain(n=30):
    """States 0..n-1 on a line; the only moves go right (a one-way chain), with two actions."""
    obs = np.arange(n - 1, dtype=float)[:, None]
    obs = np.concatenate([obs, obs])
    nxt = np.concatenate([obs[: n - 1] + 1, np.minimum(obs[n - 1:] + 2, n - 1)])
    acts = np.r_[np.zeros(n - 1), np.ones(n - 1)].astype(int)
    return make_batch(obs, acts, nxt)


@pytest.mark.parametrize("precision", ["fp32", "bf16"])
def test_one_way_chain_is_learned_quickly_and_asymmetrically(precision):
    torch.manual_seed(0)
    batch = one_way_chain()
    gd = T.GraphDistance(T.TSDLGraph.build(batch, 0.5))
    model = QuasimetricDistance(1, latent_dim=32, hidden=64, n_layers=2, component_size=8)
    model.fit(gd, batch, steps=400, warmup=20, lr=3e-3, eval_every=400, loss="log",
              local_pairs=64, global_sources=8, global_dests=32, source_pool=16, holdout=0.0,
              eval_sources=5, eval_dests=16, progress=False, precision=precision)
    assert model.fit_precision_ == precision
    X = np.arange(30, dtype=float)[:, None]
    P, D = model.pairwise(X, X), gd.pairwise(X, X)
    fin = np.isfinite(D) & (D > 0)
    rel = np.abs(P[fin] - D[fin]) / D[fin]
    assert np.median(rel) < 0.15
    # forward is short, backward is unreachable: the model must be large there
    back = ~np.isfinite(D)
    assert P[back].mean() > 3 * P[fin].mean()
    h = model.fit_history_[-1]
    assert h["step"] == 400 and h["triangle_violations"] == 0


def test_save_load_round_trip_gives_identical_outputs(tmp_path):
    m = QuasimetricDistance(4, head="mrn", latent_dim=16, hidden=32)
    m.set_normalization(np.random.default_rng(0).normal(3, 2, size=(100, 4)))
    m.save(tmp_path / "m.pt")
    n = T.load(tmp_path / "m.pt")
    X = np.random.default_rng(1).normal(size=(20, 4))
    np.testing.assert_array_equal(m.pairwise(X, X), n.pairwise(X, X))
    assert n.config == m.config
    ckpt = torch.load(tmp_path / "m.pt", weights_only=True)
    assert ckpt["format_version"] == 1 and ckpt["kind"] == "QuasimetricDistance"


def test_fourier_features_are_saved_and_feed_the_encoder(tmp_path):
    torch.manual_seed(0)
    m = QuasimetricDistance(2, latent_dim=16, hidden=16, fourier=8, fourier_scale=3.0)
    assert m.encoder[0].in_features == 2 + 2 * 8 and m.frequencies.shape == (8, 2)
    m.save(tmp_path / "m.pt")
    torch.manual_seed(1)  # the frequencies come from the file, not from a new draw
    n = T.load(tmp_path / "m.pt")
    X = np.random.default_rng(1).normal(size=(20, 2))
    np.testing.assert_array_equal(m.pairwise(X, X), n.pairwise(X, X))
    with torch.no_grad():  # the encoder reads them: other frequencies, other distances
        n.frequencies.mul_(2)
    assert not np.allclose(m.pairwise(X, X), n.pairwise(X, X))
    # without features there is no buffer, so checkpoints written before them still load
    assert "frequencies" not in QuasimetricDistance(2, latent_dim=16, hidden=16).state_dict()
    for bad in (dict(fourier=-1), dict(fourier=2.5), dict(fourier=4, fourier_scale=0.0)):
        with pytest.raises(ValueError, match="fourier"):
            QuasimetricDistance(2, **bad)


def test_bad_checkpoints_and_dimensions(tmp_path):
    with pytest.raises(ValueError, match="does not exist"):
        T.load(tmp_path / "missing.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match=r"junk.pt.*(truncated|corrupted)"):
        T.load(tmp_path / "junk.pt")
    torch.save({"weights": torch.zeros(3)}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="other.pt.*not a tsdl_torch checkpoint"):
        T.load(tmp_path / "other.pt")
    m = QuasimetricDistance(4, latent_dim=16, hidden=16)
    m.save(tmp_path / "ok.pt")
    data = torch.load(tmp_path / "ok.pt", weights_only=True)
    data["format_version"] = 99
    torch.save(data, tmp_path / "new.pt")
    with pytest.raises(ValueError, match="format version 99, newer"):
        T.load(tmp_path / "new.pt")
    with pytest.raises(ValueError, match="X must have 4 features"):
        m.pairwise(np.zeros((2, 3)), np.zeros((2, 4)))
    gd = T.GraphDistance(T.TSDLGraph.build(one_way_chain(), 0.5))
    with pytest.raises(ValueError, match="state_dim=4"):
        m.fit(gd, steps=1)
    with pytest.raises(ValueError, match="head must be one of"):
        QuasimetricDistance(4, head="pqe")


def test_pool_search_agrees_with_exhaustive_on_a_small_problem():
    torch.manual_seed(0)
    m = QuasimetricDistance(2, latent_dim=32, hidden=32, pool=64, exhaustive_targets=0)
    rng = np.random.default_rng(0)
    targets = rng.uniform(-1, 1, (400, 2))
    queries = rng.uniform(-1, 1, (30, 2))
    d_pool, i_pool = m.index(targets).query(queries, 5)
    d_ex, i_ex = m.index(targets, search="exhaustive").query(queries, 5)
    P = m.pairwise(queries, targets)
    np.testing.assert_allclose(np.sort(P, 1)[:, :5], d_ex, rtol=1e-6)
    np.testing.assert_allclose(P[np.arange(30)[:, None], i_pool], d_pool, rtol=1e-6)
    assert (d_pool >= d_ex - 1e-9).all()  # the pool can only miss, never beat, the exact top-k
    recall = np.mean([len(set(a) & set(b)) / 5 for a, b in zip(i_pool, i_ex)])
    assert recall >= 0.95  # the target, on 64 latent-nearest candidates of 400
    d, i = m.index(targets[:3]).query(queries[:2], 5)  # fewer targets than k: padded
    assert (i[:, 3:] == -1).all() and np.isinf(d[:, 3:]).all()
    # a pool of this index alone: all 400 targets is the exhaustive search, 5 candidates miss
    # some of the top 5; the model's own pool is untouched
    d_all, _ = m.index(targets, search="pool", pool=400).query(queries, 5)
    np.testing.assert_allclose(d_all, d_ex, rtol=1e-6)
    d_5, _ = m.index(targets, search="pool", pool=5).query(queries, 5)
    assert (d_5 >= d_ex - 1e-9).all() and not np.allclose(d_5, d_ex, rtol=1e-6)
    assert m.config["pool"] == 64
    np.testing.assert_array_equal(m.index(targets, pool=64).query(queries, 5)[1], i_pool)
    with pytest.raises(ValueError, match="pool"):
        m.index(targets, pool=0)


def test_pool_candidates_are_the_latent_nearest_on_the_kept_axes():
    torch.manual_seed(0)
    m = QuasimetricDistance(2, latent_dim=32, hidden=32, pool=16, exhaustive_targets=0)
    with torch.no_grad():  # latents confined to a 3-dimensional affine subspace
        last = m.encoder[-1]
        last.weight.copy_(torch.randn(32, 3) @ torch.randn(3, last.in_features))
    rng = np.random.default_rng(1)
    targets, queries = rng.uniform(-1, 1, (500, 2)), rng.uniform(-1, 1, (40, 2))
    idx = m.index(targets)
    assert idx._axes.shape[1] <= 3
    Z, ZQ = m.latents(targets), m.latents(queries)
    full = ((ZQ[:, None] - Z[None]) ** 2).sum(-1)
    got = idx.candidates(ZQ, 16)
    kth = np.sort(full, 1)[:, 15]
    # the 16 latent-nearest targets, up to float32 rounding at the boundary
    assert (np.take_along_axis(full, got, 1).max(1) <= kth * (1 + 1e-4) + 1e-9).all()
    assert all(len(set(r)) == 16 for r in got)


def test_dknn_takes_the_neural_distance_unchanged():
    batch = one_way_chain()
    m = QuasimetricDistance(1, latent_dim=16, hidden=16)
    model = T.DkNN(m, batch, k=2).fit()
    assert model.q_values([3.0]).shape == (2,)


def test_training_script_end_to_end(tmp_path):
    from train import quasimetric as job
    out = job.main(["env=cartpole", "n_episodes=6", "epsilon=0.25", "steps=30", "eval_every=15",
                    "warmup=5", "latent_dim=32", "hidden=32", "local_pairs=64",
                    "global_sources=4", "global_dests=32", "source_pool=16", "eval_sources=10",
                    "eval_dests=20", "checkpoint_every=15", "dknn_test_episodes=1",
                    f"run_root={tmp_path}", "run_name=q", "progress=false"])
    assert out == 0
    run = tmp_path / "q"
    metrics = json.loads((run / "metrics.json").read_text())
    assert metrics["history"][-1]["step"] == 30 and "dknn" in metrics
    assert (run / "model.pt").exists() and (run / "checkpoint.pt").exists()
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
    acc = EventAccumulator(str(run), size_guidance={"images": 0, "histograms": 0}).Reload()
    scalars = set(acc.Tags()["scalars"])
    assert {"loss/train", "loss/val", "lr", "pairs/median_rel_error", "pairs/spearman",
            "pairs/knn_recall", "trajectories/spearman", "eval/triangle_violations",
            "eval/asymmetry_error", "seen/median_rel_error"} <= scalars
    assert {"pairs/predicted", "pairs/true"} <= set(acc.Tags()["histograms"])
    assert "distance_field" in acc.Tags()["images"]
    model = T.load(run / "model.pt")
    assert model.config["latent_dim"] == 32


def test_resume_refuses_a_changed_training_config(tmp_path):
    from tsdl_torch.jobs import fit_in_run
    from tsdl_torch.quasimetric.trainer import train_config
    batch = one_way_chain()
    gd = T.GraphDistance(T.TSDLGraph.build(batch, 0.5))
    kw = dict(steps=4, warmup=1, local_pairs=8, candidate_pairs=8, global_sources=2,
              global_dests=8, source_pool=4, eval_every=4, eval_sources=4, eval_dests=8,
              holdout=0.0)

    def fit(resume=False, **options):
        model = QuasimetricDistance(1, latent_dim=16, hidden=16)
        return fit_in_run(model, gd, batch, train_config(**{**kw, **options}), tmp_path,
                          resume=resume, progress=False)
    fit()
    assert (tmp_path / "checkpoint.pt").exists()
    with pytest.raises(ValueError, match=r"cannot resume .* differs in \['lr'\]"):
        fit(resume=True, lr=0.5)
    # a checkpoint written before a training option existed resumes as if it had the default
    from tsdl_torch.checkpoint import load_checkpoint, save_checkpoint
    state = load_checkpoint(tmp_path / "checkpoint.pt", "QuasimetricTraining")
    del state["config"]["reverse_pairs"]
    payload = {k: v for k, v in state.items()
               if k not in ("format", "format_version", "package_version", "kind")}
    save_checkpoint(tmp_path / "checkpoint.pt", "QuasimetricTraining", payload)
    fit(resume=True)
    # how a step is computed (precision) may change on resume, not what it computes
    assert fit(resume=True, precision="bf16").model.fit_precision_ == "bf16"



def test_a_resumed_fit_keeps_the_time_it_had_spent(tmp_path):
    from tsdl_torch.quasimetric.trainer import Trainer, train_config
    batch = one_way_chain()
    gd = T.GraphDistance(T.TSDLGraph.build(batch, 0.5))
    cfg = train_config(steps=4, warmup=1, local_pairs=8, candidate_pairs=8, global_sources=2,
                       global_dests=8, source_pool=4, eval_every=4, eval_sources=4,
                       eval_dests=8, holdout=0.0, time_limit=100.0)
    first = Trainer(QuasimetricDistance(1, latent_dim=16, hidden=16), gd, batch, cfg)
    first.train_step()
    state = first.state_dict()
    state["seconds"] = 90.0  # as if the stopped fit had run 90 of its 100 seconds
    again = Trainer(QuasimetricDistance(1, latent_dim=16, hidden=16), gd, batch, cfg)
    again.load_state_dict(state)
    assert again._clock >= 90.0
    # so the schedule is near its end and the budget has 10 seconds left, not 100
    from tsdl_torch.quasimetric.trainer import _spent
    assert _spent(again._t0, cfg.time_limit, reserve=11.0)
    assert not _spent(first._t0, cfg.time_limit, reserve=11.0)


def test_lr_schedule_spans_the_time_budget_when_it_comes_first():
    from tsdl_torch.config import make_config
    from tsdl_torch.quasimetric import TrainConfig
    from tsdl_torch.quasimetric.trainer import lr_factor
    by_steps = make_config(TrainConfig, dict(steps=1200, warmup=200))
    timed = make_config(TrainConfig, dict(steps=1200, warmup=200, time_limit=100.0))
    assert lr_factor(0, timed, 0.0) == pytest.approx(1 / 200)  # warm-up is in steps
    assert lr_factor(700, by_steps, 99.0) == pytest.approx(0.525)  # halfway through the steps
    assert lr_factor(300, timed, 50.0) == pytest.approx(0.525)  # halfway through the time
    assert lr_factor(300, timed, 100.0) == pytest.approx(0.05)  # the budget is spent: the floor
    assert lr_factor(1200, timed, 10.0) == pytest.approx(0.05)  # the steps end first


def test_reverse_pairs_are_distances_from_training_sources_to_the_pool():
    from scipy.sparse.csgraph import dijkstra

    from tsdl_torch.quasimetric.targets import PairData
    batch = one_way_chain(40)
    gd = T.GraphDistance(T.TSDLGraph.build(batch, 0.5))
    rng = np.random.default_rng(0)
    data = PairData(gd, batch, rng, holdout=0.0, k_local=4, eval_sources=6, eval_dests=8,
                    eval_k=2, reverse=True)
    data.refresh_pool(rng, 8)
    for refresh in (False, True):
        if refresh:  # a partial refresh keeps destinations and columns in step
            data.refresh_pool(rng, 8, 3)
        s, t, d = data.reverse_batch(rng, 12, 5)
        assert d.shape == (12, 5)
        # validation sources never act as training sources, not even through the reverse rows
        assert np.isin(s, data.train_src).all() and not np.isin(s, data.val_src).any()
        D = dijkstra(gd.graph.adjacency_, directed=True, indices=s)[:, t]
        np.testing.assert_allclose(d, D)
        assert np.isinf(d).any() and np.isfinite(d).any()  # a one-way chain: both kinds


def test_precision_sets_the_encoders_arithmetic_in_training_steps(monkeypatch):
    fit_module = importlib.import_module("tsdl_torch.quasimetric.trainer")
    batch = one_way_chain()
    gd = T.GraphDistance(T.TSDLGraph.build(batch, 0.5))
    seen = []
    kw = dict(steps=2, warmup=1, local_pairs=8, candidate_pairs=8, global_sources=2,
              global_dests=8, source_pool=4, holdout=0.0, evaluate=False, progress=False)
    for precision, want in (("fp32", torch.float32), ("bf16", torch.bfloat16)):
        torch.manual_seed(0)
        model = QuasimetricDistance(1, latent_dim=16, hidden=16)
        hook = model.encoder[0].register_forward_hook(
            lambda mod, args, out: seen.append(out.dtype) if torch.is_grad_enabled() else None)
        model.fit(gd, batch, precision=precision, **kw)
        hook.remove()
        assert seen and set(seen) == {want}
        seen.clear()
        # the weights stay float32, and distances after training are float32 arithmetic
        assert all(p.dtype == torch.float32 for p in model.parameters())
        assert model.encode(torch.zeros(3, 1)).dtype == torch.float32
    # auto takes bf16 only where the hardware multiplies it natively
    monkeypatch.setattr(fit_module, "native_bf16", lambda device: False)
    assert fit_module.resolve_precision("auto", "cpu") == "fp32"
    monkeypatch.setattr(fit_module, "native_bf16", lambda device: True)
    assert fit_module.resolve_precision("auto", "cpu") == "bf16"
    assert fit_module.resolve_precision("fp32", "cpu") == "fp32"
    with pytest.raises(ValueError, match="precision"):
        QuasimetricDistance(1).fit(gd, batch, precision="fp16", **kw)


def test_pairs_of_table_states_go_through_the_table_and_others_through_the_encoder():
    from tsdl_torch.quasimetric import StateTable
    torch.manual_seed(0)
    m = QuasimetricDistance(3, latent_dim=8, hidden=16)
    S = np.random.default_rng(0).normal(size=(50, 3))
    S[0, 1] = -0.0  # matched as 0.0, like the graph's own state lookup
    table = StateTable(S, latent_dim=16)
    other = S[:5] + 1e-3
    X = np.concatenate([S[:10], other])
    enc = m.pairwise(X, X)
    m.set_table(table)
    assert "n=50" in repr(m) and table.latents.dtype == torch.float32
    probe = S.copy()
    probe[0, 1] = 0.0
    np.testing.assert_array_equal(m.table_rows(np.concatenate([probe, other])),
                                  np.r_[np.arange(50), -np.ones(5)])
    P = m.pairwise(X, X)
    T = table.latents_numpy()
    np.testing.assert_allclose(P[:10, :10], table.latent_pairwise(T[:10], T[:10]))
    np.testing.assert_array_equal(P[10:], enc[10:])  # a state off the table: the encoder's
    np.testing.assert_array_equal(P[:10, 10:], enc[:10, 10:])
    # the same routing through state_set and through the k-nearest index
    ss = m.state_set(X)
    q, t = np.repeat(np.arange(15), 15), np.tile(np.arange(15), 15)
    np.testing.assert_allclose(ss.pairs(q, t), P.ravel())
    np.testing.assert_allclose(ss.pairwise(np.arange(15), np.arange(15)), P)
    # k-nearest search stays the encoder's (the table ranks near neighbours worse)
    d, i = m.index(S[:10], search="exhaustive").query(X, 3)
    np.testing.assert_allclose(d, np.sort(enc[:, :10], 1)[:, :3])
    x = torch.as_tensor(X, dtype=torch.float32)
    np.testing.assert_allclose(m(x[:, None], x[None]).detach().numpy(), P, rtol=1e-5, atol=1e-4)
    with pytest.raises(ValueError, match="table must be a StateTable"):
        m.set_table(T)
    with pytest.raises(ValueError, match="3 features but the model expects state_dim=2"):
        QuasimetricDistance(2).set_table(table)
    m.set_table(None)
    np.testing.assert_array_equal(m.pairwise(X, X), enc)


def test_table_lookup_tells_close_rows_apart():
    from tsdl_torch.quasimetric import StateTable
    x = torch.as_tensor(np.random.default_rng(0).normal(size=(20000, 4)), dtype=torch.float32)
    near = x.clone()
    near[:, 2] = torch.nextafter(near[:, 2], torch.tensor(np.inf))  # one ulp away
    table = StateTable(x, latent_dim=8)
    np.testing.assert_array_equal(table.rows(torch.cat([x, near])),
                                  np.r_[np.arange(20000), -np.ones(20000)])
    assert table.rows(x.reshape(100, 200, 4)).shape == (100, 200)  # leading axes kept


def test_save_load_round_trip_keeps_the_table(tmp_path):
    from tsdl_torch.quasimetric import StateTable
    m = QuasimetricDistance(2, latent_dim=8, hidden=16)
    S = np.random.default_rng(0).normal(size=(30, 2))
    m.set_table(StateTable(S, latent_dim=16, component_size=4, reduction="sum"))
    m.save(tmp_path / "m.pt")
    n = T.load(tmp_path / "m.pt")
    X = np.concatenate([S[:10], S[:10] + 0.5])  # table states and others
    np.testing.assert_array_equal(m.pairwise(X, X), n.pairwise(X, X))
    assert len(n.table.states) == 30 and n.table.config == m.table.config
    sd = torch.load(tmp_path / "m.pt", weights_only=True)["state_dict"]
    assert sd["table.latents"].dtype == torch.float16
    # a model saved before tables existed still loads
    ckpt = torch.load(tmp_path / "m.pt", weights_only=True)
    ckpt["state_dict"] = {k: v for k, v in sd.items() if not k.startswith("table.")}
    del ckpt["table"]
    torch.save(ckpt, tmp_path / "old.pt")
    assert T.load(tmp_path / "old.pt").table is None


def test_table_pairs_never_draw_the_validation_pairs():
    from tsdl_torch.quasimetric.targets import PairData, TablePairs
    batch = one_way_chain(40)
    gd = T.GraphDistance(T.TSDLGraph.build(batch, 0.5))
    rng = np.random.default_rng(0)
    data = PairData(gd, batch, rng, holdout=0.0, k_local=4, eval_sources=6, eval_dests=8,
                    eval_k=2)
    pairs = TablePairs(data, rng, pool=8, k_local=4)
    sp = data.splits["pairs"]
    banned = set(zip(sp["src"].tolist(), sp["dst"].tolist()))
    D = gd.pairwise(gd.graph.states_, gd.graph.states_)
    seen_val_src = False
    for step in range(30):
        if step % 5 == 0:
            pairs.refresh(rng, 3)
        i, j, d = pairs.batch(rng, 4, 16, 16)
        s, t = pairs.nodes[i], pairs.nodes[j]
        assert not banned & set(zip(s.tolist(), t.tolist()))
        np.testing.assert_array_equal(d, D[s, t])
        seen_val_src |= bool(np.isin(s, data.val_src).any())
    assert seen_val_src  # validation sources are table states: they train with other partners


def test_table_stage_fits_training_states_and_leaves_the_encoder(monkeypatch):
    import copy

    from tsdl_torch.quasimetric import Trainer
    torch.manual_seed(0)
    batch = one_way_chain()
    gd = T.GraphDistance(T.TSDLGraph.build(batch, 0.5))
    before = {}
    real = Trainer.fit_table

    def snapshot_then_fit(trainer, *args, **kwargs):  # the model as the encoder stage left it
        before["model"] = copy.deepcopy(trainer.model)
        return real(trainer, *args, **kwargs)
    monkeypatch.setattr(Trainer, "fit_table", snapshot_then_fit)
    m = QuasimetricDistance(1, latent_dim=32, hidden=64, n_layers=2)
    m.fit(gd, batch, steps=100, warmup=20, lr=3e-3, eval_every=100, loss="log", local_pairs=64,
          global_sources=8, global_dests=32, source_pool=16, holdout=0.0, eval_sources=5,
          eval_dests=16, progress=False, table=True, table_steps=300, table_dim=16,
          table_dests=16, table_lr=0.1)
    base = before["model"]
    assert base.table is None
    for (name, p), q in zip(m.named_parameters(), base.parameters()):
        if not name.startswith("table."):
            torch.testing.assert_close(p, q, rtol=0, atol=0, msg=name)  # no weight moved
    X = np.arange(30, dtype=float)[:, None]
    assert len(m.table.states) == 30 and (m.table_rows(X) >= 0).all()
    D = gd.pairwise(X, X)
    fin = np.isfinite(D) & (D > 0)

    def err(P):
        return np.median(np.abs(P[fin] - D[fin]) / D[fin])
    P = m.pairwise(X, X)
    assert err(P) < 0.1 and err(P) != err(base.pairwise(X, X))
    assert P[~np.isfinite(D)].mean() > 3 * P[fin].mean()  # still one-way
    h = m.fit_history_
    assert [e["step"] for e in h] == [100, 200, 300, 400] and h[-1]["table_step"] == 300
    # the rows the fits train on (a 30-state chain leaves the validation sources too few
    # partners to place them: the held-out pairs are measured at scale, in the benchmark)
    assert h[-1]["seen/median_rel_error"] < h[1]["seen/median_rel_error"]
    # states off the table still go through the (unchanged) encoder
    Y = X[:5] + 0.5
    np.testing.assert_array_equal(m.pairwise(Y, Y), base.pairwise(Y, Y))


def test_shipped_quasimetric_configs_load():
    from pathlib import Path

    from tsdl_torch.config import load_config
    from tsdl_torch.jobs import QuasimetricJobConfig
    root = Path(__file__).parents[1] / "configs"
    cfg = load_config(QuasimetricJobConfig, root / "quasimetric_acrobot_table.yaml")
    assert cfg.table and cfg.table_dim == 64
    assert not load_config(QuasimetricJobConfig, root / "quasimetric_acrobot.yaml").table


def test_training_script_with_a_table_saves_it(tmp_path):
    from train import quasimetric as job
    out = job.main(["env=cartpole", "n_episodes=4", "epsilon=0.25", "steps=20", "eval_every=20",
                    "warmup=5", "latent_dim=16", "hidden=16", "local_pairs=32",
                    "global_sources=4", "global_dests=16", "source_pool=8", "eval_sources=5",
                    "eval_dests=10", "table=true", "table_dim=16", "table_steps=20",
                    "table_dests=16", f"run_root={tmp_path}", "run_name=t", "progress=false"])
    assert out == 0
    metrics = json.loads((tmp_path / "t" / "metrics.json").read_text())
    assert metrics["history"][-1]["table_step"] == 20 and metrics["history"][-1]["step"] == 40
    model = T.load(tmp_path / "t" / "model.pt")
    assert model.table is not None and model.table.config["latent_dim"] == 16
    assert model.checkpoint_extra_["metrics"]["table_step"] == 20


def test_table_fit_without_evaluation_holds_every_state_and_a_refit_drops_it():
    batch = one_way_chain()
    gd = T.GraphDistance(T.TSDLGraph.build(batch, 0.5))
    m = QuasimetricDistance(1, latent_dim=16, hidden=16)
    kw = dict(steps=20, evaluate=False, local_pairs=16, global_dests=8, source_pool=8,
              progress=False)
    m.fit(gd, batch, table=True, table_steps=20, table_dim=8, table_dests=8, table_refresh=0, **kw)
    assert m.fit_history_ == [] and len(m.table.states) == gd.graph.n_nodes
    m.fit(gd, batch, **kw)
    assert m.table is None


def test_table_stage_evaluations_reuse_the_frozen_encoder_metrics():
    from tsdl_torch.quasimetric import Trainer, TrainConfig, evaluate_model, hinge_level
    torch.manual_seed(0)
    batch = one_way_chain()
    gd = T.GraphDistance(T.TSDLGraph.build(batch, 0.5))
    m = QuasimetricDistance(1, latent_dim=32, hidden=64, n_layers=2)
    cfg = TrainConfig(steps=40, warmup=5, eval_every=40, local_pairs=64, global_sources=8,
                      global_dests=32, source_pool=16, holdout=0.0, eval_sources=5,
                      eval_dests=16, table=True, table_steps=40, table_dim=16, table_dests=16)
    data = Trainer(m, gd, batch, cfg).fit().data
    d_hi = hinge_level(data)
    fresh = evaluate_model(m, data, d_hi, cfg.loss)
    frozen = {}
    first = evaluate_model(m, data, d_hi, cfg.loss, frozen=frozen)
    assert set(frozen) == {"Z", "knn"} and "pairs/knn_recall" in frozen["knn"]
    frozen["knn"] = {k: -1.0 for k in frozen["knn"]}  # a second call must read them back
    again = evaluate_model(m, data, d_hi, cfg.loss, frozen=frozen)
    np.testing.assert_equal(first, fresh)  # (NaN equal to NaN)
    assert all(again[k] == -1.0 for k in frozen["knn"])
    np.testing.assert_equal({k: v for k, v in again.items() if k not in frozen["knn"]},
                            {k: v for k, v in fresh.items() if k not in frozen["knn"]})


def test_job_config_defaults_are_the_models():
    """The training job passes its model fields to QuasimetricDistance: a default changed in
    one place and not the other (the pool went 128 -> 512) would make the job's model differ
    from one built in Python."""
    import inspect

    from tsdl_torch.jobs import QuasimetricJobConfig
    cfg = QuasimetricJobConfig()
    params = inspect.signature(QuasimetricDistance).parameters
    shared = ("head", "latent_dim", "hidden", "n_layers", "component_size", "reduction", "pool")
    assert {k: getattr(cfg, k) for k in shared} == {k: params[k].default for k in shared}


class FakeClock:
    """A stand-in for the trainer's ``time`` module: seconds pass only when a test says so."""

    def __init__(self):
        self.now = 0.0

    def perf_counter(self):
        return self.now


@pytest.fixture
def clocked(monkeypatch):
    """``(clock, chain batch, its graph distance, a small model)``, the trainer on the clock."""
    from tsdl_torch.quasimetric import trainer as trainer_module
    clock = FakeClock()
    monkeypatch.setattr(trainer_module, "time", clock)
    torch.manual_seed(0)
    batch = one_way_chain()
    gd = T.GraphDistance(T.TSDLGraph.build(batch, 0.5))
    return clock, batch, gd, QuasimetricDistance(1, latent_dim=16, hidden=32, n_layers=1)


#: the small pair counts of the clocked fits
_SMALL = dict(warmup=1, local_pairs=16, global_sources=4, global_dests=16, source_pool=8,
              holdout=0.0, eval_sources=3, eval_dests=8)


@pytest.mark.parametrize("stage", ["encoder", "table"])
def test_an_evaluation_that_spends_the_time_budget_ends_the_fit(stage, clocked, monkeypatch):
    from tsdl_torch.quasimetric import Trainer, TrainConfig
    clock, batch, gd, m = clocked
    limit = dict(time_limit=5.0) if stage == "encoder" else dict(table_time_limit=5.0)
    cfg = TrainConfig(steps=10 if stage == "table" else 1000, eval_every=3,
                      table=stage == "table", table_steps=1000, table_dim=8, table_dests=8,
                      **limit, **_SMALL)
    trainer = Trainer(m, gd, batch, cfg)
    evaluate = trainer.evaluate

    def slow_at_six(*args):  # the evaluation at stage step 6 runs past the budget
        if trainer.stage_ == stage and trainer.stage_step_ == 6:
            clock.now += 10.0
        return evaluate(*args)

    monkeypatch.setattr(trainer, "evaluate", slow_at_six)
    trainer.fit()
    steps = [h.get("table_step", h["step"]) for h in trainer.history_ if (
        "table_step" in h) == (stage == "table")]
    assert steps == [3, 6]  # not a second evaluation of the same model at step 7


def test_the_time_limit_counts_the_fits_preparation(clocked, monkeypatch):
    from tsdl_torch.quasimetric import Trainer, TrainConfig, trainer as trainer_module
    clock, batch, gd, m = clocked
    pair_data = trainer_module.PairData

    def slow_pair_data(*args, **kwargs):  # as the targets' searches are at a million states
        clock.now += 2.0
        return pair_data(*args, **kwargs)

    monkeypatch.setattr(trainer_module, "PairData", slow_pair_data)
    cfg = TrainConfig(steps=1000, time_limit=1.0, eval_every=1000, **_SMALL)
    trainer = Trainer(m, gd, batch, cfg).fit()
    assert trainer.step_ == 1 and trainer.history_[-1]["seconds"] == 2.0


def test_the_fit_stops_in_time_for_its_final_evaluation(clocked, monkeypatch):
    from tsdl_torch.quasimetric import Trainer, TrainConfig
    clock, batch, gd, m = clocked
    cfg = TrainConfig(steps=1000, time_limit=10.0, eval_every=2, **_SMALL)
    trainer = Trainer(m, gd, batch, cfg)
    step, evaluate = trainer.train_step, trainer.evaluate

    def timed_step():  # a second a step, three an evaluation
        clock.now += 1.0
        return step()

    def timed_evaluation(*args):
        clock.now += 3.0
        return evaluate(*args)

    monkeypatch.setattr(trainer, "train_step", timed_step)
    monkeypatch.setattr(trainer, "evaluate", timed_evaluation)
    trainer.fit()
    # steps 1-2, evaluation (t = 5), steps 3-4, evaluation (t = 10): no time for a third
    assert [h["step"] for h in trainer.history_] == [2, 4]
    assert trainer.history_[-1]["seconds"] == 10.0


def test_state_set_pairs_of_a_few_rows_in_any_order():
    # the pairs read only their listed sources (repeated, unsorted, or none)
    torch.manual_seed(0)
    m = QuasimetricDistance(3, latent_dim=8, hidden=16)
    X = np.random.default_rng(0).normal(size=(200, 3))
    ss, P = m.state_set(X), m.pairwise(X, X)
    q, t = np.array([150, 3, 150, 77, 3, 199]), np.array([0, 199, 5, 77, 3, 150])
    np.testing.assert_allclose(ss.pairs(q, t), P[q, t])
    assert ss.pairs(np.zeros(0, int), np.zeros(0, int)).shape == (0,)


def test_a_search_budget_cuts_the_rows_and_the_pool_grows_back(monkeypatch):
    from scipy.sparse.csgraph import dijkstra

    from tsdl_torch.quasimetric import targets
    monkeypatch.setattr(targets.numba, "get_num_threads", lambda: 1)  # chunks of 8 rows
    batch = one_way_chain(400)
    gd = T.GraphDistance(T.TSDLGraph.build(batch, 0.5))
    kw = dict(holdout=0.0, k_local=4, eval_sources=40, eval_dests=8, eval_k=2)

    def data(seconds):
        rng = np.random.default_rng(0)
        d = targets.PairData(gd, batch, rng, search_seconds=seconds, **kw)
        d.refresh_pool(rng, 48)
        return d, rng

    free, _ = data(None)
    roomy, _ = data(1e9)  # a budget that does not bind changes nothing
    for key in ("val_src", "pool_src", "pool_rows"):
        np.testing.assert_array_equal(getattr(free, key), getattr(roomy, key))
    np.testing.assert_array_equal(free.splits["pairs"]["d"], roomy.splits["pairs"]["d"])

    class Clock:  # every chunk of rows takes a second
        now = 0.0

        def perf_counter(self):
            self.now += 1.0
            return self.now

    monkeypatch.setattr(targets, "time", Clock())
    cut, rng = data(0.5)
    assert len(cut.val_src) == 16 and len(cut.pool_src) == 16  # at least 16 rows each
    assert np.all(np.diff(cut.val_src) > 0) and np.isin(cut.val_src, free.val_src).all()
    # the kept sources are spread over the ids, not the lowest ones
    assert cut.val_src.max() > np.sort(free.val_src)[20]
    D = dijkstra(gd.graph.adjacency_, directed=True, indices=cut.pool_src)[:, cut.train_nodes]
    np.testing.assert_allclose(cut.pool_rows, D)
    cut.refresh_pool(rng, 48, 20)  # grows by the refresh's count, up to the pool's size
    assert len(cut.pool_src) == 36 and cut.pool_rows.shape[0] == 36 == len(cut.pool_cand)
    cut.refresh_pool(rng, 48, 20)
    assert len(cut.pool_src) == 48
    cut.refresh_pool(rng, 48, 20)  # then replaces
    assert len(cut.pool_src) == 48


def test_refreshes_wait_while_they_exceed_their_share_of_the_loop(clocked, monkeypatch):
    from tsdl_torch.quasimetric import Trainer, TrainConfig
    clock, batch, gd, m = clocked
    cfg = TrainConfig(steps=40, time_limit=1e6, search_share=0.25, refresh_every=2,
                      refresh_count=2, evaluate=False, **_SMALL)
    trainer = Trainer(m, gd, batch, cfg)
    refresh, calls = trainer.data.refresh_pool, []

    def slow_refresh(*args):  # a refresh costs 2 s of the clock, a step 1 s
        calls.append(trainer.step_)
        clock.now += 2.0
        return refresh(*args)

    step = trainer.loss

    def timed_loss():
        clock.now += 1.0
        return step()

    monkeypatch.setattr(trainer.data, "refresh_pool", slow_refresh)
    monkeypatch.setattr(trainer, "loss", timed_loss)
    trainer.fit()
    # unlimited, 19 refreshes would run (steps 2, 4, ... 38); the share holds them to about a
    # quarter of the loop's time: 7
    assert 5 <= len(calls) <= 8
    assert trainer._refresh_seconds <= 0.25 * (clock.now - trainer._loop_t0) + 2.0
