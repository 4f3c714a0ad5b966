"""The goal-reaching job: ``python -m train.goals --config configs/pointmaze_medium_navigate.yaml``.

Acts toward OGBench's five evaluation goals with a GoalReacher on the exact graph and on the
neural quasimetric that ``python -m train.mazes`` saved for the same config (nothing is
refitted), 50 episodes a task, and writes TensorBoard events, ``results/pointmaze/goals.csv``
and a picture of a few trajectories.
"""
import sys

from tsdl_torch.config import parse_args
from tsdl_torch.jobs.config import GoalJobConfig
from tsdl_torch.jobs.goals import run_goals


def main(argv=None):
    cfg = parse_args(GoalJobConfig, argv, description=__doc__)
    run_goals(cfg)
    return 0


if __name__ == "__main__":
    sys.exit(main())
