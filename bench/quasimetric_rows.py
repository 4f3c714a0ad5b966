"""Diagnosis: how fast a source's exact distance row changes as the source moves in state space.

    python bench/quasimetric_rows.py [--episodes 100] [--sources 60] [--dests 3000]

For random sources on the Acrobot graph (100 random episodes, epsilon 0.13), the row
d(source, .) over random destinations is compared with the row of the source's r-th nearest
state (standardised L2, or the graph's own L2 with --space raw) for growing r. The median relative change is the error of a model that
knows the rows exactly but resolves sources only to within that neighbour: the resolution a
learned encoder needs for a given error (docs/quasimetric.md quotes this table).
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
    dst = S[rng.choice(len(S), min(a.dests, len(S)), replace=False)]
    base = gd.pairwise(S[src], dst)
    dist, nbr = cKDTree(Z).query(Z[src], k=max(a.ranks) + 1)
    print(f"{len(S)} states; {a.sources} sources x {len(dst)} destinations")
    print(f"| r-th nearest state ({a.space} L2) | its distance | median relative row change |")
    print("|---|---|---|")
    for r in a.ranks:
        rows = gd.pairwise(S[nbr[:, r]], dst)
        both = np.isfinite(base) & np.isfinite(rows)
        err = median_rel_error(rows[both], base[both])
        print(f"| {r} | {np.median(dist[:, r]):.3f} | {err:.3f} |")


if __name__ == "__main__":
    main()
