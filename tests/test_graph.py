import numpy as np
import pytest
from scipy.spatial.distance import cdist

import tsdl_torch as T
from conftest import make_batch

# States on a line: A=0, C=0.5, B=1, D=3 (nodes are sorted: A=0, C=1, B=2, D=3).
# Transitions A->B and C->D; epsilon 0.6 gives the balls A:{C}, C:{A,B}, B:{C}.
A, C, B, D = range(4)


def small():
    return make_batch([[0.0], [0.5]], [0, 0], [[1.0], [3.0]])


def edges(g):
    coo = g.adjacency_.tocoo()
    return {(int(u), int(v)): pytest.approx(w) for u, v, w in zip(coo.row, coo.col, coo.data)}


def test_proportional_directed_edges_by_hand():
    g = T.TSDLGraph.build(small(), 0.6)
    np.testing.assert_array_equal(g.states_.ravel(), [0, 0.5, 1, 3])
    # transition edges weigh 1; epsilon edges d2(s, s'') / d2(s, s'); B and D start no transition
    assert edges(g) == {(A, B): 1, (C, D): 1, (A, C): 0.5 / 1, (C, A): 0.5 / 2.5, (C, B): 0.5 / 2.5}


def test_binary_directed_edges_by_hand():
    g = T.TSDLGraph.build(small(), 0.6, weighting="binary")
    assert edges(g) == {(A, B): 1, (C, D): 1, (A, C): 1, (C, A): 1, (C, B): 1}


def test_proportional_undirected_edges_by_hand():
    g = T.TSDLGraph.build(small(), 0.6, directed=False)
    assert edges(g) == {(A, B): 1, (B, A): 1, (C, D): 1, (D, C): 1, (A, C): 0.2, (C, A): 0.2,
                        (C, B): 0.2, (B, C): 0.2}


def test_binary_undirected_edges_by_hand():
    g = T.TSDLGraph.build(small(), 0.6, weighting="binary", directed=False)
    expected = {(A, B), (A, C), (C, D), (C, B)}
    assert edges(g) == {e: 1 for p in expected for e in (p, p[::-1])}


def test_epsilon_edge_never_overrides_a_transition_edge_and_uses_longest_transition():
    # A=0 has transitions to 0.1 (inside its ball) and to 2; the epsilon weight would be 0.1/2
    batch = make_batch([[0.0], [0.0]], [0, 1], [[0.1], [2.0]])
    g = T.TSDLGraph.build(batch, 0.5)
    e = edges(g)
    assert e[(0, 1)] == 1  # transition edge kept at 1
    g2 = T.TSDLGraph.build(make_batch([[0.0], [0.0], [0.3]], [0, 1, 0], [[1.0], [2.0], [5.0]]), 0.5)
    # from 0: ball {0.3}; longest transition from 0 is 2 -> weight 0.3 / 2
    assert edges(g2)[(0, 1)] == pytest.approx(0.15)


def test_non_moving_transition_gives_no_epsilon_edges():
    g = T.TSDLGraph.build(make_batch([[0.0]], [0], [[0.0]]), 1.0)
    assert g.n_nodes == 1 and g.n_edges == 0


def test_standardize_scales_the_balls():
    # feature 0 spreads over 1000 units, so 0 and 3 are close once it is divided by its std
    obs = np.array([[0.0, 0.0], [3.0, 0.0], [1000.0, 0.0]])
    nxt = obs + [0.0, 1.0]
    batch = make_batch(obs, [0, 0, 0], nxt)
    raw = T.TSDLGraph.build(batch, 0.9)
    std = T.TSDLGraph.build(batch, 0.9, standardize=True)
    assert raw.n_edges == 3  # only the transitions
    a, b = std.node_of(obs[:2])
    assert set(edges(std)) == set(edges(raw)) | {(a, b), (b, a)}
    np.testing.assert_allclose(std.scale_, np.concatenate([obs, nxt]).std(axis=0))


