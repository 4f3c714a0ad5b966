"""One full search of a million-node graph: the library's heap against a binary heap of node
ids (the kernel before the keyed 4-ary heap). Both are exact; the script checks that they agree.

    python research/search/heaps.py --graph runs/pointmaze-medium-navigate-v0__mazes__0/graph.pt
"""
import argparse
import time

import numpy as np
from numba import njit

from tsdl_torch import load
from tsdl_torch._search import multi_source_rows
from tsdl_torch._threads import set_threads


@njit(cache=True)
def binary_heap_of_ids(indptr, indices, weights, start, dist):
    """Dijkstra to every node with an indexed binary heap of node ids (keys read from dist)."""
    n = dist.shape[0]
    heap, pos = np.empty(n, np.int64), np.full(n, -1, np.int64)
    dist[start], heap[0], pos[start], size = 0.0, start, 0, 1
    while size > 0:
        u = heap[0]
        pos[u] = -2
        size -= 1
        if size > 0:
            last, i = heap[size], 0
            while True:
                c = 2 * i + 1
                if c >= size:
                    break
                if c + 1 < size and dist[heap[c + 1]] < dist[heap[c]]:
                    c += 1
                if dist[heap[c]] >= dist[last]:
                    break
                heap[i] = heap[c]
                pos[heap[i]] = i
                i = c
            heap[i], pos[last] = last, i
        for e in range(indptr[u], indptr[u + 1]):
            v = indices[e]
            nd = dist[u] + weights[e]
            if nd < dist[v]:
                dist[v] = nd
                i = pos[v]
                if i == -1:
                    i, size = size, size + 1
                while i > 0:
                    p = (i - 1) >> 1
                    if dist[heap[p]] <= nd:
                        break
                    heap[i] = heap[p]
                    pos[heap[i]] = i
                    i = p
                heap[i], pos[v] = v, i
    return dist


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--graph", required=True, help="a saved GraphDistance (graph.pt)")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    set_threads(1)
    g = load(args.graph).graph
    a = g.adjacency_.T.tocsr()  # the goal searches run on the reversed graph
    ip, ix, w = a.indptr.astype(np.int64), a.indices.astype(np.int64), a.data.astype(np.float64)
    n = a.shape[0]
    cols = np.arange(n, dtype=np.int64)
    lib = lambda s: multi_source_rows(ip, ix, w, np.array([0, 1]), np.array([s]), np.zeros(1),
                                      cols, 1)[0]
    old = lambda s: binary_heap_of_ids(ip, ix, w, s, np.full(n, np.inf))
    starts = np.random.default_rng(0).choice(n, args.repeats, replace=False)
    if not np.array_equal(lib(starts[0]), old(starts[0])):  # and compiles both
        raise SystemExit("the two searches disagree")
    times = {"keyed 4-ary (library)": [], "binary heap of ids": []}
    for s in starts:
        for name, f in zip(times, (lib, old)):
            t = time.perf_counter()
            f(s)
            times[name].append(time.perf_counter() - t)
    print(f"{n} nodes, {a.nnz} edges, one search to every node, {args.repeats} sources")
    for name, v in times.items():
        print(f"  {name}: median {np.median(v):.3f} s")


if __name__ == "__main__":
    main()
