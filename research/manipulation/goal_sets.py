"""Screen (issue 33): on cube-single, is it the goal's landmarks or the distance itself that
fails? Compare GoalReacher with its landmarks (the goal's ``k_landmark`` nearest graph nodes,
the library's way) against an oracle goal: the distance to the *set* of graph nodes that pass
the environment's own success test for the goal (the cube within 4 cm, any arm pose), by one
reverse Dijkstra from all of them.

    python research/manipulation/goal_sets.py --data data/cube-single-play-v0-100x1001.npz \
        --graph "runs/cube-single-play-v0-100x1001__dataset__0__dataset_type=play,env=cube-single-v0/graph.pt" \
        --tasks 20

The oracle reads the success test, which no agent of OGBench's protocol is given: it bounds
what better landmarks could give, on the family's validation tasks (never the evaluation
tasks). If the oracle also fails, the distance is what fails.
"""
import argparse
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
import gymnasium  # noqa: E402
import numpy as np  # noqa: E402
import ogbench  # noqa: E402,F401  (registers the environments)

import tsdl_torch as T  # noqa: E402
from tsdl_torch import manipulation as M  # noqa: E402
from tsdl_torch._search import multi_source_rows  # noqa: E402
from tsdl_torch.goals import GoalReacher  # noqa: E402


class GoalSetSources:
    """Stands in for ``distance.sources(states)``: ``to(goal)`` gives each state's graph
    distance to the nearest node that passes the goal's success test: one search of the
    reversed graph from all of them (the landmark extension's kernel, with the passing nodes
    as one start set at offset 0)."""

    def __init__(self, env_name, distance, states, unscale=1.0):
        self.env_name, self.distance, self.unscale = env_name, distance, unscale
        nodes = distance.graph.node_of(states)
        if (nodes < 0).any():
            raise SystemExit("the policy's states must all be graph nodes")
        self.cols, self.inv = np.unique(nodes, return_inverse=True)
        self.passing = []

    def to(self, Y):
        g = self.distance.graph
        ok = np.flatnonzero(M.success(self.env_name, g.states_ * self.unscale,
                                      Y[0] * self.unscale)).astype(np.int64)
        self.passing.append(len(ok))
        row = multi_source_rows(*self.distance._csr_reversed(), np.array([0, len(ok)]), ok,
                                np.zeros(len(ok)), self.cols, 1)[0]
        return row[self.inv.reshape(-1)][:, None]


def rollout(policy, env, env_name, task, seed):
    ob, info = env.reset(seed=seed, options=dict(task_info=task))
    goal = np.asarray(info["goal"], float)
    policy.reset()
    travel = [M.cube_travel(env_name, ob[None], goal[None])[0, 0]]
    ok = False
    for _ in range(env.spec.max_episode_steps):
        ob, _, term, trunc, info = env.step(policy.act(ob, goal))
        travel.append(M.cube_travel(env_name, ob[None], goal[None])[0, 0])
        if info.get("success"):
            ok = True
            break
        if term or trunc:
            break
    return dict(success=ok, start=travel[0], best=min(travel), end=travel[-1],
                steps=len(travel) - 1)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--env", default="cube-single-v0")
    ap.add_argument("--data", required=True)
    ap.add_argument("--graph", required=True)
    ap.add_argument("--tasks", type=int, default=20)
    ap.add_argument("--variants", nargs="+", default=["landmarks", "set"])
    a = ap.parse_args()
    tr = T.Transitions.from_ogbench(a.data)
    dist = T.load(a.graph)
    tasks = M.validation_tasks(a.env, a.tasks, 0)
    env = gymnasium.make(a.env)
    for v in a.variants:
        pol = GoalReacher(dist, tr)
        if v == "set":
            pol._sources = GoalSetSources(a.env, dist, pol.states_)
        t0 = time.perf_counter()
        recs = [rollout(pol, env, a.env, t, seed=i) for i, t in enumerate(tasks)]
        secs = time.perf_counter() - t0
        extra = ""
        if v == "set":
            extra = f", passing nodes a goal (median) {np.median(pol._sources.passing):.0f}"
        print(f"{v}: success {np.mean([r['success'] for r in recs]):.2f}, cube travel (m) "
              + ", ".join(f"{k} {np.mean([r[k] for r in recs]):.3f}"
                          for k in ("start", "best", "end"))
              + f", steps {np.mean([r['steps'] for r in recs]):.0f}{extra}; {secs:.0f} s",
              flush=True)


if __name__ == "__main__":
    main()