def test_transition_units_keep_a_rarely_changing_feature_apart():
    # an "arm" (feature 0) moves 1 a step; a "button" (feature 1) flips once in 20 steps: in
    # transition units the flip costs 20 arm steps, so a ball of 3 joins states of one button
    # value only, where standardised units (arm std 5.8, button std 0.5) join across
    x = np.arange(20.0)
    button = (x >= 10).astype(float)
    obs = np.stack([x, button], 1)
    nxt = np.stack([x + 1, (x + 1 >= 10).astype(float)], 1)
    batch = make_batch(obs, [0] * 20, nxt)
    scale = T.graph.feature_scale(batch, "transitions")
    np.testing.assert_allclose(scale, [1.0, 1 / 20])
    tr = T.TSDLGraph.build(batch, 3.0, standardize="transitions")
    assert tr.params["standardize"] == "transitions"
    np.testing.assert_allclose(tr.scale_, scale)
    coo = tr.adjacency_.tocoo()
    s = tr.states_
    cross = s[coo.row, 1] != s[coo.col, 1]
    assert cross.sum() == 1  # the one transition that flips it, no ball
    std = T.TSDLGraph.build(batch, 3.0 * 5.77, standardize=True)  # about the same arm reach
    coo = std.adjacency_.tocoo()
    assert (std.states_[coo.row, 1] != std.states_[coo.col, 1]).sum() > 1
    with pytest.raises(ValueError, match="standardize must be True, False or 'transitions'; "
                                         "got 'std'"):
        T.TSDLGraph.build(batch, 3.0, standardize="std")


def test_graph_is_sparse_and_bad_parameters_are_rejected():
    batch = small()
    g = T.TSDLGraph.build(batch, 0.6)
    import scipy.sparse as sp
    assert sp.issparse(g.adjacency_)
    for kw, match in [(dict(epsilon=0), "epsilon must be > 0; got 0"),
                      (dict(epsilon=-1.0), "epsilon"), (dict(epsilon=float("nan")), "epsilon"),
                      (dict(epsilon=0.5, weighting="heat"), "weighting must be one of"),
                      (dict(epsilon=0.5, directed="yes"), "directed")]:
        with pytest.raises(ValueError, match=match):
            T.TSDLGraph.build(batch, **kw)
    with pytest.raises(ValueError, match="Transitions"):
        T.TSDLGraph.build(np.zeros((3, 2)), 0.5)


def test_node_of_finds_observed_states_only():
    g = T.TSDLGraph.build(small(), 0.6)
    np.testing.assert_array_equal(g.node_of([[1.0], [0.25], [3.0], [-0.0]]), [B, -1, D, A])


def random_walks(rng, n_walks=30, steps=20, d=2, step=0.1):
    obs, nxt, act = [], [], []
    for _ in range(n_walks):
        s = rng.uniform(-1, 1, d)
        for _ in range(steps):
            a = int(rng.integers(3))
            t = s + step * rng.normal(size=d) + (0.05 * (a - 1))
            obs.append(s); nxt.append(t); act.append(a)
            s = t
    return make_batch(np.array(obs), act, np.array(nxt), n_actions=3)


def test_sparsify_keeps_every_state_within_eta_and_aggregates_min_weights(rng):
    batch = random_walks(rng)
    g = T.TSDLGraph.build(batch, 0.15)
    eta = 0.2
    sg, state_map = T.sparsify(g, eta, seed=1)
    assert sg.n_nodes < g.n_nodes
    gap = np.linalg.norm(g.states_ - sg.states_[state_map], axis=1)
    assert gap.max() <= eta
    reps = cdist(sg.states_, sg.states_)
    assert reps[np.triu_indices(sg.n_nodes, 1)].min() > eta  # farthest points are > eta apart
    # each aggregated edge is the min over the edges between the two groups
    coo = g.adjacency_.tocoo()
    best = {}
    for u, v, w in zip(state_map[coo.row], state_map[coo.col], coo.data):
        if u != v:
            best[(u, v)] = min(w, best.get((u, v), np.inf))
    assert edges(sg) == {e: pytest.approx(w) for e, w in best.items()}
    # observed states map to their representative
    np.testing.assert_array_equal(sg.node_of(batch.observations), state_map[g.sample_nodes_])
    with pytest.raises(ValueError, match="eta must be > 0"):
        T.sparsify(g, 0.0)


def test_the_zero_length_guard_is_proportional_weightings_only():
    # state 0's only transition stays put (d_t = 0); state 0.5 is within epsilon of it
    batch = make_batch([[0.0], [0.5]], [0, 0], [[0.0], [0.9]])
    binary = T.TSDLGraph.build(batch, 0.6, weighting="binary")
    prop = T.TSDLGraph.build(batch, 0.6, weighting="proportional")
    zero, half = binary.node_of(np.array([[0.0], [0.5]]))
    assert binary.adjacency_[zero, half] == 1.0  # Algorithm 1 with binary weights
    assert prop.adjacency_[zero].nnz == 0  # the proportional weight would divide by 0
    assert prop.adjacency_[half].nnz > 0 and binary.adjacency_[half].nnz > 0


