"""Neighbour search: the one seam for every "k nearest" and "within a radius" question.

:class:`NeighborSearch` holds a fixed set of points and answers

* ``query(X, k)``: the k nearest points of each query row, with their distances;
* ``query_radius(X, r, cap=None)``: the points within ``r`` (``<=``) of each query row, at most
  ``cap`` of them (the nearest), and which rows the cap cut short;
* ``self_join(r, k, cap)``: both questions for the points themselves (a graph's epsilon-balls
  and k-nearest rule) in one pass.

Its backend is chosen from the dimension and the size (``backend="auto"``):

* ``"kdtree"`` (scipy's ``cKDTree``) up to :data:`KDTREE_MAX_DIM` dimensions, where it is fast
  and exact. In 28 dimensions it degenerates: 4.9 s for the 9 nearest of 10k states, 32.9 s for
  20k (cube-single, standardised).
* ``"torch"``: exact brute force on a GPU, when the points are a CUDA tensor or ``device``
  names a CUDA device.
* ``"flat"``: faiss's exact index (``IndexFlatL2``), up to :data:`FLAT_MAX_POINTS` points, or
  at any size with ``exact=True``.
* ``"hnsw"``: faiss's HNSW graph (``IndexHNSWFlat``), approximate, beyond.

Every backend returns float64 distances recomputed from the float64 points (faiss searches
in float32, so its candidates' distances are computed again), sorted by distance.
faiss is the optional extra ``pip install 'tsdl_torch[ann]'``; without it ``"auto"`` falls back
to the KD-tree where that stays exact and affordable, and raises ``ImportError`` naming the
extra where HNSW is needed.
"""
from __future__ import annotations

import contextlib
import numbers
from collections import namedtuple

import numpy as np
from scipy.spatial import cKDTree

from ._checks import check_choice, check_scalar, check_states
from ._extras import missing, require

__all__ = ["NeighborSearch", "Ball", "SelfJoin", "BACKENDS", "KDTREE_MAX_DIM",
           "FLAT_MAX_POINTS"]

BACKENDS = ("auto", "kdtree", "flat", "hnsw", "torch")
#: The KD-tree's last dimension under ``backend="auto"``.
KDTREE_MAX_DIM = 8
#: The most points of faiss's exact index under ``backend="auto"`` (HNSW beyond).
FLAT_MAX_POINTS = 20000
#: The default cap of a radius query on an approximate backend (HNSW answers k-nearest
#: questions only: a ball is the ``cap`` nearest, filtered by the radius).
BALL_CAP = 32

#: ``query_radius``'s answer in CSR layout: row i's neighbours are ``idx[ptr[i]:ptr[i+1]]``
#: at ``dist[ptr[i]:ptr[i+1]]``, nearest first; ``capped[i]`` says the cap (or an approximate
#: search's reach) cut row i short, so that its ball may hold more.
Ball = namedtuple("Ball", "ptr idx dist capped")
#: ``self_join``'s answer: ``pairs`` ``(p, 2)`` with ``i < j`` within the radius, ``knn``
#: ``(n, k)`` each point's k nearest others (-1 where fewer were found), ``capped`` ``(n,)``.
SelfJoin = namedtuple("SelfJoin", "pairs knn capped")

_CHUNK = 1 << 14  # query rows at a time (bounds the float64 re-check's memory)


