"""GoalReacher: acting toward a goal with any distance; OGBench's evaluation protocol."""
import numpy as np
import pytest
import torch

import tsdl_torch as T
from tsdl_torch import mazes
from tsdl_torch.goals import GoalReacher, evaluate_goals
from conftest import make_batch

#: one-step look-ahead, no widening, no escapes, no path following, raw states: the baseline
#: rule whose mechanisms the tests below switch on one at a time
BASE = dict(horizon=1, k_max=None, scale=None, escape_radius=None, follow=False)


def reacher(distance, tr, **changes):
    return GoalReacher(distance, tr, **{**BASE, **changes})


def line_world():
    """States 0..9 on a line; from each, action 0 goes left and action 1 right (one step)."""
    obs, act, nxt = [], [], []
    for x in range(10):
        for a, dx in ((0, -1), (1, 1)):
            obs.append([float(x)])
            act.append(a)
            nxt.append([float(min(9, max(0, x + dx)))])
    return make_batch(obs, act, nxt, n_actions=2)


@pytest.mark.parametrize("horizon", [1, 3])
def test_the_policy_heads_for_the_goal_with_every_distance(horizon):
    tr = line_world()
    gd = T.GraphDistance(T.TSDLGraph.build(tr, 0.5))
    for dist in (gd, T.L2Distance()):
        pol = reacher(dist, tr, k=4, horizon=horizon)
        assert pol.act([3.0], [8.0]) == 1 and pol.act([3.0], [0.0]) == 0
        assert isinstance(pol.act([3.0], [8.0]), int)
        # a batch, one goal per row, and one goal for all rows
        acts = pol.act(np.array([[2.0], [7.0], [5.0]]), np.array([[9.0], [1.0], [5.5]]))
        assert acts.tolist()[:2] == [1, 0] and acts.shape == (3,)
        np.testing.assert_array_equal(pol.act(np.array([[2.0], [4.0]]), [9.0]), [1, 1])


def random_moves(n, d, step, seed, scale=1.0):
    """``n`` single moves from uniform states in [0, 10]^d, each by up to ``step`` per axis,
    the states times ``scale``."""
    rng = np.random.default_rng(seed)
    obs, act = rng.uniform(0, 10, (n, d)), rng.uniform(-step, step, (n, d))
    return T.Transitions(obs * scale, act, np.zeros(n), (obs + act) * scale, np.zeros(n, bool),
                         np.ones(n, bool)), act


def test_continuous_actions_are_copied_and_goals_cached():
    tr, act = random_moves(200, 1, 1.0, seed=0)
    pol = reacher(T.L2Distance(), tr, k=8)
    a = pol.act([5.0], [9.0])
    assert a.shape == (1,) and a[0] > 0 and a[0] in act  # copied, pointing right
    j = pol.choose([[5.0]], [9.0])[0]
    np.testing.assert_array_equal(a, act[j])
    pol.set_goal([9.0])
    seconds = pol.goal_seconds_
    pol.act([5.0], [9.0])  # cached: no new preparation
    assert pol.goal_seconds_ == seconds
    for g in np.linspace(0, 10, 12):  # the cache keeps the last `cache` goals only
        pol.set_goal([g])
    assert len(pol._goals) == pol.cache


def test_horizon_scores_a_later_state_of_the_episode():
    # one episode 0 -> 1 -> 2 -> 3 -> 4 (action 1), and a single move 0 -> 1.5 (action 0)
    obs = [[0.0], [1.0], [2.0], [3.0], [0.0]]
    nxt = [[1.0], [2.0], [3.0], [4.0], [1.5]]
    tr = T.Transitions(np.array(obs), np.array([1, 1, 1, 1, 0]), np.zeros(5), np.array(nxt),
                       np.zeros(5, bool), np.array([0, 0, 0, 1, 1], bool),
                       episodes=np.array([0, 0, 0, 0, 1]))
    near = reacher(T.L2Distance(), tr, k=2, horizon=1)
    far = reacher(T.L2Distance(), tr, k=2, horizon=3)
    assert near.act([0.0], [4.0]) == 0  # 1.5 beats 1.0 one step on
    assert far.act([0.0], [4.0]) == 1  # three steps on, the episode is at 3.0
    # where the episode ends sooner, its last state counts
    assert reacher(T.L2Distance(), tr, k=2, horizon=50).act([0.0], [4.0]) == 1
    # the episode passes 2.0 and goes on to 3.0: scored by its pass (0), not where it ends
    d, score = far._distances(np.array([2.0]))
    np.testing.assert_allclose(score[[0, 4]], [0.0, 0.5])
    assert far.act([0.0], [2.0]) == 1 and near.act([0.0], [2.0]) == 0


