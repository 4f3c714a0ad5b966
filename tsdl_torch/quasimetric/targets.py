"""Training targets and evaluation splits drawn from an exact TSDL graph.

* Local pairs: each training node's bounded-search neighbourhood (its ``k_local`` nearest training
  nodes under the graph distance), computed once with the search kernel.
* Global pairs: full Dijkstra rows from a pool of random training sources, refreshed during
  training, paired with uniformly drawn training destinations.
* Candidate pairs: the same rows paired with each source's nearest states in scaled state space:
  near in L2, sometimes far in transitions, the pairs a k-nearest ranking must tell apart.
* Unreachable pairs (distance ``inf``) are kept and counted; each loss says how it treats them.

Two held-out splits measure generalisation: unseen pairs of training states (sources never used
for training), and pairs that involve states of whole held-out episodes (never seen in training;
the case the landmark extension approximates). Ground truth for both is the full graph.
"""
from __future__ import annotations

import time

import numba
import numpy as np

from .._search import bounded_knn, multi_source_rows


def _rows(gd, sources, cols=None, reverse=False, seconds=None, least=1):
    """Shortest-path distances from the nodes ``sources`` to the nodes ``cols`` (default: all),
    float32; ``reverse``: on the reversed graph, the distances *to* the sources. The search
    kernel, a chunk of rows at a time: on giant stitch's graph (1M nodes, 17M edges, one
    thread) a row takes 0.28 s against 0.44 s with scipy's dijkstra; on puzzle-3x3's (1M
    nodes, 34M edges) 0.85 s. ``seconds``: stop after the chunk that passes this many seconds
    once ``least`` rows are done; the rows of that prefix of ``sources`` are returned."""
    csr = gd._csr_reversed() if reverse else gd._csr
    src = np.asarray(sources, np.int64).reshape(-1)
    cols = np.arange(gd.graph.n_nodes) if cols is None else np.asarray(cols, np.int64)
    out = np.empty((len(src), len(cols)), np.float32)
    chunk = 8 * numba.get_num_threads()
    t0 = time.perf_counter()
    for a in range(0, len(src), chunk):
        s = src[a:a + chunk]
        out[a:a + len(s)] = multi_source_rows(*csr, np.arange(len(s) + 1), s, np.zeros(len(s)),
                                              cols, 4 * numba.get_num_threads())
        done = a + len(s)
        if seconds is not None and done >= least and time.perf_counter() - t0 > seconds:
            return out[:done]
    return out


def local_table(gd, sources, target_mask, k):
    """k nearest target nodes (excluding the source itself) of each source: (dist, node)."""
    n = gd.graph.n_nodes
    targets = np.flatnonzero(target_mask)
    tptr = np.zeros(n + 1, np.int64)
    np.cumsum(target_mask.astype(np.int64), out=tptr[1:])
    # the target ids handed to the kernel are the node ids themselves
    d, node = bounded_knn(*gd._csr, np.asarray(sources, np.int64), tptr, targets.astype(np.int64),
                          k + 1, 16)
    self_hit = node == np.asarray(sources)[:, None]
    # drop the source itself (distance 0) and keep k entries
    order = np.argsort(self_hit, axis=1, kind="stable")[:, :k]
    return np.take_along_axis(d, order, 1), np.take_along_axis(node, order, 1)


