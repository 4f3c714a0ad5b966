"""The one distance interface, its exact implementations (L2 and the TSDL graph), and the
experimental ``EpisodeBound``, which caps any distance by the steps along the batch's own
episodes.

Every distance answers two questions, so that DkNN, the benchmarks and the experiments never ask
which kind they hold:

* ``pairwise(X, Y)``: the directed distances from each row of X to each row of Y.
* ``index(targets).query(X, k)``: the k nearest of a fixed set of target states from each query
  state, with their distances. DkNN builds one index per action over the sample states taken with
  that action.
"""
from __future__ import annotations

import numbers

import numba
import numpy as np
from scipy.spatial.distance import cdist

from ._checks import check_scalar, check_states
from ._search import bounded_knn, merge_landmarks, multi_source_rows
from .checkpoint import arrays, load_object, register, save_object, tensors
from .graph import TSDLGraph, _row_keys
from .neighbors import NeighborSearch


class Distance:
    """Base class: a (possibly asymmetric) distance between states of dimension ``dim``.

    Subclasses implement :meth:`pairwise` and :meth:`index`.
    """

    dim = None  # state dimension, when the distance knows it
    #: The waypoints :class:`~tsdl_torch.GoalReacher` chains this distance through by
    #: default (its ``waypoints="auto"``); None: none, the distance as it is.
    goal_waypoints = None

    def pairwise(self, X, Y):
        """Directed distances from each row of X to each row of Y.

        Shape:
            X: ``(n, d)``, Y: ``(m, d)`` -> ``(n, m)``. Unreachable pairs are ``inf``.
        """
        raise NotImplementedError

    def index(self, targets):
        """Prepare k-nearest-target queries over ``targets`` ``(m, d)``; returns a NeighborIndex."""
        raise NotImplementedError

    def sources(self, X):
        """Prepare distances from a fixed set of states ``X`` ``(n, d)`` to any targets, for
        many sources and few targets (acting toward a goal): ``sources(X).to(Y)`` is
        ``pairwise(X, Y)``, with what depends on X alone done once. Returns a SourceSet."""
        return SourceSet(self, self._states(X, "X"))

    def _states(self, X, name):
        X = np.asarray(X)
        if X.ndim == 1:
            X = X[None]
        return check_states(X, name, dim=self.dim)


def check_distance_and_batch(distance, transitions):
    """Raise ``ValueError`` unless ``distance`` is a Distance and ``transitions`` a Transitions
    batch (what a policy learned from a distance and its batch takes)."""
    from .data import Transitions
    if not isinstance(distance, Distance):
        raise ValueError(f"distance must be a tsdl_torch Distance; got "
                         f"{type(distance).__name__}")
    if not isinstance(transitions, Transitions):
        raise ValueError(f"transitions must be a Transitions batch; got "
                         f"{type(transitions).__name__}")


