import warnings

import gymnasium as gym
import numpy as np
import pytest

from tsdl_torch import Transitions, collect

# Minari nudges for author, description, ... on every dataset it writes.
pytestmark = pytest.mark.filterwarnings("ignore::UserWarning:minari.*")

FIELDS = ("observations", "actions", "rewards", "next_observations", "terminated", "truncated",
          "episodes")


@pytest.fixture
def minari(tmp_path, monkeypatch):
    """The minari module, its datasets kept in this test's folder."""
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    return pytest.importorskip("minari")


def ogbench_loader():
    return pytest.importorskip("ogbench.utils").load_dataset


def chained(lengths=(3, 1, 4), discrete=True, seed=0):
    """Trajectories that chain, as OGBench gives them back: zero rewards, truncated at ends."""
    rng = np.random.default_rng(seed)
    states = [rng.normal(size=(n + 1, 2)) for n in lengths]
    n = sum(lengths)
    truncated = np.zeros(n, bool)
    truncated[np.cumsum(lengths) - 1] = True
    return Transitions(np.concatenate([s[:-1] for s in states]),
                       rng.integers(0, 3, n) if discrete else rng.normal(size=(n, 2)),
                       np.zeros(n), np.concatenate([s[1:] for s in states]), np.zeros(n, bool),
                       truncated, n_actions=3 if discrete else None,
                       episodes=np.repeat(np.arange(len(lengths)), lengths))


def with_rewards_and_terminations(t, seed=1):
    """``t`` with random rewards and its first trajectory ending terminated, not truncated."""
    end = int(np.flatnonzero(t.truncated)[0])
    terminated, truncated = t.terminated.copy(), t.truncated.copy()
    terminated[end], truncated[end] = True, False
    return Transitions(t.observations, t.actions, np.random.default_rng(seed).normal(size=len(t)),
                       t.next_observations, terminated, truncated, n_actions=t.n_actions,
                       episodes=t.episodes)


def assert_same(a, b, fields=FIELDS):
    for f in fields:
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)
        assert getattr(a, f).dtype == getattr(b, f).dtype, f


def box(d, dtype=np.float64):
    return gym.spaces.Box(-np.inf, np.inf, (d,), dtype)


# ---------------------------------------------------------------------------------- OGBench


@pytest.mark.parametrize("discrete", [True, False])
def test_ogbench_round_trip(tmp_path, discrete):
    t = chained(discrete=discrete)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # nothing is lost, so nothing is said
        path = t.to_ogbench(tmp_path / "d.npz")
    assert path == tmp_path / "d.npz" and [p.name for p in tmp_path.iterdir()] == ["d.npz"]
    u = Transitions.from_ogbench(path)
    assert_same(t, u)
    assert u.discrete == discrete and u.n_actions == t.n_actions
    with np.load(path) as z:  # 3 trajectories: 3 + 1 + 4 transitions and one final state each
        assert z["terminals"].tolist() == [0, 0, 0, 1, 0, 1, 0, 0, 0, 0, 1]
        np.testing.assert_array_equal(z["actions"][[3, 5, 10]], 0)


def test_ogbench_own_loader_agrees(tmp_path):
    t = chained(discrete=False)
    path = t.to_ogbench(tmp_path / "d.npz")
    load_dataset = ogbench_loader()
    d = load_dataset(str(path), ob_dtype=np.float64, action_dtype=np.float64)
    np.testing.assert_array_equal(d["observations"], t.observations)
    np.testing.assert_array_equal(d["next_observations"], t.next_observations)
    np.testing.assert_array_equal(d["actions"], t.actions)
    np.testing.assert_array_equal(d["terminals"], t.truncated)  # 1 on each trajectory's last
    d32 = load_dataset(str(path))  # its default: float32
    np.testing.assert_array_equal(d32["next_observations"],
                                  t.next_observations.astype(np.float32))


