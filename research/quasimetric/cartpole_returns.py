"""CartPole returns of TSDL-DkNN and L2-DkNN against the number of random training episodes.

    python bench/cartpole_returns.py [--sizes 50 100 200] [--seeds 0 1 2] [--test-episodes 20]

For each size and training seed: collect random episodes, fit DkNN with the exact TSDL distance
(epsilon 0.25) and with L2 (k = 5), test each for 20 episodes; prints the mean over seeds of the
mean test return, with the spread between seeds.
"""
import argparse
import time
import warnings

import numpy as np

import tsdl_torch as T


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--sizes", type=int, nargs="+", default=[50, 100, 200])
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--test-episodes", type=int, default=20)
    p.add_argument("--epsilon", type=float, default=0.25)
    p.add_argument("--k", type=int, default=5)
    a = p.parse_args()
    warnings.simplefilter("ignore", RuntimeWarning)
    env = "tsdl/CartPole-v0"
    print(f"{'episodes':>8} {'method':>6} {'mean over seeds':>16} {'std over seeds':>15}  per seed")
    for n in a.sizes:
        res = {"tsdl": [], "l2": []}
        t0 = time.perf_counter()
        for seed in a.seeds:
            tr = T.collect(env, n, seed)
            dists = {"tsdl": T.GraphDistance(T.TSDLGraph.build(tr, a.epsilon)), "l2": T.L2Distance()}
            for name, dist in dists.items():
                model = T.DkNN(dist, tr, k=a.k).fit()
                res[name].append(T.evaluate(model, env, a.test_episodes, seed=10_000 + seed)["mean"])
        for name, r in res.items():
            print(f"{n:>8} {name:>6} {np.mean(r):>16.1f} {np.std(r):>15.1f}  "
                  f"{' '.join(f'{x:.1f}' for x in r)}")
        print(f"         ({time.perf_counter() - t0:.0f} s for this size)")


if __name__ == "__main__":
    main()
