"""GoalReacher: acting toward a goal with any distance; OGBench's evaluation protocol."""
import numpy as np
import pytest
import torch

import tsdl_torch as T
from tsdl_torch import mazes
from tsdl_torch.goals import GoalReacher, evaluate_goals
from conftest import make_batch

#: every heuristic off, raw states: the baseline rule whose mechanisms the tests below switch
#: on one at a time (the library's defaults are GoalReacher.PRESETS)
BASE = dict(rule="successor", horizon=1, k_max=None, near_goal=None, escape_radius=None,
            min_move=None, scale=None)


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


@pytest.mark.parametrize("rule", ["successor", "progress", "closest"])
def test_the_rule_heads_for_the_goal_with_every_distance(rule):
    tr = line_world()
    gd = T.GraphDistance(T.TSDLGraph.build(tr, 0.5))
    for dist in (gd, T.L2Distance()):
        pol = reacher(dist, tr, k=4, rule=rule)
        assert pol.act([3.0], [8.0]) == 1 and pol.act([3.0], [0.0]) == 0
        assert isinstance(pol.act([3.0], [8.0]), int)
        # a batch, one goal per row, and one goal for all rows
        acts = pol.act(np.array([[2.0], [7.0], [5.0]]), np.array([[9.0], [1.0], [5.5]]))
        assert acts.tolist()[:2] == [1, 0] and acts.shape == (3,)
        np.testing.assert_array_equal(pol.act(np.array([[2.0], [4.0]]), [9.0]), [1, 1])


def test_continuous_actions_are_copied_and_goals_cached():
    rng = np.random.default_rng(0)
    obs = rng.uniform(0, 10, (200, 1))
    act = rng.uniform(-1, 1, (200, 1))
    tr = T.Transitions(obs, act, np.zeros(200), obs + act, np.zeros(200, bool),
                       np.zeros(200, bool))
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
    # the episode passes 2.0 and goes on to 3.0: "closest" scores it by its pass, "successor"
    # by where it ends
    closest = reacher(T.L2Distance(), tr, k=2, rule="closest", horizon=3, near_goal=0)
    far = reacher(T.L2Distance(), tr, k=2, horizon=3, near_goal=0)
    for policy, want in ((closest, [0.0, 0.5]), (far, [1.0, 0.5])):
        d = policy._distances(np.array([2.0]))
        np.testing.assert_allclose(policy._score(d, np.array([0, 4])), want)
    assert closest.act([0.0], [2.0]) == 1 and far.act([0.0], [2.0]) == 0
    # within near_goal of the goal (the default: horizon - 1) the successor alone decides
    assert reacher(T.L2Distance(), tr, k=2, rule="closest", horizon=3).act([0.0], [2.0]) == 0


def test_closest_scores_are_the_least_over_each_rows_horizon():
    # chained episodes of random lengths (ends sooner than the horizon too), against the
    # running minimum over the next horizon rows' successors, capped at each row's last one
    rng = np.random.default_rng(3)
    lengths = rng.integers(1, 12, 60)
    n, horizon = lengths.sum(), 5
    episodes = np.repeat(np.arange(60), lengths)
    states = rng.normal(size=(n + 60, 1))  # each episode one state longer than its rows
    first = np.r_[0, np.cumsum(lengths)[:-1]]
    rows = np.arange(n) + episodes  # row i's state in `states`
    tr = T.Transitions(states[rows], np.zeros(n, int), np.zeros(n), states[rows + 1],
                       np.zeros(n, bool), np.isin(np.arange(n), first + lengths - 1),
                       episodes=episodes)
    policy = reacher(T.L2Distance(), tr, k=2, rule="closest", horizon=horizon)
    goal = np.array([0.3])
    succ = np.abs(tr.next_observations[:, 0] - goal[0])
    last = np.repeat(first + lengths - 1, lengths)
    ref = succ.copy()
    for t in range(1, horizon):
        np.minimum(ref, succ[np.minimum(np.arange(n) + t, last)], out=ref)
    got = policy._score(policy._distances(goal), np.arange(n)[:, None])  # (rows, candidates)
    np.testing.assert_allclose(got[:, 0], ref)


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
    # asking for more progress than any sample makes widens to k_max and keeps the best
    greedy = reacher(T.L2Distance(), tr, k=4, k_max=8, min_progress=5.0)
    assert greedy.act([0.0], [5.0]) == 0  # the mover is not among the 8 nearest
    assert "k_max=64" in repr(wide) and "k_max" not in repr(narrow)
    with pytest.raises(ValueError, match="k_max"):
        reacher(T.L2Distance(), tr, k=4, k_max=2)
    with pytest.raises(ValueError, match="min_progress"):
        reacher(T.L2Distance(), tr, min_progress=-1)
    with pytest.raises(ValueError, match="near_goal"):
        reacher(T.L2Distance(), tr, near_goal=-1)


