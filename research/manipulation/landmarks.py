"""The goals' landmarks against the success test, for a dataset job's run folder, alone.

    python research/manipulation/landmarks.py --config configs/scene_play.yaml [key=value ...]

What the dataset job's ``evaluate`` stage prints as "landmarks passing the goal's success
test", without its pair sets and its Isomap graph (14.7 GB at 1M): the graph's landmarks of
the five evaluation goals and 20 validation goals, and the dataset states that pass each.
"""
import json
import sys

from tsdl_torch import Transitions, load
from tsdl_torch.config import load_config
from tsdl_torch.jobs.config import DatasetJobConfig
from tsdl_torch.jobs.datasets import family, make_dataset, run_folder


def main(argv):
    i = argv.index("--config")
    cfg = load_config(DatasetJobConfig, argv[i + 1], argv[:i] + argv[i + 2:])
    tr = Transitions.from_ogbench(make_dataset(cfg, False))
    folder = run_folder(cfg)
    distances = {"exact": load(folder / "graph.pt")}
    if (folder / "model.pt").exists():
        distances["neural"] = load(folder / "model.pt")
    print(json.dumps(family(cfg).landmarks(cfg, tr, distances)), flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
