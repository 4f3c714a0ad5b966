"""Benchmark: the neighbour search of a high-dimensional graph, HNSW against exact neighbours,
and what the approximation does to the graph's distances.

    python bench/neighbors.py --data data/cube-single-play-v0-100x1001.npz
        [--env cube-single-v0] [--sizes 20000 50000 100000] [--sources 20] [--targets 1000]
        [--threads 1] [--seed 1] [--ef 32:40 64:40 128:80]

For each size (the dataset's first n transitions), on the standardised unique states and with
``manipulation.graph_settings(env)`` (epsilon, n_neighbors):

* the search alone (``NeighborSearch.self_join``): seconds of faiss's exact index (whole
  balls), of the exact index with HNSW's ball cap, and of HNSW; HNSW's recall of the exact k
  nearest, its recall of the exact ball pairs, and how often the cap binds (the share of
  states whose capped ball may hold more);
* the graph: ``TSDLGraph.build`` on the exact index and on HNSW at each ``--ef`` (seconds,
  edges per node), the edges HNSW's graph misses and adds, and the exact distance of each on
  the same dataset pairs (``--sources`` x ``--targets``): Spearman between HNSW's and the
  exact graph's, their mean and median relative difference on the pairs finite in both, the
  pairs finite in one graph only, and each one's Spearman against
  ``manipulation.cube_travel`` (cube environments) or ``fewest_presses`` (puzzles).

The process's peak memory (``ru_maxrss``) is printed at the end of each size. Nothing here is
asserted; the figures in docs/neighbors.md come from it.
"""
import argparse
import os
import resource
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
from scipy.stats import spearmanr  # noqa: E402

import tsdl_torch as T  # noqa: E402
from tsdl_torch import manipulation  # noqa: E402
from tsdl_torch.neighbors import NeighborSearch  # noqa: E402


def truth(env, X, Y):
    if env in manipulation.PUZZLE_ENV_NAMES:
        return manipulation.fewest_presses(env, X, Y)
    return manipulation.cube_travel(env, X, Y)


def spearman(a, b):
    fin = np.isfinite(a) & np.isfinite(b)
    return float(spearmanr(a[fin], b[fin]).statistic) if fin.sum() > 2 else float("nan")


def timed(f, *args, **kw):
    t0 = time.perf_counter()
    out = f(*args, **kw)
    return out, time.perf_counter() - t0