class PairData:
    """Node splits, the local table, the global source pool and the fixed evaluation sets."""

    def __init__(self, gd, transitions, rng, *, holdout, k_local, eval_sources, eval_dests,
                 eval_k, n_candidates=128, evaluate=True, reverse=False, search_seconds=None):
        g = gd.graph
        # the seconds the evaluation rows and the first pool's rows may take (half each; None:
        # all they need): on a slow graph they would otherwise eat a time-limited fit
        self.search_seconds = search_seconds
        self.reverse = reverse
        self._tree, self.n_candidates = None, n_candidates
        self.gd, self.n = gd, g.n_nodes
        held = np.zeros(self.n, bool)
        self.sample_nodes = None
        if transitions is not None:
            if len(transitions) != len(g.sample_nodes_):
                raise ValueError("transitions must be the batch the graph was built from; got "
                                 f"{len(transitions)} transitions for {len(g.sample_nodes_)} samples")
            # the k-nearest recall groups samples by action, as DkNN searches them; continuous
            # actions form one group
            self.actions = transitions.actions if transitions.discrete else None
            if holdout > 0 and transitions.episodes is not None:
                eps = np.unique(transitions.episodes)
                n_held = max(1, int(round(holdout * len(eps)))) if len(eps) > 1 else 0
                held_eps = rng.choice(eps, n_held, replace=False)
                in_held = np.isin(transitions.episodes, held_eps)
                held[g.sample_nodes_[in_held]] = True
                held[g.next_nodes_[in_held]] = True
                seen = np.zeros(self.n, bool)
                seen[g.sample_nodes_[~in_held]] = True
                seen[g.next_nodes_[~in_held]] = True
                held &= ~seen  # a state also met in a training episode is a training state
                self.sample_keep = ~in_held
            else:
                self.sample_keep = np.ones(len(transitions), bool)
        else:
            self.actions = None
        self.held = held
        self.train_nodes = np.flatnonzero(~held)
        n_val = min(eval_sources, max(1, len(self.train_nodes) // 10)) if evaluate else 0
        self.val_src = np.sort(rng.choice(self.train_nodes, n_val, replace=False))
        is_src = ~held
        is_src[self.val_src] = False
        self.train_src = np.flatnonzero(is_src)
        if len(self.train_src) == 0:
            raise ValueError("the graph is too small to train on: no training source nodes left")
        self.k_local = min(k_local, len(self.train_nodes) - 1)
        self.local_d, self.local_j = local_table(gd, self.train_src, ~held, max(1, self.k_local))
        self.local_ok = self.local_j >= 0
        if evaluate:
            self._eval_sets(rng, eval_dests, eval_k)

    # -- global pool -------------------------------------------------------------------------------
    def refresh_pool(self, rng, size, count=None):
        """Fill the pool of Dijkstra rows, or replace ``count`` random rows of it."""
        size = min(size, len(self.train_src))
        if count is None or count >= size:
            self.pool_src = rng.choice(self.train_src, size, replace=False)
            budget = None if self.search_seconds is None else self.search_seconds / 2
            self.pool_rows = _rows(self.gd, self.pool_src, self.train_nodes, seconds=budget,
                                   least=min(size, 16))
            self.pool_src = self.pool_src[:len(self.pool_rows)]  # the rows the budget allowed
            self.pool_cand = self.candidates_for(self.pool_src)
            if self.reverse:
                self.pool_dst = rng.choice(self.train_nodes, size, replace=False)
                self.pool_cols = self.cols_for(self.pool_dst)
            return
        # both draws in either case: a pool the budget never cut draws what it drew before
        slots = rng.choice(size, count, replace=False)
        new = rng.choice(self.train_src, count, replace=False)
        if len(self.pool_src) < size:  # a pool cut short by the budget grows to its size
            new = new[:size - len(self.pool_src)]
            self.pool_src = np.concatenate([self.pool_src, new])
            self.pool_rows = np.concatenate([self.pool_rows, self.rows_for(new)])
            self.pool_cand = np.concatenate([self.pool_cand, self.candidates_for(new)])
        else:
            self.pool_src[slots] = new
            self.pool_rows[slots] = self.rows_for(new)
            self.pool_cand[slots] = self.candidates_for(new)
        if self.reverse:
            new = rng.choice(self.train_nodes, count, replace=False)
            self.pool_dst[slots] = new
            self.pool_cols[slots] = self.cols_for(new)

    def cols_for(self, dests):
        """Distances from every training source to each of ``dests`` (Dijkstra on the reversed
        graph): ``(len(dests), len(train_src))``."""
        return _rows(self.gd, dests, self.train_src, reverse=True)

    def reverse_batch(self, rng, n_src, n_dst):
        """A grid of ``n_src`` random training sources x ``n_dst`` pool destinations: every
        training source, not only the pool's, meets far destinations."""
        r = rng.integers(len(self.pool_dst), size=n_dst)
        c = rng.integers(len(self.train_src), size=n_src)
        return self.train_src[c], self.pool_dst[r], self.pool_cols[np.ix_(r, c)].T.astype(np.float64)

    def candidates_for(self, sources):
        """Columns (into ``train_nodes``) of each source's nearest states in scaled state space:
        near in L2 and possibly far in transitions."""
        if self._tree is None:
            from scipy.spatial import cKDTree
            z = self.gd.graph.states_[self.train_nodes]
            self._std = np.where(z.std(0) > 0, z.std(0), 1.0)
            self._tree = cKDTree(z / self._std)
        c = min(self.n_candidates, len(self.train_nodes))
        _, cols = self._tree.query(self.gd.graph.states_[sources] / self._std, k=c)
        return cols.reshape(len(sources), c)

    def candidate_batch(self, rng, n_src, n_per):
        r = rng.integers(len(self.pool_src), size=n_src)
        j = rng.integers(self.pool_cand.shape[1], size=(n_src, n_per))
        cols = self.pool_cand[r[:, None], j]
        d = self.pool_rows[r[:, None], cols].astype(np.float64)
        return np.repeat(self.pool_src[r], n_per), self.train_nodes[cols].ravel(), d.ravel()

    def rows_for(self, sources):
        return _rows(self.gd, sources, self.train_nodes)

    def global_batch(self, rng, n_src, n_dst):
        r = rng.integers(len(self.pool_src), size=n_src)
        c = rng.integers(len(self.train_nodes), size=n_dst)
        return self.pool_src[r], self.train_nodes[c], self.pool_rows[np.ix_(r, c)].astype(np.float64)

    def local_batch(self, rng, n_src, n_per):
        """``n_per`` neighbours of each of ``n_src`` random sources (grouped, so that a step
        encodes each source once)."""
        rows = np.repeat(rng.integers(len(self.train_src), size=n_src), n_per)
        cols = rng.integers(self.local_j.shape[1], size=n_src * n_per)
        ok = self.local_ok[rows, cols]
        rows, cols = rows[ok], cols[ok]
        return self.train_src[rows], self.local_j[rows, cols], self.local_d[rows, cols]

    # -- evaluation sets ---------------------------------------------------------------------------
    def _eval_sets(self, rng, n_dst, k):
        self.splits = {}
        if self.search_seconds is None:
            val_rows = _rows(self.gd, self.val_src)
        else:  # each split's rows get a quarter of the budget, in an order unrelated to the ids
            order = np.argsort((self.val_src * 2654435761) % (1 << 32), kind="stable")
            val_rows = _rows(self.gd, self.val_src[order], seconds=self.search_seconds / 4,
                             least=min(16, len(order)))
            keep = np.argsort(order[:len(val_rows)], kind="stable")
            self.val_src, val_rows = self.val_src[order[keep]], val_rows[keep]
        self.splits["pairs"] = self._split(rng, self.val_src, val_rows, self.train_nodes, n_dst,
                                           ~self.held)
        held_nodes = np.flatnonzero(self.held)
        if len(held_nodes):
            hs = np.sort(rng.choice(held_nodes, min(len(self.val_src), len(held_nodes)),
                                    replace=False))
            held_rows = _rows(self.gd, hs)
            sp = self._split(rng, hs, held_rows, self.train_nodes, n_dst, ~self.held)
            # and from training states into held-out ones
            c = rng.choice(held_nodes, min(n_dst, len(held_nodes)), replace=False)
            src2 = np.repeat(self.val_src, len(c))
            dst2 = np.tile(c, len(self.val_src))
            d2 = val_rows[:, c].ravel()
            sp = {key: np.concatenate([sp[key], v]) for key, v in
                  dict(src=src2, dst=dst2, d=d2).items()}
            self.splits["trajectories"] = sp
            self.knn_queries = {"pairs": (self.val_src, val_rows), "trajectories": (hs, held_rows)}
        else:
            self.knn_queries = {"pairs": (self.val_src, val_rows)}
        # asymmetry: both directions among the validation sources
        vv = val_rows[:, self.val_src]
        self.asym = (self.val_src, vv)
        self.knn_k = k
        self.knn_truth = {name: self.true_knn(src, rows, k) for name, (src, rows) in
                          self.knn_queries.items()}

    def _split(self, rng, src, rows, dst_pool, n_dst, target_mask):
        c = rng.choice(dst_pool, min(n_dst, len(dst_pool)), replace=False)
        s = np.repeat(src, len(c))
        t = np.tile(c, len(src))
        d = rows[:, c].ravel()
        ld, lj = local_table(self.gd, src, target_mask, min(8, self.k_local))
        ok = lj >= 0
        s = np.concatenate([s, np.repeat(src, lj.shape[1])[ok.ravel()]])
        t = np.concatenate([t, lj[ok]])
        d = np.concatenate([d, ld[ok]])
        return dict(src=s, dst=t, d=d)

    def knn_groups(self):
        """Target node sets per action (training samples only), as DkNN would search them."""
        g = self.gd.graph
        if not hasattr(self, "sample_keep"):  # no transitions: every node is a target
            return [self.train_nodes]
        if self.actions is None:
            return [np.unique(g.sample_nodes_[self.sample_keep])]
        groups = []
        for a in np.unique(self.actions):
            keep = (self.actions == a) & self.sample_keep
            groups.append(np.unique(g.sample_nodes_[keep]))
        return groups

    def true_knn(self, src, rows, k):
        """Per action group: (target nodes, each source's k nearest of them by ``rows``, which
        of those are finite)."""
        out = []
        for nodes in self.knn_groups():
            d = rows[:, nodes]
            order = np.argsort(d, axis=1, kind="stable")[:, :k]
            finite = np.isfinite(np.take_along_axis(d, order, 1))
            out.append((nodes, order, finite))
        return out


class TablePairs:
    """Pairs among all training states, for a free latent per training state (``table=True``).

    Validation sources are table states too: only the pairs of the ``pairs`` split (and the
    pairs among its sources, which measure asymmetry) are never drawn, so that split is unseen
    pairs of training states. Each step draws a grid of ``n_src`` pool rows x ``n_dst`` random
    destinations, its reverse (``n_dst`` random sources x ``n_src`` pool columns, from Dijkstra
    on the reversed graph), so that every state meets far partners in both roles, and local
    pairs of random training states.
    """

    def __init__(self, data, rng, pool, k_local):
        self.data, self.nodes = data, data.train_nodes
        self.pos = np.full(data.n, -1, np.int64)  # node -> table row
        self.pos[self.nodes] = np.arange(len(self.nodes))
        # the local pairs of every training state: the fit's table plus the validation sources'
        vd, vj = local_table(data.gd, data.val_src, ~data.held, max(1, data.k_local))
        order = np.argsort(np.concatenate([data.train_src, data.val_src]), kind="stable")
        self.local_d = np.concatenate([data.local_d, vd])[order]
        self.local_j = np.concatenate([data.local_j, vj])[order]
        # excluded pairs: one row of destinations per validation source
        self._vrow = np.full(data.n, -1, np.int64)
        self._vrow[data.val_src] = np.arange(len(data.val_src))
        self._excluded = np.zeros((len(data.val_src), data.n), bool)
        if len(data.val_src):
            sp = data.splits["pairs"]
            self._excluded[self._vrow[sp["src"]], sp["dst"]] = True
            self._excluded[:, data.val_src] = True
        self.pool = min(pool, len(self.nodes))
        self.src = rng.choice(self.nodes, self.pool, replace=False)
        self.rows = _rows(data.gd, self.src, self.nodes)
        self.dst = rng.choice(self.nodes, self.pool, replace=False)
        self.cols = _rows(data.gd, self.dst, self.nodes, reverse=True)

    def refresh(self, rng, count):
        """Replace ``count`` pool rows and ``count`` pool columns."""
        slots = rng.choice(self.pool, min(count, self.pool), replace=False)
        self.src[slots] = rng.choice(self.nodes, len(slots))
        self.rows[slots] = _rows(self.data.gd, self.src[slots], self.nodes)
        self.dst[slots] = rng.choice(self.nodes, len(slots))
        self.cols[slots] = _rows(self.data.gd, self.dst[slots], self.nodes, reverse=True)

    def batch(self, rng, n_src, n_dst, n_local):
        """Table rows of sources and destinations, and their distances (float64)."""
        r, c = rng.integers(self.pool, size=n_src), rng.integers(len(self.nodes), size=n_dst)
        s1, t1, d1 = np.repeat(self.src[r], n_dst), np.tile(self.nodes[c], n_src), self.rows[np.ix_(r, c)]
        r, c = rng.integers(self.pool, size=n_src), rng.integers(len(self.nodes), size=n_dst)
        s2, t2, d2 = np.tile(self.nodes[c], n_src), np.repeat(self.dst[r], n_dst), self.cols[np.ix_(r, c)]
        i = rng.integers(len(self.nodes), size=n_local)
        j = rng.integers(self.local_j.shape[1], size=n_local)
        ok = self.local_j[i, j] >= 0
        s3, t3, d3 = self.nodes[i[ok]], self.local_j[i, j][ok], self.local_d[i, j][ok]
        s, t = np.concatenate([s1, s2, s3]), np.concatenate([t1, t2, t3])
        d = np.concatenate([d1.ravel(), d2.ravel(), d3]).astype(np.float64)
        keep = s != t
        if len(self._excluded):
            v = self._vrow[s]
            keep &= ~((v >= 0) & self._excluded[np.maximum(v, 0), t])
        return self.pos[s[keep]], self.pos[t[keep]], d[keep]
