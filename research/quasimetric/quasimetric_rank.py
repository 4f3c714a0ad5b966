"""Screen: does a listwise near-ranking loss raise the k-nearest recall of a fitted encoder?

    python bench/quasimetric.py --minutes 4 --heads iqe --save enc.pt --plot ''   # the start
    python bench/quasimetric_rank.py enc.pt [--weight 1] [--tau 1] [--minutes 4] [--threads 1]

Continues the fit of ``enc.pt`` (an IQE model fitted by the benchmark: Acrobot, 100 random
episodes, the default TrainConfig, so the same splits) for ``--minutes`` with the training
step's own loss plus, with ``--weight`` above 0, a listwise loss on 8 training-pool sources a
step: KL(softmax(-d_true / tau) || softmax(-d_pred / tau)) over 128 candidates per source (its
16 nearest training states by the exact distance, the 48 nearest by the model, refreshed every
100 steps, 32 random states and 32 L2-nearest ones). ``--weight 0`` is the control: the same
continued fit without the ranking term. ``--loss regress`` puts the training loss on the same
candidate pairs instead of the KL (the mined false-near pairs regressed to their true
distances). ``--fixed-pool N`` asks whether the model can rank the near samples of N sources it
trains on, never replaced. Prints the held-out metrics every 500 steps; before and after, where
the model ranks the true 5 nearest samples of the held-out pairs' sources and how far (truly)
its own 5 nearest are, with plain standardised L2 for scale and the model capped by the steps
along the batch's episodes (``EpisodeBound``, as DkNN can use it). ``--noise`` adds the recall that
the exact distances reach under independent per-pair noise of a given size, which calibrates
the recall goal against the error goal; ``--resolution`` adds the recall of the exact
distances with the source, the sample or both replaced by their r-th nearest state (what the
encoder's resolution allows); ``--decorr W`` adds a decorrelation loss on the latents;
``--minutes 0`` stops after the profile.
"""
import argparse
import math
import time
import warnings

import numpy as np
import torch
from scipy.optimize import brentq
from scipy.stats import norm

import tsdl_torch as T
from tsdl_torch.config import TrainConfig
from tsdl_torch.quasimetric.fit import _step, evaluate_model, hinge_level, pair_loss, topk_hits
from tsdl_torch.quasimetric.targets import PairData

SHOW = ("pairs/median_rel_error", "pairs/spearman", "pairs/knn_recall_exhaustive",
        "seen/knn_recall_exhaustive", "trajectories/median_rel_error",
        "trajectories/knn_recall_exhaustive")


def rank_loss(model, data, rng, states, latents, tau, n_src=8, kind="kl", cfg=None, d_hi=None):
    """The listwise loss of ``n_src`` pool sources (``latents``: the model's latents of the
    training states, for mining its own nearest candidates); ``kind="regress"``: instead the
    training loss (``pair_loss``) on the same candidate pairs, so the mined false-near pairs
    are regressed to their true distances."""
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
    if kind == "regress":
        return pair_loss(d_pred, d_true, cfg, d_hi).mean()
    # unreachable candidates get no probability in the target
    p = torch.softmax(torch.where(torch.isfinite(d_true), -d_true / tau,
                                  torch.full_like(d_true, -1e9)), 1)
    log_q = torch.log_softmax(-d_pred / tau, 1)
    return (p * (torch.log(p.clamp_min(1e-30)) - log_q)).sum(1).mean()


def decorrelation_loss(model, states, nodes, rng, n=1024):
    """VICReg's variance and covariance terms on the latents of ``n`` random training states:
    a hinge keeping each coordinate's std at least 1, and the squared off-diagonal covariances
    over the latent size (a screen against the flat latent: 8 principal axes hold 99.8 % of
    its variance)."""
    z = model.encode(states[torch.as_tensor(rng.choice(nodes, n, replace=False))])
    z = z - z.mean(0)
    std = torch.sqrt(z.var(0) + 1e-4)
    cov = z.T @ z / (n - 1)
    off = cov - torch.diag(torch.diag(cov))
    return torch.relu(1 - std).mean() + (off ** 2).sum() / z.shape[1]


def standardised(data):
    """The graph's states divided by the training states' std, as the encoder standardises
    them (the mean does not change an L2 distance)."""
    states = data.gd.graph.states_
    std = states[data.train_nodes].std(0)
    return states / np.where(std > 0, std, 1.0)


def recall_of(truth, score, k=5, reps=1):
    """The k-nearest recall of ranking each group's targets by ``score(nodes)`` (a matrix of
    the sources against ``nodes``), over ``truth`` (``data.knn_truth[split]``); ``reps``
    evaluations of a random ``score`` are pooled."""
    hits = total = 0
    for nodes, order, finite in truth:
        for _ in range(reps):
            h, n = topk_hits(order, finite, np.argsort(score(nodes), 1, kind="stable")[:, :k])
            hits, total = hits + h, total + n
    return hits / total


