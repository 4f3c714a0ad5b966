"""Screen (issue 33, item 5) for scene: which feature scale makes a goal's nearest dataset
states pass its success test.

    python research/manipulation/scene_scales.py data/scene-play-v0.npz

For 20 validation goals (chosen on) and the five evaluation goals (reported), the number of
the 5 nearest dataset states (brute force, of 200,000 drawn) that pass the goal's test under
each feature scale: the std (the graph's standardize=True, scene's setting now), the
mean absolute change per transition (standardize="transitions", puzzle's), and the std over
the objects' features alone (the arm's left out).
"""
import json
import sys

import numpy as np

from tsdl_torch import Transitions
from tsdl_torch import manipulation as M
from tsdl_torch.graph import feature_scale
from tsdl_torch.jobs.families import _goal_observations

ENV = "scene-v0"


def nearest(X, goals, k):
    """The k nearest rows of X to each goal (squared L2, exact)."""
    d = (X ** 2).sum(1)[:, None] - 2 * X @ goals.T + (goals ** 2).sum(1)[None]
    return np.argpartition(d, k - 1, axis=0)[:k].T


def main(path):
    tr = Transitions.from_ogbench(path)
    rng = np.random.default_rng(1)
    obs = tr.observations[rng.choice(len(tr), 200_000, replace=False)]
    tasks = M.task_infos(ENV)
    val = M.validation_tasks(ENV, 20, seed=1)
    goals = _goal_observations(ENV, tasks + val, 1)
    out = {}
    for kind in ("std", "transitions", "objects"):
        # objects: the std, with the arm's 19 features left out (the success test reads none)
        s = feature_scale(tr, "std" if kind == "objects" else kind)
        if kind == "objects":
            s = s.copy()
            s[:19] = np.inf
        idx = nearest(obs / s, goals / s, 5)
        c = [int(M.success(ENV, obs[i], g).sum()) for g, i in zip(goals, idx)]
        out[str(kind)] = dict(tasks=c[:5], validation_median=float(np.median(c[5:])),
                              validation_none=float(np.mean(np.array(c[5:]) == 0)))
        print(kind, json.dumps(out[str(kind)]), flush=True)


if __name__ == "__main__":
    main(sys.argv[1])
