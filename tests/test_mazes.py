"""Tests for tsdl_torch.mazes: OGBench PointMaze data and the ground-truth step distance."""
import math

import numpy as np
import pytest
from numba import njit

from tsdl_torch import mazes
from tsdl_torch.mazes import CLEARANCE, ENV_NAMES, STEP_SIZE, shortest_steps

MEDIUM, GIANT, TELEPORT = "pointmaze-medium-v0", "pointmaze-giant-v0", "pointmaze-teleport-v0"
T = (math.sqrt(2.0) - 1.0) * CLEARANCE  # how far an octagon vertex sits along the wall face


def cheb_steps(*points):
    """Steps along a polyline: its L-infinity length over the step size."""
    p = np.asarray(points, float)
    return np.abs(np.diff(p, axis=0)).max(axis=1).sum() / STEP_SIZE


def random_positions(env_name, n, rng):
    """Positions at least 0.7 from every wall (cell centre +- 1.3), always allowed."""
    lay = mazes.maze_layout(env_name)
    cells = lay.free_cells[rng.integers(len(lay.free_cells), size=n)]
    return lay.cell_to_xy(cells) + rng.uniform(-1.3, 1.3, (n, 2))


def concat(parts):
    return {f: np.concatenate([getattr(p, f) for p in parts])
            for f in ("observations", "actions", "rewards", "next_observations", "terminated",
                      "truncated", "episodes")}


# ---------------------------------------------------------------- layout


@pytest.mark.parametrize("env_name", ENV_NAMES)
def test_layout_and_tasks(env_name):
    lay = mazes.maze_layout(env_name)
    m = lay.maze_map
    assert lay.maze_unit == 4.0 and lay.offset == (4.0, 4.0)
    assert (m[0] == 1).all() and (m[-1] == 1).all() and (m[:, 0] == 1).all()
    assert (m[lay.free_cells[:, 0], lay.free_cells[:, 1]] == 0).all()
    assert len(lay.free_cells) == (m == 0).sum()
    assert {tuple(c) for c in lay.vertex_cells} < {tuple(c) for c in lay.free_cells}
    np.testing.assert_array_equal(lay.xy_to_cell(lay.cell_to_xy(lay.free_cells)), lay.free_cells)
    starts, goals = mazes.task_goals(env_name)
    assert starts.shape == goals.shape == (5, 2)
    for xy in (starts, goals):
        c = lay.xy_to_cell(xy)
        assert (m[c[:, 0], c[:, 1]] == 0).all()
    assert np.isfinite(np.diag(shortest_steps(env_name, starts, goals))).all()
    assert len(lay.teleport_in_xy) == (2 if env_name == TELEPORT else 0)


def test_bad_env_name():
    with pytest.raises(ValueError, match="env_name must be one of.*pointmaze-giant-v0"):
        mazes.maze_layout("antmaze-large-v0")
    with pytest.raises(ValueError, match="env_name"):
        shortest_steps("pointmaze-huge-v0", np.zeros((1, 2)), np.zeros((1, 2)))


def test_oracle_subgoal_matches_the_env(rng):
    import gymnasium
    import ogbench  # noqa: F401

    for env_name in (GIANT, TELEPORT):
        env = gymnasium.make(env_name)
        lay = mazes.maze_layout(env_name)
        n = 400
        c = lay.free_cells[rng.integers(len(lay.free_cells), size=n)]
        X = lay.cell_to_xy(c) + rng.uniform(-2, 2, (n, 2))
        X[:50] = lay.cell_to_xy(c[:50]) + rng.choice([-2.0, 2.0, -1.9999999, 1.9999999], (50, 2))
        G = random_positions(env_name, n, rng)
        ours = mazes.oracle_subgoal(env_name, X, G)
        theirs = np.array([env.unwrapped.get_oracle_subgoal(x, g)[0] for x, g in zip(X, G)])
        env.close()
        np.testing.assert_array_equal(ours, theirs)


# ---------------------------------------------------------------- collect_dataset


