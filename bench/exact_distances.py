"""Benchmark: exact TSDL neighbour tables vs the all-pairs reference (Acrobot, 100 episodes).

    python bench/exact_distances.py [--episodes 100] [--k 5] [--ref-sources 200]

Prints states, edges, seconds for the (N, n_actions, k) tables (bounded search), seconds for the
all-pairs reference (scipy's full Dijkstra, timed on a random sample of sources and scaled to all
N, as it says), their ratio, whether the neighbour sets agree on every sampled source, peak memory,
and seconds per 500-step test episode of the greedy policy.
"""
import argparse
import resource
import time
import warnings

import numpy as np
from scipy.sparse.csgraph import dijkstra

import tsdl_torch as T


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--env", default="acrobot")
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--epsilon", type=float, default=0.13)
    p.add_argument("--k", type=int, default=5)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--ref-sources", type=int, default=200)
    p.add_argument("--test-episodes", type=int, default=5)
    a = p.parse_args()
    warnings.simplefilter("ignore", RuntimeWarning)
    env_id = T.envs.DOMAINS.get(a.env, a.env)

    t = time.perf_counter()  # compile the kernel once (numba caches it on disk afterwards)
    tiny = T.collect(env_id, 1, 0)
    T.DkNN(T.GraphDistance(T.TSDLGraph.build(tiny, a.epsilon)), tiny, k=a.k).fit()
    compile_s = time.perf_counter() - t

    tr = T.collect(env_id, a.episodes, a.seed)
    t = time.perf_counter()
    g = T.TSDLGraph.build(tr, a.epsilon)
    graph_s = time.perf_counter() - t
    model = T.DkNN(T.GraphDistance(g), tr, k=a.k)
    t = time.perf_counter()
    model.fit()
    fit_s = time.perf_counter() - t
    tables_s = model.timings_["tables"]

    # All-pairs reference on a sample of sources: full Dijkstra rows, then the k nearest samples
    # of each action sorted by (distance, node, sample), as the kernel breaks ties.
    rng = np.random.default_rng(a.seed)
    rows = rng.choice(len(model.states_), size=min(a.ref_sources, len(model.states_)), replace=False)
    src_nodes = g.node_of(model.states_[rows])
    t = time.perf_counter()
    D = dijkstra(g.adjacency_, directed=True, indices=src_nodes)
    ref = []
    for r in range(len(rows)):
        per_action = []
        for act in range(tr.n_actions):
            samples = np.flatnonzero(tr.actions == act)
            nodes = g.sample_nodes_[samples]
            d = D[r, nodes]
            o = np.lexsort((samples, nodes, d))[:a.k]
            per_action.append((d[o], samples[o]))
        ref.append(per_action)
    ref_s = (time.perf_counter() - t) / len(rows) * len(model.states_)
    agree = compared = 0
    for r, row in enumerate(rows):
        for act in range(tr.n_actions):
            d_ref, i_ref = ref[r][act]
            fin = np.isfinite(d_ref)
            if not fin.any():
                continue  # a dead end: the model answers it through the landmark extension
            compared += 1
            same = (np.array_equal(model.neighbors_[row, act][:fin.sum()], i_ref[fin])
                    and np.array_equal(model.neighbor_dist_[row, act][:fin.sum()], d_ref[fin]))
            agree += same
    peak_gb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20

    res = T.evaluate(model, env_id, a.test_episodes, seed=10_000)
    print(f"domain                 {env_id}, {a.episodes} random episodes, epsilon {a.epsilon}, k {a.k}")
    print(f"states                 {g.n_nodes}")
    print(f"edges                  {g.n_edges}")
    print(f"kernel compile (once)  {compile_s:.2f} s")
    print(f"graph build            {graph_s:.2f} s")
    print(f"tables (bounded)       {tables_s:.2f} s   ({tr.n_actions} actions x k={a.k}, "
          f"{len(model.states_)} states)")
    print(f"DkNN fit (tables + VI) {fit_s:.2f} s   ({model.n_iter_} sweeps, residual "
          f"{model.residuals_[-1]:.1e})")
    print(f"all-pairs reference    {ref_s:.1f} s   (scipy dijkstra timed on {len(rows)} sampled "
          f"sources, scaled to {len(model.states_)})")
    print(f"speed-up               {ref_s / tables_s:.0f} x")
    print(f"identical neighbours   {agree} / {compared} sampled (source, action) pairs")
    print(f"peak memory            {peak_gb:.2f} GB (max RSS of this process)")
    print(f"test episodes          {a.test_episodes}: mean return {res['mean']:.1f}, "
          f"{res['seconds_per_episode']:.3f} s per episode of {np.mean(res['steps']):.0f} steps, "
          f"{500 * res['seconds_per_step']:.3f} s per 500 steps")
    print("thesis (Table 6.1)     4074.53 s to learn the distance, 36.70 s per test episode")


if __name__ == "__main__":
    main()
