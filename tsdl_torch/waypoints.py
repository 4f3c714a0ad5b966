"""Waypoints: a distance chained through short hops of another, at test time.

A network fitted to the graph's distances is accurate over short hops and can be far off over
long ones: on giant navigate it gives 154 steps where a wall makes the way 238. A quasimetric
obeys the triangle inequality, so a chain of its hops is never shorter than its direct answer;
chains of hops between states near in space follow the free space around the walls.
:class:`WaypointDistance` computes such chains over a few thousand waypoints (dataset states)
with one small shortest-path search per target: the test-time graph search of the field,
over a graph of waypoints built from the distance, not the TSDL graph.
"""
from __future__ import annotations

import numbers

import numba
import numpy as np
from numba import njit
from scipy.sparse import csr_matrix
from scipy.spatial import cKDTree

from ._checks import check_scalar, check_states
from ._search import multi_source_rows
from .checkpoint import arrays, object_from_payload, object_payload, register, tensors
from .distances import Distance, NeighborIndex, SourceSet, _check_k, _Saveable


@register("WaypointDistance")
class WaypointDistance(_Saveable, Distance):
    """A distance chained through waypoints: the shortest chain of hops of ``distance``.

    A hop joins a state and one of its ``k`` L2-nearest waypoints: from a source x to one of
    x's, from a waypoint to one of its own, and into a target y from one of y's. Each hop weighs
    its ``distance``; the chain's length is their sum, and the answer from x to y is the
    shortest chain, or ``distance(x, y)`` itself where y lies within x's hop reach (no farther
    from x in L2 than x's k-th nearest waypoint) and that is shorter. Unreachable: ``inf``.

    Over the waypoints the hops are computed once (``n_waypoints * k`` pairs). For fixed
    sources (``sources(X)``, as :class:`~tsdl_torch.GoalReacher` holds them) their hops out are
    computed once too, and each target then costs one search over the waypoints plus a minimum
    over ``k`` hops a source: at a million sources and 4,096 waypoints, tens of milliseconds.
    Meant for a distance whose pairs are cheap (the network, L2); over the exact graph every
    distinct hop end is a graph search.

    Parameters
    ----------
    distance : Distance
        The distance of the hops.
    waypoints : array (m, d)
        The waypoints, e.g. a random subset of the dataset's states (:meth:`from_transitions`);
        repeated rows count once.
    k : int >= 1
        L2-nearest waypoints each state hops to (or from).
    scale : array (d,), optional
        Divide states by this for the L2 neighbours (default: as given).

    Attributes
    ----------
    waypoints_ : ndarray (m, d)
        The distinct waypoints.
    hops_ : scipy.sparse.csr_matrix (m, m)
        The hops among waypoints (row: from, column: to), finite ones only.
    """

    def __init__(self, distance, waypoints, k=16, scale=None):
        if not isinstance(distance, Distance):
            raise ValueError(f"distance must be a tsdl_torch Distance; got "
                             f"{type(distance).__name__}")
        W = np.unique(check_states(waypoints, "waypoints", dim=distance.dim), axis=0)
        if len(W) < 2:
            raise ValueError(f"waypoints must hold at least 2 distinct states; got {len(W)}")
        self.distance, self.waypoints_ = distance, W
        self.dim = W.shape[1]
        self.k = check_scalar(k, "k", numbers.Integral, low=1)
        self.scale = None if scale is None else np.asarray(scale, np.float64)
        if self.scale is not None and (self.scale.shape != (self.dim,)
                                       or not np.all(self.scale > 0)):
            raise ValueError(f"scale must hold {self.dim} positive numbers; got {scale!r}")
        self._k = min(self.k, len(W) - 1)
        self.tree_ = cKDTree(self._z(W))
        # each waypoint's hops to its k nearest others (the first neighbour is itself)
        _, nb = self.tree_.query(self._z(W), k=self._k + 1)
        src = np.repeat(np.arange(len(W)), self._k)
        dst = nb[:, 1:].reshape(-1)
        self._from_w = distance.sources(W)
        w = self._from_w.pairs(src, W, dst)
        ok = np.isfinite(w)
        self.hops_ = csr_matrix((w[ok], (src[ok], dst[ok])), shape=(len(W), len(W)))
        t = self.hops_.T.tocsr()  # searched from the targets' side
        t.sort_indices()
        self._reversed = (t.indptr.astype(np.int64), t.indices.astype(np.int64),
                          t.data.astype(np.float64))

    @classmethod
    def from_transitions(cls, distance, transitions, n_waypoints=4096, k=16, seed=0,
                         scale=None, spread=True):
        """About ``n_waypoints`` of the batch's distinct observations (random by ``seed``).

        With ``spread`` (the default), one random observation per occupied cell of a grid over
        the (scaled) states, its cell size chosen so that about ``n_waypoints`` cells hold
        states: waypoints as dense in thinly visited space as in crowded space. Drawn
        uniformly instead, they crowd where the data does (an agent hovering at its goal), and
        each waypoint's nearest are all in its own crowd, cut off from the rest: on medium
        stitch a third of the states then reached no goal.
        """
        n_waypoints = check_scalar(n_waypoints, "n_waypoints", numbers.Integral, low=2)
        obs = np.unique(transitions.observations, axis=0)
        rng = np.random.default_rng(seed)
        if spread and len(obs) > n_waypoints:
            pick = _one_per_cell(obs if scale is None else obs / np.asarray(scale, float),
                                 n_waypoints, rng)
        else:
            pick = rng.choice(len(obs), min(n_waypoints, len(obs)), replace=False)
        return cls(distance, obs[np.sort(pick)], k=k, scale=scale)

    def __repr__(self):
        return (f"WaypointDistance({self.distance!r}, n_waypoints={len(self.waypoints_)}, "
                f"k={self.k})")

    def _z(self, X):
        return X if self.scale is None else X / self.scale

    def _near(self, X):
        """Each row's k nearest waypoints and the L2 distance of the k-th (its hop reach)."""
        r, nb = self.tree_.query(self._z(X), k=self._k)
        return nb.reshape(len(X), self._k), r.reshape(len(X), self._k)[:, -1]

    def _to_targets(self, Y):
        """``(m_waypoints, len(Y))``: the shortest chain from each waypoint into each target."""
        nb, _ = self._near(Y)
        # into y from each of y's nearest waypoints: one search a target, started at those
        # waypoints with their hop as the start distance, over the reversed hops
        hop_in = self._from_w.pairs(nb.reshape(-1), Y, np.repeat(np.arange(len(Y)), self._k))
        ptr = np.arange(len(Y) + 1, dtype=np.int64) * self._k
        R = multi_source_rows(*self._reversed, ptr, nb.reshape(-1).astype(np.int64),
                              hop_in, np.arange(len(self.waypoints_), dtype=np.int64),
                              4 * numba.get_num_threads())
        return R.T

    def pairwise(self, X, Y):
        return self.sources(X).to(Y)

    def sources(self, X):
        return _WaypointSources(self, self._states(X, "X"))

    def index(self, targets):
        return _BruteIndex(self, self._states(targets, "targets"))

    def _payload(self):
        return dict(distance=object_payload(self.distance, "the WaypointDistance's distance"),
                    waypoints=tensors(self.waypoints_), k=self.k, scale=tensors(self.scale))

    @classmethod
    def _from_payload(cls, data, device=None):
        return cls(object_from_payload(data["distance"], device), arrays(data["waypoints"]),
                   k=data["k"], scale=arrays(data["scale"]))