@pytest.mark.parametrize("dataset_type", ["navigate", "stitch"])
def test_collect_dataset(dataset_type):
    n_ep, steps = 3, 50
    d = mazes.collect_dataset(MEDIUM, dataset_type, n_ep, steps, seed=4)
    n = n_ep * steps
    assert len(d) == n and d.state_dim == 2 and not d.discrete and d.actions.shape == (n, 2)
    assert np.abs(d.actions).max() <= 1.0
    np.testing.assert_array_equal(d.episodes, np.repeat(np.arange(n_ep), steps))
    last = np.zeros(n, bool)
    last[steps - 1::steps] = True
    np.testing.assert_array_equal(d.truncated, last)
    assert not d.terminated.any() and (d.rewards == 0).all()
    same = d.episodes[1:] == d.episodes[:-1]
    np.testing.assert_array_equal(d.next_observations[:-1][same], d.observations[1:][same])
    # a step moves at most 0.2 along each axis (a little more where a corner's contact pushes)
    assert np.abs(d.next_observations - d.observations).max() < 0.25
    shortest_steps(MEDIUM, d.observations, d.observations[:1])  # every position is allowed


def test_collect_dataset_seeding():
    np.random.seed(1234)
    before = np.random.get_state()
    a = mazes.collect_dataset(MEDIUM, "navigate", 3, 40, seed=7)
    after = np.random.get_state()
    assert before[0] == after[0] and before[2:] == after[2:]
    np.testing.assert_array_equal(before[1], after[1])  # the caller's generator is untouched
    np.random.seed(99)  # the data does not depend on the caller's global state
    b = mazes.collect_dataset(MEDIUM, "navigate", 3, 40, seed=7)
    c = mazes.collect_dataset(MEDIUM, "navigate", 3, 40, seed=8)
    for f in ("observations", "actions", "next_observations"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
    assert not np.allclose(a.observations, c.observations)
    # chunks made with first_episode, concatenated, equal one call
    parts = [mazes.collect_dataset(MEDIUM, "navigate", 2, 40, seed=7),
             mazes.collect_dataset(MEDIUM, "navigate", 1, 40, seed=7, first_episode=2)]
    whole = concat([a])
    for f, v in concat(parts).items():
        np.testing.assert_array_equal(v, whole[f], err_msg=f)


def test_collect_dataset_teleport_runs():
    d = mazes.collect_dataset(TELEPORT, "stitch", 2, 30, seed=0)
    assert len(d) == 60 and d.n_episodes == 2


@pytest.mark.parametrize("kwargs, match", [
    (dict(env_name="pointmaze-arena-v0"), "env_name must be one of"),
    (dict(dataset_type="explore"), r"dataset_type must be one of \['navigate', 'stitch'\]"),
    (dict(n_episodes=0), "n_episodes must be >= 1; got 0"),
    (dict(n_episodes=2.0), "n_episodes must be an integer"),
    (dict(episode_steps=1), "episode_steps must be >= 2; got 1"),
    (dict(noise=-0.1), "noise must be >= 0; got -0.1"),
    (dict(noise=float("nan")), "noise must be a finite real number"),
    (dict(seed=-1), "seed must be >= 0"),
    (dict(seed=True), "seed must be an integer"),
    (dict(first_episode=-2), "first_episode must be >= 0"),
])
def test_collect_dataset_bad_arguments(kwargs, match):
    args = dict(env_name=MEDIUM, dataset_type="navigate", n_episodes=1, episode_steps=10)
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        mazes.collect_dataset(**args)


# ---------------------------------------------------------------- shortest_steps
# In the medium maze cells (1,1), (1,2), (2,1), (2,2) form an open block, x, y in [-2, 6]; the
# wall cell (2,3) spans x in [6, 10], y in [2, 6], with its upper-left corner (6, 6) convex.


def test_open_space_is_chebyshev():
    X = np.array([[0.0, 0.0], [0.0, 0.0], [-1.0, -1.0], [-1.3, 5.3], [2.0, 3.0]])
    Y = np.array([[4.0, 0.0], [4.0, 4.0], [5.0, 3.0], [5.3, -1.3], [2.0, 3.0]])
    got = np.diag(shortest_steps(MEDIUM, X, Y))
    np.testing.assert_allclose(got, [20.0, 20.0, 30.0, 33.0, 0.0], atol=1e-9)


def test_path_around_a_corner():
    x, y = (4.0, 2.5), (9.0, 8.0)  # cell (2,2) to cell (3,3), round the corner (6, 6)
    v1, v2 = (6 - CLEARANCE, 6 + T), (6 - T, 6 + CLEARANCE)  # the corner's octagon vertices
    got = shortest_steps(MEDIUM, [x], [y])[0, 0]
    assert got == pytest.approx(cheb_steps(x, v1, v2, y), abs=1e-9)
    assert got > cheb_steps(x, y) + 9


def test_wall_between_close_points():
    x, y = (5.0, 4.0), (11.0, 4.0)  # either side of wall (2,3): over its top, through (3,3)
    path = (x, (6 - CLEARANCE, 6 + T), (6 - T, 6 + CLEARANCE), (10 + T, 6 + CLEARANCE),
            (10 + CLEARANCE, 6 + T), y)
    got = shortest_steps(MEDIUM, [x], [y])[0, 0]
    assert got == pytest.approx(cheb_steps(*path), abs=1e-9)
    assert got > 1.5 * math.dist(x, y) / STEP_SIZE


def test_symmetric_and_triangle(rng):
    P = random_positions(GIANT, 60, rng)
    D = shortest_steps(GIANT, P, P)
    assert np.isfinite(D).all() and (np.diag(D) == 0).all()
    np.testing.assert_allclose(D, D.T, rtol=1e-12, atol=1e-9)
    cheb = np.abs(P[:, None] - P[None]).max(axis=2) / STEP_SIZE
    assert (D >= cheb - 1e-9).all()
    # triangle inequality over all triples: d(a, c) <= d(a, b) + d(b, c)
    assert (D[:, None, :] <= D[:, :, None] + D[None, :, :] + 1e-9).all()
    # the larger side is the one precomputed: both orders give the same numbers
    np.testing.assert_allclose(shortest_steps(GIANT, P[:3], P), D[:3], rtol=1e-12)
    np.testing.assert_allclose(shortest_steps(GIANT, P, P[:3]), D[:, :3], rtol=1e-12)


def test_unreachable_is_inf():
    lay = mazes.maze_layout(TELEPORT)
    shut = lay.cell_to_xy((1, 7))  # a free cell walled in on four sides (a teleport exit)
    X = np.array([shut, shut + 0.5, [0.0, 0.0]])
    D = shortest_steps(TELEPORT, X, X)
    assert D[0, 1] == pytest.approx(2.5) and np.isinf(D[:2, 2]).all() and np.isinf(D[2, :2]).all()


def test_bad_positions():
    ok = np.zeros((1, 2))
    with pytest.raises(ValueError, match=r"X .* row 1 is \[8.0, 4.0\], inside a wall"):
        shortest_steps(MEDIUM, [[0.0, 0.0], [8.0, 4.0]], ok)
    with pytest.raises(ValueError, match=r"Y .* row 0 is \[5.5, 4.0\], inside a wall or too close"):
        shortest_steps(MEDIUM, ok, [[5.5, 4.0]])  # 0.5 from the wall face: the body cannot be there
    with pytest.raises(ValueError, match="outside the maze"):
        shortest_steps(MEDIUM, [[-100.0, 0.0]], ok)
    with pytest.raises(ValueError, match="must have 2 features"):
        shortest_steps(MEDIUM, np.zeros((2, 3)), ok)
    # a little inside the band (0.62 from the face, 0.639 is reachable) counts as its edge
    near = shortest_steps(MEDIUM, [[6 - 0.62, 4.0], [6 - CLEARANCE, 4.0]], ok)
    assert near[0, 0] == pytest.approx(near[1, 0])


@njit
def _king_bfs(free, si, sj):
    """Moves to the 8 neighbours, each one grid step long in L-infinity."""
    ny, nx = free.shape
    dist = np.full((ny, nx), -1, np.int64)
    queue = np.empty(ny * nx, np.int64)
    dist[si, sj], queue[0], head, tail = 0, si * nx + sj, 0, 1
    while head < tail:
        i, j = divmod(queue[head], nx)
        head += 1
        for a in range(i - 1, i + 2):
            for b in range(j - 1, j + 2):
                if 0 <= a < ny and 0 <= b < nx and free[a, b] and dist[a, b] < 0:
                    dist[a, b] = dist[i, j] + 1
                    queue[tail] = a * nx + b
                    tail += 1
    return dist


def test_against_a_fine_grid(rng):
    """King-move BFS over grid points at least CLEARANCE (Euclidean: round corners) from every
    wall: within one step of the octagon model at h = 0.05 (the grid's own error)."""
    h, lay = 0.05, mazes.maze_layout(MEDIUM)
    xs = np.arange(-6.0, 30.0 + 1e-9, h)  # the grid points' x and y
    free = np.ones((len(xs), len(xs)), bool)
    for c in np.argwhere(lay.maze_map == 1):
        cx, cy = lay.cell_to_xy(c)
        dx = np.maximum(np.abs(xs[None, :] - cx) - 2, 0)
        dy = np.maximum(np.abs(xs[:, None] - cy) - 2, 0)
        free &= np.hypot(dx, dy) >= CLEARANCE
    X = np.round(random_positions(MEDIUM, 40, rng) / h) * h  # on grid points
    Y = np.round(random_positions(MEDIUM, 3, rng) / h) * h
    idx = lambda p: (int(round((p[1] + 6) / h)), int(round((p[0] + 6) / h)))  # noqa: E731
    ref = np.empty((len(X), len(Y)))
    for k, y in enumerate(Y):
        dist = _king_bfs(free, *idx(y))
        ref[:, k] = [dist[idx(x)] * h / STEP_SIZE for x in X]
    np.testing.assert_allclose(shortest_steps(MEDIUM, X, Y), ref, atol=1.0)


def test_noiseless_oracle_is_never_faster():
    """The env's own steps: OGBench's oracle without noise, on the medium maze's tasks, takes at
    least the truth to every point of its path and at most 1.5 times it."""
    import gymnasium
    import ogbench  # noqa: F401

    env = gymnasium.make(MEDIUM, terminate_at_goal=False, max_episode_steps=10_000)
    u = env.unwrapped
    env.reset(seed=0)
    for start, goal in zip(*mazes.task_goals(MEDIUM)):
        u.set_xy(start.copy())
        path = [u.get_xy()]
        while np.abs(path[-1] - goal).max() > STEP_SIZE and len(path) < 1000:
            d = mazes.oracle_subgoal(MEDIUM, path[-1], goal) - path[-1]
            env.step(d / (np.linalg.norm(d) + 1e-6))
            path.append(u.get_xy())
        truth = shortest_steps(MEDIUM, [start], np.array(path))[0]
        steps = np.arange(len(path))
        assert (steps >= truth - 0.5).all()
        assert steps[-1] <= 1.5 * truth[-1]
    env.close()


def test_crosses_wall_free_mask_and_sample_free():
    env = "pointmaze-medium-v0"
    lay = mazes.maze_layout(env)
    X = mazes.sample_free(env, 300, 0)
    assert X.shape == (300, 2) and mazes.free_mask(env, X).all()
    assert not np.array_equal(X, mazes.sample_free(env, 300, 1))
    np.testing.assert_array_equal(X, mazes.sample_free(env, 300, 0))
    # positions on a wall cell's centre, and off the maze, are not free
    wall = lay.cell_to_xy(np.argwhere(lay.maze_map == 1)[:5])
    assert not mazes.free_mask(env, wall).any()
    assert not mazes.free_mask(env, [[-100.0, 0.0]]).any()
    # two cells of one open corridor see each other; a wall between two points is crossed
    C = mazes.crosses_wall(env, X, X)
    assert C.shape == (300, 300) and not C.diagonal().any() and (C == C.T).all()
    T_ = mazes.shortest_steps(env, X, X)
    L = np.abs(X[:, None] - X[None]).max(-1) / mazes.STEP_SIZE
    # never shorter than the straight line, and through a wall mostly longer (in L-infinity a
    # detour along the shorter axis can cost nothing)
    assert np.all(T_ >= L - 1e-9)
    assert (T_[C] > L[C] + 1).mean() > 0.5 > (T_[~C] > L[~C] + 1).mean()
    assert C.any() and (~C).any()


def test_recipes_and_names():
    assert mazes.dataset_name("pointmaze-giant-v0", "stitch") == "pointmaze-giant-stitch-v0"
    assert mazes.recipe("pointmaze-giant-v0", "navigate") == (500, 2001)
    assert mazes.recipe("pointmaze-large-v0", "navigate") == (1000, 1001)
    assert mazes.recipe("pointmaze-large-v0", "stitch") == (5000, 201)
    assert set(mazes.EPSILON) == set(mazes.ENV_NAMES)
    with pytest.raises(ValueError, match="pointmaze-medium-v0"):
        mazes.dataset_name("pointmaze-huge-v0", "navigate")


# ---------------------------------------------------------------- validation tasks


@pytest.mark.parametrize("env_name", ENV_NAMES)
def test_validation_tasks_avoid_the_evaluation_tasks_and_span_the_lengths(env_name):
    tasks = mazes.validation_tasks(env_name, 40, seed=3)
    assert len(tasks) == 40 and tasks == mazes.validation_tasks(env_name, 40, seed=3)
    assert tasks != mazes.validation_tasks(env_name, 40, seed=4)
    lay = mazes.maze_layout(env_name)
    starts, goals = (lay.xy_to_cell(xy) for xy in mazes.task_goals(env_name))
    evaluation = {(tuple(a), tuple(b)) for a, b in zip(starts.tolist(), goals.tolist())}
    free = {tuple(c) for c in lay.free_cells.tolist()}
    bfs, _ = mazes._cell_tables(env_name)
    for t in tasks:
        pair = (tuple(t["init_ij"]), tuple(t["goal_ij"]))
        assert pair not in evaluation and pair[::-1] not in evaluation
        assert pair[0] in free and pair[1] in free and pair[0] != pair[1]
        assert t["cells"] == bfs[pair[1]][pair[0]] > 0
        lo, hi = map(int, t["band"].split()[0].split("-"))
        assert lo <= t["cells"] <= hi
        np.testing.assert_array_equal(t["goal_xy"], lay.cell_to_xy(np.array(t["goal_ij"])))
    bands = [t["band"] for t in tasks]  # in the order of the bands, short to long
    order = list(dict.fromkeys(bands))
    assert len(order) == mazes.VALIDATION_BANDS and bands == sorted(bands, key=order.index)
    counts = np.bincount([order.index(b) for b in bands])
    assert counts.max() - counts.min() <= 1  # spread evenly
    longest = bfs[lay.free_cells[:, 0], lay.free_cells[:, 1]][:, lay.free_cells[:, 0],
                                                              lay.free_cells[:, 1]].max()
    assert bands[-1].endswith(f"-{longest} cells")


def test_validation_tasks_bad_arguments_and_the_env_takes_them():
    with pytest.raises(ValueError, match="n must be >= 1"):
        mazes.validation_tasks(MEDIUM, 0)
    with pytest.raises(ValueError, match=r"n must be at most \d+ \(the start/goal cell pairs"):
        mazes.validation_tasks(MEDIUM, 10**6)
    with pytest.raises(ValueError, match="env_name"):
        mazes.validation_tasks("pointmaze-huge-v0", 5)
    import gymnasium
    import ogbench  # noqa: F401
    task = mazes.validation_tasks(MEDIUM, 1, seed=0)[0]
    env = gymnasium.make(MEDIUM)
    _, info = env.reset(seed=0, options=dict(task_info=task))
    env.close()
    assert np.abs(np.asarray(info["goal"]) - task["goal_xy"]).max() <= 1.0  # with its noise


def test_graph_settings():
    assert mazes.graph_settings(GIANT) == dict(epsilon=mazes.EPSILON[GIANT],
                                               n_neighbors=mazes.N_NEIGHBORS)
