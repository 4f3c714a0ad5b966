import numpy as np
import pytest
import scipy.sparse as sp
from scipy.sparse.csgraph import dijkstra

import tsdl_torch as T
from tsdl_torch.distances import EpisodeBound
from tsdl_torch._search import bounded_knn, multi_source_rows
from conftest import bfs_counts, grid_batch, make_batch
from test_graph import random_walks


def check_against_bfs(batch, dist):
    states = np.unique(np.concatenate([batch.observations, batch.next_observations]), axis=0)
    D = dist.pairwise(states, states)
    for i, s in enumerate(states):
        counts = bfs_counts(batch, s)
        expected = [counts.get(tuple(t), np.inf) for t in states]
        np.testing.assert_array_equal(D[i], expected)
    return states, D


def test_maze_with_wall_graph_equals_bfs_and_l2_underestimates():
    # a 5x5 grid with a wall at x=2 from y=0 to y=3: going from (1,0) to (3,0) means a detour
    wall = [(2, y) for y in range(4)]
    batch = grid_batch(5, 5, wall)
    g = T.TSDLGraph.build(batch, epsilon=0.5)  # cells are 1 apart: no epsilon-edges
    states, D = check_against_bfs(batch, T.GraphDistance(g))
    i, j = (np.flatnonzero((states == p).all(1))[0] for p in ([1, 0], [3, 0]))
    assert D[i, j] == 10  # up 4, across 2, down 4
    assert T.L2Distance().pairwise(states[[i]], states[[j]])[0, 0] == 2  # through the wall


def test_one_way_teleport_is_asymmetric_and_l2_overestimates():
    # a corridor 0..9; "left" at cell 0 teleports to cell 9, one way
    obs, act, nxt = [], [], []
    for x in range(10):
        obs += [[x], [x]]
        act += [0, 1]
        nxt += [[9] if x == 0 else [x - 1], [min(x + 1, 9)]]
    batch = make_batch(obs, act, nxt)
    g = T.TSDLGraph.build(batch, epsilon=0.5)
    states, D = check_against_bfs(batch, T.GraphDistance(g))
    assert D[0, 9] == 1 and D[9, 0] == 9
    assert T.L2Distance().pairwise([[0.0]], [[9.0]])[0, 0] == 9


def reference_knn(g, targets_nodes, k):
    """All-pairs reference: full Dijkstra rows sorted by (distance, node, target)."""
    D = dijkstra(g.adjacency_, directed=True)
    order_t = np.lexsort((np.arange(len(targets_nodes)), targets_nodes))
    out = []
    for s in range(g.n_nodes):
        d = D[s, targets_nodes[order_t]]
        o = np.argsort(d, kind="stable")[:k]
        out.append((d[o], order_t[o]))
    return out


@pytest.mark.parametrize("weighting,directed", [("proportional", True), ("binary", False)])
def test_bounded_search_matches_all_pairs_reference(rng, weighting, directed):
    batch = random_walks(rng, n_walks=25, steps=15)
    g = T.TSDLGraph.build(batch, 0.12, weighting=weighting, directed=directed)
    dist = T.GraphDistance(g)
    for a in range(3):
        samples = np.flatnonzero(batch.actions == a)
        index = dist.index(batch.observations[samples])
        nodes = g.node_of(batch.observations[samples])
        k = 7
        d, i = index.query(g.states_, k)
        for s, (rd, ri) in enumerate(reference_knn(g, nodes, k)):
            finite = np.isfinite(rd)
            if not finite.any():  # a dead end: answered by the landmark extension instead
                continue
            np.testing.assert_array_equal(i[s][:finite.sum()], ri[finite])
            np.testing.assert_array_equal(d[s][:finite.sum()], rd[finite])
            assert (i[s][finite.sum():] == -1).all() and np.isinf(d[s][finite.sum():]).all()