class _WaypointSources(SourceSet):
    """Fixed sources: their hops out to their nearest waypoints, computed once."""

    def __init__(self, distance, X):
        super().__init__(distance, X)
        self.base = distance.distance.sources(X)
        self.nb, self.reach = distance._near(X)
        self.zX = distance._z(X)
        k = distance._k
        self.hop_out = self.base.pairs(np.repeat(np.arange(len(X)), k), distance.waypoints_,
                                       self.nb.reshape(-1)).reshape(len(X), k)

    def to(self, Y):
        wd = self.distance
        Y = wd._states(Y, "Y")
        V = wd._to_targets(Y)  # (m_waypoints, len(Y))
        D, direct = _chains(self.hop_out, self.nb, V, self.zX, wd._z(Y), self.reach)
        r, c = np.nonzero(direct)
        if len(r):
            D[r, c] = np.minimum(D[r, c], self.base.pairs(r, Y, c))
        return D


def _cell_count(C):
    """The distinct rows of the integer cells ``C`` (n, d), counted by one 64-bit hash a row
    (wrapping products with fixed odd multipliers; a collision needs about 2^32 cells): a
    row-wise unique in 55 dimensions took 3 s at 100k rows, 78 s for a bisection's 24."""
    mult = np.random.default_rng(0).integers(1, 2 ** 62, size=C.shape[1]) | 1
    return len(np.unique(C @ mult))


