"""Benchmark: the neighbourhoods of a PointMaze graph against the true steps
(``mazes.EPSILON``, ``mazes.N_NEIGHBORS``).

    python bench/maze_epsilon.py --env pointmaze-medium-v0 --type navigate
        [--epsilons 0.01 0.02 0.03] [--neighbors 0 8] [--sources 20] [--targets 1000]

For each epsilon (raw xy units) and each ``n_neighbors`` (0: the epsilon-ball alone) on the
1M-transition dataset of ``python -m train.mazes ... stages=[data]``: the graph's edges per
node, its build seconds and the process's peak
memory, the seconds of the searches, and the exact distance's agreement with
``mazes.shortest_steps`` on dataset pairs and on novel positions uniform over the free space
(Spearman, the fitted scale, the median relative error after it, the share of truly reachable
pairs the graph calls unreachable). The recommended epsilon keeps the dataset pairs' goals
(Spearman 0.98, error 0.10) with a graph under 8 GB built and searched in minutes.
"""
import argparse
import os
import resource
import time
from pathlib import Path

import numpy as np

import tsdl_torch as T
from tsdl_torch import mazes
from tsdl_torch.jobs.datasets import agreement


def sweep(tr, epsilons, neighbors, sets, truth, capped=False, **build):
    """Print a header and one row per (n_neighbors, epsilon), ascending (the peak memory
    printed is the process's so far): the graph's edges a node, build seconds, peak memory,
    (``capped``: the share of balls HNSW's cap may have cut), search seconds, and each pair
    set's agreement with ``truth`` (Spearman / scale / median relative error / unreachable).
    ``build``: more keywords of ``TSDLGraph.build``. bench/manipulation_epsilon.py uses it too."""
    print(f"{'epsilon':>8} {'k':>3} {'edges/node':>10} {'build s':>8} {'peak GB':>8} "
          + (f"{'capped':>7} " if capped else "") + f"{'search s':>9}  "
          + "  ".join(f"{k + ': spearman / scale / error / unreachable':>44}" for k in sets))
    for k, eps in sorted((k, e) for e in epsilons for k in neighbors):
        t0 = time.perf_counter()
        g = T.TSDLGraph.build(tr, eps, n_neighbors=k or None, **build)
        seconds = time.perf_counter() - t0
        gd = T.GraphDistance(g)
        cells, search = [], 0.0
        for name, (X, Y) in sets.items():
            t0 = time.perf_counter()
            D = gd.pairwise(X, Y)
            search += time.perf_counter() - t0
            r = agreement(D, truth[name])
            cells.append(f"{r['spearman']:.4f} / {r['scale']:.3g} / {r['median_rel_error']:.4f}"
                         f" / {r['unreachable']:.4f}")
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
        cap = f"{g.neighbors_['capped_share']:>7.4f} " if capped else ""
        print(f"{eps:>8} {k:>3} {g.n_edges / g.n_nodes:>10.1f} {seconds:>8.1f} {peak:>8.2f} "
              f"{cap}{search:>9.1f}  " + "  ".join(f"{c:>44}" for c in cells), flush=True)
        del g, gd


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--env", default="pointmaze-medium-v0", choices=mazes.ENV_NAMES)
    p.add_argument("--type", default="navigate", choices=mazes.DATASET_TYPES)
    p.add_argument("--epsilons", type=float, nargs="+", default=[0.01, 0.02, 0.03])
    p.add_argument("--neighbors", type=int, nargs="+", default=[0, 8],
                   help="n_neighbors of the graph (0: none, the epsilon-ball alone)")
    p.add_argument("--sources", type=int, default=20)
    p.add_argument("--targets", type=int, default=1000)
    p.add_argument("--data-dir", default=os.environ.get("TSDL_DATA_DIR", "data"))
    p.add_argument("--data", help="a Transitions .npz or OGBench .npz instead of the data folder")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--threads", type=int, default=2)
    a = p.parse_args()
    T.set_threads(a.threads)
    path = Path(a.data) if a.data else (Path(a.data_dir) /
                                        f"{mazes.dataset_name(a.env, a.type)}.npz")
    try:
        tr = T.Transitions.from_ogbench(path)
    except ValueError:  # a batch saved by Transitions.save
        tr = T.Transitions.load(path)
    rng = np.random.default_rng(a.seed)
    obs = tr.observations
    sets = {"dataset": (obs[rng.choice(len(obs), a.sources, replace=False)],
                        obs[rng.choice(len(obs), a.targets, replace=False)]),
            "novel": (mazes.sample_free(a.env, a.sources, rng),
                      mazes.sample_free(a.env, a.targets, rng))}
    truth = {k: mazes.shortest_steps(a.env, *v) for k, v in sets.items()}
    print(f"{path.name}: {len(tr)} transitions; {a.sources} x {a.targets} pairs a set, "
          f"{a.threads} threads")
    sweep(tr, a.epsilons, a.neighbors, sets, truth)


if __name__ == "__main__":
    main()