def rank_profile(model, data, tr, k=5):
    """Where the model ranks each held-out source's true k nearest samples (per action), the
    true distances of the model's own k nearest (what DkNN averages over), and the same two
    for standardised L2 and for the model capped by the steps along the batch's episodes
    (``EpisodeBound``) on the same sources."""
    states = data.gd.graph.states_
    src, rows = data.knn_queries["pairs"]
    Z = model.state_set(states).Z
    bound = T.EpisodeBound(model, tr)
    Zs = standardised(data)
    ranks, dists = [], []
    found = {"model": [], "L2": [], "model + episode bound": []}  # true d of each one's k nearest
    hits = dict.fromkeys(found, 0)
    total = 0
    for nodes, order, finite in data.knn_truth["pairs"]:
        P = model.latent_pairwise(Z[src], Z[nodes])
        by_model = np.argsort(P, 1)
        ranks.append(np.take_along_axis(np.argsort(by_model, 1), order, 1)[finite.all(1)])
        dists.append(np.take_along_axis(rows[:, nodes], order, 1))
        L = ((Zs[src, None] - Zs[None, nodes]) ** 2).sum(-1)
        tops = {"model": by_model[:, :k],  # sets: the recall count needs no order
                "L2": np.argpartition(L, k, 1)[:, :k],
                "model + episode bound": np.argpartition(  # the same P, capped
                    np.minimum(P, bound.steps(states[src], states[nodes])), k, 1)[:, :k]}
        for name, top in tops.items():
            hits[name] += topk_hits(order, finite, top)[0]
            found[name].append(np.take_along_axis(rows[:, nodes], top, 1))
        total += int(finite.sum())
    ranks = np.concatenate(ranks)
    d = np.concatenate(dists)
    ev = np.linalg.eigvalsh(np.cov(Z[data.train_nodes].T))[::-1]
    print(f"latents of the training states: {ev[:8].sum() / ev.sum():.4f} of the variance on 8 "
          f"principal axes; coordinate std median {np.median(Z[data.train_nodes].std(0)):.3f}")
    print(f"true {k} nearest samples (per action), median distance: "
          f"{np.round(np.median(d, 0), 2).tolist()}")
    print(f"the model's rank of the true {k} nearest samples (0 = first), median: "
          f"{np.median(ranks, 0).tolist()}, 90th percentile: "
          f"{np.round(np.quantile(ranks, 0.9, 0)).tolist()}")
    print("share of them in the model's top K: " + ", ".join(
        f"K={K} {(ranks < K).mean():.3f}" for K in (5, 20, 100)))
    print("k-nearest recall: " + ", ".join(f"{name} {h / total:.3f}" for name, h in hits.items()))
    for name, f in found.items():
        print(f"true distance of the {k} nearest by {name}: {far_summary(np.concatenate(f))}")


def far_summary(d):
    """Median of the distances ``d`` and the shares beyond 5, 10 and 20 transitions (an
    unreachable pair, inf or NaN, counts as beyond)."""
    return (f"median {np.median(np.where(np.isnan(d), np.inf, d)):.2f}; beyond 5 / 10 / 20 "
            "transitions or unreachable " + " / ".join(f"{(~(d <= t)).mean():.3f}"
                                                       for t in (5, 10, 20)))


def noise_profile(data, k=5, reps=3, seed=0):
    """The k-nearest recall that the exact distances themselves reach once perturbed: by
    relative noise (d * exp(s z)), at a given median relative error, and by absolute noise
    (d + s z transitions). Noise is independent per pair, so this is a bound on what an
    estimator of that accuracy can recall, not a model of the network's (correlated) errors.
    Also how many samples tie with the k-th nearest (a tie makes the true k nearest ambiguous)."""
    rng = np.random.default_rng(seed)
    src, rows = data.knn_queries["pairs"]
    truth = data.knn_truth["pairs"]
    ties = []
    for nodes, order, _ in truth:
        d = rows[:, nodes]
        ties.append(((d <= np.take_along_axis(d, order[:, -1:], 1)) & np.isfinite(d)).sum(1))
    ties = np.concatenate(ties)
    print(f"samples within the k-th nearest's distance (k={k}; more than {k} means ties): "
          f"median {np.median(ties):.0f}, mean {ties.mean():.2f}, share of rows with ties "
          f"{(ties > k).mean():.3f}")

    def recall(perturb):
        return recall_of(truth, lambda nodes: perturb(rows[:, nodes]), k, reps)

    for err in (0.02, 0.05, 0.10, 0.20, 0.30):
        # |exp(s z) - 1| <= err for z ~ N(0, 1) iff log(1 - err) / s <= z <= log1p(err) / s:
        # the s at which that has probability 1/2
        s = brentq(lambda s: norm.cdf(np.log1p(err) / s) - norm.cdf(np.log1p(-err) / s) - 0.5,
                   1e-6, 10.0)
        r = recall(lambda d: d * np.exp(s * rng.standard_normal(d.shape)))
        print(f"relative noise, median relative error {err:.2f}: recall {r:.3f}")
    for s in (0.1, 0.25, 0.5, 1.0):
        r = recall(lambda d: d + s * rng.standard_normal(d.shape))
        print(f"absolute noise, std {s} transitions: recall {r:.3f}")


