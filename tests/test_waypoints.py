"""WaypointDistance: chains of short hops of a base distance, and SourceSet.pairs."""
import numpy as np
import pytest
import torch

import tsdl_torch as T
from conftest import make_batch


def u_corridor(n=3000, seed=0):
    """Points filling a U: two arms (x in [0, 1] and [4, 5], y in [0, 10]) joined at the
    bottom (y in [0, 1]); the arms' tops are 4 apart in L2 and about 22 along the U."""
    rng = np.random.default_rng(seed)
    P = rng.uniform([0, 0], [5, 10], size=(4 * n, 2))
    P = P[(P[:, 0] <= 1) | (P[:, 0] >= 4) | (P[:, 1] <= 1)]
    return P[:n]


def test_chains_of_short_hops_go_around_the_wall():
    W = u_corridor()
    wd = T.WaypointDistance(T.L2Distance(), W, k=8)
    left, right = np.array([[0.5, 9.5]]), np.array([[4.5, 9.5]])
    assert T.L2Distance().pairwise(left, right)[0, 0] == pytest.approx(4.0)
    d = wd.pairwise(left, right)[0, 0]
    assert 20 < d < 26  # the U is 9 + 4 + 9 = 22 between the arms' centre lines
    # a near target in open space: the direct hop, the L2 distance itself
    assert wd.pairwise(left, left + [0.1, 0.0])[0, 0] == pytest.approx(0.1)


def test_a_chain_is_never_shorter_than_its_metric_and_close_to_it_in_open_space():
    rng = np.random.default_rng(1)
    W = rng.uniform(0, 4, size=(2000, 2))
    wd = T.WaypointDistance(T.L2Distance(), W, k=12)
    X, Y = rng.uniform(0.5, 3.5, size=(30, 2)), rng.uniform(0.5, 3.5, size=(20, 2))
    D, L = wd.pairwise(X, Y), T.L2Distance().pairwise(X, Y)
    assert (D >= L - 1e-9).all()
    far = L > 1
    assert np.median(D[far] / L[far]) < 1.1
    np.testing.assert_array_equal(wd.sources(X).to(Y), D)
    d, i = wd.index(Y).query(X, 3)
    o = np.argsort(D, axis=1, kind="stable")[:, :3]
    np.testing.assert_array_equal(i, o)
    np.testing.assert_allclose(d, np.take_along_axis(D, o, 1))


def test_chains_keep_the_direction_of_a_one_way_graph():
    n = 30  # states 0..29 on a line, every move goes right by one
    obs = np.arange(n - 1, dtype=float)[:, None]
    tr = make_batch(obs, np.zeros(n - 1, int), obs + 1)
    gd = T.GraphDistance(T.TSDLGraph.build(tr, 0.1))
    states = np.arange(n, dtype=float)[:, None]
    wd = T.WaypointDistance(gd, states[::3], k=2)
    D = wd.pairwise(states, states)
    fwd, back = np.triu_indices(n, 1), np.tril_indices(n, -1)
    assert np.isinf(D[back]).all()
    np.testing.assert_array_equal(D[fwd], gd.pairwise(states, states)[fwd])


@pytest.mark.parametrize("kind", ["l2", "graph", "neural"])
def test_source_set_pairs_are_the_matrix_entries(kind):
    rng = np.random.default_rng(2)
    obs = rng.uniform(0, 1, size=(200, 2))
    tr = make_batch(obs, np.zeros(200, int), obs + rng.normal(0, 0.05, size=obs.shape))
    if kind == "l2":
        dist = T.L2Distance(scale=[1.0, 2.0])
    elif kind == "graph":
        dist = T.GraphDistance(T.TSDLGraph.build(tr, 0.15))
    else:
        torch.manual_seed(0)
        dist = T.QuasimetricDistance(2, latent_dim=16, hidden=16)
    X, Y = obs[:40], tr.next_observations[50:60]
    rows, cols = rng.integers(40, size=300), rng.integers(10, size=300)
    M = dist.pairwise(X, Y)
    np.testing.assert_allclose(dist.sources(X).pairs(rows, Y, cols), M[rows, cols], rtol=1e-12)
    with pytest.raises(ValueError, match="cols must index 0..9; got values from 0 to 10"):
        dist.sources(X).pairs([0, 0], Y, [0, 10])
    with pytest.raises(ValueError, match="the same length"):
        dist.sources(X).pairs([0, 1], Y, [0])


