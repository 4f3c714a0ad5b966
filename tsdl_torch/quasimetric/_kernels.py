"""CPU kernels (numba) for the IQE head: inference on many pairs, and training with a gradient.

Inference: each query's coordinates are sorted once per component (``order``), so a pair costs
one pass over the latent: the union of the intervals ``[x_j, max(x_j, y_j)]`` is accumulated in
order of the starts ``x_j``, keeping the running maximal end. Training: one pass per pair gives
the component lengths and the +-1 pattern of their gradient (see ``iqe_components_grad``).
"""
from __future__ import annotations

import numpy as np
from numba import njit, prange


@njit(inline="always")
def _iqe_pair(xs, xo, y, n_comp, m, mix, use_max):
    total = 0.0
    best = 0.0
    for c in range(n_comp):
        base = c * m
        run = -np.inf
        length = 0.0
        for j in range(m):
            s = xs[base + j]
            e = y[base + xo[base + j]]
            if e < s:
                e = s
            lo = s if s > run else run
            if e > lo:
                length += e - lo
            if e > run:
                run = e
        total += length
        if length > best:
            best = length
    if use_max:
        return mix * best + (1.0 - mix) * total / n_comp
    return total


@njit(parallel=True, cache=True)
def _iqe_pairs_parallel(xs, xo, Y, q, t, n_comp, m, mix, use_max):
    out = np.empty(q.shape[0], np.float64)
    for p in prange(q.shape[0]):
        out[p] = _iqe_pair(xs[q[p]], xo[q[p]], Y[t[p]], n_comp, m, mix, use_max)
    return out


@njit(cache=True)
def _iqe_pairs_serial(xs, xo, Y, q, t, n_comp, m, mix, use_max):
    out = np.empty(q.shape[0], np.float64)
    for p in range(q.shape[0]):
        out[p] = _iqe_pair(xs[q[p]], xo[q[p]], Y[t[p]], n_comp, m, mix, use_max)
    return out


#: Below this many pairs a call runs on one thread (see iqe_pairs).
SERIAL_PAIRS = 20_000


def iqe_pairs(xs, xo, Y, q, t, n_comp, m, mix, use_max):
    """d(X[q[p]], Y[t[p]]) for every pair p; ``xs``/``xo`` are the sorted query latents.

    Small batches (acting: one state, a pool of candidates) run on one thread: waking the thread
    pool costs more than the work, and much more when other processes hold the cores.
    """
    kernel = _iqe_pairs_serial if len(q) < SERIAL_PAIRS else _iqe_pairs_parallel
    return kernel(xs, xo, Y, q, t, n_comp, m, mix, use_max)


@njit(parallel=True, cache=True)
def _iqe_matrix_parallel(xs, xo, Y, n_comp, m, mix, use_max):
    out = np.empty((xs.shape[0], Y.shape[0]), np.float64)
    for i in prange(xs.shape[0]):
        for j in range(Y.shape[0]):
            out[i, j] = _iqe_pair(xs[i], xo[i], Y[j], n_comp, m, mix, use_max)
    return out


def iqe_matrix(xs, xo, Y, n_comp, m, mix, use_max):
    """All distances from the sorted queries to the rows of Y: ``(len(xs), len(Y))``."""
    n, k = len(xs), len(Y)
    if n * k < SERIAL_PAIRS:  # small: the one-thread pair kernel on the listed pairs
        q, t = np.repeat(np.arange(n), k), np.tile(np.arange(k), n)
        return _iqe_pairs_serial(xs, xo, Y, q, t, n_comp, m, mix, use_max).reshape(n, k)
    return _iqe_matrix_parallel(xs, xo, Y, n_comp, m, mix, use_max)


def sort_components(X, m):
    """Sort each query's coordinates within components of size m: (values, local order)."""
    n, dim = X.shape
    Z = X.reshape(n, dim // m, m)
    order = np.argsort(Z, axis=-1, kind="stable")
    return (np.take_along_axis(Z, order, -1).reshape(n, dim).astype(np.float64, copy=False),
            order.reshape(n, dim).astype(np.int64, copy=False))


# -- training: IQE components with their gradient ---------------------------------------------------
@njit(parallel=True, cache=True)
def _iqe_components_grad(X, Y, m, comps, sx, sy):
    """Component lengths of each pair (rows of X and Y) and the sign pattern of their gradient.

    The union of the intervals of a component is a set of disjoint merged groups; a group's length
    is its largest end (some y_j) minus its first start (some x_i), so d length / d y_j = +1 and
    d length / d x_i = -1 for those two coordinates of every group of positive length, 0 elsewhere.
    An empty interval (``y_j <= x_j``) covers nothing and is skipped: were it to open a group at a
    start it shares with a real interval, it would take that interval's -1.
    """
    n_pairs, dim = X.shape
    n_comp = dim // m
    for p in prange(n_pairs):
        order = np.empty(m, np.int64)
        for c in range(n_comp):
            base = c * m
            for j in range(m):  # insertion sort of the starts (m is small)
                v = X[p, base + j]
                i = j
                while i > 0 and X[p, base + order[i - 1]] > v:
                    order[i] = order[i - 1]
                    i -= 1
                order[i] = j
            length = 0.0
            g_start = -1
            g_end = -1
            lo = 0.0
            hi = 0.0
            for r in range(m):
                j = base + order[r]
                s = X[p, j]
                e = Y[p, j]
                if e <= s:
                    continue
                if g_start < 0 or s > hi:  # a gap: close the open group, start a new one
                    if g_start >= 0 and hi > lo:
                        length += hi - lo
                        sx[p, g_start] = -1
                        sy[p, g_end] = 1
                    g_start, g_end, lo, hi = j, j, s, e
                elif e > hi:
                    g_end, hi = j, e
            if g_start >= 0 and hi > lo:
                length += hi - lo
                sx[p, g_start] = -1
                sy[p, g_end] = 1
            comps[p, c] = length


def iqe_components_grad(X, Y, m):
    """(components ``(P, dim // m)``, d/dX sign ``(P, dim)``, d/dY sign ``(P, dim)``) of the pairs."""
    n, dim = X.shape
    comps = np.empty((n, dim // m), X.dtype)
    sx = np.zeros((n, dim), np.int8)
    sy = np.zeros((n, dim), np.int8)
    _iqe_components_grad(X, Y, m, comps, sx, sy)
    return comps, sx, sy
