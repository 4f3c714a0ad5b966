"""NeighborSearch: the backends agree, balls and their caps, bad input, and the graph on it."""
import builtins
import sys

import numpy as np
import pytest
import torch
from scipy.spatial import cKDTree
from scipy.spatial.distance import cdist

import tsdl_torch as T
from tsdl_torch import neighbors as N
from tsdl_torch.neighbors import NeighborSearch
from conftest import make_batch

pytest.importorskip("faiss")

EXACT = ("kdtree", "flat", "torch")


def points(n=1200, d=12, seed=0):
    return np.random.default_rng(seed).standard_normal((n, d))


def brute_knn(P, X, k):
    D = cdist(X, P)
    i = np.argsort(D, axis=1, kind="stable")[:, :k]
    return np.take_along_axis(D, i, 1), i


@pytest.mark.parametrize("backend", EXACT)
def test_exact_backends_match_brute_force(backend):
    P, X = points(), points(200, seed=1)
    d, i = NeighborSearch(P, backend, threads=1).query(X, 7)
    bd, bi = brute_knn(P, X, 7)
    assert d.shape == i.shape == (200, 7) and d.dtype == np.float64 and i.dtype == np.int64
    np.testing.assert_array_equal(i, bi)
    np.testing.assert_allclose(d, bd, rtol=1e-12)


def test_hnsw_recall_is_high_on_small_data():
    P = points(3000)
    s = NeighborSearch(P, "hnsw", threads=1)
    assert s.backend_ == "hnsw" and not s.exact_
    d, i = s.query(P[:500], 9)
    _, bi = brute_knn(P, P[:500], 9)
    recall = np.mean([len(set(a) & set(b)) / 9 for a, b in zip(i, bi)])
    assert recall > 0.95
    # the distances are the float64 ones of the returned points, nearest first
    np.testing.assert_allclose(d, np.linalg.norm(P[i] - P[:500, None], axis=2), rtol=1e-12)
    assert np.all(np.diff(d, axis=1) >= 0)


def test_single_state_and_tensor_queries_are_shaped_like_ckdtree():
    P = points(300, 3)
    s = NeighborSearch(torch.as_tensor(P))
    d, i = s.query(P[5], 4)
    td, ti = cKDTree(P).query(P[5], 4)
    assert d.shape == i.shape == (4,)
    np.testing.assert_array_equal(i, ti) and np.testing.assert_array_equal(d, td)
    d2, i2 = s.query(torch.as_tensor(P[:3]), 4)
    assert i2.shape == (3, 4) and i2[0, 0] == 0


def test_more_neighbours_than_points_are_padded():
    for backend in ("kdtree", "flat", "hnsw"):
        d, i = NeighborSearch(points(5), backend).query(points(2, seed=3), 8)
        assert (i[:, 5:] == -1).all() and np.isinf(d[:, 5:]).all() and (i[:, :5] >= 0).all()
    d, i = NeighborSearch(np.empty((0, 12))).query(points(2), 3)
    assert (i == -1).all() and np.isinf(d).all()


@pytest.mark.parametrize("backend", EXACT)
def test_radius_queries_are_the_whole_balls_on_exact_backends(backend):
    P, X = points(), points(100, seed=2)
    r = 3.5
    ball = NeighborSearch(P, backend).query_radius(X, r)
    D = cdist(X, P)
    assert not ball.capped.any()
    for j in range(len(X)):
        got = ball.idx[ball.ptr[j]:ball.ptr[j + 1]]
        assert set(got) == set(np.flatnonzero(D[j] <= r))
        np.testing.assert_allclose(ball.dist[ball.ptr[j]:ball.ptr[j + 1]], D[j, got])
        assert np.all(np.diff(D[j, got]) >= 0)


@pytest.mark.parametrize("backend", ("kdtree", "flat", "hnsw"))
def test_a_cap_keeps_the_nearest_and_says_where_it_bound(backend):
    P, X = points(), points(100, seed=2)
    r, cap = 3.5, 10
    ball = NeighborSearch(P, backend).query_radius(X, r, cap=cap)
    inside = (cdist(X, P) <= r).sum(1)
    counts = np.diff(ball.ptr)
    assert counts.max() <= cap and np.all(ball.dist <= r)
    if backend != "hnsw":
        np.testing.assert_array_equal(counts, np.minimum(inside, cap))
        np.testing.assert_array_equal(ball.capped, inside >= cap)
    else:
        assert np.mean(ball.capped == (inside >= cap)) > 0.9
    # HNSW without a cap uses ball_cap
    s = NeighborSearch(P, "hnsw", ball_cap=4)
    assert np.diff(s.query_radius(X, r).ptr).max() <= 4


def test_query_ball_point_answers_like_ckdtree():
    P = points(400, 2)
    tree, s = cKDTree(P), NeighborSearch(P)
    got = s.query_ball_point(P[0], 0.3)
    assert got.dtype == np.int64 and set(got) == set(tree.query_ball_point(P[0], 0.3))
    lists = s.query_ball_point(P[:3], 0.3)
    assert [set(a) for a in lists] == [set(a) for a in tree.query_ball_point(P[:3], 0.3)]


