"""What an action costs: GoalPolicy (the network) against GoalReacher, on the same states.

    python bench/goal_policy.py                       # network sizes on a small batch only
    python bench/goal_policy.py --run runs/pointmaze-medium-navigate-v0__mazes__0 \\
        --data data/pointmaze-medium-navigate-v0.npz --policy runs/policy_x/policy.pt

One torch thread (``torch.set_num_threads(1)``), numba's threads as set. Prints, in ms:

* for each network size (hidden x layers; timing does not depend on the weights, so the sizes
  are measured unfitted, on a fit of a few steps): ``act`` for one state (median of 2000
  calls) and for a batch of 256 states with one goal each (median of 200);
* with ``--run`` and ``--data``: GoalReacher(graph, transitions) with its defaults on the same
  one state and the same 256 (the goal prepared beforehand, its preparation timed apart: one
  reverse search and the samples' scores), and the saved ``--policy`` if given.
"""
import argparse
import time

import numpy as np
import torch

import tsdl_torch as T


def median_ms(fn, repeats):
    fn()  # warm
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1000 * float(np.median(times))


def time_policy(pol, S, G):
    one = median_ms(lambda: pol.act(S[0], G[0]), 2000)
    batch = median_ms(lambda: pol.act(S, G), 200)
    return one, batch


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--run", help="a maze run folder with graph.pt")
    ap.add_argument("--data", help="its dataset (.npz)")
    ap.add_argument("--policy", help="a saved GoalPolicy to time beside the sizes")
    ap.add_argument("--sizes", default="64x2,256x2,256x3,512x3")
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    if a.data:
        tr = T.Transitions.from_ogbench(a.data)
    else:
        n = 2000
        obs = rng.uniform(0, 20, (n, 2))
        act = rng.uniform(-1, 1, (n, 2))
        tr = T.Transitions(obs, act, np.zeros(n), obs + 0.1 * act, np.zeros(n, bool),
                           np.ones(n, bool))
    rows = rng.integers(0, len(tr), 256)
    S = tr.observations[rows]
    G = np.repeat(tr.observations[rng.integers(0, len(tr))][None], 256, 0)
    small = tr.subset(np.arange(min(len(tr), 2000)))
    print(f"{'policy':>28} | one state (ms) | batch of 256 (ms)")
    for size in a.sizes.split(","):
        hidden, layers = map(int, size.split("x"))
        pol = T.GoalPolicy(hidden=hidden, n_layers=layers, steps=2, batch_size=8,
                           time_limit=None).fit(T.L2Distance(), small)
        one, batch = time_policy(pol, S, G)
        print(f"{'GoalPolicy ' + size:>28} | {one:14.3f} | {batch:17.3f}", flush=True)
    if a.policy:
        pol = T.load(a.policy)
        one, batch = time_policy(pol, S, G)
        s = pol.settings
        print(f"{'saved ' + str(s['hidden']) + 'x' + str(s['n_layers']):>28} | {one:14.3f} | "
              f"{batch:17.3f}", flush=True)
    if a.run:
        from pathlib import Path
        reacher = T.GoalReacher(T.load(Path(a.run) / "graph.pt"), tr)
        t0 = time.perf_counter()
        reacher.set_goal(G[0])
        prep = 1000 * (time.perf_counter() - t0)
        one = median_ms(lambda: reacher.act(S[0], G[0]), 200)
        batch = median_ms(lambda: reacher.act(S, G[0]), 20)
        print(f"{'GoalReacher (exact)':>28} | {one:14.3f} | {batch:17.3f}   (the goal's "
              f"preparation, once a goal: {prep:.0f} ms)", flush=True)


if __name__ == "__main__":
    main()
