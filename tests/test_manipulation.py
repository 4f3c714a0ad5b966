"""OGBench's manipulation environments: datasets, Lights Out's fewest presses, validation tasks."""
import numpy as np
import pytest

import tsdl_torch as T
from tsdl_torch import manipulation as M

pytest.importorskip("ogbench")
pytestmark = pytest.mark.filterwarnings("ignore::UserWarning:gymnasium.*")

CUBE, PUZZLE, PUZZLE4, SCENE = "cube-single-v0", "puzzle-3x3-v0", "puzzle-4x4-v0", "scene-v0"
CENTER = np.array([0.425, 0.0, 0.0])  # the envs' observations: (xyz - CENTER) * 10


def chains(tr):
    same = tr.episodes[1:] == tr.episodes[:-1]
    pairs = [(tr.observations, tr.next_observations)]
    pairs += [(tr.infos[k], tr.next_infos[k]) for k in tr.infos]
    return all(np.array_equal(nxt[:-1][same], now[1:][same]) for now, nxt in pairs)


# ---------------------------------------------------------------- collect_dataset


@pytest.mark.parametrize("env_name,dataset_type,dim,keys", [
    (CUBE, "play", 28, ["qpos", "qvel"]),
    (PUZZLE, "noisy", 55, ["button_states", "qpos", "qvel"]),
    (SCENE, "play", 40, ["button_states", "qpos", "qvel"]),
])
def test_collect_dataset(env_name, dataset_type, dim, keys):
    n_ep, steps = 2, 50
    d = M.collect_dataset(env_name, dataset_type, n_ep, steps, seed=4)
    n = n_ep * steps
    assert len(d) == n and d.state_dim == dim and d.actions.shape == (n, 5)
    assert np.abs(d.actions).max() <= 1.0 and sorted(d.infos) == keys
    np.testing.assert_array_equal(d.episodes, np.repeat(np.arange(n_ep), steps))
    last = np.zeros(n, bool)
    last[steps - 1::steps] = True
    np.testing.assert_array_equal(d.truncated, last)
    assert not d.terminated.any() and (d.rewards == 0).all() and chains(d)
    if env_name == CUBE:  # qpos holds the cube where the observation shows it
        np.testing.assert_allclose(d.observations[:, 19:22] / 10 + CENTER,
                                   d.infos["qpos"][:, 14:17], atol=1e-12)
    if env_name == PUZZLE:  # each button's state-1 one-hot at feature 20 + 4 i
        np.testing.assert_array_equal(d.observations[:, 20::4], d.infos["button_states"])
        assert (d.infos["button_states"] != d.next_infos["button_states"]).any()  # presses


def test_collect_dataset_seeding_and_chunks():
    np.random.seed(1234)
    before = np.random.get_state()[1].copy()
    a = M.collect_dataset(PUZZLE, "noisy", 3, 20, seed=7)
    np.testing.assert_array_equal(np.random.get_state()[1], before)  # the caller's stream
    np.random.seed(99)  # the data does not depend on the caller's global state
    b = M.collect_dataset(PUZZLE, "noisy", 3, 20, seed=7)
    c = M.collect_dataset(PUZZLE, "noisy", 1, 20, seed=8)
    # a chunk made with first_episode is those episodes of one call
    part = M.collect_dataset(PUZZLE, "noisy", 2, 20, seed=7, first_episode=1)
    for x, rows in ((b, slice(None)), (part, slice(20, None))):
        for f in ("observations", "actions", "next_observations", "episodes"):
            np.testing.assert_array_equal(getattr(a, f)[rows], getattr(x, f), err_msg=f)
        for k in a.infos:
            np.testing.assert_array_equal(a.next_infos[k][rows], x.next_infos[k], err_msg=k)
    assert not np.allclose(a.observations[:20], c.observations)


@pytest.mark.slow  # two spawned workers import torch and mujoco (~20 s on 2 cores)
def test_collect_dataset_workers_do_not_change_the_data():
    a = M.collect_dataset(CUBE, "noisy", 3, 20, seed=2)
    b = M.collect_dataset(CUBE, "noisy", 3, 20, seed=2, workers=2)
    for f in ("observations", "actions", "next_observations", "episodes"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)