@pytest.mark.parametrize("backend", ("flat", "torch"))
def test_self_join_of_exact_backends_equals_the_kdtree(backend):
    P = points(800, 10)
    ref = NeighborSearch(P, "kdtree").self_join(3.0, 6)
    got = NeighborSearch(P, backend).self_join(3.0, 6)
    np.testing.assert_array_equal(np.unique(ref.pairs, axis=0), got.pairs)
    np.testing.assert_array_equal(ref.knn, got.knn)
    assert not got.capped.any()


def test_self_join_with_a_cap_reports_the_capped_points():
    P = points(800, 10)
    D = cdist(P, P)
    np.fill_diagonal(D, np.inf)
    inside = (D <= 3.0).sum(1)
    join = NeighborSearch(P, "flat").self_join(3.0, 4, cap=5)
    np.testing.assert_array_equal(join.capped, inside >= 5)
    assert join.knn.shape == (800, 4) and not (join.knn == np.arange(800)[:, None]).any()
    assert np.all(join.pairs[:, 0] < join.pairs[:, 1])
    hnsw = NeighborSearch(P, "hnsw", threads=1).self_join(3.0, 4, cap=5)
    assert np.mean(hnsw.capped == join.capped) > 0.9


def test_auto_picks_by_dimension_and_size(monkeypatch):
    assert NeighborSearch(points(50, 2)).backend_ == "kdtree"
    assert NeighborSearch(points(50, 8)).backend_ == "kdtree"
    assert NeighborSearch(points(50, 9)).backend_ == "flat"
    monkeypatch.setattr(N, "FLAT_MAX_POINTS", 40)
    assert NeighborSearch(points(50, 9)).backend_ == "hnsw"
    assert NeighborSearch(points(50, 9), exact=True).backend_ == "flat"
    assert NeighborSearch(points(50, 9), device="cpu", backend="torch").backend_ == "torch"


def _no_faiss(monkeypatch):
    real = builtins.__import__

    def fake(name, *args, **kwargs):
        if name == "faiss" or name.startswith("faiss."):
            raise ImportError("No module named 'faiss'")
        return real(name, *args, **kwargs)
    monkeypatch.setattr(builtins, "__import__", fake)
    monkeypatch.delitem(sys.modules, "faiss", raising=False)
    monkeypatch.setattr(N, "missing", lambda module: module == "faiss")


def test_missing_faiss_names_the_extra(monkeypatch):
    _no_faiss(monkeypatch)
    with pytest.raises(ImportError, match=r"pip install 'tsdl_torch\[ann\]'"):
        NeighborSearch(points(50, 9), "hnsw")
    monkeypatch.setattr(N, "FLAT_MAX_POINTS", 40)
    with pytest.raises(ImportError, match=r"tsdl_torch\[ann\]"):
        NeighborSearch(points(50, 9))
    # where the KD-tree stays exact it stands in
    assert NeighborSearch(points(50, 9), exact=True).backend_ == "kdtree"
    monkeypatch.setattr(N, "FLAT_MAX_POINTS", 20000)
    assert NeighborSearch(points(50, 9)).backend_ == "kdtree"


@pytest.mark.parametrize("kw, match", [
    (dict(backend="annoy"), r"backend must be one of \['auto', 'flat', 'hnsw', 'kdtree', "
                            r"'torch'\]; got 'annoy'"),
    (dict(hnsw_m=0), "hnsw_m must be >= 1; got 0"),
    (dict(ef_search=2.5), "ef_search must be an integer; got 2.5"),
    (dict(ball_cap=0), "ball_cap must be >= 1; got 0"),
    (dict(threads=0), "threads must be >= 1; got 0"),
    (dict(exact="yes"), "exact must be a bool; got 'yes'"),
])
def test_bad_parameters_are_rejected(kw, match):
    with pytest.raises(ValueError, match=match):
        NeighborSearch(points(20), **kw)


def test_bad_points_and_queries_are_rejected():
    P = points(20, 3)
    with pytest.raises(ValueError, match="points must be finite"):
        NeighborSearch(np.where(np.eye(20, 3) > 0, np.nan, P))
    with pytest.raises(ValueError, match=r"points must have shape \(n, d\)"):
        NeighborSearch(np.zeros(5))
    s = NeighborSearch(P)
    with pytest.raises(ValueError, match="X must have 3 features"):
        s.query(np.zeros((2, 4)), 1)
    with pytest.raises(ValueError, match="k must be >= 1; got 0"):
        s.query(P, 0)
    with pytest.raises(ValueError, match=r"r must be >= 0; got -1"):
        s.query_radius(P, -1)
    with pytest.raises(ValueError, match="cap must be >= 1; got 0"):
        s.query_radius(P, 1.0, cap=0)
    with pytest.raises(ValueError, match="X must be finite"):
        s.query([np.nan, 0, 0], 1)


# ---------------------------------------------------------------------------------------------
# the graph and the landmarks on it
# ---------------------------------------------------------------------------------------------

