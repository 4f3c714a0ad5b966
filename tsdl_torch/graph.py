"""The TSDL graph: Algorithm 1 (weighting schemes) and Algorithm 2 (sparsification)."""
from __future__ import annotations

import numbers

import numpy as np
import scipy.sparse as sp
from numba import njit
from scipy.spatial import cKDTree

from ._checks import check_choice, check_scalar, check_states
from .checkpoint import arrays, load_object, register, save_object, tensors
from .data import Transitions
from .neighbors import BACKENDS, NeighborSearch

WEIGHTINGS = ("proportional", "binary", "l2")


@register("TSDLGraph")
class TSDLGraph:
    """Directed, weighted graph over the unique states of a batch of transitions.

    Build it with :meth:`build` (Algorithm 1) or :func:`sparsify` (Algorithm 2); the constructor
    only stores arrays.

    Attributes
    ----------
    states_ : array (n_nodes, d)
        The state of each node, in the original (unscaled) units.
    adjacency_ : scipy.sparse.csr_matrix (n_nodes, n_nodes)
        ``adjacency_[u, v]`` is the weight of the edge u -> v; absent entries are no edge.
    scale_ : array (d,)
        Feature scale used for every L2 distance of the graph (epsilon balls, edge weights, the
        landmark offsets): distances are taken between ``states / scale_``. Ones when the graph
        was built without ``standardize``.
    sample_nodes_, next_nodes_ : array (N,)
        Node of each transition's observation and next observation.
    observed_states_, observed_nodes_ : arrays
        Every observed state and the node that stands for it (itself, or its representative after
        sparsification): the lookup that decides whether a query state is observed.
    neighbors_ : dict or None
        How :meth:`build` searched the neighbourhoods: ``backend`` and ``exact`` (of
        :class:`~tsdl_torch.neighbors.NeighborSearch`), ``ball_cap`` (None where the balls are
        whole), and ``capped`` / ``capped_share``, the states whose epsilon-ball the cap may
        have cut short. Not saved: None on a loaded or sparsified graph.
    """

    def __init__(self, states, adjacency, scale, sample_nodes, next_nodes, observed_states,
                 observed_nodes, params):
        self.states_ = states
        self.adjacency_ = adjacency
        self.scale_ = scale
        self.sample_nodes_ = sample_nodes
        self.next_nodes_ = next_nodes
        self.observed_states_ = observed_states
        self.observed_nodes_ = observed_nodes
        self.params = dict(params)
        self.neighbors_ = None
        self._lookup = None

    @property
    def n_nodes(self):
        return self.states_.shape[0]

    @property
    def n_edges(self):
        return int(self.adjacency_.nnz)

    def __repr__(self):
        p = ", ".join(f"{k}={v!r}" for k, v in self.params.items())
        return f"TSDLGraph(n_nodes={self.n_nodes}, n_edges={self.n_edges}, {p})"

    @classmethod
    def build(cls, transitions, epsilon, weighting="proportional", directed=True,
              standardize=False, n_neighbors=None, neighbors="auto"):
        """Algorithm 1 of the thesis, vectorised.

        Parameters
        ----------
        transitions : Transitions
        epsilon : float > 0
            Radius of the L2 neighbourhood (``<=``) that receives epsilon-edges.
        weighting : {"proportional", "binary", "l2"}
            "proportional": a transition edge s -> s' weighs 1; an epsilon-edge s -> s'' weighs
            ``d2(s, s'') / d2(s, s')``, minimised over the transitions leaving s (that is, divided
            by the longest of them). "binary": every edge weighs 1. "l2" (a baseline, not
            TSDL): every edge weighs its L2 length, as in Isomap's neighbourhood graph; with
            ``directed=False`` the distance is Isomap's undirected geodesic, in state units.
        directed : bool
            ``False`` adds every edge in both directions, keeping the smaller weight.
        standardize : bool or "transitions"
            Divide each feature by a scale before any L2 distance: True, its standard deviation
            over the states; "transitions", its mean absolute change per transition (its std
            where it never changes), so that a feature that moves every step (a robot's arm)
            weighs less than one that rarely moves (a button), and a ball joins states that
            share the rare features (:func:`feature_scale`). False: the states as given.
        n_neighbors : int >= 1, optional
            Also give each state the neighbourhood of ISOMAP's k-nearest-neighbour rule: s and
            t are neighbours if t is one of the ``n_neighbors`` nearest states of s or s one of
            t's, whatever their distance. The epsilon-ball alone leaves states in sparsely
            sampled regions (along walls, say) without edges into them; the k-nearest rule
            keeps them connected without widening epsilon, and so the edge count, where
            samples are dense. Its edges are epsilon-edges in every other respect (weights,
            who gets them).
        neighbors : str or dict
            The neighbour search of the epsilon-balls and the k-nearest rule
            (:class:`~tsdl_torch.neighbors.NeighborSearch`): ``"auto"`` picks it from the
            dimension and the size (a KD-tree up to 8 dimensions, as before; faiss's exact
            index up to 20,000 states; its HNSW index beyond, approximate); a backend's name
            forces one; a dict gives ``NeighborSearch``'s keywords (``backend``, ``ball_cap``,
            ``ef_search``, ``threads`` ...). On HNSW a state's epsilon-ball is what its
            ``max(ball_cap, n_neighbors)`` nearest others hold within epsilon; ``neighbors_``
            of the built graph says how often that cap bound.

        Notes
        -----
        Epsilon-edges leave only states that start a transition, as in Algorithm 1 (its loop is
        over transitions); an epsilon-edge never replaces a transition edge. Under proportional
        weighting a transition that does not move the state (``s == s'``) gives no epsilon-edges,
        since its weights would divide by zero (``d_t = 0``); binary weighting needs no ``d_t``
        and gives them. The nodes are numbered in a KD-tree's leaf order (not sorted), whatever
        the search: use :meth:`node_of` to find a state's node.
        """
        if not isinstance(transitions, Transitions):
            raise ValueError(f"transitions must be a Transitions batch; got {type(transitions).__name__}")
        check_scalar(epsilon, "epsilon", numbers.Real, low=0, low_inclusive=False)
        check_choice(weighting, "weighting", WEIGHTINGS)
        if not isinstance(directed, (bool, np.bool_)):
            raise ValueError(f"directed must be a bool; got {directed!r}")
        if not (isinstance(standardize, (bool, np.bool_)) or standardize == "transitions"):
            raise ValueError(f"standardize must be True, False or 'transitions'; got "
                             f"{standardize!r}")
        if n_neighbors is not None:
            check_scalar(n_neighbors, "n_neighbors", numbers.Integral, low=1)
        search_kw = _search_keywords(neighbors)

        n = len(transitions)
        both = np.concatenate([transitions.observations, transitions.next_observations])
        states, inverse = np.unique(both, axis=0, return_inverse=True)
        inverse = inverse.reshape(-1)
        src, dst = inverse[:n], inverse[n:]
        n_nodes = len(states)
        scale = feature_scale(transitions, {True: "std", False: None}.get(standardize, standardize),
                              states)
        z = states / scale

        # Transition edges, weight 1 (self-loops carry no information for shortest paths).
        moving = src != dst
        t_u, t_v = src[moving], dst[moving]
        search = NeighborSearch(z, **search_kw)
        k = min(n_neighbors, n_nodes - 1) if n_neighbors is not None else 0
        join = search.self_join(epsilon, k)
        pairs = join.pairs
        if k > 0:
            u = np.repeat(np.arange(n_nodes), k)
            v = join.knn.reshape(-1)
            off = v >= 0  # HNSW may find fewer than k
            knn = np.stack([np.minimum(u[off], v[off]), np.maximum(u[off], v[off])], 1)
            pairs = np.unique(np.concatenate([pairs, knn]), axis=0)
        e_u = np.concatenate([pairs[:, 0], pairs[:, 1]])
        e_v = np.concatenate([pairs[:, 1], pairs[:, 0]])
        if weighting == "proportional":
            # Proportional weights divide by the longest transition leaving each state, so a
            # state whose transitions all have length 0 (d_t = 0) gets no epsilon-edges.
            longest = np.zeros(n_nodes)
            np.maximum.at(longest, t_u, _lengths(z, t_u, t_v))
            keep = longest[e_u] > 0
            e_u, e_v = e_u[keep], e_v[keep]
            e_w = _lengths(z, e_u, e_v) / longest[e_u]
        else:  # every state that starts a transition, even one of length 0
            starts = np.zeros(n_nodes, bool)
            starts[src] = True
            keep = starts[e_u]
            e_u, e_v = e_u[keep], e_v[keep]
            e_w = np.ones(len(e_u)) if weighting == "binary" else _lengths(z, e_u, e_v)

        # Transition edges first so that, among duplicates, they win over epsilon-edges.
        u = np.concatenate([t_u, e_u])
        v = np.concatenate([t_v, e_v])
        t_w = _lengths(z, t_u, t_v) if weighting == "l2" else np.ones(len(t_u))
        w = np.concatenate([t_w, e_w])
        rank = np.concatenate([np.zeros(len(t_u), np.int8), np.ones(len(e_u), np.int8)])
        u, v, w = _dedupe(u, v, w, rank)
        if not directed:
            u, v, w = _dedupe(np.concatenate([u, v]), np.concatenate([v, u]),
                              np.concatenate([w, w]), np.zeros(2 * len(u), np.int8))
        # Number the nodes in the KD-tree's leaf order: states near in space get near numbers,
        # so a search's reads of its per-node arrays stay local (one search of a 1M-node maze:
        # 1.6x faster than in np.unique's lexicographic order alone, 1.8x beside other jobs;
        # bench/graph_order.py).
        order = (search.tree if search.tree is not None else cKDTree(z)).indices
        rank = np.empty(n_nodes, np.int64)
        rank[order] = np.arange(n_nodes)
        states, src, dst, u, v = states[order], rank[src], rank[dst], rank[u], rank[v]
        adjacency = _csr(u, v, w, n_nodes)
        params = dict(epsilon=float(epsilon), weighting=weighting, directed=bool(directed),
                      standardize=standardize if isinstance(standardize, str) else bool(standardize))
        if n_neighbors is not None:
            params["n_neighbors"] = int(n_neighbors)
        graph = cls(states, adjacency, scale, src, dst, states, np.arange(n_nodes), params)
        capped = int(join.capped.sum())
        graph.neighbors_ = dict(backend=search.backend_, exact=search.exact_,
                                ball_cap=None if search.exact_ else search.ball_cap,
                                capped=capped, capped_share=capped / max(1, n_nodes))
        return graph

    def save(self, path):
        """Write the graph to one checkpoint file (``tsdl_torch.load`` reads it back)."""
        save_object(self, path)

    @classmethod
    def load(cls, path):
        return load_object(cls, path)

    def _payload(self):
        a = self.adjacency_
        # int32 node ids where they fit: half the file at a million nodes
        ids = np.int32 if self.n_nodes < 2 ** 31 else np.int64
        return tensors(dict(
            states=self.states_, indptr=a.indptr.astype(np.int64), indices=a.indices.astype(ids),
            weights=a.data, scale=self.scale_, sample_nodes=self.sample_nodes_,
            next_nodes=self.next_nodes_, observed_states=self.observed_states_,
            observed_nodes=self.observed_nodes_, params=dict(self.params)))

    @classmethod
    def _from_payload(cls, data, device=None):
        d = arrays(data)
        n = len(d["states"])
        adjacency = sp.csr_matrix((d["weights"], d["indices"].astype(np.int64), d["indptr"]),
                                  shape=(n, n))
        return cls(d["states"], adjacency, d["scale"], d["sample_nodes"], d["next_nodes"],
                   d["observed_states"], d["observed_nodes"], d["params"])

    def node_of(self, X):
        """Node index of each row of ``X`` that is an observed state, ``-1`` for novel rows."""
        X = check_states(X, "X", dim=self.states_.shape[1])
        if self._lookup is None:
            self._lookup = RowLookup(self.observed_states_, self.observed_nodes_)
        return self._lookup(X)


