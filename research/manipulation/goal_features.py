"""Screen (issue 33, item 5): GoalReacher on the exact graph with a goal's landmarks found over
the objects' features alone (the arm's 19 left out), against the graph's own landmarks.

    python research/manipulation/goal_features.py --config configs/scene_play.yaml [n_tasks]

The run folder's graph and dataset; ``n_tasks`` validation tasks (the family's, seed 0), one
episode each, with the library's default GoalReacher. Only the goal's landmarks change: the
graph's exact search is wrapped so that its index and its queries zero the arm's features.
"""
import json
import sys
import time

import numpy as np

import tsdl_torch as T
from tsdl_torch.config import load_config
from tsdl_torch.jobs.config import DatasetJobConfig
from tsdl_torch.jobs.datasets import family, make_dataset, run_folder
from tsdl_torch.neighbors import NeighborSearch

ARM = 19  # the arm's features at the observation's start (manipulation.py)


class ObjectsOnly:
    """A neighbour search over the scaled nodes whose arm features are zeroed, queries too."""

    def __init__(self, points):
        self.inner = NeighborSearch(self._drop(points), exact=True)

    @staticmethod
    def _drop(X):
        X = np.array(X, np.float64, copy=True)
        X[:, :ARM] = 0.0
        return X

    def query(self, X, k):
        return self.inner.query(self._drop(X), k)


def main(argv):
    i = argv.index("--config")
    n = int(argv[i + 2]) if len(argv) > i + 2 and "=" not in argv[i + 2] else 50
    rest = [a for a in argv[:i] + argv[i + 2:] if "=" in a]
    cfg = load_config(DatasetJobConfig, argv[i + 1], rest)
    tr = T.Transitions.from_ogbench(make_dataset(cfg, False))
    gd = T.load(run_folder(cfg) / "graph.pt")
    tasks = family(cfg).validation_tasks(cfg.env, n, 0)
    for kind in ("objects", "graph"):
        if kind == "objects":
            gd._search = ObjectsOnly(gd.graph.states_ / gd.graph.scale_)
        else:
            gd._search = None
        t0 = time.perf_counter()
        res = T.evaluate_goals(T.GoalReacher(gd, tr), cfg.env, 1, tasks=tasks)
        print(json.dumps(dict(landmarks=kind, validation=res["success"], bands=res.get("bands"),
                              seconds=round(time.perf_counter() - t0))), flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