def test_from_ogbench_reads_published_layout_exactly(tmp_path):
    # As OGBench's generators write: float32 states, bool terminals, qpos beside them (infos).
    rng = np.random.default_rng(2)
    obs = rng.normal(size=(5, 3)).astype(np.float32)
    terminals = np.array([0, 0, 1, 0, 1], bool)
    qpos = rng.normal(size=(5, 2)).astype(np.float32)
    np.savez_compressed(tmp_path / "a.npz", observations=obs, terminals=terminals,
                        actions=rng.normal(size=5).astype(np.float32), qpos=qpos,
                        note=np.array([1, 2]))  # not one row per state: not an info
    t = Transitions.from_ogbench(tmp_path / "a.npz")
    assert t.observations.dtype == np.float64 and t.actions.shape == (3, 1)
    np.testing.assert_array_equal(t.observations, obs[[0, 1, 3]].astype(np.float64))
    np.testing.assert_array_equal(t.next_observations, obs[[1, 2, 4]].astype(np.float64))
    assert t.episodes.tolist() == [0, 0, 1] and t.truncated.tolist() == [False, True, True]
    assert not t.terminated.any() and not t.rewards.any()
    np.testing.assert_array_equal(t.infos["qpos"], qpos[[0, 1, 3]])
    np.testing.assert_array_equal(t.next_infos["qpos"], qpos[[1, 2, 4]])
    d = ogbench_loader()(str(tmp_path / "a.npz"))
    np.testing.assert_array_equal(d["next_observations"], t.next_observations)
    # powderworld stores int actions: discrete
    np.savez(tmp_path / "p.npz", observations=obs, terminals=terminals.astype(np.int32),
             actions=np.array([4, 1, 9, 2, 0], np.int32))
    p = Transitions.from_ogbench(tmp_path / "p.npz")
    assert p.discrete and p.actions.tolist() == [4, 1, 2] and p.n_actions == 5


GOOD = dict(observations=np.zeros((5, 2), np.float32), actions=np.zeros((5, 2), np.float32),
            terminals=np.array([0, 0, 1, 0, 1]))


@pytest.mark.parametrize("key,value,match", [
    ("terminals", None, r"missing key\(s\) \['terminals'\]"),
    ("actions", np.zeros((4, 2)), r"'actions' must have 5 rows"),
    ("observations", np.array([[0, 0]] * 3 + [[np.nan, 0]] * 2), r"'observations' must be "
     r"finite; row 3"),
    ("actions", np.array([[0, 0]] * 4 + [[np.inf, 0]]), r"'actions' must be finite; row 4"),
    ("terminals", np.array([0, 0, 1, 0, 0]), r"'terminals' must be 1 on the last row"),
    ("terminals", np.array([0, 0, 2, 0, 1]), r"'terminals' must be 0 or 1; row 2 is 2"),
    ("terminals", np.array([0, 1, 1, 0, 1]), r"'terminals' ends trajectory 1 on its first row"),
    ("observations", np.array(["a"] * 5), r"'observations' must hold real numbers"),
])
def test_from_ogbench_bad_files_name_file_and_key(tmp_path, key, value, match):
    arrays = {k: v for k, v in {**GOOD, key: value}.items() if v is not None}
    np.savez(tmp_path / "bad.npz", **arrays)
    with pytest.raises(ValueError, match=r"bad\.npz.*" + match):
        Transitions.from_ogbench(tmp_path / "bad.npz")


def test_from_ogbench_refuses_files_that_are_not_npz(tmp_path):
    (tmp_path / "junk.npz").write_bytes(b"not a zip file")
    with pytest.raises(ValueError, match=r"cannot read an OGBench dataset from .*junk\.npz"):
        Transitions.from_ogbench(tmp_path / "junk.npz")
    np.save(tmp_path / "one.npy", np.zeros(3))
    with pytest.raises(ValueError, match=r"one\.npy is not an OGBench dataset.*'terminals'"):
        Transitions.from_ogbench(tmp_path / "one.npy")


def test_to_ogbench_refuses_batches_that_do_not_chain(tmp_path):
    t = chained()
    nxt = t.next_observations.copy()
    nxt[1] += 1.0  # row 1's next state is not row 2's state
    broken = Transitions(t.observations, t.actions, t.rewards, nxt, t.terminated, t.truncated,
                         episodes=t.episodes)
    with pytest.raises(ValueError, match="to_ogbench needs transitions that chain.*row 1 "):
        broken.to_ogbench(tmp_path / "x.npz")
    shuffled = t.subset([0, 1, 2, 4, 5, 3, 6, 7])  # episode 2 split around episode 1
    with pytest.raises(ValueError, match="episode 2 starts again at row 6"):
        shuffled.to_ogbench(tmp_path / "x.npz")
    assert not (tmp_path / "x.npz").exists()