def test_kernel_on_random_graph_with_unreachable_nodes(rng):
    n = 300
    u = rng.integers(0, n, 1500)
    v = rng.integers(0, n, 1500)
    w = rng.uniform(0.1, 2.0, 1500)
    a = sp.csr_matrix((w, (u, v)), shape=(n, n))
    a.sum_duplicates()
    a.data = np.minimum(a.data, 2.0)
    targets = rng.choice(n, 40, replace=False)
    tptr = np.zeros(n + 1, np.int64)
    order = np.argsort(targets, kind="stable")
    np.cumsum(np.bincount(targets, minlength=n), out=tptr[1:])
    k = 5
    d, i = bounded_knn(a.indptr.astype(np.int64), a.indices.astype(np.int64), a.data,
                       np.arange(n), tptr, order.astype(np.int64), k, 4)
    D = dijkstra(a, directed=True)[:, targets]
    for s in range(n):
        ref = np.lexsort((np.arange(40), targets, D[s]))[:k]
        fin = np.isfinite(D[s][ref])
        np.testing.assert_array_equal(i[s][fin], ref[fin])
        np.testing.assert_allclose(d[s][fin], D[s][ref][fin], rtol=0, atol=0)
        assert (i[s][~fin] == -1).all()


def test_landmark_extension_formula(rng):
    batch = random_walks(rng, n_walks=20, steps=10)
    g = T.TSDLGraph.build(batch, 0.12)
    dist = T.GraphDistance(g, k_landmark=4)
    novel = rng.uniform(-1, 1, (6, 2))
    D_all = dijkstra(g.adjacency_, directed=True)
    P = dist.pairwise(novel, g.states_)
    for q in range(len(novel)):
        d2 = np.linalg.norm(g.states_ - novel[q], axis=1)
        nn = np.argsort(d2)[:4]
        off = d2[nn] / d2[nn].max()
        expected = (off[:, None] + D_all[nn]).min(axis=0)
        np.testing.assert_allclose(P[q], expected)
    # k-nearest through the index agrees with pairwise
    samples = np.flatnonzero(batch.actions == 0)
    d, i = dist.index(batch.observations[samples]).query(novel, 3)
    ref = dist.pairwise(novel, batch.observations[samples])
    for q in range(len(novel)):
        np.testing.assert_allclose(d[q], np.sort(ref[q])[:3])
        np.testing.assert_allclose(ref[q][i[q]], d[q])


@pytest.mark.parametrize("directed", [True, False])
def test_pairwise_searches_from_the_smaller_side(rng, directed):
    """With fewer targets than sources, pairwise searches the reversed graph from the targets
    (and their landmarks, for novel ones): the same distances as the forward searches of the
    landmark formula, up to the order in which a path's weights are summed."""
    batch = random_walks(rng, n_walks=25, steps=12)
    g = T.TSDLGraph.build(batch, 0.12, directed=directed)
    dist = T.GraphDistance(g, k_landmark=3)
    D_all = dijkstra(g.adjacency_, directed=True)

    def landmark_ends(P):  # (nodes, offsets) of each row: its node, or its 3 landmarks
        out = []
        for p in P:
            node = g.node_of(p[None])[0]
            if node >= 0:
                out.append((np.array([node]), np.zeros(1)))
                continue
            d2 = np.linalg.norm(g.states_ - p, axis=1)
            nn = np.argsort(d2, kind="stable")[:3]
            out.append((nn, d2[nn] / d2[nn].max()))
        return out

    X = np.concatenate([g.states_[rng.choice(g.n_nodes, 30)], rng.uniform(-1, 1, (10, 2))])
    Y = np.concatenate([g.states_[rng.choice(g.n_nodes, 3)], rng.uniform(-1, 1, (2, 2))])
    for P, Q in ((X, Y), (Y, X)):  # searches from the targets, then from the sources
        D = dist.pairwise(P, Q)
        E = np.array([[(ox[:, None] + D_all[np.ix_(lx, ly)] + oy[None, :]).min()
                       for ly, oy in landmark_ends(Q)] for lx, ox in landmark_ends(P)])
        assert D.shape == E.shape
        np.testing.assert_array_equal(np.isinf(D), np.isinf(E))
        fin = np.isfinite(E)
        np.testing.assert_allclose(D[fin], E[fin], rtol=1e-12, atol=1e-12)
    # duplicates of one observed state share one search and answer alike
    rep = np.repeat(g.states_[:2], 20, axis=0)
    np.testing.assert_array_equal(dist.pairwise(rep, g.states_[:3]),
                                  np.repeat(dist.pairwise(g.states_[:2], g.states_[:3]), 20, 0))


