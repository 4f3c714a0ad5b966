"""Screen (issue 33): why GoalReacher stalls on the manipulation sets, and whether following
a dataset path (rather than copying one sample's action a step) gets the agent to its goal.

    python research/manipulation/follow.py --config configs/puzzle_3x3_play.yaml --tasks 20

On the job's 1M graph (its run folder's graph.pt) and the family's validation tasks
(never the evaluation tasks), per variant: success, and per episode what the agent did to the
objects (puzzles: button presses made, the fewest presses left at the start, at best and at
the end; cubes: the cube's travel to its goal at the start, at best and at the end).

Variants:
  copy     GoalReacher(distance, transitions): the library's default
  follow   at every step without a path, the best candidate's episode up to its state nearest
           the goal is a path, followed as GoalReacher's escapes follow theirs (each step the
           candidate whose move lands nearest the path's state a few rows ahead)
  follow_k64  the same, the moves of the 64 nearest candidates tried
  replay   the same paths, each step copying the path's own action at the agent's place
  k=v,...  GoalReacher's own settings changed (follow=True: the library's path following)
"""
import argparse
import json
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
import gymnasium  # noqa: E402
import numpy as np  # noqa: E402

import tsdl_torch as T  # noqa: E402
from tsdl_torch import manipulation as M  # noqa: E402
from tsdl_torch.config import load_config  # noqa: E402
from tsdl_torch.goals import GoalReacher  # noqa: E402
from tsdl_torch.jobs.config import GoalJobConfig  # noqa: E402
from tsdl_torch.goals import evaluate_goals  # noqa: E402
from tsdl_torch.jobs.datasets import dataset_files, family, run_folder  # noqa: E402


class Follower(GoalReacher):
    """GoalReacher that always follows a dataset path to the best candidate's best state.
    ``follow_k``: the candidates whose moves are tried for the path's next state; ``replay``:
    copy the path's own action at the agent's place on it instead."""

    def __init__(self, *args, follow_k=16, replay=False, **kw):
        super().__init__(*args, **kw)
        self.follow_k, self.replay = follow_k, replay

    def _follow(self, i, zi, goal):
        if not self.replay and self.follow_k == self.k:
            return super()._follow(i, zi, goal)
        k = self.k
        self.k = self.follow_k
        try:
            j = super()._follow(i, zi, goal)
        finally:
            self.k = k
        if self.replay and j >= 0:
            return self._paths[i]["row"] if i in self._paths else j
        return j

    def choose(self, obs, goal):
        X = np.atleast_2d(np.asarray(obs, float))
        G = np.broadcast_to(self._check_goals(goal), X.shape)
        z = X / self.scale_
        out = np.empty(len(X), np.int64)
        for i in range(len(X)):
            g = G[i]
            if i in self._paths:
                j = self._follow(i, z[i], g)
                if j >= 0:
                    out[i] = j
                    continue
            d, _ = self._distances(g)
            k = self.k
            while True:
                cand = self._nearest(z[i:i + 1], min(k, self.tree_.n))[0]
                here = d[self._obs_row[cand]].min()
                _, score = self._distances(g)
                s = score[cand]
                c = int(cand[np.argmin(s)])
                if s.min() < here or k >= self.k_max:
                    break
                k *= 2
            rows = np.arange(c, min(c + self.horizon - 1, self._run_end[c]) + 1)
            end = int(rows[np.argmin(d[self._next_row[rows]])])
            out[i] = c
            if end - c > self._LEAD:
                self._paths[i] = dict(goal=g.tobytes(), row=c, end=end, left=2 * self.horizon)
                j = self._follow(i, z[i], g)
                if j >= 0:
                    out[i] = j
        return out


def objects(env_name, X, goal):
    """The objects' distance to the goal per row: fewest presses, or the cubes' travel."""
    if env_name in M.PUZZLE_ENV_NAMES:
        return M.fewest_presses(env_name, X, goal[None])[:, 0].astype(float)
    return M.cube_travel(env_name, X, goal[None])[:, 0]


def rollout(policy, env, env_name, task, seed):
    ob, info = env.reset(seed=seed, options=dict(task_info=task))
    goal = np.asarray(info["goal"], float)
    if hasattr(policy, "reset"):
        policy.reset()
    obs, ok = [ob], False
    for _ in range(env.unwrapped._max_episode_steps if hasattr(
            env.unwrapped, "_max_episode_steps") else env.spec.max_episode_steps):
        ob, _, term, trunc, info = env.step(policy.act(ob, goal))
        obs.append(ob)
        if info.get("success"):
            ok = True
            break
        if term or trunc:
            break
    X = np.asarray(obs, float)
    left = objects(env_name, X, goal)
    rec = dict(success=ok, steps=len(X) - 1, start=float(left[0]), best=float(left.min()),
               end=float(left[-1]))
    if env_name in M.PUZZLE_ENV_NAMES:
        b = M.button_states(env_name, X)
        rec["presses"] = int((b[1:] != b[:-1]).any(1).sum())
    return rec


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--config", required=True)
    ap.add_argument("--tasks", type=int, default=20)
    ap.add_argument("--variants", nargs="+", default=["copy", "follow"])
    ap.add_argument("--horizon", type=int, default=20)
    ap.add_argument("--out", default=None)
    a = ap.parse_args()
    cfg = load_config(GoalJobConfig, a.config)
    tr = T.Transitions.from_ogbench(dataset_files(cfg)[1])
    dist = T.load(run_folder(cfg) / "graph.pt")
    fam = family(cfg)
    tasks = fam.validation_tasks(cfg.env, a.tasks, 0)
    env = gymnasium.make(cfg.env)
    base = GoalReacher(dist, tr, horizon=a.horizon, goal_check=fam.goal_check(cfg.env))
    out = {}
    kinds = dict(follow={}, follow_k64=dict(follow_k=64), replay=dict(replay=True))
    for v in a.variants:
        if v == "copy":
            pol = base
        elif v in kinds:
            pol = Follower(dist, tr, horizon=a.horizon, goal_check=base.goal_check, **kinds[v])
            pol._sources, pol._goals = base._sources, base._goals
        else:  # GoalReacher's own settings: key=value,key=value (Python literals)
            import ast
            pol = base.variant(**{k: ast.literal_eval(x) for k, x in (
                kv.split("=") for kv in v.split(","))})
        t0 = time.perf_counter()
        if cfg.env not in M.ENV_NAMES:  # a maze: success per length band
            res = evaluate_goals(pol, cfg.env, 1, 0, tasks=tasks)
            out[v] = dict(success=res["success"], bands=res.get("bands"),
                          per_task=res["per_task"])
            print(f"{v}: success {res['success']:.2f} {res.get('bands')}; "
                  f"{time.perf_counter() - t0:.0f} s, {1000 * res['seconds_per_step']:.2f} ms "
                  "a step", flush=True)
            continue
        recs = [rollout(pol, env, cfg.env, t, seed=i) for i, t in enumerate(tasks)]
        secs = time.perf_counter() - t0
        out[v] = recs
        keys = [k for k in recs[0] if k != "success"]
        print(f"{v}: success {np.mean([r['success'] for r in recs]):.2f}, "
              + ", ".join(f"{k} {np.mean([r[k] for r in recs]):.2f}" for k in keys)
              + f"; {secs:.0f} s, {1000 * secs / sum(r['steps'] for r in recs):.1f} ms a step",
              flush=True)
    if a.out:
        with open(a.out, "w") as fh:
            json.dump(out, fh)


if __name__ == "__main__":
    main()
