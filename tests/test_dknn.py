import warnings

import numpy as np
import pytest

import tsdl_torch as T
from tsdl_torch.dknn import _state_values
from conftest import make_batch
from test_graph import random_walks

G = 0.9


def chain(last_terminated):
    """0 -> 1 -> 2 -> 3 with reward 1 on the last step, which is terminated or truncated."""
    return make_batch([[0.0], [1.0], [2.0]], [0, 0, 0], [[1.0], [2.0], [3.0]], rewards=[0, 0, 1.0],
                      terminated=[False, False, last_terminated],
                      truncated=[False, False, not last_terminated])


def test_no_bootstrap_after_terminated():
    m = T.DkNN(T.L2Distance(), chain(True), k=1, gamma=G, tol=1e-12).fit()
    np.testing.assert_allclose(m.q_values(np.array([[0.0], [1.0], [2.0]]))[:, 0], [G * G, G, 1.0])
    assert len(m.states_) == 3  # the terminal state is not tabulated


def test_bootstrap_after_truncated():
    m = T.DkNN(T.L2Distance(), chain(False), k=1, gamma=G, tol=1e-12).fit()
    # V(3): its nearest sample is state 2 at L2 distance 1, so V3 = G * (1 + G * V3)
    v3 = G / (1 - G * G)
    np.testing.assert_allclose(m.q_values([2.0]), [1 + G * v3])
    np.testing.assert_allclose(m.q_values([3.0]), [v3])


def test_graph_dknn_on_the_chain_uses_transition_counts():
    batch = chain(True)
    m = T.DkNN(T.GraphDistance(T.TSDLGraph.build(batch, 0.5)), batch, k=2, gamma=G,
               tol=1e-12).fit()
    # from 0 the two nearest samples are itself (d=0) and state 1 (d=1)
    q2 = 1.0 / 1          # state 2 reaches only itself: averages over the 1 reachable sample
    q1 = (G * q2 + G * q2) / 2
    q0 = (G * q1 + G * (G * q2)) / 2
    np.testing.assert_allclose(m.q_[:, 0], [q0, q1, q2])
    assert m.table_stats_["partial"] == 1


def fitted(rng, dist_cls=T.GraphDistance, **kw):
    batch = random_walks(rng, n_walks=20, steps=15)
    batch.rewards[:] = rng.normal(size=len(batch))
    batch.terminated[::37] = True
    dist = dist_cls(T.TSDLGraph.build(batch, 0.12)) if dist_cls is T.GraphDistance else dist_cls()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return T.DkNN(dist, batch, **kw).fit(), batch


@pytest.mark.parametrize("dist_cls", [T.GraphDistance, T.L2Distance])
def test_operator_is_a_gamma_contraction(rng, dist_cls):
    m, _ = fitted(rng, dist_cls, gamma=0.95)
    defined = ~np.isnan(m.q_)
    for _ in range(5):
        q1 = np.where(defined, rng.normal(scale=10, size=m.q_.shape), np.nan)
        q2 = np.where(defined, rng.normal(scale=10, size=m.q_.shape), np.nan)
        lhs = np.nanmax(np.abs(m.bellman(q1) - m.bellman(q2)))
        assert lhs <= 0.95 * np.nanmax(np.abs(q1 - q2)) + 1e-12


