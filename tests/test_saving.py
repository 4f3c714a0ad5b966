"""Every fitted object saves to one versioned checkpoint file and ``tsdl_torch.load`` returns it."""
import warnings

import numpy as np
import pytest
import torch

import tsdl_torch as T
from tsdl_torch.checkpoint import save_checkpoint
from test_graph import random_walks


@pytest.fixture
def batch():
    b = random_walks(np.random.default_rng(0), n_walks=15, steps=12)
    b.rewards[:] = np.random.default_rng(1).normal(size=len(b))
    b.terminated[::29] = True
    return b


def fit(dist, batch, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return T.DkNN(dist, batch, k=3, gamma=0.9, **kw).fit()


def novel(batch, n=25):
    return batch.observations[:n] + np.random.default_rng(2).normal(0, 0.03, (n, 2))


def test_graph_and_graph_distance_round_trip(tmp_path, batch):
    g = T.TSDLGraph.build(batch, 0.12, standardize=True)
    g.save(tmp_path / "g.pt")
    h = T.load(tmp_path / "g.pt")
    assert isinstance(h, T.TSDLGraph) and h.params == g.params
    assert (h.adjacency_ != g.adjacency_).nnz == 0
    np.testing.assert_array_equal(h.scale_, g.scale_)
    gd = T.GraphDistance(g, k_landmark=3)
    gd.save(tmp_path / "gd.pt")
    back = T.load(tmp_path / "gd.pt")
    assert isinstance(back, T.GraphDistance) and back.k_landmark == 3
    X, Y = novel(batch), batch.observations[::3]
    np.testing.assert_array_equal(back.pairwise(X, Y), gd.pairwise(X, Y))
    np.testing.assert_array_equal(T.GraphDistance.load(tmp_path / "gd.pt").pairwise(Y, X),
                                  gd.pairwise(Y, X))


@pytest.mark.parametrize("kind", ["graph", "l2", "neural"])
def test_dknn_round_trip_gives_identical_q_values_and_actions(tmp_path, batch, kind):
    if kind == "graph":
        dist = T.GraphDistance(T.TSDLGraph.build(batch, 0.12))
    elif kind == "l2":
        dist = T.L2Distance(scale=np.array([2.0, 0.5]))
    else:
        torch.manual_seed(0)
        dist = T.QuasimetricDistance(2, latent_dim=16, hidden=16)
    m = fit(dist, batch, aggregation="normalized")
    m.save(tmp_path / "p.pt")
    n = T.load(tmp_path / "p.pt")
    assert isinstance(n, T.DkNN) and type(n.distance) is type(dist)
    assert (n.k, n.gamma, n.aggregation) == (3, 0.9, "normalized")
    X = novel(batch)
    np.testing.assert_array_equal(n.q_values(X), m.q_values(X))
    np.testing.assert_array_equal(n.act(X), m.act(X))
    assert n.act(X[0]) == m.act(X[0])
    np.testing.assert_array_equal(n.q_, m.q_)
    np.testing.assert_array_equal(n.neighbors_, m.neighbors_)
    # the loaded operator is the fitted one: Q is its fixed point
    np.testing.assert_allclose(n.bellman(n.q_), n.q_, atol=1e-5)
    assert n.n_iter_ == m.n_iter_ and n.residuals_ == m.residuals_
    assert T.DkNN.load(tmp_path / "p.pt").act(X[0]) == m.act(X[0])


def test_wrong_kinds_and_unsavable_objects_are_clear_errors(tmp_path, batch):
    gd = T.GraphDistance(T.TSDLGraph.build(batch, 0.12))
    gd.save(tmp_path / "gd.pt")
    with pytest.raises(ValueError, match=r"gd.pt.*holds a 'GraphDistance', not a 'DkNN'"):
        T.DkNN.load(tmp_path / "gd.pt")
    with pytest.raises(ValueError, match="holds a 'GraphDistance', not a 'QuasimetricDistance'"):
        T.QuasimetricDistance.load(tmp_path / "gd.pt")
    save_checkpoint(tmp_path / "train.pt", "QuasimetricTraining", {"step": 1})
    with pytest.raises(ValueError, match="resumable state of a training run; load the run's "
                                         "model.pt"):
        T.load(tmp_path / "train.pt")
    save_checkpoint(tmp_path / "odd.pt", "Something", {})
    with pytest.raises(ValueError, match="holds a 'Something'.*loads .*'DkNN'"):
        T.load(tmp_path / "odd.pt")
    with pytest.raises(RuntimeError, match="not fitted"):
        T.DkNN(gd, batch).save(tmp_path / "x.pt")

    class Mine(T.L2Distance):  # a user's distance: DkNN cannot embed what it cannot save
        _checkpoint_kind = None
    m = fit(Mine(), batch)
    with pytest.raises(ValueError, match="the DkNN's distance is a Mine, which cannot be saved"):
        m.save(tmp_path / "mine.pt")
    # a file of the right kind whose content does not fit
    data = torch.load(tmp_path / "gd.pt", weights_only=True)
    del data["graph"]["indptr"]
    torch.save(data, tmp_path / "broken.pt")
    with pytest.raises(ValueError, match="broken.pt.*does not match GraphDistance"):
        T.load(tmp_path / "broken.pt")


def test_files_hold_plain_data_only(tmp_path, batch):
    m = fit(T.GraphDistance(T.TSDLGraph.build(batch, 0.12)), batch)
    m.save(tmp_path / "p.pt")
    data = torch.load(tmp_path / "p.pt", weights_only=True)  # no pickled code
    assert data["kind"] == "DkNN" and data["format_version"] == 1
    assert data["distance"]["kind"] == "GraphDistance"
