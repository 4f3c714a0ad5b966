"""Screen: the network chained through waypoints against the true steps, on the maze job's
pair sets (the same sets and metrics as results/pointmaze/<dataset>.json).

    python research/waypoints/against_truth.py --config configs/pointmaze_medium_stitch.yaml \
        [--waypoints 4096] [--k 16]

Needs the dataset and model.pt of ``python -m train.mazes`` for the config.
"""
import argparse
from pathlib import Path

import numpy as np

import tsdl_torch as T
from tsdl_torch import mazes
from tsdl_torch.config import load_config
from tsdl_torch.jobs.config import MazeJobConfig
from tsdl_torch.jobs.datasets import agreement, dataset_files, pair_sets


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--config", required=True)
    p.add_argument("--waypoints", type=int, default=4096)
    p.add_argument("--k", type=int, default=16)
    p.add_argument("overrides", nargs="*")
    a = p.parse_args()
    cfg = load_config(MazeJobConfig, a.config, a.overrides)
    T.set_threads(cfg.threads)
    tr = T.Transitions.from_ogbench(dataset_files(cfg)[1])
    name = mazes.dataset_name(cfg.env, cfg.dataset_type)
    net = T.load(Path(cfg.run_root) / f"{name}__mazes__{cfg.seed}" / "model.pt")
    chained = T.WaypointDistance.from_transitions(net, tr, a.waypoints, k=a.k, seed=cfg.seed)
    print(f"{name}: {a.waypoints} waypoints, k {a.k}")
    print("| pairs | split | distance | Spearman | scale | median rel. error |")
    print("|---|---|---|---|---|---|")
    for set_name, (X, Y) in pair_sets(cfg, tr).items():
        truth = mazes.shortest_steps(cfg.env, X, Y)
        wall = mazes.crosses_wall(cfg.env, X, Y)
        for dist_name, dist in (("neural", net), ("neural + waypoints", chained)):
            pred = dist.pairwise(X, Y)
            for split, mask in (("all", np.ones_like(wall)), ("wall", wall)):
                r = agreement(pred[mask], truth[mask])
                print(f"| {set_name} | {split} | {dist_name} | {r['spearman']:.3f} | "
                      f"{r['scale']:.3f} | {r['median_rel_error']:.3f} |", flush=True)


if __name__ == "__main__":
    main()
