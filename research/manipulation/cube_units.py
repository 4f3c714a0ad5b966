"""Screen (issue 33): a cube-single graph whose edges cannot move the cube for free.

The standardised graph's k-nearest edges join states whose cubes lie centimetres apart as
cheaply as an arm step, so its distance never asks for a grasp (goal_sets.py: even toward
the oracle's goal set the cube never moves). Transition units make a cube's move dear, but
they make its orientation dear too (yaw is uniform in the data, 0 in every goal), and the
graph splits. Here: transition units for the arm and the cube's position, the std for the
cube's quaternion and yaw, and an epsilon-ball alone.

    python research/manipulation/cube_units.py --data data/cube-single-play-v0-100x1001.npz --epsilons 25 50

Per epsilon: edges a node, the share of unreachable pairs and Spearman against the cube's
travel (20 dataset sources x 1,000 dataset targets), and GoalReacher's success on the
family's validation tasks toward the goal's landmarks and toward the oracle goal set.
"""
import argparse
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
import gymnasium  # noqa: E402
import numpy as np  # noqa: E402
import ogbench  # noqa: E402,F401
from scipy.stats import spearmanr  # noqa: E402

import tsdl_torch as T  # noqa: E402
from tsdl_torch import manipulation as M  # noqa: E402
from tsdl_torch.goals import GoalReacher  # noqa: E402
from tsdl_torch.graph import feature_scale  # noqa: E402

from goal_sets import GoalSetSources, rollout  # noqa: E402


def units(tr, orientation):
    """Transition units, with the cube's quaternion and yaw (features 22-27) in ``orientation``
    units ("std" or "transitions")."""
    s = feature_scale(tr, "transitions")
    if orientation == "std":
        s[22:28] = feature_scale(tr, "std")[22:28]
    return s


class Scaled:
    """A policy on scaled states, acting on raw ones."""

    def __init__(self, policy, s):
        self.policy, self.s = policy, s

    def reset(self):
        self.policy.reset()

    def act(self, ob, goal):
        return self.policy.act(ob / self.s, goal / self.s)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--env", default="cube-single-v0")
    ap.add_argument("--data", required=True)
    ap.add_argument("--epsilons", type=float, nargs="+", default=[25.0, 50.0])
    ap.add_argument("--orientation", default="std", choices=("std", "transitions"))
    ap.add_argument("--tasks", type=int, default=20)
    a = ap.parse_args()
    raw = T.Transitions.from_ogbench(a.data)
    s = units(raw, a.orientation)
    tr = T.Transitions(raw.observations / s, raw.actions, raw.rewards,
                       raw.next_observations / s, raw.terminated, raw.truncated,
                       episodes=raw.episodes)
    rng = np.random.default_rng(0)
    src = rng.choice(len(tr), 20, replace=False)
    dst = rng.choice(len(tr), 1000, replace=False)
    truth = M.cube_travel(a.env, raw.observations[src], raw.observations[dst])
    tasks = M.validation_tasks(a.env, a.tasks, 0)
    env = gymnasium.make(a.env)
    for eps in a.epsilons:
        t0 = time.perf_counter()
        g = T.TSDLGraph.build(tr, eps)
        dist = T.GraphDistance(g)
        D = dist.pairwise(tr.observations[src], tr.observations[dst])
        fin = np.isfinite(D)
        rho = spearmanr(D[fin], truth[fin]).statistic
        print(f"eps {eps:g}: {g.n_edges / g.n_nodes:.1f} edges a node, unreachable "
              f"{1 - fin.mean():.3f}, Spearman {rho:.3f}; {time.perf_counter() - t0:.0f} s",
              flush=True)
        for v in ("landmarks", "set"):
            pol = GoalReacher(dist, tr, scale=None)
            if v == "set":
                pol._sources = GoalSetSources(a.env, dist, pol.states_, unscale=s)
            recs = [rollout(Scaled(pol, s), env, a.env, t, seed=i) for i, t in enumerate(tasks)]
            print(f"  {v}: success {np.mean([r['success'] for r in recs]):.2f}, cube travel (m) "
                  + ", ".join(f"{k} {np.mean([r[k] for r in recs]):.3f}"
                              for k in ("start", "best", "end")), flush=True)


if __name__ == "__main__":
    main()