def test_ogbench_files_keep_qpos_and_button_states(tmp_path):
    train, val = M.make_dataset(PUZZLE, "play", 2, 20, seed=3, data_dir=tmp_path)
    assert train.name == "puzzle-3x3-play-v0-2x20-seed3.npz"  # keyed: not the recipe
    assert val.name == "puzzle-3x3-play-v0-2x20-seed3-val.npz"
    with np.load(train) as z:
        assert sorted(z.files) == ["actions", "button_states", "observations", "qpos", "qvel",
                                   "terminals"]
        assert z["observations"].shape == (2 * 21, 55) and z["button_states"].shape == (42, 9)
    tr = T.Transitions.from_ogbench(train)
    np.testing.assert_array_equal(tr.observations,
                                  M.collect_dataset(PUZZLE, "play", 2, 20, seed=3).observations)
    assert T.Transitions.from_ogbench(val).n_episodes == 1


def test_recipes_and_names():
    assert M.dataset_name(CUBE, "play") == "cube-single-play-v0"
    for e in (CUBE, "cube-double-v0", SCENE, PUZZLE, PUZZLE4):
        for t in M.DATASET_TYPES:
            assert M.recipe(e, t) == (1000, 1001) == M.RECIPES[M.dataset_name(e, t)]
    assert M.recipe("cube-triple-v0", "play") == (3000, 1001)
    assert M.recipe("puzzle-4x6-v0", "noisy") == (5000, 1001)


@pytest.mark.parametrize("kwargs, match", [
    (dict(env_name="cube-huge-v0"), r"env_name must be one of \['cube-double-v0', "),
    (dict(dataset_type="navigate"), r"dataset_type must be one of \['noisy', 'play'\]"),
    (dict(n_episodes=0), "n_episodes must be >= 1; got 0"),
    (dict(episode_steps=1), "episode_steps must be >= 2; got 1"),
    (dict(noise=-0.1), "noise must be >= 0; got -0.1"),
    (dict(seed=-1), "seed must be >= 0"),
    (dict(first_episode=-2), "first_episode must be >= 0"),
    (dict(workers=0), "workers must be >= 1"),
    (dict(backend="dask"), "backend must be one of"),
])
def test_collect_dataset_bad_arguments(kwargs, match):
    args = dict(env_name=CUBE, dataset_type="play", n_episodes=1, episode_steps=10)
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        M.collect_dataset(**args)


def test_scene_retries_an_unhealthy_episode_deterministically(monkeypatch):
    assert M._healthy(np.zeros((3, 25)))
    for xyz, ok in (((0.4, 0.29, 0.02), False), ((0.33, -0.32, 0.07), True),
                    ((0.33, -0.32, 0.02), False)):
        qpos = np.zeros((3, 25))
        qpos[1, 14:17] = xyz
        assert M._healthy(qpos) == ok
    plain = M.collect_dataset(SCENE, "play", 2, 20, seed=1)
    bad = plain.infos["qpos"][20].copy()  # episode 1's first state: call it unhealthy
    monkeypatch.setattr(M, "_healthy", lambda qpos: not np.array_equal(qpos[0], bad))
    a = M.collect_dataset(SCENE, "play", 2, 20, seed=1)
    b = M.collect_dataset(SCENE, "play", 1, 20, seed=1, first_episode=1)
    np.testing.assert_array_equal(a.observations[:20], plain.observations[:20])
    assert not np.allclose(a.observations[20:], plain.observations[20:])  # made again
    np.testing.assert_array_equal(a.observations[20:], b.observations)  # from its own seeds
    np.testing.assert_array_equal(a.episodes, plain.episodes)


# ---------------------------------------------------------------- fewest_presses


def observations(configs, rows, cols):
    """Puzzle observations of button configurations (the arm's part and the motion zero)."""
    configs = np.atleast_2d(configs)
    X = np.zeros((len(configs), 19 + 4 * rows * cols))
    X[:, 19::4] = 1 - configs
    X[:, 20::4] = configs
    return X