@pytest.mark.parametrize("horizon", [1, 2, 5, 8, 13])
def test_scores_are_the_least_over_each_rows_horizon(horizon):
    # chained episodes of random lengths (ends sooner than the horizon too), against the
    # running minimum over the next horizon rows' successors, capped at each row's last one
    rng = np.random.default_rng(horizon)
    lengths = rng.integers(1, 20, 60)
    n = lengths.sum()
    episodes = np.repeat(np.arange(60), lengths)
    states = rng.normal(size=(n + 60, 1))  # each episode one state longer than its rows
    first = np.r_[0, np.cumsum(lengths)[:-1]]
    rows = np.arange(n) + episodes  # row i's state in `states`
    tr = T.Transitions(states[rows], np.zeros(n, int), np.zeros(n), states[rows + 1],
                       np.zeros(n, bool), np.isin(np.arange(n), first + lengths - 1),
                       episodes=episodes)
    policy = reacher(T.L2Distance(), tr, k=2, horizon=horizon)
    goal = np.array([0.3])
    succ = np.abs(tr.next_observations[:, 0] - goal[0])
    last = np.repeat(first + lengths - 1, lengths)
    ref = succ.copy()
    for t in range(1, horizon):
        np.minimum(ref, succ[np.minimum(np.arange(n) + t, last)], out=ref)
    np.testing.assert_allclose(policy._distances(goal)[1], ref)


def test_candidates_widen_where_the_nearest_stand_still():
    # 30 samples standing near 0 (action 0: no move) and, farther off, one that moves right
    rng = np.random.default_rng(0)
    stand = rng.uniform(-0.05, 0.05, (30, 1))
    obs = np.r_[stand, [[0.3]]]
    nxt = np.r_[stand, [[1.3]]]
    act = np.r_[np.zeros(30, int), [1]]
    tr = T.Transitions(obs, act, np.zeros(31), nxt, np.zeros(31, bool), np.ones(31, bool))
    narrow = reacher(T.L2Distance(), tr, k=4)
    wide = reacher(T.L2Distance(), tr, k=4, k_max=64)
    assert narrow.act([0.0], [5.0]) == 0  # every near candidate stands still
    assert wide.act([0.0], [5.0]) == 1  # widened until one promises progress
    # widening stops at k_max and keeps the best it found
    assert reacher(T.L2Distance(), tr, k=4, k_max=8).act([0.0], [5.0]) == 0
    assert "k_max=64" in repr(wide) and "k_max" not in repr(narrow)
    with pytest.raises(ValueError, match="k_max"):
        reacher(T.L2Distance(), tr, k=4, k_max=2)


def test_save_load_round_trip_and_bad_goals(tmp_path):
    tr = line_world()
    torch.manual_seed(0)
    for dist in (T.GraphDistance(T.TSDLGraph.build(tr, 0.5)),
                 T.QuasimetricDistance(1, latent_dim=16, hidden=16)):
        pol = reacher(dist, tr, k=3, horizon=2, k_max=12, cache=5)
        pol.save(tmp_path / "p.pt")
        back = T.load(tmp_path / "p.pt")
        assert isinstance(back, GoalReacher)
        assert (back.k, back.horizon, back.k_max, back.cache) == (3, 2, 12, 5)
        np.testing.assert_array_equal(back.scale_, pol.scale_)
        X = np.arange(10.0)[:, None] + 0.2
        np.testing.assert_array_equal(back.act(X, [7.0]), pol.act(X, [7.0]))
    with pytest.raises(ValueError, match="goal must have 1 features"):
        pol.act([1.0], [1.0, 2.0])
    with pytest.raises(ValueError, match="goal must be finite"):
        pol.set_goal([np.nan])
    with pytest.raises(ValueError, match="one state or one per observation"):
        pol.act(np.zeros((3, 1)), np.zeros((2, 1)))
    with pytest.raises(ValueError, match="horizon must be >= 1"):
        reacher(T.L2Distance(), tr, horizon=0)