def test_multi_source_rows_match_scipy(rng):
    """The rows kernel (an indexed heap, stopped once the columns are settled) answers as
    scipy's Dijkstra: start offsets, a start node given twice, unreachable columns, and the
    scratch arrays reset between queries (the same query twice gives the same row)."""
    n = 300
    A = sp.random(n, n, density=0.01, random_state=1, format="csr")
    A.data = rng.uniform(0.05, 1.0, A.nnz)
    A.sort_indices()
    csr = (A.indptr.astype(np.int64), A.indices.astype(np.int64), A.data)
    ptr = np.array([0, 1, 4, 6, 7])
    starts = np.array([3, 10, 11, 250, 7, 7, 3])
    off = np.array([0.0, 0.2, 0.0, 0.7, 0.5, 0.1, 0.0])  # node 7 twice: the smaller counts
    D = dijkstra(A, directed=True)
    for cols in (np.arange(n), np.sort(rng.choice(n, 40, replace=False)), np.array([3, 5])):
        R = multi_source_rows(*csr, ptr, starts, off, cols, 1)
        want = np.stack([D[3, cols],
                         np.minimum.reduce([D[10, cols] + 0.2, D[11, cols], D[250, cols] + 0.7]),
                         D[7, cols] + 0.1, D[3, cols]])
        np.testing.assert_allclose(R, want, rtol=1e-12)
        np.testing.assert_array_equal(R, multi_source_rows(*csr, ptr, starts, off, cols, 4))
    full = multi_source_rows(*csr, ptr, starts, off, np.arange(n), 2)
    assert np.isinf(full).any() and np.isfinite(full).any()  # some nodes are unreachable
    # a GraphDistance asks it for every node at once (a goal's distance from every sample):
    # observed targets as scipy, novel ones by the landmark formula
    batch = random_walks(rng, n_walks=10, steps=10)
    g = T.TSDLGraph.build(batch, 0.12)
    dist = T.GraphDistance(g)
    Y = np.concatenate([g.states_[:2], rng.uniform(-1, 1, (2, 2))])
    got = dist.sources(g.states_).to(Y)
    D_all = dijkstra(g.adjacency_, directed=True)
    lm, off = dist.landmarks(Y[2:])
    want = np.concatenate([D_all[:, :2], np.stack(
        [(D_all[:, lm[j]] + off[j]).min(axis=1) for j in range(2)], axis=1)], axis=1)
    np.testing.assert_array_equal(np.isinf(got), np.isinf(want))
    fin = np.isfinite(want)
    np.testing.assert_allclose(got[fin], want[fin], rtol=1e-12)


def test_pairwise_observed_is_exact_and_zero_on_the_diagonal(rng):
    batch = random_walks(rng, n_walks=10, steps=10)
    g = T.TSDLGraph.build(batch, 0.12)
    dist = T.GraphDistance(g)
    D = dist.pairwise(g.states_[:50], g.states_)
    np.testing.assert_array_equal(D, dijkstra(g.adjacency_, directed=True)[:50])
    novel = rng.uniform(-1, 1, (3, 2))
    assert np.all(np.diag(dist.pairwise(novel, novel)) == 0)
    assert (dist.pairwise(g.states_[:5], novel) >= 0).all()


def test_l2_index_pads_missing_neighbours():
    d, i = T.L2Distance().index([[0.0], [2.0]]).query([[0.9]], 3)
    np.testing.assert_allclose(d[0, :2], [0.9, 1.1])
    assert i[0].tolist() == [0, 1, -1] and np.isinf(d[0, 2])
    scaled = T.L2Distance(scale=[2.0]).pairwise([[0.0]], [[4.0]])
    assert scaled[0, 0] == 2.0


