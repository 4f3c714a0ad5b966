"""The goal-reaching job: ``python -m train.goals --config configs/pointmaze_medium_navigate.yaml``.

Acts with the library's default goal policies on the exact graph and on the neural
quasimetric that ``python -m train.datasets`` saved for the same config (neither is refitted;
the GoalPolicy network is fitted once per distance and saved in the run's ``goals/``):
first on validation tasks (the family's ``validation_tasks``, none an evaluation task), then
on OGBench's five evaluation tasks, 50 episodes a task; writes TensorBoard events,
``results/<family>/goals.csv`` and a picture of a few trajectories. ``--report`` writes
``results/<family>/goals.md`` (every row of goals.csv beside the published methods).
"""
import sys

from tsdl_torch.jobs.config import GoalJobConfig
from tsdl_torch.jobs.datasets import job_main
from tsdl_torch.jobs.goals import run_goals, write_report


def main(argv=None):
    return job_main(GoalJobConfig, run_goals, write_report, argv, __doc__)


if __name__ == "__main__":
    sys.exit(main())