def test_moving_samples_join_where_a_cluster_stands_still(tmp_path):
    # as above: widening by count stays in the cluster; the samples that move reach past it
    rng = np.random.default_rng(0)
    stand = rng.uniform(-0.05, 0.05, (30, 1))
    obs, nxt = np.r_[stand, [[0.3]]], np.r_[stand, [[1.3]]]
    act = np.r_[np.zeros(30, int), [1]]
    tr = T.Transitions(obs, act, np.zeros(31), nxt, np.zeros(31, bool), np.ones(31, bool))
    kw = dict(k=4, k_max=8)
    assert reacher(T.L2Distance(), tr, **kw).act([0.0], [5.0]) == 0
    pol = reacher(T.L2Distance(), tr, min_move=0.5, **kw)
    assert pol.act([0.0], [5.0]) == 1
    assert reacher(T.L2Distance(), tr, min_move=0.5, rule="progress", **kw).act(
        [0.0], [5.0]) == 1
    # the goal beside the cluster: a standing candidate promises no progress, but the mover's
    # move overshoots it, so the best of both stays
    assert pol.act([0.0], [0.02]) == reacher(T.L2Distance(), tr, **kw).act([0.0], [0.02])
    assert "min_move=0.5" in repr(pol) and "min_move" not in repr(reacher(T.L2Distance(), tr))
    pol.save(tmp_path / "p.pt")
    assert T.load(tmp_path / "p.pt").min_move == 0.5
    with pytest.raises(ValueError, match="min_move must be >= 0"):
        reacher(T.L2Distance(), tr, min_move=-1)
    with pytest.raises(ValueError, match="none moves 2 steps over the horizon 1 .the most is 1.*"
                                         "got min_move=2"):
        reacher(T.L2Distance(), tr, min_move=2)


def test_save_load_round_trip_and_bad_goals(tmp_path):
    tr = line_world()
    torch.manual_seed(0)
    for dist in (T.GraphDistance(T.TSDLGraph.build(tr, 0.5)),
                 T.QuasimetricDistance(1, latent_dim=16, hidden=16)):
        pol = reacher(dist, tr, k=3, rule="progress", horizon=2, k_max=12, min_progress=0.5,
                          near_goal=3)
        pol.save(tmp_path / "p.pt")
        back = T.load(tmp_path / "p.pt")
        assert isinstance(back, GoalReacher)
        assert (back.k, back.rule, back.horizon, back.k_max, back.min_progress,
                back.near_goal) == (3, "progress", 2, 12, 0.5, 3.0)
        X = np.arange(10.0)[:, None] + 0.2
        np.testing.assert_array_equal(back.act(X, [7.0]), pol.act(X, [7.0]))
    with pytest.raises(ValueError, match="goal must have 1 features"):
        pol.act([1.0], [1.0, 2.0])
    with pytest.raises(ValueError, match="goal must be finite"):
        pol.set_goal([np.nan])
    with pytest.raises(ValueError, match="one state or one per observation"):
        pol.act(np.zeros((3, 1)), np.zeros((2, 1)))
    with pytest.raises(ValueError, match="rule must be one of"):
        reacher(T.L2Distance(), tr, rule="best")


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


