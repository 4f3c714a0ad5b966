"""Diagnosis: how fast exact distances change as their endpoints move in state space.

    python bench/quasimetric_rows.py [--episodes 100] [--sources 60] [--dests 3000]

For random sources and destinations on the Acrobot graph (100 random episodes, epsilon 0.13),
d(source, destination) is compared with the distance after replacing the source, the
destination, or both by their r-th nearest state (standardised L2, or the graph's own L2 with
--space raw) for growing r. The median relative change is the error of a model that knows the
distances exactly but resolves states only to within that neighbour: the resolution a learned
encoder needs for a given error (docs/quasimetric.md quotes this table).
"""
import argparse

import numpy as np
from scipy.spatial import cKDTree

import tsdl_torch as T
from tsdl_torch.quasimetric.fit import median_rel_error


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--epsilon", type=float, default=0.13)
    p.add_argument("--sources", type=int, default=60)
    p.add_argument("--dests", type=int, default=3000)
    p.add_argument("--ranks", type=int, nargs="+", default=[1, 4, 16, 64, 256, 1024, 4096])
    p.add_argument("--space", choices=("std", "raw"), default="std",
                   help="neighbours in standardised states or in the graph's own (raw) L2")
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    tr = T.collect("tsdl/Acrobot-v1", a.episodes, a.seed)
    gd = T.GraphDistance(T.TSDLGraph.build(tr, a.epsilon))
    S = gd.graph.states_
    std = S.std(0)
    Z = S / np.where(std > 0, std, 1.0) if a.space == "std" else S
    rng = np.random.default_rng(a.seed)
    src = rng.choice(len(S), a.sources, replace=False)
    dst = rng.choice(len(S), min(a.dests, len(S)), replace=False)
    base = gd.pairwise(S[src], S[dst])
    tree = cKDTree(Z)
    dist, nbr = tree.query(Z[src], k=max(a.ranks) + 1)
    _, nbr_dst = tree.query(Z[dst], k=max(a.ranks) + 1)
    print(f"{len(S)} states; {a.sources} sources x {len(dst)} destinations")
    print(f"| r-th nearest state ({a.space} L2) | its distance | median relative change: "
          f"source replaced | destination replaced | both replaced |")
    print("|---|---|---|---|---|")
    for r in a.ranks:
        moved = S[nbr_dst[:, r]]
        rows = gd.pairwise(S[nbr[:, r]], np.concatenate([S[dst], moved]))
        errs = [_change(rows[:, :len(dst)], base), _change(gd.pairwise(S[src], moved), base),
                _change(rows[:, len(dst):], base)]
        print(f"| {r} | {np.median(dist[:, r]):.3f} | " + " | ".join(f"{e:.3f}" for e in errs)
              + " |")


def _change(moved, base):
    """Median relative change over the pairs finite before and after."""
    ok = np.isfinite(base) & np.isfinite(moved)
    return median_rel_error(moved[ok], base[ok])


if __name__ == "__main__":
    main()
