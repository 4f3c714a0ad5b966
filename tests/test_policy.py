"""GoalPolicy: a goal-conditioned network fitted by AWR on a distance's gains."""
import numpy as np
import pytest
import torch

import tsdl_torch as T
from tsdl_torch import GoalPolicy
from conftest import grid_batch, make_batch

#: small and fast: a few hundred steps of a small network
FAST = dict(hidden=64, batch_size=256, lr=3e-3, steps=400, time_limit=None, log_every=50)


@pytest.fixture(autouse=True)
def one_thread():
    """One torch thread: these small networks run no faster on more, and slower beside other
    work."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def line_episodes(n_episodes=40, length=30, seed=0):
    """Random walks on the integers 0..19, one step left (action 0) or right (1) a move."""
    rng = np.random.default_rng(seed)
    obs, act, nxt, ep = [], [], [], []
    for e in range(n_episodes):
        x = int(rng.integers(0, 20))
        for _ in range(length):
            a = int(rng.integers(0, 2))
            y = min(19, max(0, x + (1 if a else -1)))
            obs.append([float(x)]), act.append(a), nxt.append([float(y)]), ep.append(e)
            x = y
    tr = make_batch(obs, act, nxt, n_actions=2)
    tr.episodes = np.asarray(ep)
    return tr


def plane_moves(n=3000, seed=0):
    """Single continuous moves in [0, 10]^2, actions in [-1, 1]^2 moving the state by 0.5 a."""
    rng = np.random.default_rng(seed)
    obs, act = rng.uniform(0, 10, (n, 2)), rng.uniform(-1, 1, (n, 2))
    return T.Transitions(obs, act, np.zeros(n), obs + 0.5 * act, np.zeros(n, bool),
                         np.ones(n, bool))


def test_on_a_grid_with_the_exact_distance_every_action_takes_a_shortest_path():
    tr = grid_batch(6, 6, walls=[(2, y) for y in range(1, 6)])  # a wall with a gap at y = 0
    gd = T.GraphDistance(T.TSDLGraph.build(tr, 0.5))
    pol = GoalPolicy(**FAST, p_future=0.0, p_random=1.0, temperature=0.1).fit(gd, tr)
    assert pol.targets_ == "pool" and pol.discrete_ and pol.action_dim_ == 4
    step = {(tuple(o), int(a)): n for o, a, n in zip(tr.observations, tr.actions,
                                                     tr.next_observations)}
    states = np.unique(tr.observations, axis=0)
    rng = np.random.default_rng(1)
    S, G = states[rng.integers(0, len(states), 60)], states[rng.integers(0, len(states), 60)]
    keep = (S != G).any(1)
    S, G = S[keep], G[keep]
    nxt = np.array([step[tuple(s), int(a)] for s, a in zip(S, pol.act(S, G))])
    here, there = np.diag(gd.pairwise(S, G)), np.diag(gd.pairwise(nxt, G))
    assert (there < here).mean() >= 0.9  # the move brings the goal one transition nearer
    # around the wall: from behind it, the way to (5, 5) leads down to the gap first
    assert pol.act([0.0, 5.0], [5.0, 5.0]) in (1, 3)


def test_awr_prefers_the_action_that_gains_most_over_the_commonest():
    """From every state, 80 % of the samples step away from the goal side: behaviour cloning
    would copy them; the weights make the policy head for the goal."""
    rng = np.random.default_rng(0)
    obs, act, nxt = [], [], []
    for x in range(10):
        for _ in range(20):
            a = int(rng.random() < 0.2)  # action 1 (right) in one sample of five
            obs.append([float(x)]), act.append(a), nxt.append([float(min(9, max(0, x + 2 * a - 1)))])
    tr = make_batch(obs, act, nxt, n_actions=2)
    gd = T.GraphDistance(T.TSDLGraph.build(tr, 0.5))
    pol = GoalPolicy(**FAST, p_future=0.0, p_random=1.0, temperature=0.2).fit(gd, tr)
    np.testing.assert_array_equal(pol.act(np.arange(8.0)[:, None], [9.0]), np.ones(8))
    np.testing.assert_array_equal(pol.act(np.arange(2.0, 10.0)[:, None], [0.0]), np.zeros(8))
    assert pol.history_[-1]["adv_mean"] < 0 < pol.history_[-1]["weight_mean"]


@pytest.mark.parametrize("lookahead", [1, 3])
def test_future_goals_and_the_look_ahead_along_episodes(lookahead):
    tr = line_episodes()
    gd = T.GraphDistance(T.TSDLGraph.build(tr, 0.5))
    pol = GoalPolicy(**FAST, lookahead=lookahead, p_future=0.5, p_random=0.4, p_self=0.1,
                     temperature=0.3).fit(gd, tr)
    x = np.arange(0.0, 16.0)[:, None]
    np.testing.assert_array_equal(pol.act(x, [19.0]), np.ones(16))
    np.testing.assert_array_equal(pol.act(x + 4, [0.0]), np.zeros(16))


@pytest.mark.parametrize("head", ["tanh_gaussian", "deterministic"])
def test_continuous_actions_point_at_the_goal(head):
    tr = plane_moves()
    pol = GoalPolicy(**FAST, action_head=head, p_future=0.0, p_random=1.0,
                     temperature=0.1).fit(T.L2Distance(), tr)
    assert pol.targets_ == "direct" and not pol.discrete_ and pol.action_dim_ == 2
    rng = np.random.default_rng(2)
    S, G = rng.uniform(1, 9, (50, 2)), rng.uniform(1, 9, (50, 2))
    A = pol.act(S, G)
    assert A.shape == (50, 2) and np.abs(A).max() <= 1
    cos = (A * (G - S)).sum(1) / np.linalg.norm(A, axis=1) / np.linalg.norm(G - S, axis=1)
    assert np.median(cos) > 0.9
    a = pol.act(S[0], G[0])
    assert a.shape == (2,) and a.dtype == np.float64
    np.testing.assert_allclose(a, A[0], atol=1e-6)
    drawn = pol.act(S[:5], G[0], sample=True)
    assert drawn.shape == (5, 2) and np.abs(drawn).max() <= 1
    if head == "tanh_gaussian":
        assert not np.allclose(drawn, pol.act(S[:5], G[0]))
    np.testing.assert_array_equal(pol.act(S[0], G[:3]), pol.act(np.repeat(S[:1], 3, 0), G[:3]))


def test_the_neural_distance_is_called_directly_and_logged(tmp_path):
    tr = plane_moves(500)
    torch.manual_seed(0)
    net = T.QuasimetricDistance(2, latent_dim=16, hidden=16, n_layers=1)
    pol = GoalPolicy(**{**FAST, "steps": 60, "log_every": 20}).fit(net, tr,
                                                                    log_dir=tmp_path / "tb")
    assert pol.targets_ == "direct" and pol.steps_ == 60 and len(pol.history_) == 3
    # the stored latents through the head: the network's own distances
    from tsdl_torch.policy import _Samples
    data = _Samples(pol, net, tr, "direct")
    a, b = np.arange(0, 40), np.arange(40, 80)
    np.testing.assert_allclose(data._direct(a, b).numpy(), np.diag(net.pairwise(
        data.states_np[a], data.states_np[b])), rtol=1e-4, atol=1e-5)
    assert set(pol.history_[0]) >= {"loss", "adv_mean", "adv_std", "weight_mean", "clipped",
                                    "undefined", "step"}
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
    ev = EventAccumulator(str(tmp_path / "tb"))
    ev.Reload()
    assert {"policy/loss", "policy/adv_mean", "policy/weight_mean"} <= set(ev.Tags()["scalars"])
    # the pool on request, on any distance; the time limit ends a fit
    pol = GoalPolicy(**{**FAST, "steps": 10**6, "time_limit": 1.0}, targets="pool",
                     pool_size=8).fit(net, tr)
    assert pol.targets_ == "pool" and 0 < pol.steps_ < 10**6 and pol.fit_seconds_ < 5
    assert pol.search_seconds_ > 0


def test_ddpgbc_learns_a_critic_and_climbs_it():
    # L2 as the distance: the critic learns -(1 + |s + 0.5 a - g|) from random moves, and the
    # policy's mode climbs it toward the goal in full steps; the cloning term pulls it back
    # toward the data's actions (uniform, mean 0), so a heavy bc_weight takes short steps
    tr = plane_moves()
    rng = np.random.default_rng(2)
    S, G = rng.uniform(1, 9, (50, 2)), rng.uniform(1, 9, (50, 2))
    far = np.linalg.norm(G - S, axis=1) > 3
    norms = {}
    for bc in (0.03, 1.0):
        pol = GoalPolicy(**{**FAST, "steps": 800}, extraction="ddpgbc", bc_weight=bc,
                         p_future=0.0, p_random=1.0).fit(T.L2Distance(), tr)
        A = pol.act(S, G)
        cos = (A * (G - S)).sum(1) / np.linalg.norm(A, axis=1) / np.linalg.norm(G - S, axis=1)
        assert np.median(cos) > 0.8
        norms[bc] = np.median(np.linalg.norm(A[far], axis=1))
    assert pol.critic_ is not None and "extraction='ddpgbc'" in repr(pol)
    assert norms[0.03] > 0.8 and norms[1.0] < 0.3 * norms[0.03]
    with pytest.raises(ValueError, match="extraction='ddpgbc' needs continuous actions"):
        GoalPolicy(**FAST, extraction="ddpgbc").fit(T.L2Distance(), line_episodes(5, 10))


def test_save_and_load_give_identical_actions(tmp_path):
    tr = line_episodes(10, 20)
    gd = T.GraphDistance(T.TSDLGraph.build(tr, 0.5))
    rng = np.random.default_rng(0)
    S, G = rng.uniform(0, 19, (30, 1)), rng.uniform(0, 19, (30, 1))
    for pol, data in ((GoalPolicy(**{**FAST, "steps": 50}).fit(gd, tr), (S, G)),
                      (GoalPolicy(**{**FAST, "steps": 50}, fourier=4).fit(
                          T.L2Distance(), plane_moves(300)), (np.c_[S, G], np.c_[G, S])),
                      (GoalPolicy(**{**FAST, "steps": 50}, extraction="ddpgbc").fit(
                          T.L2Distance(), plane_moves(300)), (np.c_[S, G], np.c_[G, S]))):
        pol.save(tmp_path / "p.pt")
        back = T.load(tmp_path / "p.pt")
        assert isinstance(back, GoalPolicy) and back.settings == pol.settings
        np.testing.assert_array_equal(back.act(*data), pol.act(*data))
        assert repr(back) == repr(pol)
    data = torch.load(tmp_path / "p.pt", weights_only=True)  # plain data, no pickled code
    assert data["kind"] == "GoalPolicy" and data["params_version"] == 1
    data["params_version"] = 99
    T.checkpoint.save_checkpoint(tmp_path / "q.pt", "GoalPolicy",
                                 {k: v for k, v in data.items() if k not in (
                                     "format", "format_version", "package_version", "kind")})
    with pytest.raises(ValueError, match="parameter version 99"):
        T.load(tmp_path / "q.pt")


def test_settings_are_checked_and_shown():
    assert "temperature=0.1" in repr(GoalPolicy()) and "not fitted" in repr(GoalPolicy())
    for kw, msg in ((dict(hidden=0), "hidden must be >= 1; got 0"),
                    (dict(temperature=0.0), "temperature must be > 0; got 0.0"),
                    (dict(lookahead=1.5), "lookahead must be an integer; got 1.5"),
                    (dict(p_future=0.5), r"p_future \+ p_random \+ p_self must be 1"),
                    (dict(discount=1.0), "discount must be < 1; got 1.0"),
                    (dict(action_head="beta"), "action_head must be one of"),
                    (dict(targets="cache"), "targets must be one of"),
                    (dict(extraction="iql"), "extraction must be one of"),
                    (dict(bc_weight=-1.0), "bc_weight must be >= 0; got -1.0"),
                    (dict(time_limit=-1), "time_limit must be > 0; got -1"),
                    (dict(device=3), "device must be a torch device name")):
        with pytest.raises(ValueError, match=msg):
            GoalPolicy(**kw)


def test_bad_input_is_refused_with_a_clear_error(tmp_path):
    tr = line_episodes(5, 10)
    with pytest.raises(ValueError, match="not fitted"):
        GoalPolicy().act([0.0], [1.0])
    with pytest.raises(ValueError, match="not fitted"):
        GoalPolicy().save(tmp_path / "x.pt")
    with pytest.raises(ValueError, match="distance must be a tsdl_torch Distance"):
        GoalPolicy().fit("exact", tr)
    with pytest.raises(ValueError, match="transitions must be a Transitions"):
        GoalPolicy().fit(T.L2Distance(), np.zeros((3, 1)))
    with pytest.raises(ValueError, match="distance measures states of 2 features, but the "
                                         "transitions have state_dim=1"):
        GoalPolicy().fit(T.L2Distance(scale=[1.0, 1.0]), tr)
    with pytest.raises(ValueError, match="eval_env must be one of"):
        GoalPolicy(**{**FAST, "steps": 2}).fit(T.L2Distance(), tr, eval_env="CartPole-v1")
    pol = GoalPolicy(**{**FAST, "steps": 5}).fit(T.L2Distance(), tr)
    with pytest.raises(ValueError, match=r"obs must have 1 features .* got shape \(1, 2\)"):
        pol.act([0.0, 1.0], [1.0])
    with pytest.raises(ValueError, match="goal must be finite"):
        pol.act([0.0], [np.nan])
    with pytest.raises(ValueError, match="one row each, or as many rows; got 3 and 2"):
        pol.act(np.zeros((3, 1)), np.zeros((2, 1)))
    assert isinstance(pol.act([0.0], [1.0]), int) and pol.act(np.zeros((4, 1)), [1.0]).shape == (4,)


def test_validation_success_is_logged_during_the_fit():
    from tsdl_torch import mazes
    env = "pointmaze-medium-v0"
    tr = mazes.collect_dataset(env, "navigate", 4, 100, seed=0)
    pol = GoalPolicy(**{**FAST, "steps": 20, "log_every": 10, "eval_every": 20},
                     eval_tasks=2).fit(T.L2Distance(), tr, eval_env=env)
    assert [("validation_success" in r) for r in pol.history_] == [False, True]
    assert 0 <= pol.history_[-1]["validation_success"] <= 1


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a GPU")
def test_fit_and_act_on_a_gpu(tmp_path):
    tr = line_episodes()
    pol = GoalPolicy(**FAST, device="cuda").fit(T.GraphDistance(T.TSDLGraph.build(tr, 0.5)), tr)
    assert pol.state_mean_.is_cuda
    np.testing.assert_array_equal(pol.act(np.arange(16.0)[:, None], [19.0]), np.ones(16))
    pol.save(tmp_path / "p.pt")
    cpu = T.load(tmp_path / "p.pt", device="cpu")
    np.testing.assert_array_equal(cpu.act(np.arange(16.0)[:, None], [19.0]), np.ones(16))