def test_fixed_point_does_not_depend_on_the_start(rng):
    a, batch = fitted(rng, k=3, gamma=0.9, tol=1e-10)
    b = T.DkNN(a.distance, batch, k=3, gamma=0.9, tol=1e-10, q_init=500.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        b.fit()
    np.testing.assert_allclose(a.q_, b.q_, atol=1e-8)
    np.testing.assert_allclose(a.bellman(a.q_), a.q_, atol=1e-8)
    assert a.converged_ and a.residuals_[-1] < 1e-10 and a.residuals_[0] > a.residuals_[-1]


def test_q_values_bounded_and_act_is_argmax(rng):
    m, batch = fitted(rng, k=4, gamma=0.9)
    bound = np.abs(batch.rewards).max() / (1 - 0.9)
    q = m.q_values(batch.observations)
    assert q.shape == (len(batch), 3) and np.nanmax(np.abs(q)) <= bound
    novel = rng.uniform(-1, 1, (5, 2))
    for s in novel:
        assert m.act(s) == int(np.nanargmax(m.q_values(s)))


def test_unreachable_action_is_undefined_and_skipped():
    # two components far apart: action 1 is only ever taken in the right one
    left = [[0.0], [0.1], [0.2], [0.3], [0.4], [0.5], [0.6]]
    right = [[10.0], [10.1]]
    obs = left[:-1] + right[:1]
    nxt = left[1:] + right[1:]
    acts = [0] * 6 + [1]
    batch = make_batch(obs, acts, nxt, rewards=np.ones(7), n_actions=2)
    g = T.TSDLGraph.build(batch, 0.05)
    with pytest.warns(RuntimeWarning, match=r"reach none \(Q undefined\)"):
        m = T.DkNN(T.GraphDistance(g, k_landmark=2), batch, k=2, gamma=0.9).fit()
    q = m.q_values([0.0])
    assert np.isnan(q[1]) and np.isfinite(q[0])
    assert m.act([0.0]) == 0
    # the end of the left chain is a dead end: answered through the landmark extension
    assert m.table_stats_["landmark_fallback"] > 0
    assert np.isfinite(m.q_values([0.6])[0])


def test_state_with_no_defined_action_is_treated_as_terminal():
    q = np.array([[1.0, np.nan], [np.nan, np.nan], [-3.0, -2.0]])
    np.testing.assert_array_equal(_state_values(q), [1.0, 0.0, -2.0])


def test_any_distance_object_plugs_in():
    class Manhattan(T.Distance):
        def pairwise(self, X, Y):
            return np.abs(np.asarray(X)[:, None] - np.asarray(Y)[None]).sum(-1)

        def index(self, targets):
            outer = self
            targets = np.asarray(targets, float)

            class Index(T.NeighborIndex):
                def query(self, X, k):
                    D = outer.pairwise(np.atleast_2d(X), targets)
                    i = np.argsort(D, axis=1)[:, :k]
                    return np.take_along_axis(D, i, 1), i
            return Index()

    batch = chain(True)
    a = T.DkNN(Manhattan(), batch, k=1, gamma=G).fit()
    b = T.DkNN(T.L2Distance(), batch, k=1, gamma=G).fit()  # equal to L1 in one dimension
    np.testing.assert_allclose(a.q_, b.q_)


@pytest.mark.parametrize("kw,match", [
    (dict(k=0), "k must be >= 1; got 0"), (dict(k=2.5), "k must be an integer"),
    (dict(gamma=1.0), r"gamma must be < 1; got 1.0"), (dict(gamma=-0.1), "gamma must be >= 0"),
    (dict(tol=0), "tol must be > 0"), (dict(max_iter=0), "max_iter must be >= 1"),
])
def test_bad_parameters(kw, match):
    with pytest.raises(ValueError, match=match):
        T.DkNN(T.L2Distance(), chain(True), **kw)
    with pytest.raises(ValueError, match="distance must be"):
        T.DkNN(object(), chain(True))


def test_unfitted_and_wrong_dimension():
    m = T.DkNN(T.L2Distance(), chain(True))
    with pytest.raises(RuntimeError, match="not fitted"):
        m.q_values([0.0])
    m.fit()
    with pytest.raises(ValueError, match="obs must have 1 features"):
        m.q_values([0.0, 1.0])


def test_normalized_aggregation_is_invariant_to_a_reward_offset(rng):
    batch = make_batch([[0.0], [1.0], [2.0], [3.0]], [0, 1, 0, 1], [[1.0], [2.0], [3.0], [0.0]],
                       rewards=[-1.0, -2.0, -0.5, -3.0])
    shifted = make_batch(batch.observations, batch.actions, batch.next_observations,
                         rewards=batch.rewards + 5.0)
    kw = dict(k=2, gamma=0.9, tol=1e-12, aggregation="normalized")
    a = T.DkNN(T.L2Distance(), batch, **kw).fit()
    b = T.DkNN(T.L2Distance(), shifted, **kw).fit()
    np.testing.assert_allclose(b.q_, a.q_ + 5.0 / (1 - 0.9))  # no terminal states here
    m = T.DkNN(T.L2Distance(), batch, k=2, gamma=0.9, tol=1e-12).fit()  # eq. 3.1: not invariant
    m2 = T.DkNN(T.L2Distance(), shifted, k=2, gamma=0.9, tol=1e-12).fit()
    assert np.abs(m2.q_ - m.q_ - 5.0 / (1 - 0.9)).max() > 0.1
    q1 = rng.normal(size=a.q_.shape)
    q2 = rng.normal(size=a.q_.shape)
    assert np.abs(a.bellman(q1) - a.bellman(q2)).max() <= 0.9 * np.abs(q1 - q2).max() + 1e-12
    with pytest.raises(ValueError, match="aggregation must be one of"):
        T.DkNN(T.L2Distance(), batch, aggregation="max")


def test_act_returns_an_int_for_one_state_and_an_array_for_a_batch(rng):
    m, batch = fitted(rng, k=3, gamma=0.9)
    X = batch.observations[:7] + 0.01  # novel states
    acts = m.act(X)
    assert isinstance(acts, np.ndarray) and acts.shape == (7,) and acts.dtype.kind == "i"
    q = m.q_values(X)
    np.testing.assert_array_equal(acts, np.nanargmax(q, axis=1))
    singles = [m.act(x) for x in X]
    assert all(type(a) is int for a in singles) and singles == acts.tolist()
    assert m(X[0]) == singles[0]
    # where no action is defined: action 0, for one state as in a batch
    m.q_values = lambda obs: np.full(np.shape(obs)[:-1] + (m.n_actions,), np.nan)
    assert m.act(X[0]) == 0 and m.act(X).tolist() == [0] * 7


def test_dknn_refuses_continuous_actions_and_points_to_discretising():
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(6, 2))
    tr = T.Transitions(obs, rng.uniform(-1, 1, size=(6, 1)), np.zeros(6), obs + 0.1,
                       np.zeros(6, bool), np.zeros(6, bool))
    g = T.TSDLGraph.build(tr, 0.5)  # the graph and the distances ignore actions
    with pytest.raises(ValueError, match="DkNN needs discrete actions.*Pendulum"):
        T.DkNN(T.GraphDistance(g), tr)
    with pytest.raises(ValueError, match="DkNN needs discrete actions"):
        T.DkNN(T.L2Distance(), tr)