def test_a_goal_inside_a_wall_is_refused_with_what_was_given():
    env = "pointmaze-medium-v0"
    tr = mazes.collect_dataset(env, "navigate", 2, 50)
    pol = reacher(T.L2Distance(), tr, goal_check=mazes.goal_check(env))
    wall = mazes.maze_layout(env).cell_to_xy(np.argwhere(mazes.maze_layout(env).maze_map)[:1])
    with pytest.raises(ValueError, match=rf"inside a wall.*{wall[0, 0]:.1f}|"
                                         rf"{wall[0, 0]:.1f}.*inside a wall"):
        pol.set_goal(wall[0])
    pol.set_goal(tr.observations[0])  # a dataset state is fine


def test_evaluate_goals_runs_the_protocol_and_checks_its_arguments():
    env = "pointmaze-medium-v0"
    tr = mazes.collect_dataset(env, "navigate", 20, 300, seed=0)
    pol = reacher(T.GraphDistance(T.TSDLGraph.build(tr, 0.1)), tr, k=16)
    state = np.random.get_state()[1].copy()
    a = evaluate_goals(pol, env, episodes_per_task=1, seed=3, tasks=(1, 2), record=1)
    b = evaluate_goals(pol, env, episodes_per_task=1, seed=3, tasks=(1, 2))
    np.testing.assert_array_equal(np.random.get_state()[1], state)  # the caller's generator
    assert a["episodes"] == 2 and 0 <= a["success"] <= 1
    assert {k: a[k] for k in ("task1", "task2", "success")} == \
        {k: b[k] for k in ("task1", "task2", "success")}  # the same seed, the same episodes
    path, goal, success = a["trajectories"][1][0]
    assert path.shape[1] == 2 and goal.shape == (2,) and success == bool(a["task1"])
    with pytest.raises(ValueError, match="episodes_per_task"):
        evaluate_goals(pol, env, episodes_per_task=0)
    with pytest.raises(ValueError, match="needs evaluation tasks.*'CartPole-v1' has no"):
        evaluate_goals(pol, "CartPole-v1", episodes_per_task=1)
    with pytest.raises(ValueError, match="act"):
        evaluate_goals(object(), env, episodes_per_task=1)


def test_evaluate_goals_on_validation_tasks_reports_each_band():
    env = "pointmaze-medium-v0"
    tr = mazes.collect_dataset(env, "navigate", 20, 300, seed=0)
    pol = reacher(T.GraphDistance(T.TSDLGraph.build(tr, 0.1)), tr, k=16)
    tasks = mazes.validation_tasks(env, 4, seed=1)
    r = evaluate_goals(pol, env, episodes_per_task=1, seed=2, tasks=tasks)
    assert r["episodes"] == 4 and len(r["per_task"]) == 4
    assert r["band_tasks"] == {t["band"]: 1 for t in tasks}
    assert r["success"] == np.mean(r["per_task"])
    assert 0 < r["policy_seconds_per_step"] < r["seconds_per_step"]  # the simulator's apart
    assert r["bands"] == {t["band"]: s for t, s in zip(tasks, r["per_task"])}
    assert "task1" not in r
    again = evaluate_goals(pol, env, episodes_per_task=1, seed=2, tasks=tasks)
    assert again["per_task"] == r["per_task"]  # the same seed, the same episodes
    backwards = evaluate_goals(pol, env, episodes_per_task=1, seed=2, tasks=tasks[::-1])
    assert list(backwards["bands"]) == list(r["bands"])  # short to long, in any task order
    with pytest.raises(ValueError, match="not a mix"):
        evaluate_goals(pol, env, episodes_per_task=1, tasks=[1, tasks[0]])
    with pytest.raises(ValueError, match=r"tasks must be evaluation task ids in 1\.\.5"):
        evaluate_goals(pol, env, episodes_per_task=1, tasks=(6,))
    with pytest.raises(ValueError, match="non-empty sequence"):
        evaluate_goals(pol, env, episodes_per_task=1, tasks=[])


