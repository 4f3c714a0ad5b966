"""Screen: does a listwise near-ranking loss raise the k-nearest recall of a fitted encoder?

    python bench/quasimetric.py --minutes 4 --heads iqe --save enc.pt --plot ''   # the start
    python bench/quasimetric_rank.py enc.pt [--weight 1] [--tau 1] [--minutes 4] [--threads 1]

Continues the fit of ``enc.pt`` (an IQE model fitted by the benchmark: Acrobot, 100 random
episodes, the default TrainConfig, so the same splits) for ``--minutes`` with the training
step's own loss plus, with ``--weight`` above 0, a listwise loss on 8 training-pool sources a
step: KL(softmax(-d_true / tau) || softmax(-d_pred / tau)) over 128 candidates per source (its
16 nearest training states by the exact distance, the 48 nearest by the model, refreshed every
100 steps, 32 random states and 32 L2-nearest ones). ``--weight 0`` is the control: the same
continued fit without the ranking term. ``--fixed-pool N`` asks whether the model can rank the
near samples of N sources it trains on, never replaced. Prints the held-out metrics every 500
steps, and first where the start model ranks the true 5 nearest samples of the held-out pairs'
sources, with the recall of plain standardised L2 for scale.
"""
import argparse
import math
import time
import warnings

import numpy as np
import torch

import tsdl_torch as T
from tsdl_torch.config import TrainConfig
from tsdl_torch.quasimetric.fit import _step, evaluate_model, hinge_level, topk_hits
from tsdl_torch.quasimetric.targets import PairData

SHOW = ("pairs/median_rel_error", "pairs/spearman", "pairs/knn_recall_exhaustive",
        "seen/knn_recall_exhaustive", "trajectories/median_rel_error",
        "trajectories/knn_recall_exhaustive")


def rank_loss(model, data, rng, states, latents, tau, n_src=8):
    """The listwise loss of ``n_src`` pool sources (``latents``: the model's latents of the
    training states, for mining its own nearest candidates)."""
    nodes = data.train_nodes
    r = rng.integers(len(data.pool_src), size=n_src)
    rows = data.pool_rows[r]  # exact distances to every training state
    src_cols = np.searchsorted(nodes, data.pool_src[r])  # pool sources are training states
    cand = np.concatenate([
        np.argpartition(rows, 16, axis=1)[:, :16],
        np.argpartition(model.latent_pairwise(latents[src_cols], latents), 48, axis=1)[:, :48],
        rng.integers(len(nodes), size=(n_src, 32)),
        data.pool_cand[r][:, rng.integers(data.pool_cand.shape[1], size=32)]], 1)
    d_true = torch.as_tensor(np.take_along_axis(rows, cand, 1), dtype=torch.float32)
    z = model.encode(states[torch.as_tensor(np.concatenate([data.pool_src[r],
                                                            nodes[cand.ravel()]]))])
    d_pred = model.latent_distance(z[:n_src, None], z[n_src:].reshape(n_src, cand.shape[1], -1))
    # unreachable candidates get no probability in the target
    p = torch.softmax(torch.where(torch.isfinite(d_true), -d_true / tau,
                                  torch.full_like(d_true, -1e9)), 1)
    log_q = torch.log_softmax(-d_pred / tau, 1)
    return (p * (torch.log(p.clamp_min(1e-30)) - log_q)).sum(1).mean()