def test_to_ogbench_warns_about_what_it_drops_and_splits_at_done_flags(tmp_path):
    t = with_rewards_and_terminations(chained())
    no_labels = Transitions(t.observations, t.actions, t.rewards, t.next_observations,
                            t.terminated, t.truncated)  # trajectories end at the done flags
    with pytest.warns(UserWarning, match="nonzero rewards.*terminated flags"):
        path = no_labels.to_ogbench(tmp_path / "d.npz")
    u = Transitions.from_ogbench(path)
    assert_same(chained(), u)


# ----------------------------------------------------------------------------------- Minari


def test_from_minari_reads_minaris_own_writer(minari):
    from minari.data_collector import EpisodeBuffer
    rng = np.random.default_rng(3)
    buffers = [EpisodeBuffer(observations=rng.normal(size=(n + 1, 2)),
                             actions=rng.integers(0, 4, n), rewards=rng.normal(size=n),
                             terminations=np.arange(n) == n - 1, truncations=np.zeros(n, bool))
               for n in (2, 3)]
    ds = minari.create_dataset_from_buffers("test/own-v0", buffers, observation_space=box(2),
                                            action_space=gym.spaces.Discrete(4))
    for source in (ds, "test/own-v0"):
        t = Transitions.from_minari(source)
        assert t.discrete and t.n_actions == 4 and t.episodes.tolist() == [0, 0, 1, 1, 1]
        np.testing.assert_array_equal(t.observations[2:], buffers[1].observations[:-1])
        np.testing.assert_array_equal(t.next_observations[2:], buffers[1].observations[1:])
        np.testing.assert_array_equal(t.rewards, np.r_[buffers[0].rewards, buffers[1].rewards])
        assert t.terminated.tolist() == [0, 1, 0, 0, 1] and not t.truncated.any()


def test_from_minari_dict_observations_need_a_key(minari):
    from minari.data_collector import EpisodeBuffer
    rng = np.random.default_rng(4)
    obs = {"observation": rng.normal(size=(4, 4)), "achieved_goal": rng.normal(size=(4, 2)),
           "desired_goal": rng.normal(size=(4, 2))}
    space = gym.spaces.Dict({k: box(v.shape[1]) for k, v in obs.items()})
    buf = EpisodeBuffer(observations=obs, actions=rng.normal(size=(3, 2)), rewards=np.zeros(3),
                        terminations=np.zeros(3, bool), truncations=np.arange(3) == 2)
    minari.create_dataset_from_buffers("maze-v0", [buf], observation_space=space,
                                       action_space=gym.spaces.Box(-1, 1, (2,), np.float64))
    t = Transitions.from_minari("maze-v0", observation_key="observation")
    assert t.action_dim == 2 and t.truncated.tolist() == [False, False, True]
    np.testing.assert_array_equal(t.next_observations, obs["observation"][1:])
    both = Transitions.from_minari("maze-v0", observation_key=["observation", "desired_goal"])
    np.testing.assert_array_equal(both.observations,
                                  np.hstack([obs["observation"], obs["desired_goal"]])[:-1])
    with pytest.raises(ValueError, match=r"'maze-v0' has Dict observations with keys "
                                         r"\['achieved_goal', 'desired_goal', 'observation'\]"):
        Transitions.from_minari("maze-v0")
    with pytest.raises(ValueError, match="observation_key must be one of.*got 'goal'"):
        Transitions.from_minari("maze-v0", observation_key="goal")


def test_from_minari_refuses_ids_that_are_not_local(minari):
    with pytest.raises(ValueError, match=r"'D4RL/door/human-v2' is not a local Minari dataset.*"
                                         r"local ids: \[\].*minari download D4RL/door/human-v2"):
        Transitions.from_minari("D4RL/door/human-v2")
    with pytest.raises(ValueError, match="dataset must look like 'name-v0'.*got 'door human'"):
        Transitions.from_minari("door human")


@pytest.mark.parametrize("discrete", [True, False])
def test_minari_round_trip(minari, discrete):
    t = with_rewards_and_terminations(chained(discrete=discrete))
    action_space = gym.spaces.Discrete(3) if discrete else box(2)
    ds = t.to_minari("test/trip-v0", observation_space=box(2), action_space=action_space,
                     author="tsdl")
    assert_same(t, Transitions.from_minari(ds))
    assert_same(t, Transitions.from_minari("test/trip-v0"))
    ep = minari.load_dataset("test/trip-v0")[2]  # as Minari itself reads it
    np.testing.assert_array_equal(ep.observations[:-1], t.observations[4:])
    np.testing.assert_array_equal(ep.observations[-1], t.next_observations[-1])
    np.testing.assert_array_equal(ep.rewards, t.rewards[4:])