def walk(n_steps, d, seed):
    """Random walks: observations and their next observations in d dimensions."""
    rng = np.random.default_rng(seed)
    steps = rng.standard_normal((n_steps, d)) * 0.3
    x = np.cumsum(steps, axis=0) % 3.0
    return make_batch(x[:-1], np.zeros(n_steps - 1, int), x[1:])


def same_graph(a, b):
    np.testing.assert_array_equal(a.states_, b.states_)
    np.testing.assert_array_equal(a.sample_nodes_, b.sample_nodes_)
    assert (a.adjacency_ != b.adjacency_).nnz == 0
    np.testing.assert_array_equal(a.adjacency_.data, b.adjacency_.data)


def test_low_dimensional_graphs_are_the_same_on_every_exact_backend():
    batch = walk(1500, 2, 0)
    ref = T.TSDLGraph.build(batch, 0.2, n_neighbors=4)
    assert ref.neighbors_["backend"] == "kdtree" and ref.neighbors_["capped"] == 0
    for backend in ("flat", "torch"):
        same_graph(ref, T.TSDLGraph.build(batch, 0.2, n_neighbors=4, neighbors=backend))
    same_graph(T.TSDLGraph.build(batch, 0.2), T.TSDLGraph.build(batch, 0.2, neighbors="flat"))


def test_high_dimensional_graphs_are_the_same_on_exact_backends():
    batch = walk(1500, 12, 1)
    ref = T.TSDLGraph.build(batch, 1.0, standardize=True, n_neighbors=5, neighbors="kdtree")
    auto = T.TSDLGraph.build(batch, 1.0, standardize=True, n_neighbors=5)
    assert auto.neighbors_ == dict(backend="flat", exact=True, ball_cap=None, capped=0,
                                   capped_share=0.0)
    same_graph(ref, auto)
    same_graph(ref, T.TSDLGraph.build(batch, 1.0, standardize=True, n_neighbors=5,
                                      neighbors="torch"))


def test_an_hnsw_graph_is_close_and_reports_its_cap():
    batch = walk(1500, 12, 1)
    # a ball of radius 2 holds 0-5 others (10 % and 90 % quantiles): a cap of max(3, 5) binds
    # at about a tenth of the states
    ref = T.TSDLGraph.build(batch, 2.0, standardize=True, n_neighbors=5)
    g = T.TSDLGraph.build(batch, 2.0, standardize=True, n_neighbors=5,
                          neighbors=dict(backend="hnsw", ball_cap=3, threads=1))
    s = g.neighbors_
    assert s["backend"] == "hnsw" and not s["exact"] and s["ball_cap"] == 3
    assert 0 < s["capped"] < g.n_nodes and s["capped_share"] == s["capped"] / g.n_nodes
    same = (ref.adjacency_ != 0).multiply(g.adjacency_ != 0).nnz
    assert same / ref.n_edges > 0.8 and g.n_edges <= ref.n_edges


def test_bad_neighbors_keyword_is_rejected():
    batch = walk(50, 2, 0)
    with pytest.raises(ValueError, match="neighbors must be one of"):
        T.TSDLGraph.build(batch, 0.2, neighbors="annoy")
    with pytest.raises(ValueError, match="neighbors must be one of"):
        T.TSDLGraph.build(batch, 0.2, neighbors=3)
    with pytest.raises(ValueError, match=r"neighbors\['backend'\] must be one of"):
        T.TSDLGraph.build(batch, 0.2, neighbors=dict(backend="x"))


def test_landmarks_in_high_dimension_are_the_exact_nearest_nodes():
    batch = walk(1500, 12, 2)
    g = T.TSDLGraph.build(batch, 1.0, standardize=True, n_neighbors=5)
    gd = T.GraphDistance(g, k_landmark=4)
    X = points(30, 12, seed=9)
    lm, off = gd.landmarks(X)
    assert gd.search_.backend_ == "flat"
    d, i = cKDTree(g.states_ / g.scale_).query(X / g.scale_, 4)
    np.testing.assert_array_equal(lm, i)
    np.testing.assert_allclose(off, d / d.max(1, keepdims=True))


def test_a_feature_far_from_zero_keeps_faiss_exact():
    # cube-single's standardised feature 4 sits at -7428 +- 1: float32's |x|^2 + |y|^2 - 2 x.y
    # loses the neighbours unless the points are centred first
    P = points(2000, 10) * 0.1
    P[:, 0] += -7428.0
    ref = NeighborSearch(P, "kdtree")
    flat = NeighborSearch(P, "flat", threads=1)
    np.testing.assert_array_equal(flat.query(P, 5)[1], ref.query(P, 5)[1])
    np.testing.assert_array_equal(flat.self_join(0.2, 4).pairs,
                                  np.unique(ref.self_join(0.2, 4).pairs, axis=0))
    found = NeighborSearch(P, "hnsw", threads=1).query(P, 5)[1]
    assert np.mean(found == ref.query(P, 5)[1]) > 0.95