def bfs(source, rows, cols):
    """Fewest presses from configuration code ``source`` to every code: BFS over configurations,
    a press toggling the button and its 4 neighbours (written from the rule, not the table)."""
    n = rows * cols
    moves = []
    for i in range(n):
        r, c = divmod(i, cols)
        m = 0
        for rr, cc in ((r, c), (r + 1, c), (r - 1, c), (r, c + 1), (r, c - 1)):
            if 0 <= rr < rows and 0 <= cc < cols:
                m |= 1 << (rr * cols + cc)
        moves.append(m)
    dist = np.full(1 << n, np.inf)
    dist[source] = 0
    frontier = np.array([source])
    while len(frontier):
        nxt = np.unique(np.concatenate([frontier ^ m for m in moves]))
        nxt = nxt[np.isinf(dist[nxt])]
        dist[nxt] = dist[frontier[0]] + 1
        frontier = nxt
    return dist


def codes_to_configs(codes, n):
    return (np.asarray(codes)[:, None] >> np.arange(n)) & 1


@pytest.mark.parametrize("env_name,rows,cols", [(PUZZLE, 3, 3), (PUZZLE4, 4, 4)])
def test_fewest_presses_match_bfs(env_name, rows, cols, rng):
    n = rows * cols
    sources = rng.choice(1 << n, 3, replace=False)
    targets = np.arange(1 << n) if n == 9 else rng.choice(1 << n, 2000, replace=False)
    got = M.fewest_presses(env_name, observations(codes_to_configs(sources, n), rows, cols),
                           observations(codes_to_configs(targets, n), rows, cols))
    want = np.stack([bfs(s, rows, cols)[targets] for s in sources])
    np.testing.assert_array_equal(got, want)
    if n == 9:
        assert np.isfinite(got).all() and got.max() == 9  # invertible: every pattern, <= 9
    else:  # 4x4: 1 in 16 differences can be pressed at all
        assert abs(np.isfinite(got).mean() - 1 / 16) < 0.02 and got[np.isfinite(got)].max() <= 16


def test_fewest_presses_on_the_envs_own_observations():
    d = M.collect_dataset(PUZZLE, "play", 1, 40, seed=1)
    P = M.fewest_presses(PUZZLE, d.observations, d.next_observations)
    assert P.shape == (40, 40)
    changed = (d.infos["button_states"] != d.next_infos["button_states"]).any(axis=1)
    np.testing.assert_array_equal(np.diag(P), changed.astype(float))  # a step: one press or none


def test_button_states_refuse_other_observations():
    X = observations(np.zeros(9, int), 3, 3)
    with pytest.raises(ValueError, match="X must have 55 features"):
        M.fewest_presses(PUZZLE, X[:, :-1], X)
    with pytest.raises(ValueError, match=r"raw observations.*row 0"):
        M.button_states(PUZZLE, (X - X.mean()) / 2)  # standardised
    with pytest.raises(ValueError, match=r"env_name must be one of \['puzzle-3x3-v0'"):
        M.fewest_presses(CUBE, X, X)


# ---------------------------------------------------------------- validation tasks


def reset_to_a_validation_task(env_name, seed):
    """``(task, env, ob, info)``: the env in evaluation mode (OGBench's own settings), reset to
    a validation task."""
    import gymnasium
    task = M.validation_tasks(env_name, 1, seed=seed)[0]
    env = gymnasium.make(env_name)
    return (task, env, *env.reset(options=dict(task_info=task)))


@pytest.mark.parametrize("env_name", [CUBE, "cube-double-v0", SCENE, PUZZLE, PUZZLE4])
def test_validation_tasks_differ_from_the_evaluation_tasks(env_name):
    tasks = M.validation_tasks(env_name, 30, seed=1)
    assert len(tasks) == 30
    assert [t["task_name"] for t in tasks[:2]] == ["validation1", "validation2"]
    again = M.validation_tasks(env_name, 30, seed=1)
    other = M.validation_tasks(env_name, 30, seed=2)
    flat = lambda ts: np.concatenate([np.ravel(v) for t in ts for v in _values(t)])  # noqa
    np.testing.assert_array_equal(flat(tasks), flat(again))
    assert not np.array_equal(flat(tasks), flat(other))
    evals = M.task_infos(env_name)
    assert len(evals) == 5
    for t in tasks:
        for e in evals:  # never both the start and the goal of an evaluation task
            assert _distance(env_name, t, e) > 0
        if env_name.startswith("cube"):  # on the table or on a cube, inside the bounds
            for xyz in (t["init_xyzs"], t["goal_xyzs"]):
                assert np.all((xyz[:, 0] >= 0.3) & (xyz[:, 0] <= 0.55))
                assert np.allclose((xyz[:, 2] - 0.02) / 0.04, np.round((xyz[:, 2] - 0.02) / 0.04))
    if env_name == PUZZLE4:  # every task can be solved, as every evaluation task can
        for t in tasks + evals:
            X, Y = (observations(t[k], 4, 4) for k in ("init_button_states", "goal_button_states"))
            assert 0 < M.fewest_presses(PUZZLE4, X, Y)[0, 0] < np.inf


