import numpy as np
import pytest

import tsdl_torch as T


def good(n=4, d=2):
    rng = np.random.default_rng(0)
    return dict(observations=rng.normal(size=(n, d)), actions=np.arange(n) % 2,
                rewards=rng.normal(size=n), next_observations=rng.normal(size=(n, d)),
                terminated=np.zeros(n, bool), truncated=np.zeros(n, bool))


@pytest.mark.parametrize("field,value,match", [
    ("observations", np.array([[np.nan, 0.0]] * 4), "observations must be finite"),
    ("next_observations", np.array([[np.inf, 0.0]] * 4), "next_observations must be finite"),
    ("rewards", np.array([0.0, np.nan, 0, 0]), "rewards must be finite"),
    ("observations", np.zeros((3, 2)), "same length|shape"),
    ("actions", np.array([0, 1, 0]), r"actions must have shape \(4,\)"),
    ("actions", np.array([0.0, 1.5, 0, 1]), "actions must be integers; entry 1 is 1.5"),
    ("actions", np.array([0, -1, 0, 1]), "actions must be >= 0; got -1"),
    ("actions", np.array(["a", "b", "c", "d"]), "actions must be numeric"),
    ("terminated", np.array([0, 2, 0, 0]), "terminated must be booleans"),
    ("observations", np.zeros(4), r"observations must have shape \(n, d\)"),
])
def test_bad_inputs_name_the_field(field, value, match):
    kw = good()
    kw[field] = value
    with pytest.raises(ValueError, match=match):
        T.Transitions(**kw)


def test_out_of_range_action_and_empty_batch():
    kw = good()
    with pytest.raises(ValueError, match=r"actions must be in \[0, 1\].*got 3"):
        T.Transitions(**{**kw, "actions": np.array([0, 1, 3, 0])}, n_actions=2)
    empty = {k: v[:0] for k, v in good().items()}
    with pytest.raises(ValueError, match="observations"):
        T.Transitions(**empty)


def test_integral_floats_and_01_flags_are_accepted():
    kw = good()
    t = T.Transitions(**{**kw, "actions": np.array([0.0, 1.0, 1.0, 0.0]),
                         "terminated": np.array([0, 1, 0, 0])})
    assert t.actions.dtype == np.int64 and t.terminated.dtype == bool and t.n_actions == 2


def test_save_load_round_trip(tmp_path):
    t = T.Transitions(**good(), n_actions=3, episodes=np.array([0, 0, 1, 1]))
    t.save(tmp_path / "b.npz")
    u = T.Transitions.load(tmp_path / "b.npz")
    for f in ("observations", "actions", "rewards", "next_observations", "terminated", "truncated",
              "episodes"):
        np.testing.assert_array_equal(getattr(t, f), getattr(u, f))
    assert u.n_actions == 3 and u.n_episodes == 2
    assert [p.name for p in tmp_path.iterdir()] == ["b.npz"]  # no temporary left behind


def test_load_rejects_other_files(tmp_path):
    np.savez(tmp_path / "x.npz", a=np.zeros(3))
    with pytest.raises(ValueError, match="not a Transitions file"):
        T.Transitions.load(tmp_path / "x.npz")
    (tmp_path / "y.npz").write_bytes(b"garbage")
    with pytest.raises(ValueError, match="cannot read transitions"):
        T.Transitions.load(tmp_path / "y.npz")


def test_collect_is_reproducible_and_well_formed():
    a = T.collect("tsdl/CartPole-v0", 5, seed=3)
    b = T.collect("tsdl/CartPole-v0", 5, seed=3)
    c = T.collect("tsdl/CartPole-v0", 5, seed=4)
    np.testing.assert_array_equal(a.observations, b.observations)
    np.testing.assert_array_equal(a.actions, b.actions)
    assert not np.array_equal(a.observations[:5], c.observations[:5])
    assert a.n_episodes == 5 and a.n_actions == 2
    ends = a.terminated | a.truncated
    assert ends.sum() == 5 and ends[-1]
    # consecutive transitions chain inside an episode
    inside = ~ends[:-1]
    np.testing.assert_array_equal(a.next_observations[:-1][inside], a.observations[1:][inside])
    with pytest.raises(ValueError, match="n_episodes"):
        T.collect("tsdl/CartPole-v0", 0, seed=0)


def test_continuous_actions_are_kept_as_rows():
    kw = good()
    acts = np.random.default_rng(1).uniform(-1, 1, size=(4, 2))
    t = T.Transitions(**{**kw, "actions": acts})
    assert not t.discrete and t.action_dim == 2 and t.n_actions is None
    assert t.actions.dtype == np.float64 and t.actions.shape == (4, 2)
    assert "action_dim=2" in repr(t)
    one = T.Transitions(**{**kw, "actions": acts[:, :1]})  # a 1-D continuous action is (n, 1)
    assert one.action_dim == 1 and not one.discrete
    d = T.Transitions(**kw)
    assert d.discrete and d.action_dim is None and d.n_actions == 2
    assert t.subset([0, 2]).action_dim == 2


