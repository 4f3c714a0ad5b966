"""The network on pairs near in space and far by the maze: a wall between them.

Positions uniform over a PointMaze's free space, each with a partner within 1.5 cells along
each axis; a pair counts as "through a wall" when the true steps are more than twice the
straight line's (max(|dx|, |dy|) / 0.2). Prints, per model, the median of predicted / true
steps on the other pairs (the network's scale: the data's noisy steps are slower than the
truth's), and on the wall pairs that ratio over the scale: its median and the share under 0.7
(the underestimates that pull a policy into a wall).

    python research/quasimetric/wall_pairs.py --env pointmaze-giant-v0 \
        runs/pointmaze-giant-navigate-v0__mazes__0/model.pt [more model.pt ...]
"""
import argparse

import numpy as np

import tsdl_torch as T
from tsdl_torch import mazes
from tsdl_torch._threads import set_threads


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--env", required=True)
    ap.add_argument("--positions", type=int, default=20000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("models", nargs="+")
    args = ap.parse_args()
    set_threads(1)
    rng = np.random.default_rng(args.seed)
    u = mazes.maze_layout(args.env).maze_unit
    X = mazes.sample_free(args.env, args.positions, rng)
    Y = X + rng.uniform(-1.5 * u, 1.5 * u, X.shape)
    ok = mazes.free_mask(args.env, Y)
    X, Y = X[ok], Y[ok]
    truth = np.concatenate([np.diag(mazes.shortest_steps(args.env, X[i:i + 200], Y[i:i + 200]))
                            for i in range(0, len(X), 200)])
    reach = np.isfinite(truth) & (truth > 0)
    wall = reach & (truth > 2 * np.abs(X - Y).max(axis=1) / 0.2)
    print(f"{args.env}: {reach.sum()} pairs within 1.5 cells, {wall.sum()} of them through a wall")
    idx = np.arange(len(X))
    for path in args.models:
        d = T.load(path).sources(X).pairs(idx, Y, idx)
        r = d / np.where(reach, truth, 1.0)
        scale = np.median(r[reach & ~wall])
        w = r[wall] / scale
        print(f"  {path}: scale {scale:.2f}; through a wall median {np.median(w):.2f}, "
              f"under 0.7 {np.mean(w < 0.7):.2f}")


if __name__ == "__main__":
    main()
