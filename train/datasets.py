"""The dataset job: ``python -m train.datasets --config configs/pointmaze_medium_navigate.yaml``.

Makes (or loads) an OGBench dataset (a PointMaze or a manipulation set) by OGBench's protocol,
builds the exact TSDL graph, fits the neural quasimetric, and measures both, with L2 and an
Isomap-style geodesic, against the family's ground truth; writes ``runs/<dataset>__mazes__<seed>/``
(a maze) or ``runs/<dataset>__dataset__<seed>/`` (graph.pt, model.pt, metrics.json,
TensorBoard) and ``results/<family>/<dataset>.json`` (with a maze's distance-field image).
Running it again resumes. ``stages=[data]`` only makes the dataset (into ``$TSDL_DATA_DIR``,
default ``./data``). ``--report [results_root=...]`` writes ``results/<family>/distances.md``
from the results files already there.
"""
import sys

from tsdl_torch.config import parse_args
from tsdl_torch.jobs.config import DatasetJobConfig
from tsdl_torch.jobs.datasets import results_root, run_dataset, write_report


def main(argv=None):
    argv = list(sys.argv[1:] if argv is None else argv)
    report = "--report" in argv
    cfg = parse_args(DatasetJobConfig, [a for a in argv if a != "--report"],
                     description=__doc__)
    if report:
        print(write_report(results_root(cfg)))
        return 0
    run_dataset(cfg)
    return 0


if __name__ == "__main__":
    sys.exit(main())
