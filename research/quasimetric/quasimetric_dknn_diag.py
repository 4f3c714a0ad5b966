"""Diagnosis: does neural DkNN lose to exact DkNN through its neighbour sets or its distances?

    python bench/quasimetric_dknn_diag.py MODEL [--data-seed S] [--limit 80]

On the model's Acrobot batch (100 random episodes of ``--data-seed``), fits DkNN (k = 5) with
the exact distances and with the model, then solves two hybrids on the same operator:
- the exact neighbour sets with the model's distances of those pairs;
- the model's neighbour sets with their exact distances (Dijkstra rows from every tabulated
  state, cut at ``--limit`` transitions: a farther neighbour counts as unreachable, weight 0;
  about 6 minutes on 2 cores).
Prints, for each, the share of states whose greedy action is the exact DkNN's, and the
distances of the neighbour pairs under the other distance.
"""
import copy
import time

import numpy as np
from scipy.sparse.csgraph import dijkstra

import tsdl_torch as T
from quasimetric_pool import load_model_batch, model_parser  # bench/ is the script's folder
from quasimetric_rank import far_summary


def agreement(q, ref):
    """Share of rows whose greedy action (undefined entries last) is the reference's."""
    def greedy(x):
        return np.nanargmax(np.where(np.isnan(x), -np.inf, x), 1)
    return float((greedy(q) == greedy(ref)).mean())


def hybrid(model, neighbors, dist):
    h = copy.copy(model)
    h._set_tables(neighbors, dist)
    h._solve()
    return h.q_


def main(argv=None):
    p = model_parser(__doc__)
    p.add_argument("--limit", type=float, default=80.0, help="Dijkstra cut, in transitions")
    a = p.parse_args(argv)
    tr, model = load_model_batch(a)
    gd = T.GraphDistance(T.TSDLGraph.build(tr, 0.13))
    exact = T.DkNN(gd, tr, k=5).fit()
    neural = T.DkNN(model, tr, k=5).fit()
    g = gd.graph
    src, samples = g.node_of(exact.states_), g.node_of(tr.observations)

    # the model's distances of the exact neighbour pairs
    nb = exact.neighbors_
    per = nb.shape[1] * nb.shape[2]
    d_model = model.latent_pairs(model.latents(exact.states_), model.latents(tr.observations),
                                 np.repeat(np.arange(len(nb)), per),
                                 np.maximum(nb, 0).ravel()).reshape(nb.shape)
    d_model = np.where(nb >= 0, d_model, np.inf)

    # the exact distances of the model's neighbour pairs, a chunk of Dijkstra rows at a time
    t0 = time.perf_counter()
    nb = neural.neighbors_
    d_exact = np.full(nb.shape, np.inf)
    for s in range(0, len(nb), 500):
        rows = dijkstra(g.adjacency_, directed=True, indices=src[s:s + 500], limit=a.limit)
        part = nb[s:s + 500]
        cols = samples[np.maximum(part, 0)].reshape(len(part), -1)
        d_exact[s:s + 500] = np.where(part >= 0, np.take_along_axis(rows, cols, 1)
                                      .reshape(part.shape), np.inf)
    print(f"exact distances of the model's neighbours: {time.perf_counter() - t0:.0f} s")

    print(f"{len(exact.states_)} states; agreement with the exact DkNN's greedy action:")
    print(f"  the model's neighbours, the model's distances: {agreement(neural.q_, exact.q_):.3f}")
    print(f"  exact neighbours, the model's distances: "
          f"{agreement(hybrid(exact, exact.neighbors_, d_model), exact.q_):.3f}")
    print(f"  the model's neighbours, exact distances: "
          f"{agreement(hybrid(exact, neural.neighbors_, d_exact), exact.q_):.3f}")
    print(f"exact neighbours: exact distance {far_summary(exact.neighbor_dist_)}")
    print(f"                  the model's distance {far_summary(d_model)}")
    print(f"the model's neighbours: the model's distance {far_summary(neural.neighbor_dist_)}")
    print(f"                        exact distance {far_summary(d_exact)}")


if __name__ == "__main__":
    main()
