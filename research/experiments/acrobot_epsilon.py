"""One-off: why TSDL-DkNN collapses to -500 on Acrobot as epsilon grows (issue 20).

    python research/experiments/acrobot_epsilon.py [--n 100] [--seed 0] [--eps 0.26 0.35 0.45 0.5]

For one training set and each epsilon: the graph's size, the DkNN neighbour distances, and the
test return of eq. 3.1 ("mean") beside the normalised variant. On the fitted eq.-3.1 tables it
measures the negative-reward bias: Q(s, a) = W_a * T_a, with W_a = 1/k sum_j gamma^{d_j} (the
weight) and T_a the gamma^d-weighted average target; where targets are negative, a smaller
W_a (farther neighbours) raises Q. "bias decides" is the share of tabulated states whose greedy
action under Q differs from the greedy action under T alone; "farthest wins" the share where
the greedy action is the one with the farthest neighbours. The same two on the states the
test episodes visit.
"""
import argparse
import json
import time
import warnings

import numpy as np

from tsdl_torch import DkNN, GraphDistance, TSDLGraph
from tsdl_torch.data import collect


def diagnostics(q, dist, gamma):
    """Shares of states where the weights decide the greedy action, from Q and the
    neighbour distances (n, A, k)."""
    w = np.where(np.isfinite(dist), gamma ** np.where(np.isfinite(dist), dist, 0.0), 0.0)
    k = np.maximum((np.isfinite(dist)).sum(-1), 1)
    W = w.sum(-1) / k
    T = q / np.maximum(W, 1e-300)
    ok = np.isfinite(q).all(1)
    q, T, W, dist = q[ok], T[ok], W[ok], dist[ok]
    greedy = q.argmax(1)
    mean_d = np.where(np.isfinite(dist), dist, np.nan)
    far = np.nanmean(mean_d, -1).argmax(1)
    spread = q.max(1) - q.min(1)
    return dict(states=int(ok.sum()), bias_decides=float((greedy != T.argmax(1)).mean()),
                farthest_wins=float((greedy == far).mean()),
                mean_neighbour_d=float(np.nanmean(mean_d)), mean_weight=float(W.mean()),
                weight_spread=float((W.max(1) - W.min(1)).mean()),
                q_spread=float(spread.mean()), q_mean=float(q.mean()))


def test(model, n_episodes, seed):
    import gymnasium as gym
    env = gym.make("tsdl/Acrobot-v1")
    obs, _ = env.reset(seed=seed)
    returns, visited = [], []
    for ep in range(n_episodes):
        if ep:
            obs, _ = env.reset()
        total, done = 0.0, False
        while not done:
            visited.append(obs)
            obs, r, term, trunc, _ = env.step(int(model.act(obs)))
            total += r
            done = term or trunc
        returns.append(total)
    return returns, np.asarray(visited)


def visited_diagnostics(model, X):
    """The bias shares on visited (novel) states, with their own neighbour distances."""
    A, k = model.n_actions, model.k
    dist = np.full((len(X), A, k), np.inf)
    for a, (index, _) in enumerate(model.indexes_):
        d, i = index.query(X, k)
        dist[:, a] = np.where(i >= 0, d, np.inf)
    return diagnostics(model.q_values(X), dist, model.gamma)


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--n", type=int, default=100)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--tests", type=int, default=20)
    p.add_argument("--eps", type=float, nargs="+", default=[0.26, 0.35, 0.45, 0.5])
    p.add_argument("--out", default="research/experiments/acrobot_epsilon.json")
    a = p.parse_args()
    tr = collect("tsdl/Acrobot-v1", a.n, a.seed)
    out = []
    for eps in a.eps:
        t = time.perf_counter()
        g = TSDLGraph.build(tr, eps)
        row = dict(epsilon=eps, nodes=g.n_nodes, edges=g.n_edges,
                   graph_seconds=time.perf_counter() - t)
        for agg in ("mean", "normalized"):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                m = DkNN(GraphDistance(g), tr, k=5, aggregation=agg).fit()
            rets, X = test(m, a.tests, 10_000)
            row[agg] = dict(test_mean=float(np.mean(rets)), test_std=float(np.std(rets)))
            if agg == "mean":
                row[agg]["tables"] = diagnostics(m.q_, m.neighbor_dist_, m.gamma)
                row[agg]["visited"] = visited_diagnostics(m, X[:: max(1, len(X) // 2000)])
        row["seconds"] = time.perf_counter() - t
        print(json.dumps(row), flush=True)
        out.append(row)
    with open(a.out, "w") as fh:
        json.dump(dict(n=a.n, seed=a.seed, tests=a.tests, rows=out), fh, indent=1)


if __name__ == "__main__":
    main()
