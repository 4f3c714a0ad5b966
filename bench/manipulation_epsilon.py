"""Benchmark: the graph settings of a manipulation dataset against the truth
(``manipulation.EPSILON``, ``N_NEIGHBORS``, ``STANDARDIZE``).

    python bench/manipulation_epsilon.py --env cube-single-v0
        --data data/cube-single-play-v0-100x1001.npz
        [--epsilons 0.25 0.5 1 2] [--neighbors 0 8 16] [--units std|raw|transitions]
        [--sources 20] [--targets 1000]

For each epsilon (in the graph's units: ``--units std``, standardised, the default; ``raw``;
``transitions``, each feature's mean change per transition) and each ``n_neighbors``
(0: the epsilon-ball alone) on a dataset of ``manipulation.make_dataset``: the graph's edges per
node, its build seconds, the process's peak memory, the share of states whose ball the
neighbour search's cap may have cut (``graph.neighbors_``), the search seconds, and the exact
distance's agreement with the truth (``manipulation.cube_travel`` for the cubes, the sum of
each cube's travel in metres; ``fewest_presses`` for the puzzles) on two pair sets:

* ``dataset``: ``--sources`` x ``--targets`` observations of the training file;
* ``val``: sources from the training file, targets from its validation file (``-val.npz``:
  states the graph has not seen, reached through the landmark extension).

Agreement is ``jobs.datasets.agreement``'s: Spearman over the pairs finite in the truth, the
fitted scale (steps per metre, or per press), the median relative error after it, and the share
of truly reachable pairs the graph calls unreachable. On the puzzles a press changes the truth
by 1, and pairs 0 presses apart (the same buttons) are left out by ``agreement``.
"""
import argparse
import os
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

import tsdl_torch as T  # noqa: E402
from tsdl_torch import manipulation  # noqa: E402
from maze_epsilon import sweep  # noqa: E402  (bench/ is the script's folder)


def truth(env, X, Y):
    if env in manipulation.PUZZLE_ENV_NAMES:
        return manipulation.fewest_presses(env, X, Y).astype(float)
    return manipulation.cube_travel(env, X, Y)


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--env", default="cube-single-v0", choices=manipulation.ENV_NAMES)
    p.add_argument("--data", required=True, help="the training .npz (its -val.npz beside it)")
    p.add_argument("--epsilons", type=float, nargs="+", default=[0.25, 0.5, 1.0, 2.0])
    p.add_argument("--neighbors", type=int, nargs="+", default=[0, 8, 16],
                   help="n_neighbors of the graph (0: none, the epsilon-ball alone)")
    p.add_argument("--units", default="std", choices=("std", "raw", "transitions"),
                   help="the graph's feature units (TSDLGraph.build's standardize)")
    p.add_argument("--raw", action="store_true", help="the same as --units raw")
    p.add_argument("--sources", type=int, default=20)
    p.add_argument("--targets", type=int, default=1000)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--threads", type=int, default=1)
    a = p.parse_args()
    T.set_threads(a.threads)
    standardize = {"std": True, "raw": False}.get("raw" if a.raw else a.units, a.units)
    path = Path(a.data)
    tr = T.Transitions.from_ogbench(path)
    val = T.Transitions.from_ogbench(path.with_name(path.stem + "-val.npz"))
    rng = np.random.default_rng(a.seed)
    X = tr.observations[rng.choice(len(tr), a.sources, replace=False)]
    sets = {"dataset": (X, tr.observations[rng.choice(len(tr), a.targets, replace=False)]),
            "val": (X, val.observations[rng.choice(len(val), a.targets, replace=False)])}
    true = {k: truth(a.env, *v) for k, v in sets.items()}
    print(f"{path.name}: {len(tr)} transitions, {tr.state_dim} dims; {a.sources} x {a.targets} "
          f"pairs a set; standardize={standardize!r}; {a.threads} thread(s)")
    sweep(tr, a.epsilons, a.neighbors, sets, true, capped=True, standardize=standardize)


if __name__ == "__main__":
    main()