def search_figures(z, eps, k, cap, threads):
    exact = NeighborSearch(z, "flat", threads=threads)
    full, t_full = timed(exact.self_join, eps, k)
    capped, t_cap = timed(exact.self_join, eps, k, cap)
    hnsw, t_build = timed(NeighborSearch, z, "hnsw", threads=threads, ball_cap=cap)
    approx, t_h = timed(hnsw.self_join, eps, k)
    recall = np.mean([len(set(a) & set(b)) / len(a) for a, b in zip(full.knn, approx.knn)])

    def keys(p):
        return p[:, 0] * len(z) + p[:, 1]
    kf, kc, kh = keys(full.pairs), keys(capped.pairs), keys(approx.pairs)
    return dict(flat_s=t_full, flat_cap_s=t_cap, hnsw_s=t_build + t_h, knn_recall=recall,
                pairs=len(kf), cap_pair_recall=np.isin(kf, kc).mean() if len(kf) else 1.0,
                hnsw_pair_recall=np.isin(kf, kh).mean() if len(kf) else 1.0,
                capped_exact=capped.capped.mean(), capped_hnsw=approx.capped.mean())


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--data", required=True, help="an OGBench .npz of a manipulation dataset")
    p.add_argument("--env", default="cube-single-v0", choices=manipulation.ENV_NAMES)
    p.add_argument("--sizes", type=int, nargs="+", default=[20000, 50000, 100000])
    p.add_argument("--sources", type=int, default=20)
    p.add_argument("--targets", type=int, default=1000)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--ef", type=lambda v: tuple(int(x) for x in v.split(":")), nargs="+",
                   default=[(32, 40)], help="HNSW graphs to compare, efSearch:efConstruction")
    a = p.parse_args()
    T.set_threads(a.threads)
    full = T.Transitions.from_ogbench(a.data)
    settings = manipulation.graph_settings(a.env)
    eps, k = settings["epsilon"], settings["n_neighbors"]
    cap = max(NeighborSearch(np.zeros((1, 1))).ball_cap, k)
    print(f"{a.data}: {len(full)} transitions; {settings}; HNSW's balls: the {cap} nearest; "
          f"{a.threads} thread(s)")
    for n in a.sizes:
        tr = full.subset(np.arange(min(n, len(full))))
        states = np.unique(np.concatenate([tr.observations, tr.next_observations]), axis=0)
        std = states.std(axis=0)
        z = states / np.where(std > 0, std, 1.0)  # the graph's standardised units
        s = search_figures(z, eps, k, cap, a.threads)
        print(f"\n== {len(tr)} transitions, {len(z)} states, {z.shape[1]} dims ==")
        print(f"search: flat (whole balls) {s['flat_s']:.1f} s, flat capped "
              f"{s['flat_cap_s']:.1f} s, "
              f"HNSW (build + search) {s['hnsw_s']:.1f} s; HNSW recall of the {k} nearest "
              f"{s['knn_recall']:.4f}; ball pairs {s['pairs']}: kept by the cap "
              f"{s['cap_pair_recall']:.4f}, by HNSW {s['hnsw_pair_recall']:.4f}; cap binds at "
              f"{s['capped_exact']:.4f} of the states (exact), {s['capped_hnsw']:.4f} (HNSW)")
        rng = np.random.default_rng(a.seed)
        X = tr.observations[rng.choice(len(tr), a.sources, replace=False)]
        Y = tr.observations[rng.choice(len(tr), a.targets, replace=False)]
        true = truth(a.env, X, Y)
        D, G, rows = {}, {}, []
        variants = [("flat", dict(backend="flat"))] + [
            (f"hnsw ef {ef}/{efc}", dict(backend="hnsw", ef_search=ef, ef_construction=efc))
            for ef, efc in a.ef]
        for name, kw in variants:
            g, t = timed(T.TSDLGraph.build, tr, neighbors=dict(kw, threads=a.threads),
                         **settings)
            D[name], ts = timed(T.GraphDistance(g).pairwise, X, Y)
            rows.append(f"{name}: build {t:.1f} s, {g.n_edges / g.n_nodes:.1f} edges/node, "
                        f"capped {g.neighbors_['capped_share']:.4f}, search {ts:.1f} s, "
                        f"Spearman vs truth {spearman(D[name], true):.4f}, unreachable "
                        f"{np.mean(~np.isfinite(D[name])):.4f}")
            G[name] = g.adjacency_ != 0
        print("graph: " + "\n       ".join(rows))
        e = D["flat"]
        for name, _ in variants[1:]:
            h = D[name]
            shared = G["flat"].multiply(G[name]).nnz
            both = np.isfinite(e) & np.isfinite(h) & (e > 0)
            rel = np.abs(h[both] - e[both]) / e[both]
            print(f"{name} vs exact: edges missed {1 - shared / G['flat'].nnz:.4f}, added "
                  f"{1 - shared / G[name].nnz:.4f}; distances: Spearman {spearman(e, h):.4f}, "
                  f"relative difference mean {rel.mean():.4f} median {np.median(rel):.4f} "
                  f"(longer on {np.mean(h[both] > e[both] + 1e-9):.3f} of pairs, shorter on "
                  f"{np.mean(h[both] < e[both] - 1e-9):.3f}); finite in one only "
                  f"{np.mean(np.isfinite(e) != np.isfinite(h)):.4f}")
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
        print(f"peak memory so far {peak:.2f} GB", flush=True)


if __name__ == "__main__":
    main()