def test_the_defaults_are_one_policy_for_every_distance():
    # the defaults were chosen for the exact and the neural distance alike: what a user who
    # passes nothing gets, whatever the distance, and what the goal job runs
    tr = line_world()
    dists = (T.GraphDistance(T.TSDLGraph.build(tr, 0.5)), T.L2Distance(),
             T.QuasimetricDistance(1, latent_dim=8, hidden=8),
             T.WaypointDistance(T.L2Distance(), tr.observations[::2], k=2))
    settings = {(p.k, p.horizon, p.k_max, p.scale, p.escape_radius, p._escape_h, p.follow)
                for p in (GoalReacher(d, tr) for d in dists)}
    assert settings == {(16, 20, 1024, "transitions", 5.0, (40, 80, 160), True)}
    pol = GoalReacher(dists[0], tr, horizon=3, k_max=None, escape_radius=None)
    assert (pol.horizon, pol.k_max, pol._escape_h) == (3, 16, (6, 12, 24))
    assert "horizon=3" in repr(pol) and "k_max" not in repr(pol)
    assert "escape_radius=None" in repr(pol)
    for bad in (0, -1.0, "far"):
        with pytest.raises(ValueError, match="escape_radius"):
            GoalReacher(dists[0], tr, escape_radius=bad)
    for bad in ((), (0,), "40"):
        with pytest.raises(ValueError, match="escape_horizons"):
            GoalReacher(dists[0], tr, escape_horizons=bad)
    for gone in ("rule", "near_goal", "min_move", "min_progress"):
        with pytest.raises(TypeError, match=gone):
            GoalReacher(dists[0], tr, **{gone: None})


class Pocket(T.Distance):
    """A misleading distance to a goal at x = 10 (as a network's across a wall): a pocket at
    x = 0 that every step out of looks worse, until x = 6."""

    dim = 1

    def pairwise(self, X, Y):
        x = np.asarray(X, float)[:, :1]
        d = np.where(x < 6, 1 + np.abs(x), 10 - x)
        return np.repeat(d, len(np.atleast_2d(Y)), axis=1)


def pocket_world():
    """x on a grid of 0.5 in [-10, 10]: an episode that walks right across it (action 1), one
    that walks left (action 2), and a sample standing still (action 0) at every point, each its
    own episode."""
    grid = np.arange(-10, 10.01, 0.5)
    obs = np.r_[grid[:-1], grid[:0:-1], grid]
    nxt = np.r_[grid[1:], grid[-2::-1], grid]
    act = np.r_[np.ones(40, int), np.full(40, 2), np.zeros(len(grid), int)]
    episodes = np.r_[np.zeros(40, int), np.ones(40, int), 2 + np.arange(len(grid))]
    n = len(obs)
    return T.Transitions(obs[:, None], act, np.zeros(n), nxt[:, None], np.zeros(n, bool),
                         np.zeros(n, bool), n_actions=3, episodes=episodes)


def walk(policy, x=0.0, steps=150):
    """Steps of the pocket world from ``x`` toward x = 10; whether it got there."""
    if hasattr(policy, "reset"):
        policy.reset()
    for _ in range(steps):
        x = float(np.clip(x + (0.0, 0.5, -0.5)[policy.act([x], [10.0])], -10, 10))
        if x >= 10:
            return True
    return False


