"""Property tests (hypothesis): exact graph distances, quasimetric heads, DkNN, ingest.

Every property runs on generated cases; ``python -m pytest tests/test_properties.py
--hypothesis-show-statistics`` prints how many each one ran. Numba compiles on the first call,
so no case has a deadline.
"""
from __future__ import annotations

import warnings
from collections import deque

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, assume, event, example, given, note, settings
from hypothesis import strategies as st
from scipy.sparse.csgraph import dijkstra
from scipy.spatial.distance import cdist

import tsdl_torch as T
from tsdl_torch.quasimetric import IQE, MRN, QuasimetricDistance
from conftest import bfs_counts

FAST = settings(deadline=None, max_examples=300,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
SCHEMES = [("proportional", True), ("proportional", False), ("binary", True), ("binary", False)]


# -- strategies ------------------------------------------------------------------------------------
def _coordinate():
    """Coarse lattice values (states repeat, epsilon-balls have ties) or any float in [-1, 1]."""
    return st.one_of(st.integers(-8, 8).map(lambda v: v / 8),
                     st.floats(-1.0, 1.0, allow_nan=False, allow_infinity=False))


@st.composite
def transition_batches(draw, min_n=2, max_n=40, n_actions=None):
    """A batch of 2-40 transitions between states of a small pool (dims 1-3), so that
    trajectories cross, loop and dead-end."""
    d = draw(st.integers(1, 3))
    pool = np.array(draw(st.lists(st.tuples(*[_coordinate()] * d), min_size=1, max_size=20)),
                    dtype=np.float64).reshape(-1, d)
    n = draw(st.integers(min_n, max_n))
    idx = st.integers(0, len(pool) - 1)
    src = np.array(draw(st.lists(idx, min_size=n, max_size=n)))
    dst = np.array(draw(st.lists(idx, min_size=n, max_size=n)))
    A = n_actions if n_actions is not None else draw(st.integers(1, 3))
    actions = np.array(draw(st.lists(st.integers(0, A - 1), min_size=n, max_size=n)))
    rewards = np.array(draw(st.lists(st.floats(-10, 10, allow_nan=False), min_size=n, max_size=n)))
    term = np.array(draw(st.lists(st.booleans(), min_size=n, max_size=n)))
    trunc = np.array(draw(st.lists(st.booleans(), min_size=n, max_size=n)))
    note(f"observations={pool[src].tolist()}\nnext_observations={pool[dst].tolist()}\n"
         f"actions={actions.tolist()}")
    return T.Transitions(pool[src], actions, rewards, pool[dst], term, trunc, n_actions=A)


epsilons = st.floats(0.01, 1.0, allow_nan=False)
schemes = st.sampled_from(SCHEMES)


def _away_from_boundary(states, epsilon):
    """Pairwise distances are not within rounding of epsilon (KD-tree and cdist may disagree)."""
    D = cdist(states, states)
    return not np.any(np.abs(D - epsilon) <= 1e-9 * max(1.0, epsilon))


def _triangle_ok(D, tol=1e-9):
    """d(x, z) <= d(x, y) + d(y, z) for all x, y, z (inf + anything = inf)."""
    via = D[:, :, None] + D[None, :, :]  # via[x, y, z] = d(x, y) + d(y, z)
    direct = D[:, None, :]
    return bool(np.all(direct <= via + tol * (1 + np.where(np.isfinite(via), via, 0))))


def _bfs_hops(adjacency):
    """Hop counts over the graph's own edge structure (every edge weighs 1)."""
    coo = adjacency.tocoo()
    return _bfs_over(adjacency.shape[0], zip(coo.row.tolist(), coo.col.tolist()))


def _algorithm1_edges(batch, epsilon, directed):
    """Algorithm 1's edge set under binary weighting, rebuilt by brute force: transition edges
    s -> s' (s != s'), and epsilon-edges s -> s'' for every s that starts a transition (one of
    length 0 too: binary weighting has no d_t to divide by) and every other state within
    epsilon. Returns (states, set of (u, v))."""
    states = np.unique(np.concatenate([batch.observations, batch.next_observations]), axis=0)
    key = {tuple(s): i for i, s in enumerate(states)}
    edges = set()
    starts = set()
    for s, t in zip(batch.observations, batch.next_observations):
        u, v = key[tuple(s)], key[tuple(t)]
        starts.add(u)
        if u != v:
            edges.add((u, v))
    D2 = cdist(states, states)
    for u in starts:
        for v in np.flatnonzero(D2[u] <= epsilon):
            if v != u:
                edges.add((u, int(v)))
    if not directed:
        edges |= {(v, u) for u, v in edges}
    return states, edges


def _bfs_over(n, edges):
    succ = [[] for _ in range(n)]
    for u, v in edges:
        succ[u].append(v)
    out = np.full((n, n), np.inf)
    for s in range(n):
        out[s, s] = 0
        q = deque([s])
        while q:
            u = q.popleft()
            for v in succ[u]:
                if not np.isfinite(out[s, v]):
                    out[s, v] = out[s, u] + 1
                    q.append(v)
    return out


# -- exact graph distances ---------------------------------------------------------------------------
@FAST
@given(batch=transition_batches(), epsilon=epsilons, scheme=schemes)
def test_graph_distance_is_a_quasimetric_on_observed_states(batch, epsilon, scheme):
    weighting, directed = scheme
    event(f"weighting={weighting} directed={directed}")
    g = T.TSDLGraph.build(batch, epsilon, weighting=weighting, directed=directed)
    dist = T.GraphDistance(g)
    S = g.states_
    D = dist.pairwise(S, S)
    assert D.shape == (len(S), len(S)) and not np.isnan(D).any()
    assert np.all(np.diag(D) == 0)
    assert np.all(D >= 0)
    assert _triangle_ok(D)
    np.testing.assert_array_equal(D, dijkstra(g.adjacency_, directed=True))
    if not directed:  # the same paths walked from the other end: sums in another order
        np.testing.assert_allclose(D, D.T, rtol=1e-12, atol=0)
    # the observations in batch order (duplicates included) answer the same
    rows = g.node_of(batch.observations)
    assert (rows >= 0).all()
    np.testing.assert_array_equal(dist.pairwise(batch.observations, S), D[rows])


# found by hypothesis: a real transition 0 -> 1e-170 measured 0 (its square underflows), so
# state 0 got no epsilon-edges (fixed in graph._norms)
_TINY_MOVE = T.Transitions([[0.0], [0.5]], [0, 0], [0.0, 0.0], [[1e-170], [0.9]], [False] * 2,
                           [False] * 2)


# a state whose only transition has length 0 keeps its epsilon-edges under binary weighting
_STANDING = T.Transitions([[0.0], [0.5]], [0, 0], [0.0, 0.0], [[0.0], [0.9]], [False] * 2,
                          [False] * 2)


@FAST
@given(batch=transition_batches(), epsilon=epsilons, directed=st.booleans())
@example(batch=_TINY_MOVE, epsilon=0.6, directed=True)
@example(batch=_STANDING, epsilon=0.6, directed=True)
def test_binary_weighting_equals_breadth_first_search(batch, epsilon, directed):
    """Every edge weighs 1 under binary weighting: shortest paths are BFS hop counts, over the
    graph's own adjacency and over Algorithm 1's edge set rebuilt by brute force."""
    g = T.TSDLGraph.build(batch, epsilon, weighting="binary", directed=directed)
    assert np.all(g.adjacency_.data == 1.0)
    D = T.GraphDistance(g).pairwise(g.states_, g.states_)
    np.testing.assert_array_equal(D, _bfs_hops(g.adjacency_))
    assume(_away_from_boundary(g.states_, epsilon))
    states, edges = _algorithm1_edges(batch, epsilon, directed)
    node = g.node_of(states)  # the graph numbers its nodes in its own order
    np.testing.assert_array_equal(np.sort(node), np.arange(g.n_nodes))
    np.testing.assert_array_equal(D[np.ix_(node, node)], _bfs_over(len(states), edges))


@FAST
@given(batch=transition_batches(), epsilon=st.floats(1e-4, 0.05), weighting=st.sampled_from(
    ["proportional", "binary"]))
def test_without_epsilon_edges_distance_is_the_transition_count(batch, epsilon, weighting):
    """epsilon below every gap between states: no epsilon-edges, every edge is a transition of
    weight 1, and the distance is the BFS transition count over the batch (conftest)."""
    S = np.unique(np.concatenate([batch.observations, batch.next_observations]), axis=0)
    D2 = cdist(S, S)
    np.fill_diagonal(D2, np.inf)
    assume(D2.min() > epsilon)
    g = T.TSDLGraph.build(batch, epsilon, weighting=weighting)
    D = T.GraphDistance(g).pairwise(g.states_, g.states_)
    for i, s in enumerate(g.states_):
        counts = bfs_counts(batch, s)
        np.testing.assert_array_equal(D[i], [counts.get(tuple(t), np.inf) for t in g.states_])


@FAST
@given(batch=transition_batches(n_actions=2), epsilon=epsilons, scheme=schemes,
       k=st.integers(1, 6), action=st.integers(0, 1))
def test_bounded_search_equals_all_pairs_reference(batch, epsilon, scheme, k, action):
    weighting, directed = scheme
    samples = np.flatnonzero(batch.actions == action)
    assume(len(samples) > 0)
    g = T.TSDLGraph.build(batch, epsilon, weighting=weighting, directed=directed)
    dist = T.GraphDistance(g)
    targets = batch.observations[samples]
    d, i = dist.index(targets).query(g.states_, k)
    assert d.shape == i.shape == (g.n_nodes, k)
    Dt = dijkstra(g.adjacency_, directed=True)[:, g.node_of(targets)]  # (nodes, targets)
    checked = 0
    for s in range(g.n_nodes):
        ref = np.sort(Dt[s])
        f = int(np.isfinite(ref).sum())
        if f == 0:  # an observed dead end: answered through the landmark extension instead
            continue
        kk = min(k, f)
        np.testing.assert_array_equal(d[s, :kk], ref[:kk])  # exact, not approximately
        np.testing.assert_array_equal(Dt[s, i[s, :kk]], d[s, :kk])  # indices carry them
        assert len(set(i[s, :kk].tolist())) == kk
        assert np.all(np.isinf(d[s, kk:])) and np.all(i[s, kk:] == -1)
        if kk < len(ref) and ref[kk - 1] < ref[kk]:  # no tie at the boundary: same set
            assert set(i[s, :kk].tolist()) == set(np.flatnonzero(Dt[s] <= ref[kk - 1]).tolist())
        checked += 1
    event(f"rows checked: {'0' if checked == 0 else '1-9' if checked < 10 else '10+'}")


# -- neural quasimetric heads ------------------------------------------------------------------------
@st.composite
def heads(draw):
    kind = draw(st.sampled_from(["iqe-maxmean", "iqe-sum", "mrn"]))
    event(kind)
    if kind.startswith("iqe"):
        cs = draw(st.sampled_from([1, 2, 4, 8]))
        dim = cs * draw(st.integers(1, 6))
        head = IQE(dim, cs, kind.split("-")[1])
    else:
        dim = draw(st.integers(2, 40))
        head = MRN(dim, sym_dim=draw(st.integers(1, dim - 1)))
    seed = draw(st.integers(0, 2**31 - 1))
    scale = draw(st.floats(1e-3, 1e3))
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in head.parameters():  # the maxmean mixing logit: any value keeps the axioms
            p.copy_(torch.randn(p.shape, generator=g) * draw(st.floats(0, 10)))
    return head, dim, g, scale


@settings(FAST, max_examples=300)
@given(spec=heads(), n=st.integers(2, 64))
def test_quasimetric_heads_axioms(spec, n):
    head, dim, g, scale = spec
    with torch.no_grad():
        x, y, z = (torch.randn(n, dim, generator=g, dtype=torch.float64) * scale for _ in range(3))
        head = head.double()
        dxy, dyz, dxz, dyx = head(x, y), head(y, z), head(x, z), head(y, x)
        assert torch.all(head(x, x) == 0)
        assert torch.all(dxy >= 0) and torch.all(torch.isfinite(dxy))
        tol = 1e-9 * (dxy + dyz) + 1e-12 * scale
        assert torch.all(dxz <= dxy + dyz + tol)
        # all pairs of the first points too: d(a, c) <= d(a, b) + d(b, c) over every triple
        P = head(x[:16, None], x[None, :16]).numpy()
        assert _triangle_ok(P, tol=1e-9)
        # asymmetric pairs exist
        assert torch.any((dxy - dyx).abs() > 1e-6 * (dxy + dyx))


@settings(FAST, max_examples=60)
@given(seed=st.integers(0, 2**31 - 1), head=st.sampled_from(["iqe", "mrn"]),
       reduction=st.sampled_from(["maxmean", "sum"]), d=st.integers(1, 4),
       scale=st.floats(1e-2, 1e2))
def test_quasimetric_distance_axioms_through_the_numpy_interface(seed, head, reduction, d, scale):
    """The full model (encoder + head, and on the CPU the compiled IQE kernel DkNN uses)."""
    torch.manual_seed(seed)
    m = QuasimetricDistance(d, head=head, latent_dim=16, hidden=16, n_layers=2,
                            component_size=4, reduction=reduction)
    with torch.no_grad():
        m.log_scale.fill_(float(np.log(scale)))
    X = np.random.default_rng(seed).normal(size=(24, d))
    D = m.pairwise(X, X)
    assert np.all(np.diag(D) == 0) and np.all(D >= 0) and np.isfinite(D).all()
    assert _triangle_ok(D, tol=1e-6)
    assert np.any(np.abs(D - D.T) > 1e-9 * (np.abs(D) + np.abs(D.T)))


# -- DkNN ------------------------------------------------------------------------------------------
@st.composite
def distances_for(draw, batch):
    kind = draw(st.sampled_from(["l2", "l2-scaled", "graph"]))
    if kind == "l2":
        dist = T.L2Distance()
    elif kind == "l2-scaled":
        dist = T.L2Distance(scale=draw(st.lists(st.floats(0.1, 10), min_size=batch.state_dim,
                                                max_size=batch.state_dim)))
    else:
        weighting, directed = draw(schemes)
        kind = f"graph-{weighting}-{'directed' if directed else 'undirected'}"
        g = T.TSDLGraph.build(batch, draw(epsilons), weighting=weighting, directed=directed)
        dist = T.GraphDistance(g, k_landmark=draw(st.integers(1, 5)))
    event(kind)
    return dist


@settings(FAST, max_examples=250)
@given(data=st.data(), batch=transition_batches(), k=st.integers(1, 5),
       gamma=st.floats(0.0, 0.99))
def test_dknn_q_values_are_finite_and_bounded(data, batch, k, gamma):
    dist = data.draw(distances_for(batch))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        model = T.DkNN(dist, batch, k=k, gamma=gamma).fit()
    bound = np.abs(batch.rewards).max() / (1 - gamma)
    tol = 1e-9 * (1 + bound)
    q = model.q_
    counts = (model.neighbors_ >= 0).sum(axis=2)
    assert not np.isinf(q).any()
    np.testing.assert_array_equal(np.isnan(q), counts == 0)  # NaN only where none reachable
    assert np.all(np.abs(q[~np.isnan(q)]) <= bound + tol)
    event(f"undefined entries: {'none' if counts.min() > 0 else 'some'}")
    for a in range(batch.n_actions):
        samples = np.flatnonzero(batch.actions == a)
        if not len(samples):
            assert np.isnan(q[:, a]).all()
            continue
        if isinstance(dist, T.L2Distance):  # every sample is reachable in L2
            assert not np.isnan(q[:, a]).any()
        else:  # undefined only where the exact distance reaches no sample of a
            reach = np.isfinite(dist.pairwise(model.states_, batch.observations[samples])).any(1)
            assert not np.isnan(q[reach, a]).any()
    # the fitted function on the table's states and on novel states
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        qs = model.q_values(model.states_)
        novel = np.random.default_rng(0).uniform(-1.5, 1.5, (5, batch.state_dim))
        qn = model.q_values(novel)
    np.testing.assert_array_equal(np.isnan(qs), np.isnan(q))
    if model.converged_:
        np.testing.assert_allclose(qs[~np.isnan(q)], q[~np.isnan(q)], rtol=0, atol=1e-5)
    for Q in (qs, qn):
        assert not np.isinf(Q).any()
        assert np.all(np.abs(Q[~np.isnan(Q)]) <= bound + tol)
    for a in range(batch.n_actions):
        samples = np.flatnonzero(batch.actions == a)
        if len(samples):
            reach = np.isfinite(dist.pairwise(novel, batch.observations[samples])).any(1)
            assert not np.isnan(qn[reach, a]).any()
        else:
            assert np.isnan(qn[:, a]).all()


# -- ingest ----------------------------------------------------------------------------------------
FIELDS = ("observations", "actions", "rewards", "next_observations", "terminated", "truncated")


@st.composite
def valid_fields(draw):
    n = draw(st.integers(1, 12))
    d = draw(st.integers(1, 3))
    f = st.floats(-5, 5, allow_nan=False)
    arr = lambda *shape: np.array(draw(st.lists(f, min_size=int(np.prod(shape)),
                                                max_size=int(np.prod(shape))))).reshape(shape)
    bools = lambda: np.array(draw(st.lists(st.booleans(), min_size=n, max_size=n)))
    return dict(observations=arr(n, d), actions=np.array(draw(st.lists(
        st.integers(0, 3), min_size=n, max_size=n))), rewards=arr(n), next_observations=arr(n, d),
        terminated=bools(), truncated=bools())


CORRUPTIONS = ["nan", "inf", "-inf", "string", "bytes", "object", "complex", "timedelta",
               "datetime", "longer", "shorter", "empty", "non-integer action", "negative action",
               "huge action", "3-D observations", "1-D observations", "2-D vector", "flag not 0/1",
               "no features", "ragged", "none"]


@st.composite
def malformed_batches(draw, kind):
    kw = draw(valid_fields())
    n, d = kw["observations"].shape
    field = "observations"  # the field the error must name
    floats_ = ["observations", "next_observations", "rewards"]
    if kind in ("nan", "inf", "-inf"):
        field = draw(st.sampled_from(floats_ + ["actions"]))
        a = kw[field].astype(np.float64)
        flat = a.reshape(-1)
        flat[draw(st.integers(0, flat.size - 1))] = float(kind)
        kw[field] = a
    elif kind in ("string", "bytes", "object", "complex", "timedelta", "datetime"):
        field = draw(st.sampled_from(FIELDS))
        a = kw[field]
        kw[field] = {"string": lambda: a.astype(str), "bytes": lambda: a.astype(str).astype(bytes),
                     "object": lambda: a.astype(object),
                     "complex": lambda: a.astype(np.complex128) + 1j * draw(st.floats(-1, 1)),
                     "timedelta": lambda: a.astype(np.int64).astype("m8[s]"),
                     "datetime": lambda: a.astype(np.int64).astype("M8[s]")}[kind]()
    elif kind in ("longer", "shorter"):
        field = draw(st.sampled_from(FIELDS[1:]))
        a = kw[field]
        kw[field] = np.concatenate([a, a[:1]]) if kind == "longer" else a[:-1]
    elif kind == "empty":
        kw = {f: v[:0] for f, v in kw.items()}
    elif kind == "non-integer action":
        field = "actions"
        a = kw["actions"].astype(np.float64)
        a[draw(st.integers(0, n - 1))] += draw(st.floats(0.01, 0.99))
        kw["actions"] = a
    elif kind == "negative action":
        field = "actions"
        a = kw["actions"].copy()
        a[draw(st.integers(0, n - 1))] = -draw(st.integers(1, 10**6))
        kw["actions"] = a
    elif kind == "huge action":  # beyond int64: must not wrap around into a negative number
        field = "actions"
        kw["actions"] = draw(st.sampled_from([
            np.full(n, 2.0 ** 64), np.full(n, 1e300), np.full(n, 2**64 - 1, np.uint64)]))
    elif kind == "3-D observations":
        field = draw(st.sampled_from(["observations", "next_observations"]))
        kw[field] = kw[field][:, :, None]
    elif kind == "1-D observations":
        field = draw(st.sampled_from(["observations", "next_observations"]))
        kw[field] = kw[field][:, 0]
    elif kind == "2-D vector":  # not actions: (n, 1) actions are continuous ones
        field = draw(st.sampled_from([f for f in FIELDS[1:3] + FIELDS[4:] if f != "actions"]))
        kw[field] = kw[field][:, None]
    elif kind == "flag not 0/1":
        field = draw(st.sampled_from(["terminated", "truncated"]))
        a = kw[field].astype(np.float64)
        a[draw(st.integers(0, n - 1))] = draw(st.sampled_from([2.0, -1.0, 0.5, np.nan]))
        kw[field] = a
    elif kind == "no features":
        kw["observations"] = kw["observations"][:, :0]
        kw["next_observations"] = kw["next_observations"][:, :0]
    elif kind == "ragged":
        rows = [list(r) for r in kw["observations"]] + [[0.0] * (d + 1)]
        kw["observations"] = rows
    elif kind == "none":
        field = draw(st.sampled_from(FIELDS))
        kw[field] = None
    return field, kw


@pytest.mark.parametrize("kind", CORRUPTIONS)
@settings(FAST, max_examples=30)
@given(data=st.data())
def test_malformed_batches_are_rejected(kind, data):
    field, kw = data.draw(malformed_batches(kind))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a ComplexWarning would mean the data was cast silently
        with pytest.raises(ValueError, match=rf"\b{field}\b"):
            T.Transitions(**kw)


@settings(FAST, max_examples=100)
@given(kw=valid_fields())
def test_valid_batches_are_accepted_unchanged(kw):
    t = T.Transitions(**kw)
    for f in FIELDS:
        np.testing.assert_array_equal(getattr(t, f), kw[f])