def test_save_load_round_trip_gives_identical_distances(tmp_path):
    torch.manual_seed(0)
    q = T.QuasimetricDistance(2, latent_dim=16, hidden=16)
    W = u_corridor(500)
    wd = T.WaypointDistance(q, W, k=6, scale=[1.0, 2.0])
    wd.save(tmp_path / "w.pt")
    back = T.load(tmp_path / "w.pt")
    assert isinstance(back, T.WaypointDistance) and back.k == 6
    X = u_corridor(40, seed=3)
    np.testing.assert_array_equal(back.pairwise(X, X), wd.pairwise(X, X))
    assert "n_waypoints=500" in repr(wd)


def test_from_transitions_draws_distinct_observations():
    rng = np.random.default_rng(4)
    obs = np.repeat(rng.uniform(0, 1, size=(50, 2)), 2, axis=0)
    tr = make_batch(obs, np.zeros(100, int), obs + 0.01)
    wd = T.WaypointDistance.from_transitions(T.L2Distance(), tr, n_waypoints=30, seed=1)
    assert len(wd.waypoints_) == 30 and len(np.unique(wd.waypoints_, axis=0)) == 30
    assert np.isin(wd.waypoints_, obs).all()
    again = T.WaypointDistance.from_transitions(T.L2Distance(), tr, n_waypoints=30, seed=1)
    np.testing.assert_array_equal(again.waypoints_, wd.waypoints_)


def test_bad_arguments_are_named():
    W = u_corridor(100)
    with pytest.raises(ValueError, match="distance must be a tsdl_torch Distance"):
        T.WaypointDistance(np.eye(2), W)
    with pytest.raises(ValueError, match="k must be"):
        T.WaypointDistance(T.L2Distance(), W, k=0)
    with pytest.raises(ValueError, match="at least 2 distinct states; got 1"):
        T.WaypointDistance(T.L2Distance(), np.zeros((5, 2)))
    with pytest.raises(ValueError, match="waypoints must have 2 features"):
        T.WaypointDistance(T.L2Distance(scale=[1.0, 1.0]), np.zeros((5, 3)))
    with pytest.raises(ValueError, match="scale must hold 2 positive numbers"):
        T.WaypointDistance(T.L2Distance(), W, scale=[1.0, -1.0])
    with pytest.raises(ValueError, match="n_waypoints must be"):
        T.WaypointDistance.from_transitions(T.L2Distance(), make_batch(
            W, np.zeros(100, int), W), n_waypoints=1)


def test_spread_waypoints_cover_thin_space_as_well_as_crowds():
    rng = np.random.default_rng(5)
    crowd = rng.normal([0.5, 0.5], 0.01, size=(9000, 2))  # an agent hovering at its goal
    thin = rng.uniform(0, 10, size=(1000, 2))
    obs = np.concatenate([crowd, thin])
    tr = make_batch(obs, np.zeros(len(obs), int), obs)
    spread = T.WaypointDistance.from_transitions(T.L2Distance(), tr, n_waypoints=200, seed=0)
    drawn = T.WaypointDistance.from_transitions(T.L2Distance(), tr, n_waypoints=200, seed=0,
                                                spread=False)
    in_crowd = lambda w: (np.linalg.norm(w.waypoints_ - 0.5, axis=1) < 0.1).sum()  # noqa: E731
    assert 150 <= len(spread.waypoints_) <= 200
    assert in_crowd(spread) <= 3 and in_crowd(drawn) > 150


def test_spread_waypoints_count_the_cells_of_many_dimensions():
    # 40 features: the cells are counted by a hash of each row's cell, one per occupied cell
    from tsdl_torch.waypoints import _one_per_cell
    rng = np.random.default_rng(0)
    Z = np.repeat(rng.normal(size=(300, 40)), 3, axis=0)
    pick = _one_per_cell(Z, 500, np.random.default_rng(1))
    # 300 distinct rows, each three times: at most 300 cells, and fine enough for 500 to
    # part them all, one row of each
    assert len(pick) == 300 and len(np.unique(pick // 3)) == 300


def test_the_cell_count_hash_counts_the_distinct_rows():
    from tsdl_torch.waypoints import _cell_count
    rng = np.random.default_rng(0)
    for d, span in ((2, 5), (55, 3), (40, 10 ** 12)):  # small and huge cells (products wrap)
        C = rng.integers(-span, span, size=(3000, d))
        C = np.concatenate([C, C[rng.integers(0, 3000, 1000)]])  # and repeated rows
        assert _cell_count(C) == len(np.unique(C, axis=0))