def test_distance_bad_inputs():
    g = T.TSDLGraph.build(make_batch([[0.0, 0.0]], [0], [[1.0, 0.0]]), 0.5)
    dist = T.GraphDistance(g)
    with pytest.raises(ValueError, match="X must have 2 features"):
        dist.pairwise(np.zeros((1, 3)), np.zeros((1, 2)))
    with pytest.raises(ValueError, match="X must be finite"):
        dist.pairwise([[np.nan, 0.0]], [[0.0, 0.0]])
    with pytest.raises(ValueError, match="targets must be observed states"):
        dist.index([[5.0, 5.0]])
    with pytest.raises(ValueError, match="k must be >= 1; got 0"):
        dist.index([[0.0, 0.0]]).query([[0.0, 0.0]], 0)
    with pytest.raises(ValueError, match="k_landmark must be >= 1"):
        T.GraphDistance(g, k_landmark=0)
    with pytest.raises(ValueError, match="scale must be"):
        T.L2Distance(scale=[0.0])


def walks_with_episodes(rng, n_walks=6, steps=15, d=2):
    """Random walks as a batch with episode ids, rows in time order; actions random."""
    obs, nxt, act, ep = [], [], [], []
    for e in range(n_walks):
        s = rng.uniform(-1, 1, d)
        for _ in range(steps):
            t = s + 0.1 * rng.normal(size=d)
            obs.append(s); nxt.append(t); act.append(int(rng.integers(2))); ep.append(e)
            s = t
    n = len(obs)
    return T.Transitions(np.array(obs), np.array(act), np.zeros(n), np.array(nxt),
                         np.zeros(n, bool), np.zeros(n, bool), n_actions=2, episodes=np.array(ep))


def test_episode_bound_caps_pairs_along_an_episode_and_nothing_else(rng):
    tr = walks_with_episodes(rng)
    base = T.L2Distance()
    eb = EpisodeBound(base, tr)
    obs = tr.observations
    # rows 0..14 are episode 0 in order; row 15 starts episode 1
    novel = obs[:1] + 1e-9
    X = np.concatenate([obs[[0, 3, 15]], novel])
    Y = np.concatenate([obs[[0, 3, 10, 16]], tr.next_observations[[14]], novel])
    D, L = eb.pairwise(X, Y), base.pairwise(X, Y)
    steps = np.full_like(L, np.inf)
    steps[0, :3] = [0, 3, 10]
    steps[0, 4] = 15  # the episode's last next observation
    steps[1, 1:3] = [0, 7]
    steps[1, 4] = 12
    steps[2, 3] = 1
    np.testing.assert_array_equal(D, np.minimum(L, steps))
    np.testing.assert_array_equal(eb.steps(X, Y), steps)
    assert D[1, 0] == L[1, 0]  # backwards along the episode: the base alone
    assert np.all(D[3] == L[3]) and np.all(D[:, 5] == L[:, 5])  # a novel state: the base alone


def test_episode_bound_index_matches_its_pairwise(rng):
    tr = walks_with_episodes(rng)
    eb = EpisodeBound(T.L2Distance(), tr)  # L2's KD-tree search is exact, so the merge is
    targets = tr.observations[tr.actions == 0]
    queries = np.concatenate([tr.observations, tr.next_observations[-5:],
                              rng.uniform(-1, 1, (20, 2))])
    for k in (1, 5, len(targets) + 3):
        d, i = eb.index(targets).query(queries, k)
        ref = np.sort(eb.pairwise(queries, targets), 1)[:, :k]
        ref = np.pad(ref, ((0, 0), (0, k - ref.shape[1])), constant_values=np.inf)
        np.testing.assert_array_equal(d, ref)
        found = i >= 0
        assert np.array_equal(found, np.isfinite(d))
        np.testing.assert_array_equal(
            eb.pairwise(queries, targets)[np.nonzero(found)[0], i[found]], d[found])
        assert all(len(set(r[r >= 0])) == (r >= 0).sum() for r in i)  # no target twice