@pytest.mark.parametrize("actions,kw,match", [
    (np.full((4, 2), np.nan), {}, "actions must be finite; row 0"),
    (np.zeros((3, 2)), {}, "actions must have 4 rows"),
    (np.zeros((4, 0)), {}, "at least one coordinate"),
    (np.zeros((4, 2, 1)), {}, r"actions must have shape \(4,\) \(discrete\) or \(4, action_dim\)"),
    (np.zeros((4, 2)), {"n_actions": 3}, "n_actions is only for discrete actions"),
    (np.array([[1j, 0]] * 4), {}, "actions must be real"),
])
def test_bad_continuous_actions(actions, kw, match):
    with pytest.raises(ValueError, match=match):
        T.Transitions(**{**good(), "actions": actions}, **kw)


def test_save_load_keeps_the_kind_of_action(tmp_path):
    acts = np.linspace(-1, 1, 4)[:, None]
    c = T.Transitions(**{**good(), "actions": acts})
    c.save(tmp_path / "c.npz")
    u = T.Transitions.load(tmp_path / "c.npz")
    assert not u.discrete and u.action_dim == 1
    np.testing.assert_array_equal(u.actions, acts)
    d = T.Transitions(**{**good(), "actions": np.array([0.0, 1.0, 1.0, 0.0])}, n_actions=4)
    d.save(tmp_path / "d.npz")
    v = T.Transitions.load(tmp_path / "d.npz")
    assert v.discrete and v.n_actions == 4 and v.actions.dtype == np.int64


def test_collect_takes_box_action_spaces():
    t = T.collect("Pendulum-v1", 1, seed=0)
    assert not t.discrete and t.action_dim == 1 and len(t) == 200
    assert np.all(np.abs(t.actions) <= 2.0)


def with_infos(n=4):
    rng = np.random.default_rng(1)
    return dict(infos=dict(qpos=rng.normal(size=(n, 3)), button_states=rng.integers(0, 2, (n, 2))),
                next_infos=dict(qpos=rng.normal(size=(n, 3)),
                                button_states=rng.integers(0, 2, (n, 2))))


def test_infos_are_kept_by_subset_concatenate_and_save_load(tmp_path):
    t = T.Transitions(**good(), episodes=np.array([0, 0, 1, 1]), **with_infos())
    assert "infos=['button_states', 'qpos']" in repr(t)
    s = t.subset([3, 1])
    np.testing.assert_array_equal(s.infos["qpos"], t.infos["qpos"][[3, 1]])
    np.testing.assert_array_equal(s.next_infos["button_states"],
                                  t.next_infos["button_states"][[3, 1]])
    c = T.Transitions.concatenate([t.subset([0, 1]), t.subset([2, 3])])
    t.save(tmp_path / "b.npz")
    for u in (c, T.Transitions.load(tmp_path / "b.npz")):
        for which in ("infos", "next_infos"):
            for k, v in getattr(t, which).items():
                np.testing.assert_array_equal(getattr(u, which)[k], v)
                assert getattr(u, which)[k].dtype == v.dtype  # int64 stays int64
        np.testing.assert_array_equal(u.episodes, t.episodes)
    assert T.Transitions(**good()).infos == {} and "infos" not in repr(T.Transitions(**good()))


@pytest.mark.parametrize("change,match", [
    (dict(next_infos={}), r"infos and next_infos must hold the same keys; got \['qpos'\] and \[\]"),
    (dict(infos=dict(qpos=np.zeros((3, 2)))), r"infos\['qpos'\] must have 4 rows"),
    (dict(infos=dict(qpos=np.full((4, 2), np.nan))), r"infos\['qpos'\] must be finite; row 0"),
    (dict(infos=dict(qpos=np.zeros((4, 3)))), "must have the same shape and dtype"),
    (dict(infos=dict(terminals=np.zeros((4, 2))), next_infos=dict(terminals=np.zeros((4, 2)))),
     "infos keys must be names without '/' other than"),
    (dict(infos=[1]), "infos must be a dict of arrays; got list"),
])
def test_bad_infos_are_refused(change, match):
    kw = dict(infos=dict(qpos=np.zeros((4, 2))), next_infos=dict(qpos=np.zeros((4, 2))))
    with pytest.raises(ValueError, match=match):
        T.Transitions(**good(), **{**kw, **change})


def test_concatenate_refuses_batches_of_other_kinds():
    t = T.Transitions(**good(), **with_infos())
    with pytest.raises(ValueError, match="batch 1 is"):
        T.Transitions.concatenate([t, T.Transitions(**good())])
    with pytest.raises(ValueError, match="at least one"):
        T.Transitions.concatenate([])
    assert T.Transitions.concatenate([T.Transitions(**good()), T.Transitions(
        **{**good(), "actions": np.array([0, 4, 0, 1])})]).n_actions == 5
