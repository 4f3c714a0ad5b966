"""Screen (issue 33): why GoalReacher stalls on the manipulation sets, and whether following
a dataset path (rather than copying one sample's action a step) gets the agent to its goal.

    python research/manipulation/follow.py --config configs/puzzle_3x3_play.yaml --tasks 20

On the job's 1M graph (its run folder's graph.pt) and the family's validation tasks
(never the evaluation tasks), per variant: success, and per episode what the agent did to the
objects (puzzles: button presses made, the fewest presses left at the start, at best and at
the end; cubes: the cube's travel to its goal at the start, at best and at the end).

Variants: ``copy`` (``follow=False``: version 4's policy, a copied action a step) or
GoalReacher's own settings, ``key=value,...`` (``follow=True``: the library's default since
version 5). The figures of docs/manipulation.md came from ``--variants copy follow=True``; the
prototype that preceded the library's ``follow`` (47 %) is gone with it. Mazes: use
bench/goal_variants.py.
"""
import argparse
import ast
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
from tsdl_torch.jobs.datasets import dataset_files, family, run_folder  # noqa: E402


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
    ap.add_argument("--variants", nargs="+", default=["copy", "follow=True"])
    ap.add_argument("--horizon", type=int, default=20)
    ap.add_argument("--out", default=None)
    a = ap.parse_args()
    cfg = load_config(GoalJobConfig, a.config)
    if cfg.env not in M.ENV_NAMES:
        raise SystemExit(f"{cfg.env} is a maze: bench/goal_variants.py screens those")
    tr = T.Transitions.from_ogbench(dataset_files(cfg)[1])
    dist = T.load(run_folder(cfg) / "graph.pt")
    fam = family(cfg)
    tasks = fam.validation_tasks(cfg.env, a.tasks, 0)
    env = gymnasium.make(cfg.env)
    base = GoalReacher(dist, tr, horizon=a.horizon, follow=False,
                       goal_check=fam.goal_check(cfg.env))
    out = {}
    for v in a.variants:
        pol = base if v == "copy" else base.variant(**{  # shares the prepared goals
            k: ast.literal_eval(x) for k, x in (kv.split("=") for kv in v.split(","))})
        t0 = time.perf_counter()
        recs = [rollout(pol, env, cfg.env, t, seed=i) for i, t in enumerate(tasks)]
        secs = time.perf_counter() - t0
        out[v] = recs
        del pol  # each variant holds its own search index (GBs at 1M)
        keys = [k for k in recs[0] if k not in ("success", "band")]
        bands = {}
        for t, r in zip(tasks, recs):
            bands.setdefault(t["band"], []).append(r["success"])
        print(f"{v}: success {np.mean([r['success'] for r in recs]):.2f}, "
              + ", ".join(f"{k} {np.mean([r[k] for r in recs]):.2f}" for k in keys)
              + f"; {secs:.0f} s, {1000 * secs / sum(r['steps'] for r in recs):.1f} ms a step"
              + " (" + ", ".join(f"{b}: {np.mean(v):.2f} of {len(v)}"
                                 for b, v in sorted(bands.items())) + ")", flush=True)
    if a.out:
        with open(a.out, "w") as fh:
            json.dump(out, fh)


if __name__ == "__main__":
    main()