def test_exact_graph_distances_already_obey_the_episode_bound(rng):
    tr = walks_with_episodes(rng)
    gd = T.GraphDistance(T.TSDLGraph.build(tr, 0.15))
    S = np.concatenate([tr.observations, tr.next_observations])
    np.testing.assert_array_equal(EpisodeBound(gd, tr).pairwise(S, S), gd.pairwise(S, S))


def test_dknn_with_the_episode_bound_takes_in_the_successors(rng):
    tr = walks_with_episodes(rng)
    far = T.L2Distance(scale=np.full(2, 0.01))  # 100 x L2: a step along an episode costs less
    plain = T.DkNN(far, tr, k=3).fit()
    bounded = T.DkNN(EpisodeBound(far, tr), tr, k=3).fit()
    assert np.isfinite(bounded.q_).all()
    # capping can only bring each state's j-th nearest closer, and here it brings in successors
    assert np.all(bounded.neighbor_dist_ <= plain.neighbor_dist_)
    assert (bounded.neighbors_ != plain.neighbors_).mean() > 0.3
    steps = bounded.neighbor_dist_[np.isfinite(bounded.neighbor_dist_)]
    assert np.mean((steps == np.round(steps)) & (steps > 0)) > 0.5  # mostly step counts now


def test_episode_bound_bad_inputs(rng):
    tr = walks_with_episodes(rng)
    with pytest.raises(ValueError, match="distance must be a tsdl_torch Distance"):
        EpisodeBound(object(), tr)
    with pytest.raises(ValueError, match="transitions must be a Transitions"):
        EpisodeBound(T.L2Distance(), tr.observations)
    no_ep = T.Transitions(tr.observations, tr.actions, tr.rewards, tr.next_observations,
                          tr.terminated, tr.truncated, n_actions=2)
    with pytest.raises(ValueError, match="episodes=None"):
        EpisodeBound(T.L2Distance(), no_ep)
    with pytest.raises(ValueError, match="time order; episode 0"):
        EpisodeBound(T.L2Distance(), tr.subset(np.r_[1, 0, 2:len(tr)]))
    with pytest.raises(ValueError, match="dimension 3 like the distance; got 2"):
        EpisodeBound(T.QuasimetricDistance(3), tr)
    # interleaved episodes are fine: each episode's rows in order
    inter = tr.subset(np.argsort(np.tile(np.arange(15), 6), kind="stable"))
    S = tr.observations
    np.testing.assert_array_equal(EpisodeBound(T.L2Distance(), inter).pairwise(S, S),
                                  EpisodeBound(T.L2Distance(), tr).pairwise(S, S))


def test_sources_answer_as_pairwise_for_every_distance(rng):
    """sources(X).to(Y) prepares X once (search ends, latents) for targets given later."""
    import torch
    batch = random_walks(rng, n_walks=20, steps=10)
    g = T.TSDLGraph.build(batch, 0.12)
    X = np.concatenate([g.states_[:50], rng.uniform(-1, 1, (10, 2))])
    Y = np.concatenate([g.states_[60:63], rng.uniform(-1, 1, (2, 2)), X[55:56]])
    torch.manual_seed(0)
    for dist in (T.GraphDistance(g), T.L2Distance(),
                 T.QuasimetricDistance(2, latent_dim=16, hidden=16)):
        prepared = dist.sources(X)
        assert len(prepared) == len(X)
        for targets in (Y, Y[:1], Y[-1]):
            A, B = prepared.to(targets), dist.pairwise(X, targets)
            assert A.shape == B.shape
            np.testing.assert_array_equal(np.isinf(A), np.isinf(B))
            np.testing.assert_allclose(A[np.isfinite(B)], B[np.isfinite(B)], rtol=1e-12)
        assert prepared.to(X[55])[55, 0] <= 1e-6  # a novel source is 0 from itself