def _values(t):
    return [v for k, v in sorted(t.items()) if k not in ("task_name", "band")
            and not isinstance(v, dict)] + [
        np.ravel(v) for k, sub in sorted(t.items()) if isinstance(sub, dict)
        for _, v in sorted(sub.items())]


def _distance(env_name, t, e):
    """How far task ``t`` is from evaluation task ``e``: 0 when every object's start and goal
    lie within 4 cm (buttons equal)."""
    if env_name.startswith("puzzle"):
        return sum(int(np.any(t[k] != e[k])) for k in ("init_button_states", "goal_button_states"))
    if env_name.startswith("cube"):
        import itertools
        n = len(e["init_xyzs"])
        return min(max(np.linalg.norm(t[k][list(p)] - e[k], axis=1).max() - 0.04
                       for k in ("init_xyzs", "goal_xyzs"))
                   for p in itertools.permutations(range(n)))
    gaps = []
    for w in ("init", "goal"):
        gaps.append(np.linalg.norm(t[w]["block_xyzs"] - e[w]["block_xyzs"]) - 0.04)
        gaps.append(float(np.any(t[w]["button_states"] != e[w]["button_states"])))
        gaps += [abs(t[w][k] - e[w][k]) - 0.04 for k in ("drawer_pos", "window_pos")]
    return max(gaps)


def test_a_puzzle_validation_task_resets_the_env_to_it():
    task, env, ob, info = reset_to_a_validation_task(PUZZLE, 3)
    np.testing.assert_array_equal(M.button_states(PUZZLE, ob[None])[0], task["init_button_states"])
    np.testing.assert_array_equal(M.button_states(PUZZLE, info["goal"][None])[0],
                                  task["goal_button_states"])
    goal_ob = info["goal"]
    ob, _, _, _, info = env.step(np.zeros(5))
    assert not info["success"] and not M.success(PUZZLE, ob[None], goal_ob)[0]
    env.unwrapped._cur_button_states = task["goal_button_states"].copy()  # as if solved
    ob, _, _, _, info = env.step(np.zeros(5))
    assert info["success"]  # scored against the task's goal
    assert M.success(PUZZLE, ob[None], goal_ob)[0]  # and so by the observations
    env.close()


def test_a_cube_validation_task_resets_the_env_to_it():
    task, env, ob, info = reset_to_a_validation_task(CUBE, 3)
    u = env.unwrapped
    start = ob[19:22] / 10 + CENTER  # the env adds up to 1 cm of noise to the start
    assert np.abs(start[:2] - task["init_xyzs"][0, :2]).max() <= 0.0101
    goal = info["goal"][19:22] / 10 + CENTER  # the goal observation shows the goal's cube
    assert np.linalg.norm(goal - task["goal_xyzs"][0]) < 0.01
    goal_ob = info["goal"]
    ob, _, _, _, info = env.step(np.zeros(5))
    assert not info["success"] and not M.success(CUBE, ob[None], goal_ob)[0]
    qpos, qvel = u._data.qpos.copy(), np.zeros_like(u._data.qvel)
    qpos[14:17] = task["goal_xyzs"][0] + [0.03, 0, 0]  # the cube put 3 cm off its goal
    u.set_state(qpos, qvel)
    ob, _, _, _, info = env.step(np.zeros(5))
    assert info["success"] and M.success(CUBE, ob[None], goal_ob)[0]
    qpos[14:17] = task["goal_xyzs"][0] + [0.05, 0, 0]  # 5 cm off: outside the 4 cm
    u.set_state(qpos, qvel)
    ob, _, _, _, info = env.step(np.zeros(5))
    assert not info["success"] and not M.success(CUBE, ob[None], goal_ob)[0]
    env.close()


