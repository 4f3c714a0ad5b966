"""The bounded search kernel (numba).

For each source node, Dijkstra runs until ``k`` targets are settled and then stops, so the cost
depends on the size of the neighbourhood, not on the graph. Scratch arrays are allocated once per
thread and only the nodes a search touched are reset, so nothing of size N is written per source
(scipy's ``dijkstra(limit=...)`` writes a dense row of N per source, which is what this avoids).

Ties are broken by node index and then by target index, the same order that sorting the full
shortest-path row by ``(distance, node, target)`` gives, so results match the all-pairs reference.
"""
from __future__ import annotations

import numpy as np
from numba import njit, prange


@njit(inline="always")
def _less(hd, hn, i, j):
    return hd[i] < hd[j] or (hd[i] == hd[j] and hn[i] < hn[j])


@njit
def _push(hd, hn, size, d, n):
    if size == hd.shape[0]:  # grow: heaps stay small for bounded searches, so this is rare
        nd = np.empty(2 * size, np.float64)
        nn = np.empty(2 * size, np.int64)
        nd[:size] = hd
        nn[:size] = hn
        hd, hn = nd, nn
    i = size
    hd[i] = d
    hn[i] = n
    while i > 0:
        p = (i - 1) >> 1
        if _less(hd, hn, i, p):
            hd[i], hd[p] = hd[p], hd[i]
            hn[i], hn[p] = hn[p], hn[i]
            i = p
        else:
            break
    return hd, hn, size + 1


@njit
def _pop(hd, hn, size):
    d, n = hd[0], hn[0]
    size -= 1
    hd[0], hn[0] = hd[size], hn[size]
    i = 0
    while True:
        l = 2 * i + 1
        if l >= size:
            break
        c = l
        if l + 1 < size and _less(hd, hn, l + 1, l):
            c = l + 1
        if _less(hd, hn, c, i):
            hd[i], hd[c] = hd[c], hd[i]
            hn[i], hn[c] = hn[c], hn[i]
            i = c
        else:
            break
    return d, n, size


@njit
def _dijkstra(starts, start_d, indptr, indices, weights, tptr, tidx, k, dist, done, touched,
              hd, hn, out_d, out_i):
    """One search from the nodes ``starts`` at the distances ``start_d``, stopped once ``k``
    targets are settled; fills ``out_d``/``out_i`` (length k, in settling order, padded with
    inf / -1) and returns the heaps."""
    n_touched = 0
    size = 0
    for j in range(starts.shape[0]):
        u = starts[j]
        if start_d[j] < dist[u]:
            if dist[u] == np.inf:
                touched[n_touched] = u
                n_touched += 1
            dist[u] = start_d[j]
            hd, hn, size = _push(hd, hn, size, start_d[j], u)
    found = 0
    while size > 0 and found < k:
        d, u, size = _pop(hd, hn, size)
        if done[u]:
            continue
        done[u] = True
        for t in range(tptr[u], tptr[u + 1]):
            if found < k:
                out_d[found] = d
                out_i[found] = tidx[t]
                found += 1
        if found >= k:
            break
        for e in range(indptr[u], indptr[u + 1]):
            v = indices[e]
            nd = d + weights[e]
            if nd < dist[v]:
                if dist[v] == np.inf:
                    touched[n_touched] = v
                    n_touched += 1
                dist[v] = nd
                hd, hn, size = _push(hd, hn, size, nd, v)
    for f in range(found, k):
        out_d[f] = np.inf
        out_i[f] = -1
    for j in range(n_touched):  # reset only what this search touched
        dist[touched[j]] = np.inf
        done[touched[j]] = False
    return hd, hn


