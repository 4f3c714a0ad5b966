"""Benchmark: the seconds and peak memory of ``TSDLGraph.build`` with an environment's settings.

    /usr/bin/time -v python bench/graph_build.py --data data/cube-single-play-v0-100x1001.npz
        [--env cube-single-v0] [--copies 1] [--threads 1]

Builds ``TSDLGraph.build(batch, **manipulation.graph_settings(env))`` once and prints its
nodes, edges, seconds, ``graph.neighbors_`` and the process's peak memory (``ru_maxrss``; run
it under ``/usr/bin/time -v`` for the same figure from outside). ``--copies c`` stands in for a
larger dataset, for timing only: the transitions ``c`` times, each copy shifted by its own
Gaussian offset of 0.05 std per feature (the same for a transition's two ends, so each copy
holds two states per transition: the copies of 100k transitions make ``2 c x 100k`` nodes).
"""
import argparse
import os
import resource
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

import tsdl_torch as T  # noqa: E402
from tsdl_torch import manipulation  # noqa: E402


def copies(tr, c, seed=0):
    if c == 1:
        return tr
    std = np.concatenate([tr.observations, tr.next_observations]).std(0)
    rng = np.random.default_rng(seed)
    shifts = [rng.standard_normal(tr.observations.shape) * 0.05 * std for _ in range(c)]
    n = c * len(tr)
    return T.Transitions(np.concatenate([tr.observations + s for s in shifts]),
                         np.tile(tr.actions, (c, 1)), np.zeros(n),
                         np.concatenate([tr.next_observations + s for s in shifts]),
                         np.zeros(n, bool), np.zeros(n, bool))


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--data", required=True)
    p.add_argument("--env", default="cube-single-v0", choices=manipulation.ENV_NAMES)
    p.add_argument("--copies", type=int, default=1)
    p.add_argument("--threads", type=int, default=1)
    a = p.parse_args()
    T.set_threads(a.threads)
    tr = copies(T.Transitions.from_ogbench(a.data), a.copies)
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
    t0 = time.perf_counter()
    g = T.TSDLGraph.build(tr, **manipulation.graph_settings(a.env))
    seconds = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
    print(f"{len(tr)} transitions, {g.n_nodes} nodes, {g.n_edges / g.n_nodes:.1f} edges/node; "
          f"build {seconds:.1f} s on {a.threads} thread(s); peak memory {peak:.2f} GB "
          f"({before:.2f} GB with the data loaded); {g.neighbors_}")


if __name__ == "__main__":
    main()