def test_escapes_follow_an_episode_out_of_a_trap():
    tr = pocket_world()
    # every candidate near 0 scores no better than staying (widening does not help)
    assert not walk(reacher(Pocket(), tr, k=4, k_max=64))
    pol = reacher(Pocket(), tr, k=4, escape_radius=5.0, escape_horizons=(40,))
    assert pol.step_ == 0.5  # the radius is in steps: 2.5 here
    assert walk(pol)
    # the escape is the row's state: a path under way, which reset forgets
    pol.reset().act([0.0], [10.0])
    assert list(pol._paths) == [0]
    assert pol.reset()._paths == {}
    # no episode within the radius leads as near as here in a look-ahead this short: none
    # is taken, and the search waits `horizon` steps before it is tried again
    short = reacher(Pocket(), tr, k=4, escape_radius=5.0, escape_horizons=(2,))
    assert not walk(short)
    assert 0 in short._waits and short._paths == {}
    # a batch keeps one path per row, each toward its own goal
    both = reacher(Pocket(), tr, k=4, escape_radius=5.0, escape_horizons=(40,))
    X = np.array([[0.0], [0.0]])
    for _ in range(150):
        X = np.clip(X + np.array([0.0, 0.5, -0.5])[both.act(X, [10.0])][:, None], -10, 10)
    assert (X[:, 0] == 10).all()


def offset_world(n_scattered=600, seed=0):
    """A plane, moves x -> x + a: one episode of 30 steps along y = 1 (a = (1, 0)), and
    single moves (1, u), u ~ U(-0.5, 0.5), from states scattered over [0, 30] x [-1, 2]."""
    rng = np.random.default_rng(seed)
    path = np.c_[np.arange(30.0), np.ones(30)]
    scattered = np.c_[rng.uniform(0, 30, n_scattered), rng.uniform(-1, 2, n_scattered)]
    act = np.r_[np.tile([1.0, 0.0], (30, 1)),
                np.c_[np.ones(n_scattered), rng.uniform(-0.5, 0.5, n_scattered)]]
    obs = np.r_[path, scattered]
    n = len(obs)
    return T.Transitions(obs, act, np.zeros(n), obs + act, np.zeros(n, bool),
                         np.zeros(n, bool), episodes=np.r_[np.zeros(30, int),
                                                           1 + np.arange(n_scattered)])


def test_following_a_path_steers_onto_it_where_copying_keeps_the_offset():
    # the agent starts 1 below the one episode that runs to the goal: copying that episode's
    # action (1, 0) each step moves parallel to it; following it steers onto it, each step
    # taking the candidate's move that lands nearest the path a few rows ahead
    tr, goal = offset_world(), np.array([29.0, 1.0])
    ys = {}
    for follow in (False, True):
        pol = reacher(T.L2Distance(), tr, k=16, k_max=64, horizon=10, follow=follow)
        x = np.array([0.0, 0.0])
        for _ in range(12):
            x = x + pol.act(x, goal)
        ys[follow] = x[1]
        if follow:
            assert list(pol._paths) == [0] and pol.reset()._paths == {}
    assert abs(ys[False] - 1.0) > 0.3 and abs(ys[True] - 1.0) < 0.1
    with pytest.raises(ValueError, match="follow must be True or False; got 1"):
        reacher(T.L2Distance(), tr, follow=1)


def test_the_search_runs_in_transition_units_so_rare_features_weigh_more():
    # one episode: feature 0 moves 1 a step; feature 1 (a switch) flips once, at x = 50. An
    # agent at x = 45 with the switch on: in raw units the nearest samples are those at x near
    # 45 with the switch off; in transition units (the switch changes once in 100 steps) a
    # switch flip costs 100 steps, and the nearest share the agent's switch
    x = np.arange(100.0)
    b = (x >= 50).astype(float)
    obs, nxt = np.c_[x, b], np.c_[x + 1, (x + 1 >= 50).astype(float)]
    tr = T.Transitions(obs, np.zeros((100, 1)), np.zeros(100), nxt, np.zeros(100, bool),
                       np.r_[np.zeros(99, bool), True])
    here = np.array([[45.0, 1.0]])
    raw = reacher(T.L2Distance(), tr, k=4, scale=None)
    units = reacher(T.L2Distance(), tr, k=4, scale="transitions")
    np.testing.assert_allclose(units.scale_, [1.0, 0.01])
    assert set(b[raw.tree_.query(here / raw.scale_, 4)[1][0]]) == {0.0}
    assert set(b[units.tree_.query(here / units.scale_, 4)[1][0]]) == {1.0}
    assert reacher(T.L2Distance(), tr, scale="std").scale_.tolist() == obs.std(0).tolist()
    const = T.Transitions(np.c_[x, np.full(100, 2.0)], np.zeros((100, 1)), np.zeros(100),
                          np.c_[x + 1, np.full(100, 2.0)], np.zeros(100, bool),
                          np.ones(100, bool))
    assert reacher(T.L2Distance(), const).scale_.tolist() == [1.0, 1.0]  # never changes
    with pytest.raises(ValueError, match="scale must be 'transitions', 'std', None or 2"):
        reacher(T.L2Distance(), tr, scale=[1.0, -1.0])
    with pytest.raises(ValueError, match="scale must be one of"):
        reacher(T.L2Distance(), tr, scale="raw")