class NeighborSearch:
    """k-nearest and within-radius search over fixed points, with the backend chosen by the
    dimension and the size.

    Parameters
    ----------
    points : array or torch.Tensor (n, d)
        Finite (no rows is allowed: every query then finds nothing). A CUDA tensor selects
        the torch backend under ``"auto"``.
    backend : {"auto", "kdtree", "flat", "hnsw", "torch"}
        See the module's docstring; ``"auto"`` picks by :data:`KDTREE_MAX_DIM` and
        :data:`FLAT_MAX_POINTS`.
    exact : bool
        Under ``"auto"``, never pick the approximate HNSW (faiss's flat index at any size, or
        the KD-tree without faiss).
    device : str or torch.device, optional
        The torch backend's device; a CUDA device selects it under ``"auto"``.
    hnsw_m, ef_construction, ef_search : int >= 1
        HNSW's links per node, its build-time and its query-time beam width (a query of k
        neighbours searches with ``max(ef_search, k)``). Defaults 32, 40, 32: recall 0.997 for
        the 9 nearest of 100k cube-single states (docs/neighbors.md).
    ball_cap : int >= 1
        The cap of a radius query on the HNSW backend when the call gives none.
    threads : int >= 1, optional
        faiss's and torch's threads during a call; default numba's thread count (the library's
        ``threads`` setting). An HNSW index built on more than one thread is not reproducible
        bit for bit (its insertions race); one thread is.

    Attributes
    ----------
    backend_ : str
        The backend in use.
    exact_ : bool
        Whether answers are exact (every backend but HNSW).
    n, dim : int
        The number of points and their dimension (``n`` as in ``cKDTree``).
    tree : scipy.spatial.cKDTree or None
        The KD-tree, on that backend.
    """

    def __init__(self, points, backend="auto", *, exact=False, device=None, hnsw_m=32,
                 ef_construction=40, ef_search=32, ball_cap=BALL_CAP, threads=None):
        check_choice(backend, "backend", BACKENDS)
        if not isinstance(exact, (bool, np.bool_)):
            raise ValueError(f"exact must be a bool; got {exact!r}")
        for name, v in (("hnsw_m", hnsw_m), ("ef_construction", ef_construction),
                        ("ef_search", ef_search), ("ball_cap", ball_cap)):
            check_scalar(v, name, numbers.Integral, low=1)
        if threads is not None:
            check_scalar(threads, "threads", numbers.Integral, low=1)
        cuda_points = _is_cuda_tensor(points)
        if _is_tensor(points):
            if device is None:
                device = points.device
            points = points.detach().cpu().numpy()
        P = check_states(points, "points")
        self.points = P
        self.n, self.dim = P.shape
        self.hnsw_m, self.ef_construction, self.ef_search = hnsw_m, ef_construction, ef_search
        self.ball_cap, self.threads = ball_cap, threads
        self.device = device
        self.backend_ = self._pick(backend, bool(exact), cuda_points or _is_cuda(device))
        self.exact_ = self.backend_ != "hnsw"
        self.tree = None
        self._center = P.mean(axis=0) if len(P) else np.zeros(self.dim)
        self._radius2 = float(np.max(np.einsum("ij,ij->i", P - self._center, P - self._center),
                                     initial=0.0))
        self._index = None
        self._torch_points = None
        if self.backend_ == "kdtree":
            self.tree = cKDTree(P)
        elif self.backend_ in ("flat", "hnsw"):
            self._index = self._faiss_index()
        else:
            import torch
            self._torch_points = torch.as_tensor(P, device=device or "cpu")

    def __repr__(self):
        return f"NeighborSearch(n={self.n}, dim={self.dim}, backend={self.backend_!r})"

    # ----------------------------------------------------------------------------------------
    # choosing and building
    # ----------------------------------------------------------------------------------------

    def _pick(self, backend, exact, cuda):
        if backend == "torch" or (backend == "auto" and cuda and self.dim > KDTREE_MAX_DIM):
            return "torch"
        if backend != "auto":
            if backend in ("flat", "hnsw"):
                _faiss(f"NeighborSearch(backend={backend!r})")
            return backend
        if self.dim <= KDTREE_MAX_DIM or self.n == 0:
            return "kdtree"
        if missing("faiss"):
            if exact or self.n <= FLAT_MAX_POINTS:
                return "kdtree"  # exact as the flat index, slower per query
            _faiss(f"an approximate neighbour search over {self.n} points in {self.dim} "
                   f"dimensions (exact=True would use a KD-tree, which degenerates there)")
        return "flat" if exact or self.n <= FLAT_MAX_POINTS else "hnsw"

    def _f32(self, X):
        """Rows for faiss: centred on the points' mean, then float32. Uncentred, a feature
        far from 0 against its spread (cube-single's standardised feature 4: mean -7428, std
        1) makes float32's ``|x|^2 + |y|^2 - 2 x.y`` useless: the flat index then found 26 % of
        the 8 nearest of 20k states."""
        return np.ascontiguousarray(X - self._center, dtype=np.float32)

    def _slack(self, X):
        """A bound on float32's error in a squared distance between centred rows of X and
        the points (with a margin of 8 roundings)."""
        q = np.max(np.einsum("ij,ij->i", X - self._center, X - self._center), initial=0.0)
        return 8 * 2.0 ** -24 * 4 * (q + self._radius2)

    def _faiss_index(self):
        faiss = _faiss("NeighborSearch")
        with _faiss_threads(faiss, self._threads()):
            if self.backend_ == "flat":
                index = faiss.IndexFlatL2(self.dim)
            else:
                index = faiss.IndexHNSWFlat(self.dim, self.hnsw_m)
                index.hnsw.efConstruction = self.ef_construction
            index.add(self._f32(self.points))
        return index

    def _chunk(self):
        """Query rows at a time: torch holds a chunk's whole distance matrix (1 GiB at most)."""
        if self.backend_ == "torch":
            return max(1, min(_CHUNK, (1 << 27) // max(1, self.n)))
        return _CHUNK

    def _threads(self):
        if self.threads is not None:
            return self.threads
        import numba
        return numba.get_num_threads()

    # ----------------------------------------------------------------------------------------
    # questions
    # ----------------------------------------------------------------------------------------

    def _queries(self, X):
        if _is_tensor(X):
            X = X.detach().cpu().numpy()
        X = np.asarray(X)
        single = X.ndim == 1
        X = check_states(X[None] if single else X, "X", dim=self.dim)
        return X, single

    def query(self, X, k):
        """The k nearest points of each row of X.

        Shape:
            X: ``(n, d)`` -> ``dist`` ``(n, k)`` float64, ``idx`` ``(n, k)`` int64, each row
            nearest first; a single state ``(d,)`` -> ``(k,)`` and ``(k,)`` (as ``cKDTree``).
            Where fewer than k points exist (or, on HNSW, were found) a row ends in
            ``inf`` / ``-1``.
        """
        check_scalar(k, "k", numbers.Integral, low=1)
        X, single = self._queries(X)
        d, i = self._knn(X, int(k))
        return (d[0], i[0]) if single else (d, i)

    def _knn(self, X, k):
        n = len(X)
        kk = min(k, self.n)
        if kk == 0:
            d, i = np.empty((n, 0)), np.empty((n, 0), np.int64)
        elif self.backend_ == "kdtree":
            d, i = self.tree.query(X, k=kk)
            d, i = d.reshape(n, kk), i.reshape(n, kk).astype(np.int64)
        else:
            d = np.empty((n, kk))
            i = np.empty((n, kk), np.int64)
            step = self._chunk()
            for s in range(0, n, step):
                d[s:s + step], i[s:s + step] = self._search(X[s:s + step], kk)
        if kk < k:  # pad like NeighborIndex
            d = np.concatenate([d, np.full((n, k - kk), np.inf)], 1)
            i = np.concatenate([i, np.full((n, k - kk), -1, np.int64)], 1)
        return d, i

    def _search(self, X, k):
        """Candidates of faiss or torch, their distances recomputed in float64 and re-sorted."""
        if self.backend_ == "torch":
            i = self._torch_topk(X, k)
        else:
            faiss = _faiss("NeighborSearch")
            # the flat index asks for a few more, so that float32's near-ties at the k-th
            # cannot push a nearer point out; their float64 distances then decide
            kk = k if self.backend_ == "hnsw" else min(self.n, k + max(8, k // 4))
            with _faiss_threads(faiss, self._threads()):
                if self.backend_ == "hnsw":
                    self._index.hnsw.efSearch = max(self.ef_search, k)
                _, i = self._index.search(self._f32(X), kk)
            i = i.astype(np.int64)
        d, i = _recheck(self.points, X, i)
        return d[:, :k], i[:, :k]

    def _torch_topk(self, X, k):
        import torch
        P = self._torch_points
        with _torch_threads(torch, self._threads()):
            q = torch.as_tensor(X, device=P.device)
            # float64 on the device: exact candidates, the GPU's bandwidth does the rest
            d = torch.cdist(q, P)
            return torch.topk(d, k, dim=1, largest=False).indices.cpu().numpy()

    def query_radius(self, X, r, cap=None):
        """The points within distance ``r`` (``<=``) of each row of X, nearest first.

        Parameters
        ----------
        X : array (n, d) or (d,)
        r : float >= 0
        cap : int >= 1, optional
            At most this many per row (the nearest). Default: no cap on the exact backends;
            ``ball_cap`` on HNSW, which can only ask for the k nearest.

        Returns
        -------
        Ball(ptr, idx, dist, capped)
            CSR layout: row i's points are ``idx[ptr[i]:ptr[i+1]]``, their distances
            ``dist[ptr[i]:ptr[i+1]]``. ``capped[i]``: the row's answer reached its cap (or, on
            HNSW, every candidate the search returned lay within ``r``), so the ball may hold
            more. For a single state ``(d,)`` the result is that row's ``(idx, dist)`` alone,
            like ``cKDTree.query_ball_point`` (sorted by distance, not by index).

        Shape:
            X: ``(n, d)`` -> ptr ``(n + 1,)``, idx and dist ``(ptr[-1],)``, capped ``(n,)``.
        """
        check_scalar(r, "r", numbers.Real, low=0)
        if cap is not None:
            check_scalar(cap, "cap", numbers.Integral, low=1)
        elif not self.exact_:
            cap = self.ball_cap
        X, single = self._queries(X)
        ball = self._ball(X, float(r), cap)
        return (ball.idx, ball.dist) if single else ball

    def query_ball_point(self, x, r, cap=None):
        """``cKDTree.query_ball_point``'s answer, for a drop-in swap: the indices within ``r``
        of a state ``(d,)`` as one int64 array, of each row of ``(n, d)`` as a list of arrays
        (nearest first, not by index; ``cap`` as in :meth:`query_radius`)."""
        check_scalar(r, "r", numbers.Real, low=0)
        X, single = self._queries(x)
        ball = self.query_radius(X, r, cap)
        rows = np.split(ball.idx, ball.ptr[1:-1])
        return rows[0] if single else rows

    def _ball(self, X, r, cap):
        n = len(X)
        if cap is None:
            lists = self._full_balls(X, r)
            counts = np.array([len(a) for a in lists], np.int64)
            idx = np.concatenate(lists) if n else np.empty(0, np.int64)
            rows = np.repeat(np.arange(n), counts)
            dist = _pair_norms(self.points, X, idx, rows)
            ptr = np.zeros(n + 1, np.int64)
            np.cumsum(counts, out=ptr[1:])
            order = np.lexsort((idx, dist, rows))  # nearest first, ties by index
            return Ball(ptr, idx[order].astype(np.int64), dist[order], np.zeros(n, bool))
        d, i = self._knn(X, cap)
        inside = (d <= r) & (i >= 0)
        found = (i >= 0).sum(1)
        capped = (inside.sum(1) == cap) & (cap < self.n)
        if not self.exact_:  # the search's own reach, when it found fewer than asked
            capped |= (found < min(cap, self.n)) & (inside.sum(1) == found)
        ptr = np.zeros(n + 1, np.int64)
        np.cumsum(inside.sum(1), out=ptr[1:])
        return Ball(ptr, i[inside], d[inside], capped)

    def _full_balls(self, X, r):
        """Every point within r of each row (exact backends): a list of index arrays."""
        if self.backend_ == "kdtree":
            return [np.asarray(a, np.int64) for a in self.tree.query_ball_point(X, r)]
        out = []
        step = self._chunk()
        for s in range(0, len(X), step):
            q = X[s:s + step]
            rows, cols = self._range(q, r)
            keep = _pair_norms(self.points, q, cols, rows) <= r
            rows, cols = rows[keep], cols[keep]
            cut = np.searchsorted(rows, np.arange(len(q) + 1))
            out.extend(cols[cut[j]:cut[j + 1]] for j in range(len(q)))
        return out

    def _range(self, X, r):
        """Candidate (row, point) pairs within a slightly widened r, from float32 distances;
        rows ascending."""
        wide = r * (1 + 1e-4) + 1e-6  # float rounding must not drop a pair within r
        if self.backend_ == "torch":
            import torch
            with _torch_threads(torch, self._threads()):
                q = torch.as_tensor(X, device=self._torch_points.device)
                rows, cols = torch.nonzero(torch.cdist(q, self._torch_points) <= wide,
                                           as_tuple=True)
            return rows.cpu().numpy().astype(np.int64), cols.cpu().numpy().astype(np.int64)
        faiss = _faiss("NeighborSearch")
        with _faiss_threads(faiss, self._threads()):
            lims, _, cols = self._index.range_search(self._f32(X),
                                                     wide * wide + self._slack(X))
        rows = np.repeat(np.arange(len(X)), np.diff(lims.astype(np.int64)))
        return rows.astype(np.int64), cols.astype(np.int64)

    def self_join(self, r, k=0, cap=None):
        """The points' own neighbourhoods: every pair within ``r`` of each other, and each
        point's ``k`` nearest other points, in one search on faiss's backends.

        The KD-tree answers as ``cKDTree.query_pairs(r)`` and ``query(points, k + 1)`` (a
        graph built on it is the same as before this class). Elsewhere a point's ball is
        what its nearest ``max(cap, k)`` others hold within ``r``; without a cap the exact
        backends find whole balls, HNSW uses ``ball_cap``.

        Returns
        -------
        SelfJoin(pairs, knn, capped)
            ``pairs`` ``(p, 2)`` int64 with ``i < j``, each pair once; ``knn`` ``(n, k)``
            int64, nearest first, -1 where fewer were found; ``capped`` ``(n,)`` bool, the
            points whose ball the cap (or HNSW's reach) may have cut short.
        """
        check_scalar(r, "r", numbers.Real, low=0)
        check_scalar(k, "k", numbers.Integral, low=0)
        if cap is not None:
            check_scalar(cap, "cap", numbers.Integral, low=1)
        elif not self.exact_:
            cap = self.ball_cap
        n, r, k = self.n, float(r), int(max(0, min(k, self.n - 1)))
        P = self.points
        if self.backend_ == "kdtree" and cap is None:
            pairs = self.tree.query_pairs(r, output_type="ndarray").astype(np.int64)
            knn = np.empty((n, 0), np.int64)
            if k > 0:
                _, nn = self.tree.query(P, k=k + 1)
                knn = _drop_self(nn.reshape(n, k + 1).astype(np.int64), k)
            return SelfJoin(pairs, knn, np.zeros(n, bool))
        if cap is None:  # whole balls (exact), and the k nearest apart
            ball = self._ball(P, r, None)
            rows = np.repeat(np.arange(n), np.diff(ball.ptr))
            cols = ball.idx
            capped = ball.capped
            knn = _drop_self(self._knn(P, k + 1)[1], k) if k > 0 else np.empty((n, 0), np.int64)
        else:
            m = min(max(cap, k) + 1, n)
            d, i = self._knn(P, m)
            own = i == np.arange(n)[:, None]
            knn = _drop_self(i, k) if k > 0 else np.empty((n, 0), np.int64)
            inside = (d <= r) & (i >= 0) & ~own
            others = ((i >= 0) & ~own).sum(1)
            capped = (inside.sum(1) == others) & (others > 0) & (others < n - 1)
            rows, cols = np.nonzero(inside)
            cols = i[rows, cols]
        off = rows != cols
        a, b = rows[off], cols[off]
        pairs = np.unique(np.stack([np.minimum(a, b), np.maximum(a, b)], 1), axis=0)
        return SelfJoin(pairs.reshape(-1, 2).astype(np.int64), knn, capped)


def _drop_self(nn, k):
    """The first k entries of each row that are not the row's own index (the KD-tree's rule
    of ``TSDLGraph.build``: the own entry is dropped wherever it stands)."""
    own = nn == np.arange(len(nn))[:, None]
    keep = np.argsort(own, axis=1, kind="stable")[:, :k]
    return np.take_along_axis(nn, keep, 1)


def _recheck(P, X, i):
    """Float64 distances of the candidates ``i`` ``(n, k)`` (-1 none), re-sorted (ties by
    index); -1 candidates go last at inf."""
    valid = i >= 0
    d = np.empty(i.shape)
    # in blocks of rows: the differences of all rows at once are (n, k, dim) floats, 14 GB
    # for the 33 nearest of 1M states in 55 dimensions
    step = max(1, (1 << 22) // max(1, i.shape[1] * P.shape[1]))
    for a in range(0, len(i), step):
        diff = P[np.maximum(i[a:a + step], 0)] - X[a:a + step, None, :]
        d[a:a + step] = np.sqrt(np.einsum("ijk,ijk->ij", diff, diff))
    d[~valid] = np.inf
    i = np.where(valid, i, -1)
    order = _row_order(d, i)
    return np.take_along_axis(d, order, 1), np.take_along_axis(i, order, 1)


def _row_order(d, i):
    """Per row: by distance, then by index (-1 last among equals)."""
    key_i = np.where(i >= 0, i, np.iinfo(np.int64).max)
    o = np.argsort(key_i, axis=1, kind="stable")
    o2 = np.argsort(np.take_along_axis(d, o, 1), axis=1, kind="stable")
    return np.take_along_axis(o, o2, 1)


def _pair_norms(P, X, cols, rows):
    out = np.empty(len(cols))
    for s in range(0, len(cols), 1 << 20):
        diff = P[cols[s:s + (1 << 20)]] - X[rows[s:s + (1 << 20)]]
        out[s:s + (1 << 20)] = np.sqrt(np.einsum("ij,ij->i", diff, diff))
    return out


def _faiss(what):
    return require("faiss", what)


def _is_tensor(x):
    return type(x).__module__.startswith("torch") and hasattr(x, "detach")


def _is_cuda_tensor(x):
    return _is_tensor(x) and x.device.type == "cuda"


def _is_cuda(device):
    return device is not None and str(device).startswith("cuda")


@contextlib.contextmanager
def _using_threads(get, set_, n):
    """A library's thread count (faiss's OpenMP, torch's) for one call, restored after."""
    old = get()
    set_(n)
    try:
        yield
    finally:
        set_(old)


def _faiss_threads(faiss, n):
    return _using_threads(faiss.omp_get_max_threads, faiss.omp_set_num_threads, n)


def _torch_threads(torch, n):
    return _using_threads(torch.get_num_threads, torch.set_num_threads, n)
