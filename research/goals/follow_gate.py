"""Screen (issues 31, 33): follow only where copying cannot do.

Version 5's ``follow=True`` took puzzle-3x3 from 5 % to 49 % of its validation tasks and cost
the giant mazes 1-3 points there (4-6 on their evaluation tasks). Following corrects the
offset between the agent and the sample whose action it copies; on a maze at a million
states the chosen sample is usually a fraction of a step away, so there is little to correct
and the 20-step commitment only costs. The gate: start a path only where the chosen sample
lies more than ``gate`` median steps (``step_``) from the agent.

    python research/goals/follow_gate.py --config configs/pointmaze_giant_navigate.yaml --gates 0 1 3
    python research/goals/follow_gate.py --config configs/puzzle_3x3_play.yaml --gates 1 3

On the family's validation tasks (never the evaluation tasks), the job's exact graph (or its
network, ``--distance neural``), one episode a task; gate 0 is the library's default. Prints
success, success by band, the median distance (in steps) from the agent to its chosen sample
and the policy's own milliseconds a step.
"""
import argparse
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
import numpy as np  # noqa: E402

import tsdl_torch as T  # noqa: E402
from tsdl_torch.config import load_config  # noqa: E402
from tsdl_torch.goals import GoalReacher, evaluate_goals  # noqa: E402
from tsdl_torch.jobs.config import GoalJobConfig  # noqa: E402
from tsdl_torch.jobs.datasets import (dataset_files, family, run_folder,  # noqa: E402
                                      saved_network)


class GatedReacher(GoalReacher):
    """GoalReacher whose paths start only where the chosen sample is ``gate`` steps away."""

    gate = 0.0

    def _start_follows(self, rows, z, g, out):
        far = np.linalg.norm(z[rows] - self._z[out[rows]], axis=1) / self.step_
        self.offsets.extend(far.tolist())
        super()._start_follows(rows[far > self.gate] if self.gate > 0 else rows, z, g, out)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--config", required=True)
    ap.add_argument("--tasks", type=int, default=100)
    ap.add_argument("--gates", type=float, nargs="+", default=[0.0, 1.0])
    ap.add_argument("--seed", type=int, default=0, help="evaluate_goals' seed")
    ap.add_argument("--distance", default="exact", choices=("exact", "neural"))
    ap.add_argument("--graph", default=None, help="default: the job's run folder's graph.pt")
    ap.add_argument("overrides", nargs="*", help="key=value of the goal job's config")
    a = ap.parse_args()
    cfg = load_config(GoalJobConfig, a.config, a.overrides)
    tr = T.Transitions.from_ogbench(dataset_files(cfg)[1])
    dist = (saved_network(run_folder(cfg) / "model.pt", cfg) if a.distance == "neural"
            else T.load(a.graph or run_folder(cfg) / "graph.pt"))
    fam = family(cfg)
    tasks = fam.validation_tasks(cfg.env, a.tasks, 0)
    pol = GatedReacher(dist, tr, goal_check=fam.goal_check(cfg.env))
    for gate in a.gates:  # one policy: its prepared goals serve every gate
        pol.gate, pol.offsets = gate, []
        t0 = time.perf_counter()
        r = evaluate_goals(pol, cfg.env, 1, a.seed, tasks=tasks)
        bands = " ".join(f"{b}: {100 * s:.0f}" for b, s in r.get("bands", {}).items())
        print(f"{a.distance} seed {a.seed} gate {gate:g}: success {100 * r['success']:.0f} "
              f"({bands}); chosen sample {np.median(pol.offsets):.2f} steps away (median; "
              f"90th percentile {np.percentile(pol.offsets, 90):.2f}); the policy "
              f"{1000 * r['policy_seconds_per_step']:.2f} ms a step; "
              f"{time.perf_counter() - t0:.0f} s",
              flush=True)


if __name__ == "__main__":
    main()
