"""Where the network's goal policy fails on one task, and what its escapes did (this stop's
traces behind GoalReacher's escape_radius; docs/design.md, "Escapes").

    python research/goals/traps.py configs/pointmaze_giant_navigate.yaml 5 \
        runs/pointmaze-giant-navigate-v0__mazes__0 [key=value ...]

Runs 6 episodes of the task (``episodes=N`` for more) with the config's network policy (the
goal job's: escapes within 1 unit and moving samples unless an override says otherwise), and prints each episode's end with the network's and the exact
graph's distance to the goal there, the positions every 50 steps of the failed ones, and each
escape search: where it ran and the path it chose (its rows and the state it leads to), or
None. Frozen: it runs against commit 1c2f4b2 (``git worktree add /tmp/old 1c2f4b2``), whose
GoalReacher still had the escapes; the validation tasks of issue 31 showed that they did not
pay, and they went (docs/design.md, "One goal policy, chosen on validation tasks").
"""
import sys, numpy as np
from pathlib import Path
import tsdl_torch as T
from tsdl_torch.config import load_config
from tsdl_torch.jobs.config import GoalJobConfig
from tsdl_torch.jobs.goals import policies
from tsdl_torch.jobs.datasets import dataset_files
from tsdl_torch.goals import evaluate_goals, GoalReacher

extra = [a for a in sys.argv[4:] if not a.startswith("episodes=")]
episodes = int(next((a.split("=")[1] for a in sys.argv[4:] if a.startswith("episodes=")), 6))
cfg = load_config(GoalJobConfig, sys.argv[1], ["threads=1"] + extra)
task = int(sys.argv[2]); run = Path(sys.argv[3])
T.set_threads(1)
_, train, _, _ = dataset_files(cfg)
tr = T.Transitions.from_ogbench(train)
cfg.distances = ["neural", "exact"]
ps = policies(cfg, tr, run)
pol, ex = ps["neural"], ps["exact"]
log = []
orig = GoalReacher._escape
def spy(self, i, zi, goal, g, here, out):
    orig(self, i, zi, goal, g, here, out)
    p = self._paths.get(i)
    log.append((zi.copy(), None if p is None else (p["row"], p["end"], tr.next_observations[p["end"]].round(1))))
GoalReacher._escape = spy
r = evaluate_goals(pol, cfg.env, episodes_per_task=episodes, seed=0, tasks=(task,),
                   record=episodes)
print("success", r[f"task{task}"])
for path, goal, succ in r["trajectories"][task]:
    end = path[-1]
    dn, de = pol._distances(goal), ex._distances(goal)
    _, c = pol.tree_.query(end, k=16)
    if not succ:
        print("   path every 50:", [tuple(p.round(1)) for p in path[::50]])
    print("success", succ, "steps", len(path), "end", end.round(2), "goal", goal.round(2),
          f"here neural {dn[pol._obs_row[c]].min():.0f} exact {de[ex._obs_row[c]].min():.0f}")
print("escape searches", len(log), "found", sum(p is not None for _, p in log))
for z, p in log[:40]:
    print(z.round(1), p)
