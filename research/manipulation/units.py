"""Screen (issue 33, item 5): the graph and the landmarks in transition units.

    python research/manipulation/units.py --env cube-single-v0 --data data/cube-single-play-v0-100x1001.npz

For each feature scale (std: the recommended graph's; transitions: each feature's mean
absolute change per transition), on 100k play transitions: the graph (k-nearest 8, epsilon
half the median step) against the truth (Spearman, dataset and val pairs), and for 20
validation tasks' goal observations how many of the goal's 5 and 64 nearest dataset states
(the landmarks) pass the task's success test (cube within 4 cm; buttons equal).
"""
import argparse
import os
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
import gymnasium  # noqa: E402
import numpy as np  # noqa: E402

import tsdl_torch as T  # noqa: E402
from tsdl_torch import manipulation as M  # noqa: E402
from tsdl_torch.jobs.datasets import agreement  # noqa: E402
from tsdl_torch.neighbors import NeighborSearch  # noqa: E402


def truth(env, X, Y):
    if env in M.PUZZLE_ENV_NAMES:
        return M.fewest_presses(env, X, Y).astype(float)
    return M.cube_travel(env, X, Y)


def passes(env, goal, X):
    """Rows of X that pass goal's success test."""
    if env in M.PUZZLE_ENV_NAMES:
        return (M.button_states(env, X) == M.button_states(env, goal[None])).all(1)
    P, Q = M.cube_positions(env, X), M.cube_positions(env, goal[None])
    return (np.linalg.norm(P - Q, axis=-1) <= 0.04).all(1)


def goals_of(env_name, tasks):
    env = gymnasium.make(env_name)
    out = []
    for t in tasks:
        _, info = env.reset(options=dict(task_info=t))
        out.append(np.asarray(info["goal"], float))
    env.close()
    return np.stack(out)


def scale_of(tr, kind):
    std = tr.observations.std(0)
    std = np.where(std > 0, std, 1.0)
    if kind == "std":
        return std
    if kind == "raw":
        return np.ones_like(std)
    if kind.startswith("cap"):  # transition units, no feature above R times its std's weight
        change = np.abs(tr.next_observations - tr.observations).mean(0)
        return np.maximum(change, std / float(kind[3:]))
    if kind == "geo":  # halfway (geometrically) between std and transition units
        change = np.abs(tr.next_observations - tr.observations).mean(0)
        return np.sqrt(std * np.where(change > 0, change, std))
    change = np.abs(tr.next_observations - tr.observations).mean(0)
    return np.where(change > 0, change, std)


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--env", default="cube-single-v0")
    p.add_argument("--data", required=True)
    p.add_argument("--scales", nargs="+", default=["std", "transitions"])
    p.add_argument("--neighbors", type=int, default=8)
    p.add_argument("--eps", type=float, default=0.5, help="epsilon in median steps")
    p.add_argument("--reweigh", default=None,
                   help="re-weigh the epsilon / k-nearest edges proportionally in these units")
    p.add_argument("--caps", type=float, nargs="+", default=[0],
                   help="drop epsilon/k-nearest edges longer than this many median steps (0: keep)")
    a = p.parse_args()
    path = Path(a.data)
    tr = T.Transitions.from_ogbench(path)
    val = T.Transitions.from_ogbench(path.with_name(path.stem + "-val.npz"))
    rng = np.random.default_rng(1)
    X = tr.observations[rng.choice(len(tr), 20, replace=False)]
    sets = {"dataset": (X, tr.observations[rng.choice(len(tr), 1000, replace=False)]),
            "val": (X, val.observations[rng.choice(len(val), 1000, replace=False)])}
    true = {k: truth(a.env, *v) for k, v in sets.items()}
    G = goals_of(a.env, M.validation_tasks(a.env, 20, seed=0))
    ok_any = np.array([passes(a.env, g, tr.observations).sum() for g in G])
    print(f"{path.name}: {len(tr)} x {tr.state_dim}; dataset states passing each goal: "
          f"median {np.median(ok_any):.0f}, min {ok_any.min()}")
    for kind in a.scales:
        s = scale_of(tr, kind)
        z, zn = tr.observations / s, tr.next_observations / s
        step = np.median(np.linalg.norm(zn - z, axis=1))
        t0 = time.perf_counter()
        ts = T.Transitions(z, tr.actions, tr.rewards, zn, tr.terminated, tr.truncated,
                           episodes=tr.episodes)
        g0 = T.TSDLGraph.build(ts, a.eps * step, n_neighbors=a.neighbors or None)
        build = time.perf_counter() - t0
        if a.reweigh:
            g0 = reweighed(g0, s, scale_of(tr, a.reweigh))
        for cap in a.caps:
            g = g0 if not cap else capped(g0, cap * step)
            gd = T.GraphDistance(g)
            report(a, kind, cap, step, g, gd, build, sets, true, s, tr, G)