class SourceSet:
    """Distances from a fixed set of sources to any targets (made by ``Distance.sources``).

    This base answers through ``pairwise``; a distance that can prepare its sources (the
    graph's search ends, the network's latents) returns its own subclass.
    """

    def __init__(self, distance, X):
        self.distance, self.X = distance, X

    def __len__(self):
        return len(self.X)

    def to(self, Y):
        """Distances from every source to each row of ``Y``.

        Shape:
            Y: ``(m, d)`` or ``(d,)`` -> ``(n_sources, m)``.
        """
        return self.distance.pairwise(self.X, Y)

    def pairs(self, rows, Y, cols):
        """Distances of listed pairs: from source ``rows[p]`` to ``Y[cols[p]]``.

        This base answers through :meth:`to`, one target row at a time for each distinct
        ``cols`` (a graph search each); the network and L2 answer pair by pair.

        Shape:
            rows, cols: ``(p,)`` int, Y: ``(m, d)`` -> ``(p,)`` float.
        """
        rows, cols, Y = self._pair_args(rows, Y, cols)
        out = np.empty(len(rows))
        order = np.argsort(cols, kind="stable")
        starts = np.flatnonzero(np.r_[True, np.diff(cols[order]) != 0])
        # distinct targets in blocks, so that a block's matrix stays near 16M entries
        block = max(1, (1 << 24) // max(1, len(self)))
        for b in range(0, len(starts), block):
            lo, hi = starts[b], starts[b + block] if b + block < len(starts) else len(order)
            p = order[lo:hi]
            uc, at = np.unique(cols[p], return_inverse=True)
            out[p] = self.to(Y[uc])[rows[p], at.reshape(-1)]
        return out

    def _pair_args(self, rows, Y, cols):
        Y = self.distance._states(Y, "Y")
        rows, cols = np.asarray(rows, np.int64).reshape(-1), np.asarray(cols, np.int64).reshape(-1)
        if rows.shape != cols.shape:
            raise ValueError(f"rows and cols must have the same length; got {len(rows)} and "
                             f"{len(cols)}")
        for name, a, n in (("rows", rows, len(self)), ("cols", cols, len(Y))):
            if len(a) and (a.min() < 0 or a.max() >= n):
                raise ValueError(f"{name} must index 0..{n - 1}; got values from {a.min()} to "
                                 f"{a.max()}")
        return rows, cols, Y


class NeighborIndex:
    """k-nearest-target search over a fixed set of targets (made by ``Distance.index``)."""

    n_targets = 0

    def query(self, X, k):
        """The k nearest targets of each row of X.

        Shape:
            X: ``(n, d)`` or ``(d,)`` -> ``dist`` ``(n, k)`` float, ``idx`` ``(n, k)`` int, each row
            sorted by distance. Where fewer than k targets are reachable the row is padded with
            ``inf`` / ``-1``.
        """
        raise NotImplementedError


def _check_k(k):
    return check_scalar(k, "k", numbers.Integral, low=1)


class _Saveable:
    """``save`` / ``load`` through the checkpoint format, for the distances that register."""

    def save(self, path):
        """Write the distance to one checkpoint file (``tsdl_torch.load`` reads it back)."""
        save_object(self, path)

    @classmethod
    def load(cls, path, device=None):
        return load_object(cls, path, device)


@register("L2Distance")
class L2Distance(_Saveable, Distance):
    """Ambient L2 distance, optionally on scaled features (``x / scale``); symmetric."""

    def __init__(self, scale=None):
        self.scale = None if scale is None else np.asarray(scale, dtype=np.float64)
        if self.scale is not None:
            if self.scale.ndim != 1 or not np.all(np.isfinite(self.scale)) or np.any(self.scale <= 0):
                raise ValueError(f"scale must be a 1-D array of positive finite numbers; got {scale!r}")
            self.dim = len(self.scale)

    @classmethod
    def standardized(cls, transitions):
        """L2 on features divided by their std over a batch's observed states (the space of a
        graph built with ``standardize=True``)."""
        from .graph import _feature_scale
        return cls(scale=_feature_scale(np.concatenate([transitions.observations,
                                                        transitions.next_observations])))

    def _z(self, X, name):
        X = self._states(X, name)
        return X if self.scale is None else X / self.scale

    def pairwise(self, X, Y):
        return cdist(self._z(X, "X"), self._z(Y, "Y"))

    def sources(self, X):
        return _L2Sources(self, self._states(X, "X"))

    def index(self, targets):
        return _L2Index(self, self._z(targets, "targets"))

    def __repr__(self):
        return "L2Distance()" if self.scale is None else f"L2Distance(scale={self.scale.tolist()})"

    def _payload(self):
        return tensors(dict(scale=self.scale))

    @classmethod
    def _from_payload(cls, data, device=None):
        return cls(scale=arrays(data)["scale"])


class _L2Sources(SourceSet):
    def pairs(self, rows, Y, cols):
        rows, cols, Y = self._pair_args(rows, Y, cols)
        d = self.distance
        return np.linalg.norm(d._z(self.X[rows], "X") - d._z(Y[cols], "Y"), axis=1)


class _L2Index(NeighborIndex):
    def __init__(self, dist, z):
        self.distance, self.n_targets = dist, len(z)
        self.search = NeighborSearch(z, exact=True)

    def query(self, X, k):
        _check_k(k)
        z = self.distance._z(X, "X")
        if z.shape[1] != self.search.dim:
            raise ValueError(f"X must have {self.search.dim} features like the targets; got "
                             f"{z.shape[1]}")
        return self.search.query(z, k)


@register("GraphDistance")
class GraphDistance(_Saveable, Distance):
    """Exact TSDL distance: directed shortest paths in a :class:`TSDLGraph`.

    Observed states (those the graph was built from, or mapped to a representative by
    :func:`~tsdl_torch.sparsify`) get exact shortest-path distances. A novel source state s is
    answered with the landmark extension of chapter 5, the out-of-sample step of Landmark ISOMAP:
    with N_s its ``k_landmark`` L2-nearest nodes and ``d_max`` the largest of those L2 distances,
    ``d(s, t) = min_{s' in N_s} d2(s, s') / d_max + d(s', t)``. A novel target state t is handled
    the same way at the other end: ``d(s, t) = min_{t' in N_t} d(s, t') + d2(t', t) / d_max``.

    k-nearest queries use the bounded search kernel: Dijkstra from each query node stopped once k
    targets are settled, never an N x N matrix. An observed state whose search reaches no target
    at all (a dead end: a terminal state, the last state of a truncated episode) is answered through
    the landmark extension over its nearest *other* nodes, as if it were novel;
    ``n_fallback_`` of the index counts such rows.

    Parameters
    ----------
    graph : TSDLGraph
    k_landmark : int >= 1
        Number of L2-nearest nodes used by the landmark extension.
    progress : bool
        Show a progress bar while large neighbour tables are computed.
    """

    def __init__(self, graph, k_landmark=5, progress=False):
        if not isinstance(graph, TSDLGraph):
            raise ValueError(f"graph must be a TSDLGraph; got {type(graph).__name__}")
        self.graph = graph
        self.k_landmark = check_scalar(k_landmark, "k_landmark", numbers.Integral, low=1)
        self.progress = progress
        self.dim = graph.states_.shape[1]
        self._search = None
        a = graph.adjacency_
        self._csr = (a.indptr.astype(np.int64), a.indices.astype(np.int64),
                     a.data.astype(np.float64))
        self._memo = None

    def __repr__(self):
        return f"GraphDistance({self.graph!r}, k_landmark={self.k_landmark})"

    def _payload(self):
        return dict(graph=self.graph._payload(), k_landmark=self.k_landmark)

    @classmethod
    def _from_payload(cls, data, device=None):
        return cls(TSDLGraph._from_payload(data["graph"]), k_landmark=data["k_landmark"])

    @property
    def search_(self):
        """The landmarks' exact neighbour search over the graph's scaled nodes
        (:class:`~tsdl_torch.neighbors.NeighborSearch`: a KD-tree in low dimension, faiss's
        exact index beyond), built at the first novel state."""
        if self._search is None:
            self._search = NeighborSearch(self.graph.states_ / self.graph.scale_, exact=True)
        return self._search

    def landmarks(self, X, exclude=None):
        """Landmark nodes of each row of X and their offsets ``d2 / d_max``.

        Shape:
            X: ``(n, d)`` -> nodes ``(n, L)`` int, offsets ``(n, L)`` float, ``L = min(k_landmark,
            n_nodes)``. ``exclude`` (``(n,)`` node ids or -1) drops a row's own node.
        """
        n_nodes = self.graph.n_nodes
        L = min(self.k_landmark, n_nodes - (exclude is not None))
        if L < 1:
            return np.empty((len(X), 0), np.int64), np.empty((len(X), 0))
        extra = 1 if exclude is not None else 0
        d, i = self.search_.query(X / self.graph.scale_, k=L + extra)
        if exclude is not None:
            drop = i == np.asarray(exclude)[:, None]
            # keep the first L entries that are not the row's own node
            keep = np.argsort(drop, axis=1, kind="stable")[:, :L]
            d, i = np.take_along_axis(d, keep, 1), np.take_along_axis(i, keep, 1)
        dmax = d.max(axis=1, keepdims=True)
        off = np.divide(d, dmax, out=np.zeros_like(d), where=dmax > 0)
        return i.astype(np.int64), off

    def _locate(self, X):
        """Nodes of the rows of X (-1 novel) and the landmarks of the novel rows.

        DkNN asks once per action about the same state while acting, so the answer for the last
        small batch is kept.
        """
        key = X.tobytes() if len(X) <= 16 else None
        if key is not None and self._memo is not None and self._memo[0] == key:
            return self._memo[1]
        nodes = self.graph.node_of(X)
        lm, off = self.landmarks(X[nodes < 0])
        if key is not None:
            self._memo = (key, (nodes, lm, off))
        return nodes, lm, off

    def pairwise(self, X, Y):
        """Directed distances from each row of X to each row of Y.

        One search per row of the smaller side: forward searches from the rows of X, or, when
        Y has fewer rows, searches of the reversed graph from the rows of Y (the distances *to*
        them). A novel row starts its search at its landmarks with their offsets, so it costs
        one search too. Each search stops once it has settled every node the other side needs.

        Shape:
            X: ``(n, d)``, Y: ``(m, d)`` -> ``(n, m)``. Unreachable pairs are ``inf``.
        """
        X, Y = self._states(X, "X"), self._states(Y, "Y")
        (xs, xrow, xnovel), (ys, yrow, ynovel) = self._ends(X), self._ends(Y)
        if len(xs[0]) <= len(ys[0]):  # as many searches as the smaller side has distinct ends
            D = self._rows(self._csr, xs, ys)
        else:
            D = self._rows(self._csr_reversed(), ys, xs).T
        D = D[np.ix_(xrow, yrow)]
        if xnovel.any() and ynovel.any():  # a novel state is 0 from itself
            xi, yi = np.flatnonzero(xnovel), np.flatnonzero(ynovel)
            same = _row_keys(X[xi])[:, None] == _row_keys(Y[yi])[None, :]
            r, c = np.nonzero(same)
            D[xi[r], yi[c]] = 0.0
        return D

    def _ends(self, X):
        """The distinct ends of the rows of X for a search: ``(start_ptr, start_nodes,
        start_off, counts)`` in the CSR layout the kernel reads (an observed node once, at 0;
        each novel row as its landmarks with their offsets), the end of each row, and which
        rows are novel."""
        nodes = self.graph.node_of(X)
        novel = nodes < 0
        lm, off = self.landmarks(X[novel])
        observed, obs_end = np.unique(nodes[~novel], return_inverse=True)
        n_obs, n_nov, L = len(observed), int(novel.sum()), lm.shape[1]
        row_end = np.empty(len(X), np.int64)
        row_end[~novel] = obs_end.reshape(-1)
        row_end[novel] = n_obs + np.arange(n_nov)
        counts = np.r_[np.ones(n_obs, np.int64), np.full(n_nov, L, np.int64)]
        ptr = np.zeros(n_obs + n_nov + 1, np.int64)
        np.cumsum(counts, out=ptr[1:])
        start = np.concatenate([observed, lm.reshape(-1)]).astype(np.int64)
        start_off = np.concatenate([np.zeros(n_obs), off.reshape(-1)])
        return (ptr, start, start_off, counts), row_end, novel

    def _rows(self, csr, src, dst, columns=None):
        """``(source ends, destination ends)``: from each source end (a start set) to each
        destination end (its node, or the min over its landmarks of distance plus offset);
        ``csr`` the graph, or the reversed graph with the two sides swapped. ``columns``: the
        destination ends' distinct nodes and inverse (``np.unique``), when the caller keeps
        them."""
        s_ptr, s_nodes, s_off, _ = src
        d_ptr, d_nodes, d_off, d_counts = dst
        cols, inv = columns or np.unique(d_nodes, return_inverse=True)
        R = multi_source_rows(*csr, s_ptr, s_nodes, s_off, cols, 4 * numba.get_num_threads())
        if not len(d_counts):
            return R[:, :0]
        C = R[:, inv.reshape(-1)]
        if (d_counts == 1).all():  # observed ends only: the node's own column
            return C
        # the min over each end's landmarks of the distance plus the offset
        return np.minimum.reduceat(C + d_off[None, :], d_ptr[:-1], axis=1)

    def sources(self, X):
        """Fixed sources for targets given later: their search ends are found once, and
        ``to(Y)`` searches the reversed graph from the rows of Y (one search a row), so a
        million sources to one goal cost one search."""
        return _GraphSources(self, self._states(X, "X"))

    def _csr_reversed(self):
        if getattr(self, "_csr_T", None) is None:
            t = self.graph.adjacency_.T.tocsr()
            t.sort_indices()
            self._csr_T = (t.indptr.astype(np.int64), t.indices.astype(np.int64),
                           t.data.astype(np.float64))
        return self._csr_T

    def index(self, targets):
        return _GraphIndex(self, self._states(targets, "targets"))

    def search(self, sources, index, k):
        """Bounded search from graph nodes ``sources`` to the targets of ``index`` (top-k)."""
        n_threads = numba.get_num_threads()
        out_d = np.empty((len(sources), k))
        out_i = np.empty((len(sources), k), np.int64)
        step = max(4096, len(sources) // 20)
        from tqdm.auto import tqdm
        bar = tqdm(total=len(sources), desc="bounded search", leave=False,
                   disable=not self.progress or len(sources) < 20000)
        for s in range(0, len(sources), step):
            out_d[s:s + step], out_i[s:s + step] = bounded_knn(
                *self._csr, sources[s:s + step], index.tptr, index.tidx, k, 8 * n_threads)
            bar.update(len(sources[s:s + step]))
        bar.close()
        return out_d, out_i


class _GraphSources(SourceSet):
    def __init__(self, distance, X):
        super().__init__(distance, X)
        self.ends, self.row_end, self.novel = distance._ends(X)
        # once, not at every goal: at a million sources np.unique took 28 ms of a 0.33 s goal
        self._columns = np.unique(self.ends[1], return_inverse=True)

    def to(self, Y):
        d = self.distance
        Y = d._states(Y, "Y")
        ends, row_end, novel = d._ends(Y)
        D = d._rows(d._csr_reversed(), ends, self.ends, self._columns).T[
            np.ix_(self.row_end, row_end)]
        if self.novel.any() and novel.any():  # a novel state is 0 from itself
            xi, yi = np.flatnonzero(self.novel), np.flatnonzero(novel)
            r, c = np.nonzero(_row_keys(self.X[xi])[:, None] == _row_keys(Y[yi])[None, :])
            D[xi[r], yi[c]] = 0.0
        return D


class _GraphIndex(NeighborIndex):
    """Targets placed on graph nodes, with a per-node cache of bounded-search results."""

    def __init__(self, distance, targets):
        self.distance = distance
        self.n_targets = len(targets)
        nodes = distance.graph.node_of(targets)
        if (nodes < 0).any():
            bad = int(np.argmax(nodes < 0))
            raise ValueError(f"targets must be observed states of the graph; row {bad} "
                             f"({targets[bad].tolist()}) is not")
        order = np.argsort(nodes, kind="stable")
        self.tidx = order.astype(np.int64)
        self.tptr = np.zeros(distance.graph.n_nodes + 1, np.int64)
        np.cumsum(np.bincount(nodes, minlength=distance.graph.n_nodes), out=self.tptr[1:])
        self._k = None
        self.n_fallback_ = 0

    def _rows(self, nodes, k):
        """Make sure the cache holds the top-k of every node in ``nodes``."""
        if self._k != k:
            n = self.distance.graph.n_nodes
            self._k, self._have = k, np.zeros(n, bool)
            self._d, self._i = np.empty((n, k)), np.empty((n, k), np.int64)
        need = np.unique(nodes[~self._have[nodes]])
        if len(need):
            self._d[need], self._i[need] = self.distance.search(need, self, k)
            self._have[need] = True

    def _via_landmarks(self, X, k, exclude=None):
        lm, off = self.distance.landmarks(X, exclude)
        self._rows(lm.ravel(), k)
        return merge_landmarks(lm, off, self._d, self._i, k)

    def query(self, X, k):
        _check_k(k)
        X = self.distance._states(X, "X")
        nodes, lm, off = self.distance._locate(X)
        obs = nodes >= 0
        d = np.empty((len(X), k))
        i = np.empty((len(X), k), np.int64)
        if obs.any():
            self._rows(nodes[obs], k)
            d[obs], i[obs] = self._d[nodes[obs]], self._i[nodes[obs]]
            dead = obs & (i[:, 0] < 0)
            if dead.any() and self.n_targets:
                d[dead], i[dead] = self._via_landmarks(X[dead], k, exclude=nodes[dead])
                self.n_fallback_ += int(dead.sum())
        if (~obs).any():
            self._rows(lm.ravel(), k)
            d[~obs], i[~obs] = merge_landmarks(lm, off, self._d, self._i, k)
        return d, i


class EpisodeBound(Distance):
    """A distance capped by the steps along the batch's own episodes.

    Every transition edge of the TSDL graph weighs 1, so if state y comes j steps after state x
    in one of the batch's episodes, the exact distance from x to y is at most j. This wrapper
    answers ``min(distance(x, y), j)`` for such pairs and ``distance(x, y)`` for every other
    pair. It keeps no graph: only the order of the batch's states, which DkNN holds anyway. It
    is meant for learned distances (``QuasimetricDistance``), whose k nearest samples of a batch
    state often miss its own successors; an exact ``GraphDistance`` already obeys the bound, and
    on ``L2Distance`` a step count is in the wrong unit. The result is not a quasimetric (a path
    that mixes the two may break the triangle inequality); DkNN does not need one.

    Experimental: it raises a learned distance's recall of the true nearest samples, but not
    DkNN's returns, so nothing applies it by default (docs/design.md, "EpisodeBound is off by
    default").

    A state counts as a batch state when it equals (exactly) an observation or next observation
    of ``transitions``; a state that occurs more than once keeps one occurrence (the bound from
    it is still an upper bound on the exact distance). Novel states get ``distance`` alone.

    Parameters
    ----------
    distance : Distance
    transitions : Transitions
        With ``episodes``; each episode's rows in time order (each next observation is the next
        row's observation), as ``collect`` returns them.
    """

    _EPISODE_STRIDE = 1 << 32  # position = episode * stride + step: one integer per state

    def __init__(self, distance, transitions):
        from .data import Transitions
        from .graph import RowLookup
        check_distance_and_batch(distance, transitions)
        if transitions.episodes is None:
            raise ValueError("transitions must carry episodes (Transitions(..., episodes=...)) "
                             "for the steps along them; got episodes=None")
        if distance.dim is not None and distance.dim != transitions.state_dim:
            raise ValueError(f"transitions must have states of dimension {distance.dim} like the "
                             f"distance; got {transitions.state_dim}")
        self.distance, self.dim = distance, transitions.state_dim
        ep = np.asarray(transitions.episodes, np.int64)
        order = np.argsort(ep, kind="stable")  # each episode's rows, in their batch order
        first = np.r_[True, ep[order][1:] != ep[order][:-1]]
        step = np.arange(len(ep)) - np.maximum.accumulate(np.where(first, np.arange(len(ep)), 0))
        cont = ~first[1:]
        broken = np.flatnonzero(cont & np.any(transitions.next_observations[order[:-1]]
                                              != transitions.observations[order[1:]], axis=1))
        if len(broken):
            i = order[broken[0]]
            raise ValueError(f"transitions must list each episode in time order; episode "
                             f"{ep[i]}: row {i}'s next observation is not the observation of "
                             f"row {order[broken[0] + 1]}, its episode's next row")
        pos = np.empty(len(ep), np.int64)
        pos[order] = (ep[order] - ep.min()) * self._EPISODE_STRIDE + step
        # a next observation is its episode's next observation, at the same position, except
        # at the episode's end
        self._lookup = RowLookup(np.concatenate([transitions.observations,
                                                 transitions.next_observations]),
                                 np.concatenate([pos, pos + 1]))

    def __repr__(self):
        return f"EpisodeBound({self.distance!r})"

    def _steps(self, px, py):
        """Steps from the positions ``px`` ``(n, 1)`` to ``py`` (broadcasting with it): inf where
        the second state does not follow the first in one episode, or either is not a batch
        state (position -1)."""
        j = py - px
        same = px // self._EPISODE_STRIDE == py // self._EPISODE_STRIDE
        ok = (px >= 0) & (py >= 0) & same & (j >= 0)
        return np.where(ok, j, np.inf)

    def steps(self, X, Y):
        """The bound alone: steps from each row of X to each row of Y along one of the batch's
        episodes, inf where there is none (so ``pairwise`` is ``min(distance.pairwise, steps)``,
        and a caller that holds the base matrix already caps it without computing it again).

        Shape:
            X: ``(n, d)``, Y: ``(m, d)`` -> ``(n, m)`` float.
        """
        X, Y = self._states(X, "X"), self._states(Y, "Y")
        return self._steps(self._lookup(X)[:, None], self._lookup(Y)[None, :])

    def pairwise(self, X, Y):
        X, Y = self._states(X, "X"), self._states(Y, "Y")
        return np.minimum(self.distance.pairwise(X, Y), self.steps(X, Y))

    def index(self, targets):
        return _EpisodeBoundIndex(self, self._states(targets, "targets"))


class _EpisodeBoundIndex(NeighborIndex):
    """The base index's k nearest, each capped by its steps, merged with the k targets that
    follow the query soonest in its episode. That merge is exact for an exact base search: a
    target outside the base's k nearest is at least the base's k-th distance away, so it enters
    the merged k nearest only through its step count."""

    def __init__(self, bound, targets):
        self.bound, self.n_targets = bound, len(targets)
        self.base = bound.distance.index(targets)
        self.pos = bound._lookup(targets)
        known = np.flatnonzero(self.pos >= 0)
        self.by_pos = known[np.argsort(self.pos[known], kind="stable")]
        self.sorted_pos = self.pos[self.by_pos]

    def query(self, X, k):
        _check_k(k)
        X = self.bound._states(X, "X")
        d, i = self.base.query(X, k)
        px = self.bound._lookup(X)
        if len(self.by_pos) == 0 or not (px >= 0).any():
            return d, i
        px = px[:, None]
        d = np.minimum(d, np.where(i >= 0, self.bound._steps(px, self.pos[np.maximum(i, 0)]),
                                   np.inf))
        # the k targets that follow each query soonest in its episode
        at = np.searchsorted(self.sorted_pos, px[:, 0])[:, None] + np.arange(k)
        past = at >= len(self.sorted_pos)
        at = np.minimum(at, len(self.sorted_pos) - 1)
        cand = self.by_pos[at]
        steps = self.bound._steps(px, self.sorted_pos[at])
        steps[past] = np.inf
        steps[(cand[:, :, None] == i[:, None, :]).any(-1)] = np.inf  # already merged above
        D = np.concatenate([d, steps], 1)
        Ix = np.concatenate([i, np.where(np.isfinite(steps), cand, -1)], 1)
        o = np.argsort(D, 1, kind="stable")[:, :k]
        return np.take_along_axis(D, o, 1), np.take_along_axis(Ix, o, 1)