def test_to_minari_takes_spaces_from_env(minari):
    t = collect("tsdl/CartPole-v0", 2, seed=0)  # float32 states, stored exactly as float32
    ds = t.to_minari("cart-v0", env="tsdl/CartPole-v0")
    assert ds.observation_space == gym.make("tsdl/CartPole-v0").observation_space
    assert_same(t, Transitions.from_minari("cart-v0"))


def test_to_minari_refusals(minari):
    t = chained(discrete=False)
    spaces = dict(observation_space=box(2), action_space=box(2))
    with pytest.raises(ValueError, match="pass observation_space= and action_space="):
        t.to_minari("x-v0")
    with pytest.raises(ValueError, match="dataset_id must look like.*got 'x'"):
        t.to_minari("x", **spaces)
    with pytest.raises(ValueError, match=r"takes \[.*'author'.*got \['auhtor'\]"):
        t.to_minari("x-v0", auhtor="me", **spaces)
    with pytest.raises(ValueError, match="must fit observation_space's dtype float32 exactly"):
        t.to_minari("x-v0", observation_space=box(2, np.float32), action_space=box(2))
    with pytest.raises(ValueError, match="action_space must be Discrete for discrete actions"):
        chained().to_minari("x-v0", **spaces)
    broken = t.subset([0, 2, 3])
    with pytest.raises(ValueError, match="to_minari needs transitions that chain.*row 0 "):
        broken.to_minari("x-v0", **spaces)
    assert minari.list_local_datasets() == {}  # no refused call left anything behind


def test_to_minari_overwrite(minari):
    t = chained(discrete=False)
    spaces = dict(observation_space=box(2), action_space=box(2))
    t.to_minari("test/over-v0", **spaces)
    with pytest.raises(ValueError, match="'test/over-v0' already exists.*overwrite=True"):
        t.to_minari("test/over-v0", **spaces)
    other = chained(discrete=False, seed=5)
    other.to_minari("test/over-v0", overwrite=True, **spaces)
    assert_same(other, Transitions.from_minari("test/over-v0"))


def test_ogbench_infos_round_trip_and_published_keys(tmp_path):
    # OGBench's manipulation files hold qpos, qvel and button_states, one row per state
    t = chained(discrete=False)
    rng = np.random.default_rng(3)
    lengths = (3, 1, 4)
    states = [rng.normal(size=(n + 1, 2)) for n in lengths]
    buttons = [rng.integers(0, 2, (n + 1, 3)) for n in lengths]
    infos = dict(qpos=np.concatenate([s[:-1] for s in states]),
                 button_states=np.concatenate([b[:-1] for b in buttons]))
    nxt = dict(qpos=np.concatenate([s[1:] for s in states]),
               button_states=np.concatenate([b[1:] for b in buttons]))
    t = Transitions(t.observations, t.actions, t.rewards, t.next_observations, t.terminated,
                    t.truncated, episodes=t.episodes, infos=infos, next_infos=nxt)
    path = t.to_ogbench(tmp_path / "d.npz")
    with np.load(path) as z:
        assert sorted(z.files) == ["actions", "button_states", "observations", "qpos",
                                   "terminals"]
        np.testing.assert_array_equal(z["qpos"], np.concatenate(states))  # the final states too
        assert z["button_states"].dtype == np.int64
    u = Transitions.from_ogbench(path)
    assert_same(t, u)
    for which in ("infos", "next_infos"):
        for k, v in getattr(t, which).items():
            np.testing.assert_array_equal(getattr(u, which)[k], v)
    assert sorted(Transitions.from_ogbench(path, infos=["qpos"]).infos) == ["qpos"]
    assert Transitions.from_ogbench(path, infos=[]).infos == {}
    with pytest.raises(ValueError, match=r"infos must name other keys of .*\['qvel'\]"):
        Transitions.from_ogbench(path, infos=["qvel"])
    # infos that do not chain would be written wrong: refused like observations
    bad = dict(nxt, qpos=nxt["qpos"] + 1)
    with pytest.raises(ValueError, match=r"row 0 has next_infos\['qpos'\]"):
        Transitions(t.observations, t.actions, t.rewards, t.next_observations, t.terminated,
                    t.truncated, episodes=t.episodes, infos=infos,
                    next_infos=bad).to_ogbench(tmp_path / "e.npz")
