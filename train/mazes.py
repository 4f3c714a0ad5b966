"""The PointMaze job: ``python -m train.mazes --config configs/pointmaze_medium_navigate.yaml``.

Makes (or loads) an OGBench PointMaze dataset by OGBench's protocol, builds the exact TSDL
graph, fits the neural quasimetric, and measures both, with L2 and an Isomap-style geodesic,
against the true steps; writes ``runs/<dataset>__mazes__<seed>/`` (graph.pt, model.pt,
metrics.json, TensorBoard) and ``results/pointmaze/<dataset>.json`` with the distance-field
image. Running it again resumes. ``stages=[data]`` only makes the dataset (into
``$TSDL_DATA_DIR``, default ``./data``).
"""
import sys

from tsdl_torch.config import parse_args
from tsdl_torch.jobs.config import MazeJobConfig
from tsdl_torch.jobs.mazes import run_mazes


def main(argv=None):
    cfg = parse_args(MazeJobConfig, argv, description=__doc__)
    run_mazes(cfg)
    return 0


if __name__ == "__main__":
    sys.exit(main())