def test_l2_weighting_undirected_is_the_isomap_geodesic():
    """weighting='l2', directed=False: every edge (transition or epsilon) weighs its length and
    goes both ways: shortest paths are Isomap's geodesic over the neighbourhood graph (whose
    epsilon-edges, as in Algorithm 1, start at the states that start a transition)."""
    from scipy.sparse.csgraph import shortest_path
    rng = np.random.default_rng(0)
    obs = rng.uniform(0, 1, (40, 2))
    nxt = obs + rng.normal(0, 0.05, (40, 2))
    batch = make_batch(obs, np.zeros(40, int), nxt)
    g = T.TSDLGraph.build(batch, 0.2, weighting="l2", directed=False)
    S = g.states_
    D2 = cdist(S, S)
    u, v = g.node_of(obs), g.node_of(nxt)
    starts = np.zeros(len(S), bool)
    starts[u] = True
    near = (D2 <= 0.2) & (starts[:, None] | starts[None, :])
    W = np.where(near, D2, np.inf)  # epsilon-neighbours ...
    W[u, v] = W[v, u] = D2[u, v]  # ... and the transitions, both ways
    np.fill_diagonal(W, 0)
    ref = shortest_path(np.where(np.isfinite(W), W, 0), directed=False)
    ref[~np.isfinite(shortest_path(np.where(np.isfinite(W), 1.0, 0), directed=False))] = np.inf
    D = T.GraphDistance(g).pairwise(S, S)
    np.testing.assert_allclose(D, ref, rtol=1e-12)
    np.testing.assert_allclose(D, D.T, rtol=1e-12)


def test_n_neighbors_adds_the_k_nearest_rule_to_the_epsilon_ball():
    # a dense cluster and one far state: the ball leaves it without edges, k-nearest does not
    obs = np.array([[0.0], [0.1], [0.2], [0.3], [5.0]])
    nxt = obs + 0.05
    batch = make_batch(obs, np.zeros(5, int), nxt)
    ball = T.TSDLGraph.build(batch, 0.15)
    knn = T.TSDLGraph.build(batch, 0.15, n_neighbors=3)  # 5.0's 3 nearest reach a start
    far = ball.node_of(np.array([[5.0]]))[0]
    assert ball.adjacency_[:, far].nnz == 0  # no transition leads to it, no state is near
    into = knn.adjacency_[:, far]
    assert into.nnz > ball.adjacency_[:, far].nnz and knn.adjacency_[far].nnz > 1
    assert knn.params["n_neighbors"] == 3 and "n_neighbors" not in ball.params
    # every ball edge stays, with its weight; the k-nearest edges weigh proportionally too
    B, K = ball.adjacency_.toarray(), knn.adjacency_.toarray()
    assert np.all(K[B > 0] == B[B > 0])
    u, v = np.nonzero((K > 0) & (B == 0))
    S = knn.states_
    longest = {i: np.linalg.norm(S[i] - S[j]) for i, j in zip(*np.nonzero(B == 1))}
    for a, b in zip(u, v):
        if a in longest:
            np.testing.assert_allclose(K[a, b], np.linalg.norm(S[a] - S[b]) / longest[a])
    with pytest.raises(ValueError, match="n_neighbors must be >= 1"):
        T.TSDLGraph.build(batch, 0.15, n_neighbors=0)


def test_nodes_are_numbered_so_that_edges_join_near_numbers(rng):
    # the build numbers nodes in its KD-tree's leaf order, so a search reads its per-node
    # arrays locally; np.unique's lexicographic order puts a state's neighbours in y ~ a
    # column of states away
    batch = random_walks(rng, n_walks=200, steps=50)
    g = T.TSDLGraph.build(batch, 0.05)
    coo = g.adjacency_.tocoo()
    rank = np.empty(g.n_nodes, np.int64)
    rank[np.lexsort(g.states_.T[::-1])] = np.arange(g.n_nodes)
    gap = np.median(np.abs(coo.row - coo.col))
    lexicographic = np.median(np.abs(rank[coo.row] - rank[coo.col]))
    assert gap * 4 < lexicographic
    # the numbering is a relabelling: every observed state still finds its node
    np.testing.assert_array_equal(g.states_[g.node_of(batch.observations)], batch.observations)
    np.testing.assert_array_equal(g.states_[g.sample_nodes_], batch.observations)
    np.testing.assert_array_equal(g.states_[g.next_nodes_], batch.next_observations)
