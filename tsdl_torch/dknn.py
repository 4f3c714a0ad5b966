"""Discounted k-nearest neighbours (DkNN): eq. 3.1/3.2 of the thesis, solved by value iteration."""
from __future__ import annotations

import numbers
import time
import warnings

import numpy as np

from ._checks import check_choice, check_scalar, check_states
from .checkpoint import (arrays, load_object, object_from_payload, object_payload, register,
                         save_object, tensors)
from .data import Transitions
from .distances import Distance


AGGREGATIONS = ("mean", "normalized")


@register("DkNN")
class DkNN:
    """The DkNN action-value function over a batch of transitions, for any distance.

    For a state s and action a, with j = 1..k the samples taken with action a nearest to s under
    ``distance`` (s itself included when it is a sample) and d_j their distances,

        Q(s, a) = 1/k * sum_j gamma^{d_j} [r_j + gamma * (1 - terminated_j) * max_a' Q(s'_j, a')]

    ``fit`` applies this operator (Theorem 1: a gamma-contraction in max-norm) to every observed
    state that can be bootstrapped from (the observations and the non-terminal next
    observations), until the largest change is below
    ``tol`` or ``max_iter`` sweeps have run; there is no bootstrap after ``terminated`` and there is
    after ``truncated``.

    Missing neighbours: where fewer than k samples of action a are reachable from s (the graph
    distance is ``inf`` beyond them), Q(s, a) averages over the reachable ones. Where none is
    reachable, Q(s, a) is undefined (NaN): it is left out of the max over actions, and a state with
    no defined action has V(s) = 0 in the bootstrap, i.e. it is treated as terminal. ``act`` picks
    among the defined actions and returns action 0 when none is defined. ``fit`` warns with the
    counts of both cases. (``GraphDistance`` already answers an observed dead end through the
    landmark extension, so undefined entries are rare.)

    Parameters
    ----------
    distance : Distance
        Anything with the ``pairwise`` / ``index`` interface: ``GraphDistance``, ``L2Distance``,
        ``QuasimetricDistance``.
    transitions : Transitions
    k : int >= 1
    gamma : float in [0, 1)
    tol : float > 0
        Stop when ``max |Q_new - Q_old| < tol``.
    max_iter : int >= 1
    q_init : float
        Starting value of every Q entry (the fixed point does not depend on it).
    aggregation : {"mean", "normalized"}
        "mean" is eq. 3.1: the discounted values are averaged, so gamma^d also shrinks a
        neighbour's value towards zero, which favours distant neighbours wherever values are
        negative. "normalized" (a variant, not the thesis's method) divides by the sum of the
        weights gamma^{d_j} instead of by k: a weighted average that is invariant to a constant
        reward offset and still a gamma-contraction.

    Attributes (after ``fit``)
    --------------------------
    states_ : (U, d) the observed states Q is tabulated on; ``q_`` : (U, n_actions)
    neighbors_, neighbor_dist_ : (U, n_actions, k) sample indices (-1 missing) and distances
    residuals_ : list of the max-norm change at each sweep; ``n_iter_``, ``converged_``
    timings_ : seconds spent on the neighbour tables and on value iteration
    """

    def __init__(self, distance, transitions, k=5, gamma=0.99, tol=1e-6, max_iter=10_000,
                 q_init=0.0, aggregation="mean"):
        if not isinstance(distance, Distance):
            raise ValueError(f"distance must be a tsdl_torch Distance (pairwise/index); got "
                             f"{type(distance).__name__}")
        if not isinstance(transitions, Transitions):
            raise ValueError(f"transitions must be a Transitions batch; got {type(transitions).__name__}")
        if not transitions.discrete:
            raise ValueError(
                f"DkNN needs discrete actions (its Q-function has one entry per action); got "
                f"continuous actions of shape {transitions.actions.shape}. Discretise them first: "
                f"map each action to the nearest of a few fixed values and pass their indices, "
                f"as the tsdl/Pendulum-v1 domain does with the torques linspace(-2, 2, 5) "
                f"(tsdl_torch.envs.TORQUES)")
        self.distance = distance
        self.transitions = transitions
        self.k = check_scalar(k, "k", numbers.Integral, low=1)
        self.gamma = check_scalar(gamma, "gamma", numbers.Real, low=0, high=1, high_inclusive=False)
        self.tol = check_scalar(tol, "tol", numbers.Real, low=0, low_inclusive=False)
        self.max_iter = check_scalar(max_iter, "max_iter", numbers.Integral, low=1)
        self.q_init = check_scalar(q_init, "q_init", numbers.Real)
        self.aggregation = check_choice(aggregation, "aggregation", AGGREGATIONS)
        self.n_actions = transitions.n_actions

    def __repr__(self):
        return (f"DkNN({self.distance!r}, k={self.k}, gamma={self.gamma}, tol={self.tol}, "
                f"max_iter={self.max_iter}, aggregation={self.aggregation!r})")

    # -- building the neighbour tables ------------------------------------------------------
    def _index_states(self):
        """The states Q is tabulated on, and the row of each sample's state and next state."""
        tr = self.transitions
        n = len(tr)
        # Terminal next states are never bootstrapped from, so Q is not tabulated on them.
        live = ~tr.terminated
        both = np.concatenate([tr.observations, tr.next_observations[live]])
        self.states_, inv = np.unique(both, axis=0, return_inverse=True)
        inv = inv.reshape(-1)
        self._obs_row = inv[:n]
        self._next_row = np.zeros(n, np.int64)  # terminated rows are masked in _targets
        self._next_row[live] = inv[n:]

    def _make_indexes(self):
        """One k-nearest index per action, over the samples taken with it (None: no sample)."""
        tr = self.transitions
        self.indexes_ = []
        for a in range(self.n_actions):
            samples = np.flatnonzero(tr.actions == a)
            self.indexes_.append(None if len(samples) == 0 else
                                 (self.distance.index(tr.observations[samples]), samples))

    def _build_tables(self):
        self._index_states()
        self._make_indexes()
        U, A, k = len(self.states_), self.n_actions, self.k
        neighbors = np.full((U, A, k), -1, np.int64)
        dist = np.full((U, A, k), np.inf)
        for a, entry in enumerate(self.indexes_):
            if entry is None:
                continue
            index, samples = entry
            d, i = index.query(self.states_, k)
            neighbors[:, a] = np.where(i >= 0, samples[np.maximum(i, 0)], -1)
            dist[:, a] = np.where(i >= 0, d, np.inf)
        self._set_tables(neighbors, dist)

        partial = int(((self._counts > 0) & (self._counts < k)).sum())
        empty = int((self._counts == 0).sum())
        fallback = sum(getattr(ix[0], "n_fallback_", 0) for ix in self.indexes_ if ix)
        self.table_stats_ = dict(partial=partial, undefined=empty, landmark_fallback=fallback)
        if partial or empty or fallback:
            warnings.warn(
                f"DkNN: {partial} of {U * A} (state, action) pairs reach fewer than k={k} samples "
                f"(Q averages over the reachable ones); {empty} reach none (Q undefined); "
                f"{fallback} dead-end state queries were answered through the landmark extension",
                RuntimeWarning, stacklevel=3)

    def _set_tables(self, neighbors, dist):
        """Use these neighbour tables ``(U, n_actions, k)`` (sample ids, -1 missing; distances)
        in the operator."""
        self.neighbors_, self.neighbor_dist_ = neighbors, dist
        self._weights = self._discount(dist)
        self._counts = (neighbors >= 0).sum(axis=2)
        self._norm = self._normalizer(self._weights, self._counts)

    def _normalizer(self, w, counts):
        """What the weighted sum is divided by: the number of neighbours, or their total weight
        (0 where no neighbour is defined, so the entry stays undefined)."""
        if self.aggregation == "mean":
            return counts
        total = w.sum(axis=-1)
        return np.where(counts > 0, np.maximum(total, np.finfo(float).tiny), 0.0)

    def _discount(self, d):
        with np.errstate(over="ignore", under="ignore"):
            return np.where(np.isfinite(d), self.gamma ** np.where(np.isfinite(d), d, 0.0), 0.0)

    # -- the operator ------------------------------------------------------------------------
    def _targets(self, q):
        """r_j + gamma * (1 - terminated_j) * V(s'_j) for every sample j."""
        v = _state_values(q)
        tr = self.transitions
        return tr.rewards + self.gamma * np.where(tr.terminated, 0.0, v[self._next_row])

    def bellman(self, q):
        """Apply the approximate Bellman operator (eq. 3.2) to a table ``q`` of shape (U, A)."""
        t = self._targets(q)
        with np.errstate(invalid="ignore", divide="ignore"):
            return (self._weights * t[self.neighbors_]).sum(axis=2) / self._norm

    def fit(self, progress=False):
        """Build the neighbour tables and run value iteration to the fixed point."""
        t0 = time.perf_counter()
        self._build_tables()
        t1 = time.perf_counter()
        self._solve(progress)
        self.timings_ = dict(tables=t1 - t0, value_iteration=time.perf_counter() - t1)
        return self

    def _solve(self, progress=False):
        """Value iteration on the current neighbour tables, from ``q_init``."""
        from tqdm.auto import tqdm

        q = np.where(self._counts > 0, float(self.q_init), np.nan)
        self.residuals_ = []
        self.converged_ = False
        bar = tqdm(total=self.max_iter, desc="value iteration", leave=False, disable=not progress)
        for it in range(self.max_iter):
            new = self.bellman(q)
            res = float(np.nanmax(np.abs(new - q))) if np.isfinite(new).any() else 0.0
            q = new
            self.residuals_.append(res)
            bar.update(1)
            if it % 50 == 0:
                bar.set_postfix(residual=f"{res:.2e}")
            if res < self.tol:
                self.converged_ = True
                break
        bar.close()
        self.q_ = q
        self.n_iter_ = len(self.residuals_)
        self.targets_ = self._targets(q)
        if not self.converged_:
            warnings.warn(f"DkNN value iteration stopped at max_iter={self.max_iter} with residual "
                          f"{self.residuals_[-1]:.3g} >= tol={self.tol}", RuntimeWarning,
                          stacklevel=3)

    # -- using the fitted function --------------------------------------------------------------
    def q_values(self, obs):
        """Q(s, a) for every action.

        Shape:
            obs ``(d,)`` -> ``(n_actions,)``; ``(n, d)`` -> ``(n, n_actions)``. Undefined entries
            (no reachable sample of that action) are NaN.
        """
        if not hasattr(self, "targets_"):
            raise RuntimeError("DkNN is not fitted; call fit() first")
        single = np.ndim(obs) == 1
        X = check_states(np.atleast_2d(obs), "obs", dim=self.transitions.state_dim)
        out = np.full((len(X), self.n_actions), np.nan)
        for a, entry in enumerate(self.indexes_):
            if entry is None:
                continue
            index, samples = entry
            d, i = index.query(X, self.k)
            w = self._discount(np.where(i >= 0, d, np.inf))
            cnt = (i >= 0).sum(axis=1)
            t = self.targets_[samples[np.maximum(i, 0)]]
            with np.errstate(invalid="ignore", divide="ignore"):
                out[:, a] = (w * t).sum(axis=1) / self._normalizer(w, cnt)
        return out[0] if single else out

    def act(self, obs):
        """Greedy action; ties go to the lowest index, and action 0 where no action is defined.

        Shape:
            obs ``(d,)`` -> an ``int``; ``(n, d)`` -> an int array ``(n,)``.
        """
        q = self.q_values(obs)
        single = q.ndim == 1
        q = np.atleast_2d(q)
        defined = ~np.isnan(q)
        a = np.where(defined, q, -np.inf).argmax(axis=1)  # the first of equal maxima
        a[~defined.any(axis=1)] = 0
        return int(a[0]) if single else a

    __call__ = act

    # -- files ------------------------------------------------------------------------------------
    def save(self, path):
        """Write the fitted DkNN to one checkpoint file: its parameters, Q and the neighbour
        tables, the distance it used (a graph or a network, embedded) and the transitions, so
        that ``tsdl_torch.load(path)`` acts with nothing else at hand."""
        if not hasattr(self, "targets_"):
            raise RuntimeError("DkNN is not fitted; call fit() before save()")
        save_object(self, path)

    @classmethod
    def load(cls, path, device=None):
        return load_object(cls, path, device)

    def _payload(self):
        fitted = dict(q=self.q_, neighbors=self.neighbors_, neighbor_dist=self.neighbor_dist_,
                      residuals=np.asarray(self.residuals_), n_iter=self.n_iter_,
                      converged=self.converged_, timings=dict(self.timings_),
                      table_stats=dict(self.table_stats_))
        return dict(params=dict(k=self.k, gamma=self.gamma, tol=self.tol,
                                max_iter=self.max_iter, q_init=self.q_init,
                                aggregation=self.aggregation),
                    distance=object_payload(self.distance, "the DkNN's distance"),
                    transitions=self.transitions._payload(), fitted=tensors(fitted))

    @classmethod
    def _from_payload(cls, data, device=None):
        tr = Transitions._from_payload(data["transitions"])
        model = cls(object_from_payload(data["distance"], device), tr, **data["params"])
        f = arrays(data["fitted"])
        model._index_states()
        if f["q"].shape != (len(model.states_), model.n_actions):
            raise ValueError(f"the Q table has shape {f['q'].shape}, not (states, actions) = "
                             f"{(len(model.states_), model.n_actions)}")
        model._make_indexes()
        model._set_tables(f["neighbors"], f["neighbor_dist"])
        model.q_ = f["q"]
        model.targets_ = model._targets(model.q_)
        model.residuals_ = f["residuals"].tolist()
        model.n_iter_, model.converged_ = f["n_iter"], f["converged"]
        model.timings_, model.table_stats_ = f["timings"], f["table_stats"]
        return model


def _state_values(q):
    """max over defined actions; 0 where no action is defined (treated as terminal)."""
    defined = ~np.isnan(q)
    v = np.where(defined, q, -np.inf).max(axis=1)
    return np.where(defined.any(axis=1), v, 0.0)