def wall_world(pushes_pass=False):
    """A wall along x = 1 for |y| < 2 between (0.9, 0) and the goal (2.5, 0), and transitions
    that move by their action (a move across the wall stays put). The data: a pusher at (0.9,
    0) trying 8 directions (8 samples each; the three toward the wall stay put, none comes
    nearer the goal), and one episode from (0.9, 0.25) around the wall's end to the goal.
    ``pushes_pass``: the pusher's data went through the wall (as a network's does): its
    samples promise progress that the world's moves do not make."""
    def move(x, a):
        y = x + a
        return x.copy() if (x[0] < 1 <= y[0] and abs(x[1]) < 2 and abs(y[1]) < 2) else y
    obs, act = [], []
    for t in np.repeat(np.linspace(0, 2 * np.pi, 8, endpoint=False), 8):
        obs.append([0.9, 0.0])
        act.append(0.25 * np.array([np.cos(t), np.sin(t)]))
    corners = [(0.9, 0.25), (0.9, 2.5), (2.4, 2.5), (2.4, 0.0), (2.5, 0.0)]
    path = [np.array(corners[0])]
    for a, b in zip(corners[:-1], corners[1:]):
        n = max(1, int(round(np.abs(np.subtract(b, a)).max() / 0.25)))
        path += [np.array(a) + (np.subtract(b, a)) * (i + 1) / n for i in range(n)]
    nxt = [x + a if pushes_pass else move(x, a) for x, a in zip(obs, act)]
    for p, q in zip(path[:-1], path[1:]):  # next is q itself, not p + (q - p), so rows chain
        obs.append(p)
        act.append(q - p)
        nxt.append(q)
    obs, act, nxt = np.array(obs), np.array(act), np.array(nxt)
    n, n_push = len(obs), 64
    trunc = np.r_[np.ones(n_push, bool), np.zeros(n - n_push - 1, bool), [True]]
    episodes = np.r_[np.arange(n_push), np.full(n - n_push, n_push)]
    return T.Transitions(obs, act, np.zeros(n), nxt, np.zeros(n, bool), trunc,
                         episodes=episodes), move


def test_an_escape_follows_the_data_out_of_a_trap():
    tr, move = wall_world()
    goal = np.array([2.5, 0.0])

    def run(pol, steps=60):
        """Whether the agent gets round the wall (to its far side, beside the goal)."""
        x = np.array([0.9, 0.0])
        for _ in range(steps):
            x = move(x, pol.act(x, goal))
            if x[0] > 1.5 and abs(x[1]) < 2:
                return True, x
        return False, x

    # L2 cuts through the wall: at the pusher every candidate's successor is no nearer
    kw = dict(k=16, min_progress=0.01)
    around, x = run(reacher(T.L2Distance(), tr, **kw))
    assert not around and np.linalg.norm(x - [0.9, 0.0]) < 0.3
    pol = reacher(T.L2Distance(), tr, escape_radius=1.0, escape_horizons=(8, 32), **kw)
    assert run(pol)[0]
    # too short a look-ahead finds no way out: the escape needs the path past the wall's end
    short = reacher(T.L2Distance(), tr, escape_radius=1.0, escape_horizons=(4,), **kw)
    assert not run(short)[0]
    # the path is a row's state: a batch keeps one per row, and reset() forgets them
    pol.reset()
    X = np.array([[2.4, 0.5], [0.9, 0.0]])  # the second row is at the pusher
    pol.act(X, goal)
    assert list(pol._paths) == [1]
    pol.act(X, goal)  # the same batch: row 1 keeps its path
    assert list(pol._paths) == [1]
    pol.act(X[:1], goal)  # a batch of one: its rows are others, the paths go
    assert pol._paths == {}
    pol.act(X, goal)
    assert list(pol._paths) == [1] and pol.reset()._paths == {}
    assert "escape_radius=1" in repr(pol)
    # where the candidates promise progress that the moves do not make, the agent stalls at
    # the wall: no progress over `horizon` steps also starts an escape
    tr, move = wall_world(pushes_pass=True)
    assert not run(reacher(T.L2Distance(), tr, **kw))[0]
    assert run(reacher(T.L2Distance(), tr, escape_radius=1.0, escape_horizons=(8, 32),
                           **kw))[0]
    # also where the candidates may widen (a row that is not widened still counts its stall)
    assert run(reacher(T.L2Distance(), tr, escape_radius=1.0, escape_horizons=(8, 32),
                           k_max=64, **kw))[0]