def test_scene_success_reads_the_cube_buttons_drawer_and_window_as_the_env_does():
    task, env, ob, info = reset_to_a_validation_task(SCENE, 5)
    u, goal_ob = env.unwrapped, info["goal"]
    ob, _, _, _, info = env.step(np.zeros(5))
    assert M.success(SCENE, ob[None], goal_ob)[0] == info["success"] is False

    def put(cube=(0, 0, 0), drawer=0.0, window=0.0, buttons=None):
        """The scene set to the task's goal, off by the given offsets, then one step."""
        u._cur_button_states = np.array(task["goal"]["button_states"] if buttons is None
                                        else buttons)
        u._data.joint("object_joint_0").qpos[:3] = task["goal"]["block_xyzs"][0] + cube
        u._data.joint("drawer_slide").qpos[0] = task["goal"]["drawer_pos"] + drawer
        u._data.joint("window_slide").qpos[0] = task["goal"]["window_pos"] + window
        u._data.qvel[:] = 0
        ob, _, _, _, info = env.step(np.zeros(5))
        return bool(M.success(SCENE, ob[None], goal_ob)[0]), info["success"]

    assert put() == (True, True)
    assert put(cube=(0.03, 0, 0), drawer=0.02, window=-0.02) == (True, True)
    assert put(drawer=0.06) == (False, False)
    assert put(window=-0.06) == (False, False)
    assert put(cube=(0.06, 0, 0)) == (False, False)
    flipped = 1 - np.asarray(task["goal"]["button_states"])
    assert put(buttons=flipped) == (False, False)
    env.close()


def test_a_scene_validation_task_resets_the_env_to_it():
    task, env, _, info = reset_to_a_validation_task(SCENE, 5)
    u = env.unwrapped
    np.testing.assert_array_equal(u._target_button_states, task["goal"]["button_states"])
    assert u._target_drawer_pos == task["goal"]["drawer_pos"]
    assert u._target_window_pos == task["goal"]["window_pos"]
    goal = info["goal"][19:22] / 10 + CENTER
    assert np.linalg.norm(goal - task["goal"]["block_xyzs"][0]) < 0.02
    env.close()


@pytest.mark.parametrize("env_name", [PUZZLE, PUZZLE4])
def test_a_puzzle_task_s_band_is_its_fewest_presses(env_name):
    rows, cols = (3, 3) if env_name == PUZZLE else (4, 4)
    seen = set()
    for t in M.validation_tasks(env_name, 60, seed=3):
        X, Y = (observations(t[k], rows, cols) for k in ("init_button_states",
                                                          "goal_button_states"))
        p = M.fewest_presses(env_name, X, Y)[0, 0]
        assert t["band"] == ("1-3 presses" if p <= 3 else "4-5 presses" if p <= 5
                             else "6+ presses")
        seen.add(t["band"])
    assert seen == {"1-3 presses", "4-5 presses", "6+ presses"}


def test_cube_and_scene_tasks_bands():
    far = lambda t: 100 * np.linalg.norm(t["init_xyzs"] - t["goal_xyzs"], axis=1).sum()  # noqa
    for t in M.validation_tasks(CUBE, 40, seed=3):  # one cube: its travel
        cm = far(t)
        assert t["band"] == ("0-20 cm" if cm < 20 else "20-40 cm" if cm < 40 else "40+ cm")
    bands = {t["band"] for t in M.validation_tasks(SCENE, 40, seed=3)}
    assert bands <= {"1-2 objects", "3 objects", "4-5 objects"} and len(bands) >= 2


def test_validation_tasks_bad_arguments():
    with pytest.raises(ValueError, match="n must be >= 1"):
        M.validation_tasks(CUBE, 0)
    with pytest.raises(ValueError, match="env_name must be one of"):
        M.validation_tasks("cube-huge-v0", 3)


def test_a_goal_observation_is_the_same_in_two_runs_of_one_seed():
    """OGBench settles a goal's scene with two samples of a fresh, unseeded action space; the
    evaluation seeds them, so a seed gives the same goal (the arm's pose included)."""
    class Still:
        def act(self, obs, goal):
            return np.zeros(5)

    def goal(seed):
        out = T.evaluate_goals(Still(), PUZZLE, 1, seed=seed, tasks=(2,), record=1)
        return out["trajectories"][2][0][1]

    np.testing.assert_array_equal(goal(3), goal(3))
    assert np.abs(goal(3)[:19] - goal(4)[:19]).max() > 1e-3  # the arm's pose is drawn