def reweighed(g, s, s2):
    """The graph (built on states / s) with its epsilon / k-nearest edges weighed
    proportionally in the units s2: d(u, v) / (the longest transition leaving u), there."""
    import scipy.sparse as sp
    A = g.adjacency_.tocoo()
    X = g.states_ * s / s2
    trans = set(zip(g.sample_nodes_.tolist(), g.next_nodes_.tolist()))
    is_t = np.array([(u, v) in trans for u, v in zip(A.row.tolist(), A.col.tolist())])
    longest = np.zeros(g.n_nodes)
    step = np.linalg.norm(X[g.sample_nodes_] - X[g.next_nodes_], axis=1)
    np.maximum.at(longest, g.sample_nodes_, step)
    w = np.where(is_t, A.data, np.linalg.norm(X[A.row] - X[A.col], axis=1)
                 / np.maximum(longest[A.row], 1e-12))
    B = sp.csr_matrix((w, (A.row, A.col)), shape=A.shape)
    return T.TSDLGraph(g.states_, B, g.scale_, g.sample_nodes_, g.next_nodes_, g.observed_states_,
                       g.observed_nodes_, dict(g.params))


def capped(g, length):
    """The graph without the epsilon / k-nearest edges longer than ``length`` (in its units)."""
    import scipy.sparse as sp
    A = g.adjacency_.tocoo()
    lengths = np.linalg.norm(g.states_[A.row] - g.states_[A.col], axis=1)
    trans = set(zip(g.sample_nodes_.tolist(), g.next_nodes_.tolist()))
    keep = (lengths <= length) | np.array([(u, v) in trans for u, v in zip(A.row.tolist(), A.col.tolist())])
    B = sp.csr_matrix((A.data[keep], (A.row[keep], A.col[keep])), shape=A.shape)
    return T.TSDLGraph(g.states_, B, g.scale_, g.sample_nodes_, g.next_nodes_, g.observed_states_,
                       g.observed_nodes_, dict(g.params))


def report(a, kind, cap, step, g, gd, build, sets, true, s, tr, G):
        """One line: the graph against the truth and the goals' landmarks."""
        z = tr.observations / s
        cells = []
        for name, (A, B) in sets.items():
            r = agreement(gd.pairwise(A / s, B / s), true[name])
            cells.append(f"{name} {r['spearman']:.3f} unr {r['unreachable']:.3f}")
        search = NeighborSearch(z)
        _, idx = search.query(G / s, k=64)
        p5 = [passes(a.env, g_, tr.observations[i[:5]]).sum() for g_, i in zip(G, idx)]
        p64 = [passes(a.env, g_, tr.observations[i]).sum() for g_, i in zip(G, idx)]
        print(f"{kind:>12} cap {cap:g}: step {step:.3g}, edges/node {g.n_edges / g.n_nodes:.1f}, "
              f"build {build:.0f} s; {'; '.join(cells)}; landmarks passing of 5: "
              f"{' '.join(map(str, p5))} (median {np.median(p5):.0f}); of 64: median "
              f"{np.median(p64):.0f}, zero on {sum(x == 0 for x in p64)}/20", flush=True)


if __name__ == "__main__":
    main()