def test_in_transition_units_a_rescaled_world_acts_the_same():
    tr, _ = random_moves(300, 2, 0.3, seed=1)
    big, _ = random_moves(300, 2, 0.3, seed=1, scale=np.array([10, 0.1]))
    X, goal = np.random.default_rng(2).uniform(0, 10, (20, 2)), np.array([5.0, 5.0])
    # the distance is L2 in the scaled units of each world, so only the search's scale differs
    pol = reacher(T.L2Distance(), tr, k=8, scale="transitions")
    pol_big = reacher(T.L2Distance(scale=[10, 0.1]), big, k=8,
                      scale="transitions")
    np.testing.assert_array_equal(pol.choose(X, goal), pol_big.choose(X * [10, 0.1],
                                                                      goal * [10, 0.1]))


def test_variants_share_the_prepared_goals():
    tr = line_world()
    pol = reacher(T.GraphDistance(T.TSDLGraph.build(tr, 0.5)), tr, k=4)
    pol.set_goal([8.0])
    other = pol.variant(k_max=16)
    assert (other.k_max, other.k) == (16, 4)
    seconds = other.goal_seconds_
    other.act([3.0], [8.0])  # prepared by pol: no search
    assert other.goal_seconds_ == seconds and other._goals is pol._goals
    longer = pol.variant(horizon=2)  # other scores from the same distances
    longer.act([3.0], [8.0])
    assert longer._goals is pol._goals and len(pol._goals) == 1
    assert longer._scores is not pol._scores
    with pytest.raises(ValueError, match="variant takes GoalReacher's settings"):
        pol.variant(radius=2)


def test_files_of_earlier_parameter_versions_load_with_a_warning(tmp_path):
    tr = line_world()
    pol = GoalReacher(T.L2Distance(), tr, k=4, horizon=2, scale=None, escape_radius=3.0)
    pol.save(tmp_path / "p.pt")
    data = torch.load(tmp_path / "p.pt", weights_only=True)
    X = np.arange(10.0)[:, None] + 0.2
    escapes = dict(escape_radius=3.0, escape_horizons=None, escape_samples=1024)
    later = ("follow", "waypoints")  # the parameters of versions 5 and 6
    # version 2 (and 1) had rules, near_goal, escapes, min_move and min_progress; version 1
    # also wrote no version, meant raw states by scale None and its escape radius in them
    removed = dict(rule="closest", near_goal=1.0, min_move=0.1, min_progress=0.25)
    for version, match in ((1, "escape_horizons, escape_radius, escape_samples, min_move"),
                           (2, "min_move, min_progress, near_goal, rule")):
        old = dict(data, params=dict(data["params"], **removed))
        if version == 1:
            del old["params_version"]
            old["scale"] = None
        else:
            old["params_version"] = 2
        torch.save(old, tmp_path / "old.pt")
        with pytest.warns(UserWarning, match=rf"parameter version {version}: dropping {match}"):
            back = T.load(tmp_path / "old.pt")
        assert (back.k, back.horizon) == (4, 2)
        assert back.escape_radius == (None if version == 1 else 3.0)
        np.testing.assert_array_equal(back.scale_, np.ones(1))
        np.testing.assert_array_equal(back.act(X, [7.0]), pol.act(X, [7.0]))
    # version 3 had no escapes: its files act as they did, without them
    v3 = dict(data, params_version=3, params={n: v for n, v in data["params"].items()
                                              if n not in escapes and n not in later})
    torch.save(v3, tmp_path / "v3.pt")
    assert T.load(tmp_path / "v3.pt").escape_radius is None
    # version 4 did not follow paths: its files act as they did
    v4 = dict(data, params_version=4, params={n: v for n, v in data["params"].items()
                                              if n not in later})
    torch.save(v4, tmp_path / "v4.pt")
    assert T.load(tmp_path / "v4.pt").follow is False
    for bad, match in ((dict(data, params_version=99), "version 99: this tsdl_torch reads "
                                                       "versions 1 to 6"),
                       (dict(data, params=dict(data["params"], knob=3)),
                        r"version 6 holds parameters \['knob'\] that no version had")):
        torch.save(bad, tmp_path / "bad.pt")
        with pytest.raises(ValueError, match=match):
            T.load(tmp_path / "bad.pt")