def test_escape_parameters_are_checked_and_saved(tmp_path):
    tr, _ = wall_world()
    pol = reacher(T.L2Distance(), tr, horizon=3, escape_radius=0.5, escape_samples=7)
    assert pol.escape_horizons == (6, 12, 24)  # default: 2, 4 and 8 horizons
    pol.save(tmp_path / "p.pt")
    back = T.load(tmp_path / "p.pt")
    assert (back.escape_radius, back.escape_horizons, back.escape_samples) == (0.5, (6, 12, 24), 7)
    for bad, match in [(dict(escape_radius=0), "escape_radius must be > 0"),
                       (dict(escape_horizons=()), "escape_horizons must be a non-empty"),
                       (dict(escape_horizons=(3, 0)), "escape_horizons must be >= 1"),
                       (dict(escape_samples=0), "escape_samples must be >= 1")]:
        with pytest.raises(ValueError, match=match):
            reacher(T.L2Distance(), tr, **bad)


def test_evaluate_goals_on_validation_tasks_reports_each_band():
    env = "pointmaze-medium-v0"
    tr = mazes.collect_dataset(env, "navigate", 20, 300, seed=0)
    pol = reacher(T.GraphDistance(T.TSDLGraph.build(tr, 0.1)), tr, k=16)
    tasks = mazes.validation_tasks(env, 4, seed=1)
    r = evaluate_goals(pol, env, episodes_per_task=1, seed=2, tasks=tasks)
    assert r["episodes"] == 4 and len(r["per_task"]) == 4
    assert r["band_tasks"] == {t["band"]: 1 for t in tasks}
    assert r["success"] == np.mean(r["per_task"])
    assert r["bands"] == {t["band"]: s for t, s in zip(tasks, r["per_task"])}
    assert "task1" not in r
    again = evaluate_goals(pol, env, episodes_per_task=1, seed=2, tasks=tasks)
    assert again["per_task"] == r["per_task"]  # the same seed, the same episodes
    with pytest.raises(ValueError, match="not a mix"):
        evaluate_goals(pol, env, episodes_per_task=1, tasks=[1, tasks[0]])
    with pytest.raises(ValueError, match=r"tasks must be evaluation task ids in 1\.\.5"):
        evaluate_goals(pol, env, episodes_per_task=1, tasks=(6,))
    with pytest.raises(ValueError, match="non-empty sequence"):
        evaluate_goals(pol, env, episodes_per_task=1, tasks=[])