def rank_profile(model, data, k=5):
    """Where the model ranks each held-out source's true k nearest samples (per action), and
    the k-nearest recall of standardised L2 on the same sources."""
    states = data.gd.graph.states_
    src, rows = data.knn_queries["pairs"]
    Z = model.state_set(states).Z
    std = np.where(states[data.train_nodes].std(0) > 0, states[data.train_nodes].std(0), 1.0)
    ranks, dists, l2_hits, total = [], [], 0, 0
    for nodes, order, finite in data.knn_truth["pairs"]:
        P = model.latent_pairwise(Z[src], Z[nodes])
        ranks.append(np.take_along_axis(np.argsort(np.argsort(P, 1), 1), order, 1)[finite.all(1)])
        dists.append(np.take_along_axis(rows[:, nodes], order, 1))
        L = (((states[src, None] - states[None, nodes]) / std) ** 2).sum(-1)
        h, n = topk_hits(order, finite, np.argsort(L, 1)[:, :k])
        l2_hits, total = l2_hits + h, total + n
    ranks = np.concatenate(ranks)
    d = np.concatenate(dists)
    print(f"true {k} nearest samples (per action), median distance: "
          f"{np.round(np.median(d, 0), 2).tolist()}")
    print(f"the model's rank of the true {k} nearest samples (0 = first), median: "
          f"{np.median(ranks, 0).tolist()}, 90th percentile: "
          f"{np.round(np.quantile(ranks, 0.9, 0)).tolist()}")
    print("share of them in the model's top K: " + ", ".join(
        f"K={K} {(ranks < K).mean():.3f}" for K in (5, 20, 100)))
    print(f"k-nearest recall of standardised L2: {l2_hits / total:.3f}")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("model", help="a model fitted by bench/quasimetric.py --save")
    p.add_argument("--weight", type=float, default=1.0, help="weight of the ranking loss")
    p.add_argument("--tau", type=float, default=1.0, help="temperature, in transitions")
    p.add_argument("--minutes", type=float, default=4.0)
    p.add_argument("--lr", type=float, default=5e-4, help="start of a cosine to lr / 20")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--fixed-pool", type=int, metavar="N",
                   help="a capacity test: N training sources, never replaced, for the global "
                        "pairs and the ranking loss alike (the seen recall is then of them)")
    a = p.parse_args(argv)
    warnings.simplefilter("ignore", RuntimeWarning)
    import numba
    torch.set_num_threads(a.threads)
    numba.set_num_threads(a.threads)
    tr = T.collect("tsdl/Acrobot-v1", 100, 0)
    gd = T.GraphDistance(T.TSDLGraph.build(tr, 0.13))
    cfg = TrainConfig()
    rng = np.random.default_rng(cfg.seed)  # as fit draws them: the model's own splits
    data = PairData(gd, tr, rng, holdout=cfg.holdout, k_local=cfg.k_local,
                    eval_sources=cfg.eval_sources, eval_dests=cfg.eval_dests, eval_k=cfg.eval_k,
                    n_candidates=cfg.n_candidates)
    model = T.load(a.model)
    model.set_table(None)
    data.refresh_pool(rng, a.fixed_pool or cfg.source_pool)
    states = torch.as_tensor(gd.graph.states_, dtype=torch.float32)
    d_hi = hinge_level(data)  # as fit sets it

    def show(tag):
        m = evaluate_model(model, data, cfg, d_hi)
        print(tag, " ".join(f"{k} {m[k]:.3f}" for k in SHOW), flush=True)
        model.train()

    rank_profile(model, data)
    show("start")
    opt = torch.optim.AdamW(model.parameters(), lr=a.lr, weight_decay=cfg.weight_decay)
    t0, step, latents = time.perf_counter(), 0, None
    model.train()
    while (elapsed := time.perf_counter() - t0) < 60 * a.minutes:
        for g in opt.param_groups:
            g["lr"] = a.lr * (0.05 + 0.475 * (1 + math.cos(math.pi * elapsed / (60 * a.minutes))))
        if step > 0 and step % cfg.refresh_every == 0 and not a.fixed_pool:
            data.refresh_pool(rng, cfg.source_pool, cfg.refresh_count)
        loss = _step(model, data, rng, states, cfg, d_hi, "cpu", "fp32")
        if a.weight > 0:
            if step % 100 == 0:
                with torch.no_grad():
                    latents = model.encode(states[torch.as_tensor(data.train_nodes)]).numpy()
            loss = loss + a.weight * rank_loss(model, data, rng, states, latents, a.tau)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        step += 1
        if step % 500 == 0:
            show(f"step {step} ({time.perf_counter() - t0:.0f} s)")
    show(f"end, step {step}")


if __name__ == "__main__":
    main()