class RowLookup:
    """Exact lookup of whole rows: ``RowLookup(rows, ids)(X)`` is the id of each row of ``X``
    found among ``rows``, ``-1`` elsewhere (sorted byte keys and one binary search, so a batch
    of queries costs no Python loop)."""

    def __init__(self, rows, ids):
        keys = _row_keys(rows)
        order = np.argsort(keys)
        self._keys, self._ids = keys[order], np.asarray(ids)[order]

    def __call__(self, X):
        if len(self._keys) == 0:
            return np.full(len(X), -1, np.int64)
        q = _row_keys(X)
        pos = np.minimum(np.searchsorted(self._keys, q), len(self._keys) - 1)
        return np.where(self._keys[pos] == q, self._ids[pos], -1)


def _search_keywords(neighbors):
    """``TSDLGraph.build``'s ``neighbors`` as NeighborSearch's keywords."""
    if isinstance(neighbors, str):
        check_choice(neighbors, "neighbors", BACKENDS)
        return dict(backend=neighbors)
    if isinstance(neighbors, dict):
        kw = dict(neighbors)
        check_choice(kw.setdefault("backend", "auto"), "neighbors['backend']", BACKENDS)
        return kw
    raise ValueError(f"neighbors must be one of {sorted(BACKENDS)} or a dict of NeighborSearch's "
                     f"keywords; got {neighbors!r}")