def test_the_defaults_follow_the_distances_kind():
    tr = line_world()
    graph = T.GraphDistance(T.TSDLGraph.build(tr, 0.5))
    for dist, kind in ((graph, "graph"), (T.L2Distance(), "learned"),
                       (T.QuasimetricDistance(1, latent_dim=8, hidden=8), "learned"),
                       (T.WaypointDistance(T.L2Distance(), tr.observations[::2], k=2),
                        "graph")):
        pol = GoalReacher(dist, tr)
        preset = GoalReacher.PRESETS[kind]
        assert pol.kind == kind and pol.rule == preset["rule"]
        assert pol.horizon == preset["horizon"]
        assert pol.k_max == (preset["k_max"] or pol.k)
        assert pol.near_goal == (pol.horizon - 1 if preset["near_goal"] is None
                                 else preset["near_goal"])
    assert GoalReacher.PRESETS["graph"] != GoalReacher.PRESETS["learned"]
    # a value given wins over the preset; None turns a knob off
    pol = GoalReacher(graph, tr, rule="successor", horizon=3, k_max=None)
    assert (pol.rule, pol.horizon, pol.k_max, pol.near_goal) == ("successor", 3, 16, 2.0)
    assert "rule='successor'" in repr(pol) and "horizon=3" in repr(pol)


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
    assert set(b[raw._nearest(here / raw.scale_, 4)[0]]) == {0.0}
    assert set(b[units._nearest(here / units.scale_, 4)[0]]) == {1.0}
    assert reacher(T.L2Distance(), tr, scale="std").scale_.tolist() == obs.std(0).tolist()
    const = T.Transitions(np.c_[x, np.full(100, 2.0)], np.zeros((100, 1)), np.zeros(100),
                          np.c_[x + 1, np.full(100, 2.0)], np.zeros(100, bool),
                          np.ones(100, bool))
    assert reacher(T.L2Distance(), const).scale_.tolist() == [1.0, 1.0]  # never changes
    with pytest.raises(ValueError, match="scale must be 'transitions', 'std', None or 2"):
        reacher(T.L2Distance(), tr, scale=[1.0, -1.0])
    with pytest.raises(ValueError, match="scale must be one of"):
        reacher(T.L2Distance(), tr, scale="raw")


def test_radii_are_in_steps_so_a_rescaled_world_acts_the_same():
    tr, move = wall_world()
    goal = np.array([2.5, 0.0])
    kw = dict(k=16, min_progress=0.01, escape_radius=4.0, escape_horizons=(8, 32))
    X = np.array([[0.9, 0.0], [0.87, 0.21], [1.43, 2.37]])
    for scale in (None, "transitions"):
        pol = reacher(T.L2Distance(), tr, scale=scale, **kw)
        big = T.Transitions(10 * tr.observations, tr.actions, tr.rewards,
                            10 * tr.next_observations, tr.terminated, tr.truncated,
                            episodes=tr.episodes)
        pol10 = reacher(T.L2Distance(), big, scale=scale, **kw)
        assert pol10.step_ == pytest.approx(10 * pol.step_ if scale is None else pol.step_)
        for _ in range(3):  # the escapes' paths too
            np.testing.assert_array_equal(pol.choose(X, goal), pol10.choose(10 * X, 10 * goal))


def test_variants_share_the_prepared_goals():
    tr = line_world()
    pol = reacher(T.GraphDistance(T.TSDLGraph.build(tr, 0.5)), tr, k=4)
    pol.set_goal([8.0])
    other = pol.variant(rule="progress", horizon=2)
    assert (other.rule, other.horizon, other.k) == ("progress", 2, 4)
    seconds = other.goal_seconds_
    other.act([3.0], [8.0])  # prepared by pol: no search
    assert other.goal_seconds_ == seconds and other._goals is pol._goals
    with pytest.raises(ValueError, match="variant takes GoalReacher's settings"):
        pol.variant(radius=2)


def test_a_file_of_the_first_parameter_version_loads_converted(tmp_path):
    tr, _ = wall_world()
    pol = reacher(T.L2Distance(), tr, escape_radius=2.0, min_move=1.0, scale=None)
    pol.save(tmp_path / "p.pt")
    data = torch.load(tmp_path / "p.pt", weights_only=True)
    # what version 1 wrote: no version, scale None meant raw states, radii in raw units,
    # and a parameter this version has dropped
    del data["params_version"]
    data["scale"] = None
    data["params"].update(escape_radius=0.5, min_move=0.25, dropped_knob=3)
    torch.save(data, tmp_path / "old.pt")
    with pytest.warns(UserWarning, match="parameter version 1: converted escape_radius, "
                                         "min_move to steps"):
        old = T.load(tmp_path / "old.pt")
    assert old.escape_radius == pytest.approx(0.5 / pol.step_)
    assert old.min_move == pytest.approx(0.25 / pol.step_)
    np.testing.assert_array_equal(old.scale_, np.ones(2))
    data["params_version"] = 99
    torch.save(data, tmp_path / "new.pt")
    with pytest.raises(ValueError, match="parameters of version 99, newer than"):
        T.load(tmp_path / "new.pt")
