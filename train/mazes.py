"""The PointMaze job: ``python -m train.mazes --config configs/pointmaze_medium_navigate.yaml``.

Makes (or loads) an OGBench PointMaze dataset by OGBench's protocol, builds the exact TSDL
graph, fits the neural quasimetric, and measures both, with L2 and an Isomap-style geodesic,
against the true steps; writes ``runs/<dataset>__mazes__<seed>/`` (graph.pt, model.pt,
metrics.json, TensorBoard) and ``results/pointmaze/<dataset>.json`` with the distance-field
image. Running it again resumes. ``stages=[data]`` only makes the dataset (into
``$TSDL_DATA_DIR``, default ``./data``). ``--report [results_root=...]`` writes
``results/pointmaze/distances.md`` from the results files already there.
"""
import sys

from tsdl_torch.config import parse_args
from tsdl_torch.jobs.config import MazeJobConfig
from tsdl_torch.jobs.mazes import run_mazes, write_report


def main(argv=None):
    argv = list(sys.argv[1:] if argv is None else argv)
    report = "--report" in argv
    cfg = parse_args(MazeJobConfig, [a for a in argv if a != "--report"], description=__doc__)
    if report:
        print(write_report(cfg.results_root))
        return 0
    run_mazes(cfg)
    return 0


if __name__ == "__main__":
    sys.exit(main())