def _lengths(z, u, v):
    """``_norms(z[u] - z[v])`` in blocks of edges: at once it holds three (edges, dim) arrays,
    40 GB for the 30 edges a node of 1M states in 55 dimensions."""
    out = np.empty(len(u))
    step = max(1, (1 << 22) // max(1, z.shape[1]))
    for a in range(0, len(u), step):
        out[a:a + step] = _norms(z[u[a:a + step]] - z[v[a:a + step]])
    return out


def _norms(v):
    """L2 norms of the rows of ``v``. The plain formula squares the entries, so a real but tiny
    transition (entries below ~1e-154) would measure 0 and lose its epsilon-edges, and a huge one
    inf; such rows are rescaled first. Every other row is the plain ``np.linalg.norm``, bit for
    bit."""
    with np.errstate(over="ignore"):
        n = np.linalg.norm(v, axis=1)
    bad = ((n < 1e-150) | ~np.isfinite(n)) & np.any(v != 0, axis=1)
    if bad.any():
        m = np.abs(v[bad]).max(axis=1)
        with np.errstate(invalid="ignore", over="ignore"):
            r = m * np.linalg.norm(v[bad] / m[:, None], axis=1)
        n[bad] = np.where(np.isfinite(m), r, np.inf)
    return n


def _feature_scale(states):
    std = states.std(axis=0)
    return np.where(std > 0, std, 1.0)


def feature_scale(transitions, kind, states=None):
    """Each feature's unit, ``(d,)``: ``"std"`` its standard deviation over ``states``
    (default: the batch's observations); ``"transitions"`` its mean absolute change per
    transition of the batch (the std where it never changes); None ones. What
    ``TSDLGraph.build``'s ``standardize`` and ``GoalReacher``'s ``scale`` divide by."""
    std = _feature_scale(transitions.observations if states is None else states)
    if kind is None:
        return np.ones(len(std))
    if kind == "std":
        return std
    change = np.abs(transitions.next_observations - transitions.observations).mean(axis=0)
    return np.where(change > 0, change, std)


def _row_keys(X):
    """Rows as opaque byte keys, so whole rows compare and sort exactly."""
    X = np.ascontiguousarray(X, dtype=np.float64) + 0.0  # +0.0 turns -0.0 into 0.0
    return X.view(np.dtype((np.void, X.dtype.itemsize * X.shape[1]))).reshape(-1)


def _dedupe(u, v, w, rank):
    """One edge per (u, v): the lowest rank, then the smallest weight."""
    if len(u) == 0:
        return u, v, w
    order = np.lexsort((w, rank, v, u))
    u, v, w = u[order], v[order], w[order]
    first = np.ones(len(u), bool)
    first[1:] = (u[1:] != u[:-1]) | (v[1:] != v[:-1])
    return u[first], v[first], w[first]


def _csr(u, v, w, n):
    a = sp.csr_matrix((w.astype(np.float64), (u, v)), shape=(n, n))
    a.sort_indices()
    return a


def sparsify(graph, eta, seed=0):
    """Algorithm 2: keep farthest-point representatives, aggregate the edges onto them.

    Representatives are chosen as in ``RepresentativeStates``: a random first state, then
    repeatedly the state farthest (L2, in the graph's scaled space) from all chosen ones, until
    every state is within ``eta`` of one. Each state is then mapped to its nearest
    representative, and the edge r -> r' takes the smallest weight of any edge from a state of r's
    group to a state of r''s group (the thesis's ``min_n W[n, r']`` taken over the whole group, so
    that edges into non-representative states are not lost); edges inside a group are dropped.

    Returns
    -------
    graph : TSDLGraph over the representatives (its ``observed_*`` lookup maps every original
        state to its representative, so DkNN and ``GraphDistance`` use it unchanged).
    state_map : array (graph.n_nodes,)
        The representative (a node of the new graph) of each node of the input graph.
    """
    if not isinstance(graph, TSDLGraph):
        raise ValueError(f"graph must be a TSDLGraph; got {type(graph).__name__}")
    check_scalar(eta, "eta", numbers.Real, low=0, low_inclusive=False)
    check_scalar(seed, "seed", numbers.Integral, low=0)
    z = graph.states_ / graph.scale_
    reps = _farthest_points(z, eta, np.random.default_rng(seed))
    _, nearest = NeighborSearch(z[reps], exact=True).query(z, k=1)
    state_map = nearest[:, 0].astype(np.int64)
    coo = graph.adjacency_.tocoo()
    u, v = state_map[coo.row], state_map[coo.col]
    off = u != v
    u, v, w = _dedupe(u[off], v[off], coo.data[off], np.zeros(int(off.sum()), np.int8))
    adjacency = _csr(u, v, w, len(reps))
    params = dict(graph.params, eta=float(eta), sparsify_seed=int(seed))
    new = TSDLGraph(graph.states_[reps], adjacency, graph.scale_, state_map[graph.sample_nodes_],
                    state_map[graph.next_nodes_], graph.observed_states_,
                    state_map[graph.observed_nodes_], params)
    return new, state_map


def _farthest_points(z, eta, rng):
    return _farthest_points_kernel(np.ascontiguousarray(z, dtype=np.float64), float(eta),
                                   int(rng.integers(len(z))))


@njit(cache=True)
def _farthest_points_kernel(z, eta, first):
    """RepresentativeStates of Algorithm 2: greedy farthest points until all are within eta."""
    n, d = z.shape
    gap = np.empty(n)
    reps = [first]
    cur = first
    while True:
        far, best = 0, -1.0
        for i in range(n):
            acc = 0.0
            for j in range(d):
                diff = z[i, j] - z[cur, j]
                acc += diff * diff
            g = np.sqrt(acc)
            if len(reps) == 1 or g < gap[i]:
                gap[i] = g
            if gap[i] > best:
                best, far = gap[i], i
        if best <= eta:
            return np.array(reps, dtype=np.int64)
        reps.append(far)
        cur = far