def resolution_profile(data, split="pairs", ranks=(1, 2, 4, 8), k=5, smooth=4):
    """The k-nearest recall of a model that knew every distance exactly but resolved states
    only to within their r-th nearest other state (in L2 of the standardised states):
    the source, the sample or both replaced by it, then ranked by the exact distance. And the
    recall of a smoother over the ``smooth`` nearest of both ends (the mean of log(1 + d) over
    those pairs, the source and sample themselves left out), which is what a regressor that
    generalises from neighbouring states approaches. The ceiling on the recall that the
    resolution of "Why the error flattens" (docs) allows, on the sources of ``split``."""
    from scipy.spatial import cKDTree

    from tsdl_torch.quasimetric.targets import _rows
    Z = standardised(data)
    src, rows = data.knn_queries[split]
    R = max(max(ranks), smooth)
    _, nbr = cKDTree(Z).query(Z, k=R + 1)
    # drop each state itself (not always column 0 where states repeat exactly): a stable sort
    # of "is itself" moves it last and keeps the order of the others
    keep = np.argsort(nbr == np.arange(len(Z))[:, None], axis=1, kind="stable")[:, :R]
    nbr = np.take_along_axis(nbr, keep, 1)
    moved_rows = {r: _rows(data.gd, nbr[src, r - 1])
                  for r in sorted(set(ranks) | set(range(1, smooth + 1)))}
    truth = data.knn_truth[split]

    def recall(score):
        return recall_of(truth, score, k)

    print(f"the recall of the exact distance at a resolution of the r-th nearest state "
          f"(k={k}; the {len(src)} sources of the {split} split):")
    print("| r | source replaced | sample replaced | both replaced |")
    print("|---|---|---|---|")
    for r in ranks:
        out = [recall(lambda nodes: moved_rows[r][:, nodes]),
               recall(lambda nodes: rows[:, nbr[nodes, r - 1]]),
               recall(lambda nodes: moved_rows[r][:, nbr[nodes, r - 1]])]
        print(f"| {r} | " + " | ".join(f"{x:.3f}" for x in out) + " |")

    def smoothed(nodes):
        logs = [np.log1p(np.minimum(moved_rows[i][:, nbr[nodes, j]], 1e4))
                for i in range(1, smooth + 1) for j in range(smooth)]
        return np.mean(logs, 0)

    print(f"mean of log(1 + d) over the {smooth} nearest of both ends: recall "
          f"{recall(smoothed):.3f}")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("model", help="a model fitted by bench/quasimetric.py --save")
    p.add_argument("--weight", type=float, default=1.0, help="weight of the ranking loss")
    p.add_argument("--tau", type=float, default=1.0, help="temperature, in transitions")
    p.add_argument("--loss", choices=("kl", "regress"), default="kl",
                   help="kl: the listwise loss; regress: the training loss on the same "
                        "candidate pairs")
    p.add_argument("--minutes", type=float, default=4.0)
    p.add_argument("--lr", type=float, default=5e-4, help="start of a cosine to lr / 20")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--decorr", type=float, default=0.0, metavar="W",
                   help="add W x a decorrelation loss on the latents (VICReg's variance and "
                        "covariance terms)")
    p.add_argument("--fixed-pool", type=int, metavar="N",
                   help="a capacity test: N training sources, never replaced, for the global "
                        "pairs and the ranking loss alike (the seen recall is then of them)")
    p.add_argument("--resolution", action="store_true",
                   help="also print the recall of the exact distances at the resolution of "
                        "the r-th nearest state")
    p.add_argument("--noise", action="store_true",
                   help="also print the recall of the exact distances under per-pair noise")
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

    rank_profile(model, data, tr)
    if a.noise:
        noise_profile(data)
    if a.resolution:
        for split in data.knn_queries:
            resolution_profile(data, split)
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
        if a.decorr > 0:
            loss = loss + a.decorr * decorrelation_loss(model, states, data.train_nodes, rng)
        if a.weight > 0:
            if step % 100 == 0:
                with torch.no_grad():
                    latents = model.encode(states[torch.as_tensor(data.train_nodes)]).numpy()
            loss = loss + a.weight * rank_loss(model, data, rng, states, latents, a.tau,
                                               kind=a.loss, cfg=cfg, d_hi=d_hi)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        step += 1
        if step % 500 == 0:
            show(f"step {step} ({time.perf_counter() - t0:.0f} s)")
    show(f"end, step {step}")
    rank_profile(model, data, tr)


if __name__ == "__main__":
    main()
