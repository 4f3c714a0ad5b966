"""Benchmark: GoalReacher's rules against each other on OGBench's PointMaze tasks.

    python bench/goal_variants.py --config configs/pointmaze_medium_navigate.yaml
        [--distance exact] [--episodes 10] [--variants successor:16:1 progress:64:1 ...]

Each variant is ``rule:k:horizon[:k_max[:near_goal[:escape_radius[:min_move]]]]``
(GoalReacher's parameters: widen the candidates up to ``k_max`` where none promises progress;
within ``near_goal`` of the goal score by the successor alone, default ``horizon - 1``; escape
a trap along the data's episodes within ``escape_radius``, default off; where none promises
progress, the nearest samples that move at least ``min_move`` over the horizon join the
candidates, default off). An empty field keeps its default: ``successor:16:50:16:0::1.0``
sets k_max, near_goal and min_move. The distance is the one
``python -m train.mazes`` saved for the config (``exact``: graph.pt, ``neural``: model.pt;
``l2``: plain L2). For each variant: the success over the five tasks (``--episodes`` a task,
the same episodes for every variant), each task's, the mean steps to success, and the
milliseconds a step.

The override ``waypoints=N`` chains the neural or L2 distance through N waypoints drawn from
the dataset (``tsdl_torch.WaypointDistance``, ``waypoint_k`` hops a state), as the goal job
does with it.

``--walk STEP`` (the teleport maze): drop the transitions that move farther than STEP (the
teleports' random jumps) and act on the exact graph rebuilt without them, so that the policy
walks instead of betting on where a teleporter throws it.
"""
import argparse
import time

import tsdl_torch as T
from tsdl_torch.config import load_config
from tsdl_torch.jobs.config import GoalJobConfig
from tsdl_torch.jobs.goals import policies
from tsdl_torch.jobs.mazes import dataset_files


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--config", required=True, help="a PointMaze config (train.mazes ran on it)")
    p.add_argument("--distance", default="exact", choices=("exact", "neural", "l2"))
    p.add_argument("--episodes", type=int, default=10, help="episodes per task")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--variants", nargs="+", default=[
        "successor:16:1", "progress:16:1", "successor:64:1", "progress:64:1",
        "successor:16:5", "progress:64:5"], help="rule:k:horizon")
    p.add_argument("--walk", type=float, metavar="STEP",
                   help="drop transitions longer than STEP and rebuild the exact graph")
    p.add_argument("overrides", nargs="*", metavar="key=value", help="config overrides")
    a = p.parse_args()
    # argparse hands overrides written after --variants to --variants: give them back
    a.overrides += [v for v in a.variants if "=" in v]
    a.variants = [v for v in a.variants if "=" not in v]
    cfg = load_config(GoalJobConfig, a.config, a.overrides)
    T.set_threads(cfg.threads)
    _, train, _, _ = dataset_files(cfg)
    tr = T.Transitions.from_ogbench(train)
    from pathlib import Path
    from tsdl_torch import mazes
    run = Path(cfg.run_root) / (cfg.run_name or
                                f"{mazes.dataset_name(cfg.env, cfg.dataset_type)}__mazes__"
                                f"{cfg.seed}")
    cfg.distances = [a.distance]
    if a.walk is not None:
        import numpy as np
        from tsdl_torch.jobs.mazes import neighbourhood
        step = np.abs(tr.next_observations - tr.observations).max(1)
        print(f"--walk {a.walk}: dropped {int((step > a.walk).sum())} of {len(tr)} transitions")
        tr = tr.subset(step <= a.walk)
        eps, k = neighbourhood(cfg)
        base = T.GoalReacher(T.GraphDistance(T.TSDLGraph.build(tr, eps, n_neighbors=k)), tr,
                             goal_check=mazes.goal_check(cfg.env))
        a.distance = f"exact, walking (steps <= {a.walk})"
    else:
        base = policies(cfg, tr, run)[a.distance]
    way = (f", chained through {len(base.distance.waypoints_)} waypoints"
           if isinstance(base.distance, T.WaypointDistance) else "")
    print(f"{train.name}, {a.distance} distance{way}, {a.episodes} episodes a task")
    print(f"{'rule':>10} {'k':>4} {'horizon':>7} {'k_max':>6} {'near':>5} {'escape':>6} "
          f"{'move':>5} {'success':>8}   "
          f"tasks 1-5            {'steps':>6} {'ms/step':>8}")
    for v in a.variants:
        rule, k, horizon, *more = v.split(":")
        more = [None if m == "" else m for m in more] + [None] * 4
        policy = T.GoalReacher(base.distance, tr, k=int(k), rule=rule, horizon=int(horizon),
                               k_max=None if more[0] is None else int(more[0]),
                               near_goal=None if more[1] is None else float(more[1]),
                               escape_radius=None if more[2] is None else float(more[2]),
                               min_move=None if more[3] is None else float(more[3]),
                               goal_check=base.goal_check)
        t0 = time.perf_counter()
        r = T.evaluate_goals(policy, cfg.env, a.episodes, a.seed)
        tasks = " ".join(f"{r[f'task{i}']:.2f}" for i in range(1, 6))
        escape = f"{policy.escape_radius:g}" if policy.escape_radius else "-"
        print(f"{rule:>10} {k:>4} {horizon:>7} {policy.k_max:>6} {policy.near_goal:>5g} "
              f"{escape:>6} {policy.min_move or 0:>5g} "
              f"{r['success']:>8.3f}   {tasks}   "
              f"{r['steps_to_success']:>6.0f} {1000 * r['seconds_per_step']:>8.2f}"
              f"   ({time.perf_counter() - t0:.0f} s)", flush=True)


if __name__ == "__main__":
    main()