def _one_per_cell(Z, n, rng):
    """Rows of ``Z``, one random row per occupied cell of a grid whose cell size (found by
    bisection on a sample of rows) makes about ``n`` cells occupied; at most ``n`` rows."""
    lo = Z.min(axis=0)
    sample = Z[rng.choice(len(Z), min(len(Z), 100_000), replace=False)]

    def cells(P, h):
        return np.floor((P - lo) / h).astype(np.int64)

    large = float(np.ptp(Z, axis=0).max()) or 1.0
    small = large * 1e-6
    for _ in range(24):  # the occupied cells of the sample fall as the cell size grows
        h = np.sqrt(small * large)
        if _cell_count(cells(sample, h)) > n:
            small = h
        else:
            large = h
    order = rng.permutation(len(Z))  # the first row of each cell in a random order
    _, first = np.unique(cells(Z[order], large), axis=0, return_index=True)
    pick = order[first]
    return pick if len(pick) <= n else rng.choice(pick, n, replace=False)


@njit(cache=True)
def _chains(hop_out, nb, V, zX, zY, reach):
    """``D[i, t] = min_j hop_out[i, j] + V[nb[i, j], t]`` and where target t lies within
    source i's reach (L2), in one pass over the sources (numpy's took 0.6 s a target at 1M
    sources, 16 hops each)."""
    n, k = nb.shape
    m, d = zY.shape
    D = np.full((n, m), np.inf)
    direct = np.zeros((n, m), np.bool_)
    for i in range(n):
        for t in range(m):
            best = np.inf
            for j in range(k):
                v = hop_out[i, j] + V[nb[i, j], t]
                if v < best:
                    best = v
            D[i, t] = best
            gap = 0.0
            for c in range(d):
                gap += (zX[i, c] - zY[t, c]) ** 2
            direct[i, t] = gap <= reach[i] * reach[i]
    return D, direct


class _BruteIndex(NeighborIndex):
    """k nearest targets by the whole matrix, in blocks of query rows (a block's matrix near
    16M entries)."""

    def __init__(self, distance, targets):
        self.distance, self.targets, self.n_targets = distance, targets, len(targets)

    def query(self, X, k):
        _check_k(k)
        X = self.distance._states(X, "X")
        k_eff = min(k, self.n_targets)
        d = np.full((len(X), k), np.inf)
        i = np.full((len(X), k), -1, np.int64)
        rows = max(1, (1 << 24) // max(1, self.n_targets))
        for a in range(0, len(X), rows):
            D = self.distance.pairwise(X[a:a + rows], self.targets)
            o = np.argsort(D, axis=1, kind="stable")[:, :k_eff]
            d[a:a + rows, :k_eff] = np.take_along_axis(D, o, 1)
            i[a:a + rows, :k_eff] = np.where(np.isfinite(d[a:a + rows, :k_eff]), o, -1)
        return d, i