@njit(parallel=True, cache=True)
def bounded_knn(indptr, indices, weights, sources, tptr, tidx, k, n_chunks):
    """k nearest targets of every source under shortest-path distance.

    ``tptr``/``tidx`` list the targets located at each node (CSR layout, target ids sorted within a
    node). Returns ``(dist, idx)`` of shape ``(len(sources), k)``, sorted by distance; missing
    neighbours (fewer than k reachable targets) are ``inf`` / ``-1``. ``n_chunks`` blocks of
    sources are shared out over numba's threads (pass a few per thread for balance).
    """
    n = indptr.shape[0] - 1
    m = sources.shape[0]
    out_d = np.empty((m, k), np.float64)
    out_i = np.empty((m, k), np.int64)
    n_chunks = max(1, min(m, n_chunks))
    for c in prange(n_chunks):
        dist = np.full(n, np.inf)
        done = np.zeros(n, np.bool_)
        touched = np.empty(n, np.int64)
        hd = np.empty(64, np.float64)
        hn = np.empty(64, np.int64)
        zero = np.zeros(1)
        for s in range(c * m // n_chunks, (c + 1) * m // n_chunks):
            hd, hn = _dijkstra(sources[s:s + 1], zero, indptr, indices, weights, tptr, tidx, k,
                               dist, done, touched, hd, hn, out_d[s], out_i[s])
    return out_d, out_i


@njit(cache=True)
def merge_landmarks(rows, offsets, table_d, table_i, k):
    """Landmark extension: top-k of ``min_l (offset_l + d(l, t))`` over targets t.

    ``rows[q, l]`` is the row of landmark l of query q in ``table_d``/``table_i`` (each row the
    landmark's own sorted top-k), ``offsets[q, l]`` its offset d2(q, l) / d_max. The top-k of the
    union of the landmarks' top-k lists is the exact top-k of the minimum, since a target in the
    answer is within the top-k of the landmark that attains its minimum.
    """
    nq, nl = rows.shape
    kk = table_d.shape[1]
    out_d = np.full((nq, k), np.inf)
    out_i = np.full((nq, k), -1, np.int64)
    cand_d = np.empty(nl * kk, np.float64)
    cand_i = np.empty(nl * kk, np.int64)
    for q in range(nq):
        c = 0
        for l in range(nl):
            r = rows[q, l]
            if r < 0:
                continue
            for j in range(kk):
                if table_i[r, j] >= 0:
                    cand_d[c] = offsets[q, l] + table_d[r, j]
                    cand_i[c] = table_i[r, j]
                    c += 1
        # order by (distance, target) so ties break as in the bounded search
        order = np.argsort(cand_i[:c], kind="mergesort")
        order = order[np.argsort(cand_d[:c][order], kind="mergesort")]
        f = 0
        for o in order:
            t = cand_i[o]
            seen = False
            for g in range(f):
                if out_i[q, g] == t:
                    seen = True
                    break
            if not seen:
                out_d[q, f] = cand_d[o]
                out_i[q, f] = t
                f += 1
                if f == k:
                    break
    return out_d, out_i


# The full searches (multi_source_rows) keep an indexed 4-ary heap with the keys in it (hk,
# the nodes in hn, their slots in pos): each node is in the heap once and a shorter path moves
# it up, and a comparison reads the heap, not dist[heap[i]] somewhere in memory. Medium
# navigate (1M nodes, 10.8M edges), one search to every node, nothing else running: 0.29 s
# against 0.37 s for a binary heap of node ids written the same way (research/search/heaps.py);
# a goal's search with the kernel before took 0.45 s (with a per-goal np.unique of 28 ms).
@njit(cache=True)
def _rows_search(indptr, indices, weights, starts, start_d, is_col, n_cols, dist, hk, hn, pos,
                 touched):
    """Dijkstra from ``starts`` (at ``start_d``) until the ``n_cols`` nodes marked in
    ``is_col`` are settled. Leaves the distances in ``dist`` and returns the number of nodes
    touched, listed in ``touched``; the caller reads its columns and then resets the touched
    nodes (``dist`` inf, ``pos`` -1). The heap code is written out in the loop: through
    inlined helpers numba ran the same search about 1.4 times slower."""
    pushed = popped = settled = 0
    # the first round relaxes the start nodes (from no node, u = -1), the later ones the edges
    # of the node just settled
    u, du, lo, hi = -1, 0.0, 0, starts.shape[0]
    while True:
        for e in range(lo, hi):
            if u < 0:
                v, nd = starts[e], start_d[e]
            else:
                v, nd = indices[e], du + weights[e]
            if nd < dist[v]:
                dist[v] = nd
                i = pos[v]
                if i == -1:
                    touched[pushed] = v
                    i = pushed - popped
                    pushed += 1
                while i > 0:  # sift up
                    p = (i - 1) >> 2
                    if hk[p] <= nd:
                        break
                    hk[i] = hk[p]
                    hn[i] = hn[p]
                    pos[hn[i]] = i
                    i = p
                hk[i] = nd
                hn[i] = v
                pos[v] = i
        if pushed == popped or settled == n_cols:
            break
        # pop the root (the nearest), mark it settled, move the last leaf down into its place
        u = hn[0]
        du = hk[0]
        pos[u] = -2
        popped += 1
        settled += is_col[u]
        lo, hi = indptr[u], indptr[u + 1]
        size = pushed - popped
        if size > 0:
            lk = hk[size]
            ln = hn[size]
            i = 0
            while True:
                c = 4 * i + 1
                if c >= size:
                    break
                best = c
                bk = hk[c]
                for cc in range(c + 1, min(c + 4, size)):
                    if hk[cc] < bk:
                        bk = hk[cc]
                        best = cc
                if bk >= lk:
                    break
                hk[i] = bk
                hn[i] = hn[best]
                pos[hn[i]] = i
                i = best
            hk[i] = lk
            hn[i] = ln
            pos[ln] = i
    return pushed


@njit(parallel=True, cache=True)
def multi_source_rows(indptr, indices, weights, start_ptr, start_nodes, start_off, cols,
                      n_chunks):
    """Shortest-path distances to the nodes ``cols`` from each query's start set.

    Query q starts at the nodes ``start_nodes[start_ptr[q]:start_ptr[q + 1]]`` with the start
    distances ``start_off[...]``, so its row is ``min_j (off_j + d(node_j, col))``: the landmark
    extension of a novel state in one search (an observed state is one start node at 0). On
    the reversed graph the rows are distances *to* the start set. ``cols`` must be distinct
    nodes; a search stops once all of them are settled (unreachable ones stay ``inf``), and
    only the nodes it touched are reset. Returns ``(n_queries, len(cols))``.
    """
    n = indptr.shape[0] - 1
    m = start_ptr.shape[0] - 1
    n_cols = cols.shape[0]
    is_col = np.zeros(n, np.uint8)  # a byte a node: read at every pop, it stays in cache
    for c in range(n_cols):
        is_col[cols[c]] = 1
    out = np.empty((m, n_cols), np.float64)
    n_chunks = max(1, min(m, n_chunks))
    for c in prange(n_chunks):
        dist = np.full(n, np.inf)
        hk = np.empty(n, np.float64)
        hn = np.empty(n, np.int32)  # int32 node arrays: more of the scratch stays in cache
        pos = np.full(n, -1, np.int32)
        touched = np.empty(n, np.int32)
        for q in range(c * m // n_chunks, (c + 1) * m // n_chunks):
            lo, hi = start_ptr[q], start_ptr[q + 1]
            n_touched = _rows_search(indptr, indices, weights, start_nodes[lo:hi],
                                     start_off[lo:hi], is_col, n_cols, dist, hk, hn, pos,
                                     touched)
            for j in range(n_cols):
                out[q, j] = dist[cols[j]]
            if n_touched > n // 8:  # most of the graph: a sequential fill beats scattered writes
                dist[:] = np.inf
                pos[:] = -1
            else:
                for j in range(n_touched):
                    dist[touched[j]] = np.inf
                    pos[touched[j]] = -1
    return out
