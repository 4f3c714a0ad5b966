"""Benchmark: the seconds of one goal's search in the graph's node order against np.unique's.

    python bench/graph_order.py [--env pointmaze-medium-v0 --type navigate] [--repeats 3]

``TSDLGraph.build`` numbers its nodes in its KD-tree's leaf order, so that states near in space
get near numbers and a search reads its per-node arrays (distances, heap positions) and the
edges' targets locally. This builds the graph of the 1M-transition dataset of ``python -m
train.mazes ... stages=[data]`` (the maze's ``mazes.EPSILON`` and ``mazes.N_NEIGHBORS``),
relabels the same graph in np.unique's lexicographic order, and times what ``GoalReacher``
does once per goal in both: the distances from every state to each of the maze's five task
goals (``GraphDistance.sources(states).to(goal)``, one search of the reversed graph). It checks
that both orders give the same distances. Run it with nothing else on the machine.
"""
import argparse
import os
import time

import numpy as np

import tsdl_torch as T
from tsdl_torch import mazes


def relabelled(g, order):
    """The graph ``g`` with node ``order[i]`` renumbered ``i``."""
    rank = np.empty(g.n_nodes, np.int64)
    rank[order] = np.arange(g.n_nodes)
    a = g.adjacency_[order][:, order].tocsr()
    a.sort_indices()
    return T.TSDLGraph(g.states_[order], a, g.scale_, rank[g.sample_nodes_],
                       rank[g.next_nodes_], g.observed_states_, rank[g.observed_nodes_],
                       g.params)


def goal_seconds(g, states, goals, repeats):
    """Best-of-``repeats`` seconds of each goal's search from ``states``, and the distances."""
    d = T.GraphDistance(g)
    src = d.sources(states)
    d.sources(states[:1]).to(goals[:1])  # compile and build the reversed graph first
    secs, out = [], []
    for goal in goals:
        best = np.inf
        for _ in range(repeats):
            t0 = time.perf_counter()
            col = src.to(goal[None])[:, 0]
            best = min(best, time.perf_counter() - t0)
        secs.append(best)
        out.append(col)
    return np.array(secs), np.stack(out, 1)


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--env", default="pointmaze-medium-v0", choices=mazes.ENV_NAMES)
    p.add_argument("--type", default="navigate", choices=mazes.DATASET_TYPES)
    p.add_argument("--data-dir", default=os.environ.get("TSDL_DATA_DIR", "data"))
    p.add_argument("--seed", type=int, default=0, help="dataset seed")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--threads", type=int, default=1)
    a = p.parse_args()
    T.set_threads(a.threads)
    name = mazes.dataset_name(a.env, a.type)
    stem = name if a.seed == 0 else f"{name}-seed{a.seed}"
    path = os.path.join(a.data_dir, f"{stem}.npz")
    if not os.path.exists(path):
        raise SystemExit(f"{path} not found: make it with python -m train.mazes --config "
                         f"configs/pointmaze_<size>_<type>.yaml stages=[data]")
    tr = T.Transitions.from_ogbench(path)
    t0 = time.perf_counter()
    g = T.TSDLGraph.build(tr, mazes.EPSILON[a.env], n_neighbors=mazes.N_NEIGHBORS)
    print(f"{name}: {g.n_nodes} nodes, {g.n_edges} edges, built in "
          f"{time.perf_counter() - t0:.1f} s")
    _, goals = mazes.task_goals(a.env)
    goals = np.asarray(goals, float)
    lex = relabelled(g, np.lexsort(g.states_.T[::-1]))
    s_tree, d_tree = goal_seconds(g, g.states_, goals, a.repeats)
    s_lex, d_lex = goal_seconds(lex, g.states_, goals, a.repeats)
    # the same states in both: relabelling changes no distance (bar rounding: the sums may
    # add their edges in another order)
    fin = np.isfinite(d_tree)
    same = np.array_equal(fin, np.isfinite(d_lex)) and np.allclose(d_tree[fin], d_lex[fin],
                                                                  rtol=1e-9, atol=0)
    print("| order | seconds a goal (tasks 1-5) | mean |")
    print("|---|---|---|")
    for label, s in (("KD-tree leaves (the build's)", s_tree), ("lexicographic (np.unique)", s_lex)):
        print(f"| {label} | {' '.join(f'{x:.2f}' for x in s)} | {s.mean():.2f} |")
    print(f"speed-up {s_lex.mean() / s_tree.mean():.2f}x; same distances: {same}")


if __name__ == "__main__":
    main()