def test_many_dimensions_search_candidates_with_faiss_and_act_the_same():
    pytest.importorskip("faiss")
    tr = line_world()
    pad = lambda X: np.c_[X, np.zeros((len(X), 11))]  # the line in 12 dimensions
    wide = T.Transitions(pad(tr.observations), tr.actions, tr.rewards,
                         pad(tr.next_observations), tr.terminated, tr.truncated, n_actions=2)
    low = GoalReacher(T.L2Distance(), tr, horizon=3)
    high = GoalReacher(T.L2Distance(), wide, horizon=3)
    assert low.tree_.backend_ == "kdtree" and high.tree_.backend_ != "kdtree"
    X = np.arange(10.0)[:, None] + 0.2
    np.testing.assert_array_equal(high.act(pad(X), pad(np.array([[7.0]]))[0]),
                                  low.act(X, [7.0]))


def test_the_network_is_chained_through_waypoints_by_default(tmp_path):
    from tsdl_torch.waypoints import WaypointDistance
    tr, _ = random_moves(600, 2, 0.5, seed=0)
    torch.manual_seed(0)
    net = T.QuasimetricDistance(2, latent_dim=8, hidden=16)
    pol = GoalReacher(net, tr)
    assert isinstance(pol.distance_, WaypointDistance) and pol.distance is net
    assert pol.waypoints_ == len(pol.distance_.waypoints_) > 0 and "waypoints=" in repr(pol)
    assert GoalReacher(net, tr, waypoints=None).distance_ is net
    assert 0 < GoalReacher(net, tr, waypoints=64).waypoints_ <= 100
    gd = T.GraphDistance(T.TSDLGraph.build(tr, 0.3))
    exact = GoalReacher(gd, tr)
    assert exact.distance_ is gd and exact.waypoints_ == 0  # the graph's long hops are exact
    chained = WaypointDistance.from_transitions(net, tr, 64)
    assert GoalReacher(chained, tr).distance_ is chained  # never chained twice
    for bad in (1, True, "many", 2.5):
        with pytest.raises(ValueError, match="waypoints"):
            GoalReacher(net, tr, waypoints=bad)
    # a variant keeps the chain (its hops computed once) unless it changes it
    pol.set_goal([9.0, 9.0])
    assert pol.variant(k_max=64).distance_ is pol.distance_
    assert pol.variant(waypoints=None).distance_ is net
    # the file holds the setting; the chain is rebuilt from it, acting the same
    X = np.random.default_rng(1).uniform(0, 10, (20, 2))
    pol.save(tmp_path / "p.pt")
    back = T.load(tmp_path / "p.pt")
    assert back.waypoints_ == pol.waypoints_
    np.testing.assert_array_equal(back.act(X, [9.0, 9.0]), pol.act(X, [9.0, 9.0]))
    # version 5 had none: its files act as they did, on the network itself
    data = torch.load(tmp_path / "p.pt", weights_only=True)
    v5 = dict(data, params_version=5, params={n: v for n, v in data["params"].items()
                                              if n != "waypoints"})
    torch.save(v5, tmp_path / "v5.pt")
    v5 = T.load(tmp_path / "v5.pt")
    assert isinstance(v5.distance_, T.QuasimetricDistance) and v5.waypoints_ == 0
