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

from tsdl_torch.jobs.config import DatasetJobConfig
from tsdl_torch.jobs.datasets import job_main, run_dataset, write_report


def main(argv=None):
    return job_main(DatasetJobConfig, run_dataset, write_report, argv, __doc__)


if __name__ == "__main__":
    sys.exit(main())
