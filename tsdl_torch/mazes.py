"""OGBench PointMaze: datasets collected by OGBench's protocol, and the true step distance.

Three parts:

* :func:`maze_layout` and :func:`task_goals`: the maze's cells and coordinates, and OGBench's
  five evaluation tasks.
* :func:`collect_dataset`: a navigate or stitch dataset of a noisy BFS oracle, as OGBench's
  ``data_gen_scripts/generate_locomaze.py`` collects it, with reproducible, chunkable seeding.
* :func:`shortest_steps`: the fewest steps between positions, walking (the ground truth a
  learned distance is scored against).

The geometry, as measured in the environment (``pointmaze-*-v0``, OGBench 1.2.2):

* A step adds ``0.2 * action`` to the position, ``action`` in ``[-1, 1]^2``, and then runs the
  physics (5 substeps) with zero velocity: in open space the point moves exactly ``0.2 * action``
  (no drift), so a diagonal step is as long as a straight one and the fewest steps between two
  open points is their Chebyshev (L-infinity) distance over 0.2.
* The body is a sphere of radius 0.7 and walls are soft: pushed into a wall face with full
  actions its centre settles 0.657 from the face (0.654 pushed into a concave corner along the
  diagonal), and 0.700 when it stops pushing. Around a convex wall corner the clearance is a
  quarter circle (0.657 pushed radially, 0.639 pushed by the full diagonal action): the body is
  round. :data:`CLEARANCE` (0.65) is the model's clearance.
* Moving along a wall while pushing into it keeps the full 0.2 along the wall (the contact only
  removes the normal part), so paths may hug walls at the clearance.

``ogbench`` and ``mujoco`` are imported only inside the functions that need an environment.
"""
from __future__ import annotations

import contextlib
import functools
import math
import numbers
from dataclasses import dataclass

import numpy as np
from numba import get_num_threads, njit, prange

from ._checks import check_choice, check_scalar, check_states
from .collection import episode_seeds, global_numpy_state
from .data import Transitions

__all__ = ["ENV_NAMES", "DATASET_TYPES", "STEP_SIZE", "CLEARANCE", "SNAP_TOLERANCE", "RECIPES",
           "EPSILON", "N_NEIGHBORS", "graph_settings", "MazeLayout", "maze_layout", "task_goals", "validation_tasks",
           "oracle_subgoal",
           "collect_dataset", "dataset_name", "recipe", "shortest_steps", "crosses_wall",
           "sample_free", "free_mask", "goal_check"]

ENV_NAMES = ("pointmaze-medium-v0", "pointmaze-large-v0", "pointmaze-giant-v0",
             "pointmaze-teleport-v0")
DATASET_TYPES = ("navigate", "stitch")
#: the oracle's action noise of OGBench's recipe (generate_locomaze.py)
NOISE = 0.5

STEP_SIZE = 0.2
"""Largest move per step along each axis (the action box ``[-1, 1]^2`` times 0.2)."""

CLEARANCE = 0.65
"""Distance the body's centre keeps from a wall in the model of :func:`shortest_steps`."""

SNAP_TOLERANCE = 0.1
"""Positions up to this far inside the clearance band are moved onto its edge; deeper ones (the
body cannot be there: it reaches 0.639 at the closest) are a ``ValueError``."""

_STITCH_CELLS = 4  # OGBench's stitch goals are exactly this many cells away (BFS over cells)
_EPS = 1e-7  # obstacles shrink by this much, so a path may run along an obstacle's edge


# --------------------------------------------------------------------------------------------
# Layout
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class MazeLayout:
    """The layout of one PointMaze.

    Cell ``(i, j)`` is row ``i`` (the y axis) and column ``j`` (the x axis) of ``maze_map``; its
    centre is ``(j * maze_unit - offset[0], i * maze_unit - offset[1])`` and it spans
    ``maze_unit`` around it. The map's border is wall.

    Attributes
    ----------
    env_name : str
    maze_map : int array of shape (H, W)
        1 for a wall cell, 0 for a free one.
    maze_unit : float
        Side of a cell (4.0).
    offset : tuple of float
        ``(offset_x, offset_y)`` of the cell grid (4.0, 4.0).
    free_cells : int array of shape (n_free, 2)
        ``(i, j)`` of every free cell, row by row.
    vertex_cells : int array of shape (n_vertex, 2)
        The free cells that are not the middle of a straight hallway (OGBench's navigate goals).
    teleport_in_xy, teleport_out_xy : float arrays of shape (k, 2)
        Centres of the teleporters (teleport maze only; empty elsewhere). Within
        ``1.5 * teleport_radius`` of an inbound one the agent jumps to a random outbound one.
    teleport_radius : float
    """

    env_name: str
    maze_map: np.ndarray
    maze_unit: float
    offset: tuple
    free_cells: np.ndarray
    vertex_cells: np.ndarray
    teleport_in_xy: np.ndarray
    teleport_out_xy: np.ndarray
    teleport_radius: float

    def cell_to_xy(self, cells):
        """Centres of cells.

        Parameters
        ----------
        cells : int array of shape (n, 2) or (2,)
            ``(i, j)`` rows.

        Returns
        -------
        xy : float array of the same shape
        """
        c = np.asarray(cells)
        return np.stack([c[..., 1] * self.maze_unit - self.offset[0],
                         c[..., 0] * self.maze_unit - self.offset[1]], axis=-1).astype(np.float64)

    def xy_to_cell(self, xy):
        """Cells that contain positions (OGBench's ``xy_to_ij``, vectorised).

        Parameters
        ----------
        xy : float array of shape (n, 2) or (2,)

        Returns
        -------
        cells : int array of the same shape, ``(i, j)`` rows (not checked against the map)
        """
        p = np.asarray(xy, np.float64)
        half = 0.5 * self.maze_unit
        j = np.floor((p[..., 0] + self.offset[0] + half) / self.maze_unit)
        i = np.floor((p[..., 1] + self.offset[1] + half) / self.maze_unit)
        return np.stack([i, j], axis=-1).astype(np.int64)


def _check_env_name(env_name):
    return check_choice(env_name, "env_name", ENV_NAMES)


@functools.lru_cache(maxsize=None)
def _env_facts(env_name):
    """What one environment instance tells about its maze (making one costs ~0.3 s)."""
    import gymnasium
    import ogbench  # noqa: F401  (registers the pointmaze-* ids)

    env = gymnasium.make(env_name)
    try:
        u = env.unwrapped
        tele = u._teleport_info
        facts = dict(
            maze_map=np.array(u.maze_map, dtype=np.int64), maze_unit=float(u._maze_unit),
            offset=(float(u._offset_x), float(u._offset_y)),
            starts=np.array([t["init_xy"] for t in u.task_infos], np.float64),
            goals=np.array([t["goal_xy"] for t in u.task_infos], np.float64),
            teleport_in=np.array(tele["teleport_in_xys"] if tele else np.zeros((0, 2)), float),
            teleport_out=np.array(tele["teleport_out_xys"] if tele else np.zeros((0, 2)), float),
            teleport_radius=float(tele["teleport_radius"]) if tele else 0.0)
    finally:
        env.close()
    for v in facts.values():
        if isinstance(v, np.ndarray):
            v.flags.writeable = False  # cached: shared by every caller
    return facts


def _frozen(a):
    a = np.ascontiguousarray(a)
    a.flags.writeable = False
    return a


@functools.lru_cache(maxsize=None)
def _layout(env_name):
    f = _env_facts(env_name)
    m = f["maze_map"]
    free = np.argwhere(m == 0)
    # OGBench's goal cells leave out the middles of straight hallways (the border is wall, so
    # the neighbours of a free cell are always inside the map)
    up, down = m[free[:, 0] - 1, free[:, 1]], m[free[:, 0] + 1, free[:, 1]]
    left, right = m[free[:, 0], free[:, 1] - 1], m[free[:, 0], free[:, 1] + 1]
    hallway = (((up == 0) & (down == 0) & (left == 1) & (right == 1))
               | ((left == 0) & (right == 0) & (up == 1) & (down == 1)))
    return MazeLayout(env_name, m, f["maze_unit"], f["offset"], _frozen(free),
                      _frozen(free[~hallway]), f["teleport_in"], f["teleport_out"],
                      f["teleport_radius"])


def maze_layout(env_name):
    """The layout of a PointMaze (cached; the first call makes the environment once).

    Parameters
    ----------
    env_name : str
        One of :data:`ENV_NAMES`.

    Returns
    -------
    MazeLayout
    """
    return _layout(_check_env_name(env_name))


def task_goals(env_name):
    """OGBench's five evaluation tasks of a maze (``env.unwrapped.task_infos``).

    The positions are cell centres; at evaluation OGBench adds uniform noise of up to
    ``maze_unit / 4`` along each axis to the start and to the goal.

    Parameters
    ----------
    env_name : str
        One of :data:`ENV_NAMES`.

    Returns
    -------
    starts, goals : float arrays of shape (5, 2)
        Task ``k`` (``task_id=k + 1`` in OGBench) starts at ``starts[k]`` and ends at
        ``goals[k]``.
    """
    f = _env_facts(_check_env_name(env_name))
    return f["starts"].copy(), f["goals"].copy()


#: Length bands of :func:`validation_tasks`: the BFS cell distances from 1 to the maze's
#: longest are cut into this many bands of equal width, and the tasks are spread evenly over
#: them, so that the long paths (few pairs) weigh as much as the short ones (many).
VALIDATION_BANDS = 4


def validation_tasks(env_name, n, seed=0):
    """``n`` start/goal tasks for choosing settings, none of them an evaluation task.

    Each task is a ``task_info`` dict as OGBench's maze takes it
    (``env.reset(options=dict(task_info=task))``, which adds the same noise to the start and
    the goal as at evaluation): a start cell and a goal cell, drawn among the free cells. The
    BFS cell distances from 1 to the maze's longest are cut into :data:`VALIDATION_BANDS`
    bands of equal width; the tasks are spread evenly over the bands (a band with fewer pairs
    than its share gives all it has, the others the rest) and drawn uniformly inside each.
    No task has the start and goal cells of one of the five evaluation tasks, in either
    direction (a task may share one of their cells). Unreachable pairs (the teleport maze's
    walled-in cell, teleporters ignored) are never drawn.

    Parameters
    ----------
    env_name : str
        One of :data:`ENV_NAMES`.
    n : int >= 1
        Number of tasks (at most the number of candidate pairs).
    seed : int >= 0

    Returns
    -------
    list of dict
        ``task_name``, ``init_ij``, ``goal_ij`` (cells), ``init_xy``, ``goal_xy`` (their
        centres), ``cells`` (the BFS distance between them, in cells) and ``band`` (its length
        band, e.g. ``"1-4 cells"``; :func:`~tsdl_torch.evaluate_goals` reports success per
        band), in the order of the bands, short to long.
    """
    _check_env_name(env_name)
    check_scalar(n, "n", numbers.Integral, low=1)
    check_scalar(seed, "seed", numbers.Integral, low=0)
    lay = _layout(env_name)
    bfs, _ = _cell_tables(env_name)
    free = lay.free_cells
    steps = bfs[free[:, 0], free[:, 1]][:, free[:, 0], free[:, 1]]  # (goal, start) cells
    gi, si = np.nonzero(steps > 0)
    cells = steps[gi, si]
    starts, goals = (lay.xy_to_cell(xy) for xy in task_goals(env_name))
    index = {tuple(c): k for k, c in enumerate(free.tolist())}
    taken = set()
    for a, b in zip(starts.tolist(), goals.tolist()):
        taken |= {(index[tuple(a)], index[tuple(b)]), (index[tuple(b)], index[tuple(a)])}
    keep = np.array([(s, g) not in taken for s, g in zip(si.tolist(), gi.tolist())], bool)
    si, gi, cells = si[keep], gi[keep], cells[keep]
    if n > len(cells):
        raise ValueError(f"n must be at most {len(cells)} (the start/goal cell pairs of "
                         f"{env_name} that are not evaluation tasks); got {n}")
    longest = int(cells.max())
    edges = np.linspace(0, longest, VALIDATION_BANDS + 1)
    band = np.clip(np.searchsorted(edges, cells, side="left") - 1, 0, VALIDATION_BANDS - 1)
    sizes = np.bincount(band, minlength=VALIDATION_BANDS)
    share = np.zeros(VALIDATION_BANDS, np.int64)
    while share.sum() < n:  # even shares; a band that runs out passes the rest on
        open_ = np.flatnonzero(share < sizes)
        per, extra = divmod(n - int(share.sum()), len(open_))
        add = np.full(len(open_), per)
        add[:extra] += 1
        share[open_] = np.minimum(sizes[open_], share[open_] + add)
    rng = np.random.default_rng(seed)
    tasks = []
    for b in range(VALIDATION_BANDS):
        rows = np.flatnonzero(band == b)
        lo, hi = int(edges[b]) + 1, int(edges[b + 1])
        for r in rng.choice(rows, share[b], replace=False) if share[b] else ():
            s, g = free[si[r]], free[gi[r]]
            tasks.append(dict(task_name=f"validation_{len(tasks) + 1}",
                              init_ij=(int(s[0]), int(s[1])), goal_ij=(int(g[0]), int(g[1])),
                              init_xy=tuple(lay.cell_to_xy(s).tolist()),
                              goal_xy=tuple(lay.cell_to_xy(g).tolist()),
                              cells=int(cells[r]), band=f"{lo}-{hi} cells"))
    return tasks


def _cell_bfs(maze_map, source):
    """BFS steps over free cells (4-neighbour) from ``source``; -1 where unreachable. The source
    itself is seeded even if it is a wall, as OGBench's ``get_oracle_subgoal`` does."""
    h, w = maze_map.shape
    dist = np.full((h, w), -1, np.int64)
    dist[source] = 0
    queue = [source]
    for i, j in queue:  # the list grows while it is read: a FIFO queue
        for di, dj in ((-1, 0), (0, -1), (1, 0), (0, 1)):
            ni, nj = i + di, j + dj
            if 0 <= ni < h and 0 <= nj < w and maze_map[ni, nj] == 0 and dist[ni, nj] == -1:
                dist[ni, nj] = dist[i, j] + 1
                queue.append((ni, nj))
    return dist


@functools.lru_cache(maxsize=None)
def _cell_tables(env_name):
    """``(bfs, subgoal)``: ``bfs[gi, gj]`` is the BFS map from goal cell ``(gi, gj)`` and
    ``subgoal[i, j, gi, gj]`` the cell OGBench's oracle heads for from cell ``(i, j)``.

    ``get_oracle_subgoal`` runs a BFS over the cells on every step (0.27 ms in the giant maze,
    twice the cost of the physics); the table gives the same cell in a lookup.
    """
    m = _layout(env_name).maze_map
    h, w = m.shape
    bfs = np.empty((h, w, h, w), np.int64)
    sub = np.empty((h, w, h, w, 2), np.int64)
    ii, jj = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
    for gi in range(h):
        for gj in range(w):
            b = _cell_bfs(m, (gi, gj))
            bfs[gi, gj] = b
            best = b.copy()
            si, sj = ii.copy(), jj.copy()
            # the same scan as OGBench: neighbours in this order, a strictly smaller BFS value
            # than the best so far (starting from the cell's own value) wins
            for di, dj in ((-1, 0), (0, -1), (1, 0), (0, 1)):
                ni, nj = ii + di, jj + dj
                inside = (ni >= 0) & (ni < h) & (nj >= 0) & (nj < w)
                nic, njc = np.clip(ni, 0, h - 1), np.clip(nj, 0, w - 1)
                bn = b[nic, njc]
                better = inside & (m[nic, njc] == 0) & (bn < best)
                best = np.where(better, bn, best)
                si, sj = np.where(better, ni, si), np.where(better, nj, sj)
            sub[:, :, gi, gj, 0], sub[:, :, gi, gj, 1] = si, sj
    return _frozen(bfs), _frozen(sub)


def oracle_subgoal(env_name, xy, goal_xy):
    """Centre of the cell OGBench's BFS oracle heads for (``get_oracle_subgoal``, from a table).

    Parameters
    ----------
    env_name : str
        One of :data:`ENV_NAMES`.
    xy, goal_xy : float arrays of shape (n, 2) or (2,)
        Positions of the agent and of its goal, inside the maze.

    Returns
    -------
    subgoal_xy : float array of the broadcast shape
        The neighbouring cell one BFS step closer to the goal's cell, or the agent's own cell
        in the goal's cell (or where the goal cannot be reached).
    """
    lay = maze_layout(env_name)
    _, sub = _cell_tables(env_name)
    c, g = lay.xy_to_cell(xy), lay.xy_to_cell(goal_xy)
    h, w = lay.maze_map.shape
    for name, value, cells in (("xy", xy, c), ("goal_xy", goal_xy, g)):
        if np.any((cells < 0) | (cells >= (h, w))):
            raise ValueError(f"{name} must lie inside the maze's {h} x {w} cells; got "
                             f"{np.asarray(value).tolist()}")
    return lay.cell_to_xy(sub[c[..., 0], c[..., 1], g[..., 0], g[..., 1]])


# --------------------------------------------------------------------------------------------
# Dataset collection
# --------------------------------------------------------------------------------------------

def collect_dataset(env_name, dataset_type, n_episodes, episode_steps, noise=NOISE, seed=0,
                    progress=False, *, first_episode=0):
    """A PointMaze dataset of OGBench's noisy BFS oracle, by OGBench's protocol.

    The environment is made with ``terminate_at_goal=False`` and
    ``max_episode_steps=episode_steps``. At each step the oracle takes the unit vector towards
    the centre of the next cell on a BFS path to the goal's cell, ``d / (|d| + 1e-6)``, adds
    Gaussian noise of std ``noise`` to each coordinate and clips to ``[-1, 1]``.

    * ``"navigate"``: start in a random free cell, goal in a random vertex cell (a free cell that
      is not the middle of a straight hallway); whenever the goal is reached (the env's
      ``success``: within 1.0 of it after the step) a new vertex goal is drawn. OGBench uses
      1000 episodes of 1001 steps (giant: 500 of 2001) and ``noise=0.5``.
    * ``"stitch"``: start in a random free cell, goal a random cell exactly 4 cells away by BFS
      over cells (the start itself if there is none); the goal is kept. OGBench uses 5000
      episodes of 201 steps.

    The env adds uniform noise of up to 1.0 along each axis to the start and goal positions.
    In the teleport maze the env returns the observation from before a teleport, so, as in
    OGBench's datasets, the jump shows in the transition after the one that entered the pad.

    Seeding (:func:`tsdl_torch.collection.episode_seeds`): episode ``k`` (``first_episode <= k <
    first_episode + n_episodes``) draws everything from ``np.random.SeedSequence(seed,
    spawn_key=(k,))``: one child for the oracle's cells and noise, one that seeds numpy's global
    generator (the env draws its position noise and teleports from ``np.random``) and the env's
    own generators. An episode is thus a pure
    function of the arguments and its index: chunks made with ``first_episode`` and
    concatenated equal one call (a long collection can be resumed). The caller's global numpy
    state is restored on return.

    Parameters
    ----------
    env_name : str
        One of :data:`ENV_NAMES`.
    dataset_type : str
        ``"navigate"`` or ``"stitch"``.
    n_episodes : int
        Number of episodes, >= 1.
    episode_steps : int
        Steps per episode, >= 2 (every episode runs to the time limit).
    noise : float, default 0.5
        Std of the action noise, >= 0.
    seed : int, default 0
        Seed, >= 0.
    progress : bool, default False
        Show a progress bar over episodes.
    first_episode : int, default 0
        Index of the first episode (for chunks), >= 0.

    Returns
    -------
    Transitions
        ``n_episodes * episode_steps`` transitions. Observations are the 2-D ``xy`` position;
        actions are continuous rows of shape ``(n, 2)`` in ``[-1, 1]``; rewards are zero (the
        data is goal-conditioned and carries no reward); ``terminated`` is False everywhere and
        ``truncated`` is True on each episode's last transition (the time limit); ``episodes``
        holds the episode indices.
    """
    import gymnasium
    import ogbench  # noqa: F401  (registers the pointmaze-* ids)
    from tqdm.auto import tqdm

    _check_env_name(env_name)
    check_choice(dataset_type, "dataset_type", DATASET_TYPES)
    check_scalar(n_episodes, "n_episodes", numbers.Integral, low=1)
    check_scalar(episode_steps, "episode_steps", numbers.Integral, low=2)
    check_scalar(noise, "noise", numbers.Real, low=0)
    check_scalar(seed, "seed", numbers.Integral, low=0)
    check_scalar(first_episode, "first_episode", numbers.Integral, low=0)

    lay = maze_layout(env_name)
    bfs, sub = _cell_tables(env_name)
    free = [tuple(map(int, c)) for c in lay.free_cells]
    vertex = [tuple(map(int, c)) for c in lay.vertex_cells]
    unit, (ox, oy) = lay.maze_unit, lay.offset
    half = 0.5 * unit
    n = n_episodes * episode_steps
    obs, nxt, act = np.empty((n, 2)), np.empty((n, 2)), np.empty((n, 2))
    truncated = np.zeros(n, bool)
    episodes = np.repeat(np.arange(first_episode, first_episode + n_episodes), episode_steps)

    with global_numpy_state(), contextlib.closing(gymnasium.make(
            env_name, terminate_at_goal=False, max_episode_steps=episode_steps)) as env:
        u = env.unwrapped
        row = 0
        for k in tqdm(range(first_episode, first_episode + n_episodes), disable=not progress,
                      desc=f"collect {env_name} {dataset_type}", leave=False):
            rng, global_seed, env_seed, space_seed = episode_seeds(seed, k)
            np.random.seed(global_seed)
            u.action_space.seed(space_seed)
            init = free[rng.integers(len(free))]
            if dataset_type == "navigate":
                goal = vertex[rng.integers(len(vertex))]
            else:
                near = np.argwhere(bfs[init] == _STITCH_CELLS)
                goal = tuple(map(int, near[rng.integers(len(near))])) if len(near) else init
            ob, _ = env.reset(seed=env_seed,
                              options=dict(task_info=dict(init_ij=init, goal_ij=goal)))
            done = False
            while not done:
                x, y = u.get_xy()
                gx, gy = u.cur_goal_xy
                si, sj = sub[int((y + oy + half) // unit), int((x + ox + half) // unit),
                             int((gy + oy + half) // unit), int((gx + ox + half) // unit)]
                dx, dy = sj * unit - ox - x, si * unit - oy - y
                norm = math.hypot(dx, dy) + 1e-6
                a = np.clip(np.array([dx / norm, dy / norm]) + rng.normal(0.0, noise, 2), -1, 1)
                ob_next, _, term, trunc, info = env.step(a)
                if info["success"] and dataset_type == "navigate":
                    u.set_goal(vertex[rng.integers(len(vertex))])  # draws its noise from np.random
                obs[row], act[row], nxt[row], truncated[row] = ob, a, ob_next, trunc
                ob, done, row = ob_next, term or trunc, row + 1
            if row != (k - first_episode + 1) * episode_steps:
                raise RuntimeError(f"episode {k} of {env_name} ended after "
                                   f"{row - (k - first_episode) * episode_steps} steps, not "
                                   f"{episode_steps}")
    return Transitions(obs, act, np.zeros(n), nxt, np.zeros(n, bool), truncated,
                       episodes=episodes)


# --------------------------------------------------------------------------------------------
# Shortest steps: L-infinity shortest paths among the walls inflated by the clearance
# --------------------------------------------------------------------------------------------
#
# The free space of the body's centre is the plane minus every wall square inflated by the
# clearance. Inflating by a disc rounds the convex corners; the model inflates by the regular
# octagon circumscribed about the disc instead (its sides at 0, 45, 90 ... degrees), which
# makes each inflated wall the convex octagon |dx| <= a + r, |dy| <= a + r,
# |dx| + |dy| <= 2a + sqrt(2) r around the wall's centre (a: half the cell). The octagon lies
# at most 0.082 r (0.05) outside the disc, but in L-infinity that costs nothing: a path round
# the corner is y-dominant up to the 45-degree tangent point and x-dominant after it, on the
# arc and on the octagon alike, so both have the same length (king-move BFS on fine grids gives
# identical distances for the round and the octagonal model).
#
# Among polygonal obstacles a shortest path (in any norm, L-infinity included) is a polyline
# that bends only at obstacle vertices, so the distance is the direct L-infinity length where
# the segment is free, else the shortest route over the visibility graph of the octagons'
# vertices at convex wall corners: min over vertices c1 seen from x and c2 seen from y of
# |x - c1| + D(c1, c2) + |c2 - y|, with D the all-pairs vertex distances (once per maze).

@njit(cache=True)
def _hits_octagon(px, py, qx, qy, cx, cy, lim_a, lim_b):
    """Whether segment p-q meets the open octagon |d_x| < a, |d_y| < a, |d_x| + |d_y| < b
    around c (Cyrus-Beck clipping)."""
    dx, dy = px - cx, py - cy
    ex, ey = qx - px, qy - py
    tlo, thi = 0.0, 1.0
    for k in range(8):
        if k < 4:
            nx = (1.0, -1.0, 0.0, 0.0)[k]
            ny = (0.0, 0.0, 1.0, -1.0)[k]
            lim = lim_a
        else:
            nx = (1.0, 1.0, -1.0, -1.0)[k - 4]
            ny = (1.0, -1.0, 1.0, -1.0)[k - 4]
            lim = lim_b
        num = lim - (nx * dx + ny * dy)
        den = nx * ex + ny * ey
        if den == 0.0:
            if num <= 0.0:
                return False
        elif den > 0.0:
            thi = min(thi, num / den)
        else:
            tlo = max(tlo, num / den)
        if tlo >= thi:
            return False
    return True


@njit(cache=True)
def _blocked(px, py, qx, qy, wall, x0, y0, unit, r, lim_a, lim_b):
    """Whether segment p-q meets an inflated wall. ``wall`` is the padded map; cell (i, j)
    spans [x0 + j unit, x0 + (j + 1) unit] x [y0 + i unit, ...]. Only the walls whose inflated
    box meets the segment are tested, column by column from p's end."""
    h, w = wall.shape
    j0 = int(math.floor((px - x0) / unit))
    j1 = int(math.floor((qx - x0) / unit))
    step = 1 if j1 >= j0 else -1
    jlo = int(math.floor((min(px, qx) - r - x0) / unit))
    jhi = int(math.floor((max(px, qx) + r - x0) / unit))
    ja, jb = (jlo, jhi) if step == 1 else (jhi, jlo)
    ex = qx - px
    j = ja
    while True:
        if 0 <= j < w:
            left, right = x0 + j * unit - r, x0 + (j + 1) * unit + r
            if ex == 0.0:
                ylo, yhi = min(py, qy), max(py, qy)
            else:
                t1, t2 = (left - px) / ex, (right - px) / ex
                ta, tb = max(0.0, min(t1, t2)), min(1.0, max(t1, t2))
                ya, yb = py + ta * (qy - py), py + tb * (qy - py)
                ylo, yhi = min(ya, yb), max(ya, yb)
            ilo = max(0, int(math.floor((ylo - r - y0) / unit)))
            ihi = min(h - 1, int(math.floor((yhi + r - y0) / unit)))
            cx = x0 + (j + 0.5) * unit
            for i in range(ilo, ihi + 1):
                if wall[i, j] and _hits_octagon(px, py, qx, qy, cx, y0 + (i + 0.5) * unit,
                                                lim_a, lim_b):
                    return True
        if j == jb:
            return False
        j += step


@njit(cache=True)
def _penetration(px, py, wall, x0, y0, unit, lim_a, lim_b):
    """``(depth, nx, ny)``: how far p lies inside the deepest inflated wall near it and the unit
    normal that leads out of it (depth <= 0: outside every one)."""
    h, w = wall.shape
    ci = int(math.floor((py - y0) / unit))
    cj = int(math.floor((px - x0) / unit))
    best, bnx, bny = -np.inf, 0.0, 0.0
    s2 = math.sqrt(0.5)
    for i in range(max(0, ci - 1), min(h, ci + 2)):
        for j in range(max(0, cj - 1), min(w, cj + 2)):
            if not wall[i, j]:
                continue
            dx, dy = px - (x0 + (j + 0.5) * unit), py - (y0 + (i + 0.5) * unit)
            # the signed distance to the octagon's nearest side plane (negative inside)
            out, onx, ony = -np.inf, 0.0, 0.0
            for k in range(8):
                if k < 4:
                    nx = (1.0, -1.0, 0.0, 0.0)[k]
                    ny = (0.0, 0.0, 1.0, -1.0)[k]
                    s = nx * dx + ny * dy - lim_a
                else:
                    nx = (s2, s2, -s2, -s2)[k - 4]
                    ny = (s2, -s2, s2, -s2)[k - 4]
                    s = nx * dx + ny * dy - lim_b * s2
                if s > out:
                    out, onx, ony = s, nx, ny
            if -out > best:
                best, bnx, bny = -out, onx, ony
    return best, bnx, bny


@njit(cache=True)
def _snap(P, wall, x0, y0, unit, lim_a, lim_b, tol):
    """Move points that lie a little inside the inflated walls onto their edge. Returns the
    moved points and, per point, the total distance moved (inf where ``tol`` did not suffice)."""
    n = P.shape[0]
    out = P.copy()
    moved = np.zeros(n)
    for p in range(n):
        for _ in range(8):  # a concave corner takes two pushes, one per wall
            d, nx, ny = _penetration(out[p, 0], out[p, 1], wall, x0, y0, unit, lim_a, lim_b)
            if d <= 0.0:
                break
            out[p, 0] += (d + 1e-9) * nx
            out[p, 1] += (d + 1e-9) * ny
            moved[p] += d
            if moved[p] > tol:
                break
        d, _, _ = _penetration(out[p, 0], out[p, 1], wall, x0, y0, unit, lim_a, lim_b)
        if d > 0.0 or moved[p] > tol:
            moved[p] = np.inf
    return out, moved


@njit(parallel=True, cache=True)
def _seen(P, V, wall, x0, y0, unit, r, lim_a, lim_b):
    """L-infinity distance from every point of P to every vertex of V it sees (else inf)."""
    n, m = P.shape[0], V.shape[0]
    out = np.full((n, m), np.inf)
    for p in prange(n):
        for v in range(m):
            if not _blocked(P[p, 0], P[p, 1], V[v, 0], V[v, 1], wall, x0, y0, unit, r,
                            lim_a, lim_b):
                out[p, v] = max(abs(P[p, 0] - V[v, 0]), abs(P[p, 1] - V[v, 1]))
    return out


@njit(parallel=True, cache=True)
def _via(A, D):
    """min-plus product: out[p, c2] = min over c1 of A[p, c1] + D[c1, c2], over finite A."""
    n, m = A.shape
    out = np.full((n, m), np.inf)
    for p in prange(n):
        for c1 in range(m):
            a = A[p, c1]
            if a == np.inf:
                continue
            for c2 in range(m):
                s = a + D[c1, c2]
                if s < out[p, c2]:
                    out[p, c2] = s
    return out


@njit(parallel=True, cache=True)
def _pair_distances(S, Av, L, V, wall, x0, y0, unit, r, lim_a, lim_b, n_chunks):
    """out[s, l]: the direct L-infinity distance where S[s]-L[l] is free, else the best route
    min over vertices c seen from L[l] of Av[s, c] + |c - L[l]|. ``Av[s]`` is the distance from
    S[s] to every vertex (through the graph)."""
    ns, nl, m = S.shape[0], L.shape[0], V.shape[0]
    out = np.empty((ns, nl))
    n_chunks = max(1, min(nl, n_chunks))
    for c in prange(n_chunks):
        seen = np.empty(m, np.int64)
        dseen = np.empty(m)
        for l in range(c * nl // n_chunks, (c + 1) * nl // n_chunks):
            lx, ly = L[l, 0], L[l, 1]
            k = 0
            for v in range(m):
                if not _blocked(lx, ly, V[v, 0], V[v, 1], wall, x0, y0, unit, r, lim_a, lim_b):
                    seen[k] = v
                    dseen[k] = max(abs(lx - V[v, 0]), abs(ly - V[v, 1]))
                    k += 1
            for s in range(ns):
                best = np.inf
                for q in range(k):
                    t = Av[s, seen[q]] + dseen[q]
                    if t < best:
                        best = t
                direct = max(abs(S[s, 0] - lx), abs(S[s, 1] - ly))
                # a route over vertices is never shorter than the straight line, so the segment
                # needs testing only when the line would be shorter
                if direct < best and not _blocked(S[s, 0], S[s, 1], lx, ly, wall, x0, y0, unit,
                                                  r, lim_a, lim_b):
                    best = direct
                out[s, l] = best
    return out


class _Geometry:
    """The inflated walls of one maze, the visibility graph's vertices and their distances."""

    def __init__(self, env_name):
        lay = _layout(env_name)
        self.layout = lay
        self.unit = unit = lay.maze_unit
        self.r = r = CLEARANCE
        self.wall = np.pad(lay.maze_map.astype(np.uint8), 1, constant_values=1)  # outside: wall
        # left / bottom edge of padded cell (0, 0)
        self.x0 = -lay.offset[0] - 0.5 * unit - unit
        self.y0 = -lay.offset[1] - 0.5 * unit - unit
        a = 0.5 * unit
        self.lim = (a + r, 2 * a + math.sqrt(2.0) * r)  # the octagon's sides
        self.lim_shrunk = (self.lim[0] - _EPS, self.lim[1] - _EPS)
        # candidates: both octagon vertices at each corner of each real wall; those inside
        # another inflated wall (corners that are not convex) are dropped
        t = (math.sqrt(2.0) - 1.0) * r
        cand = []
        for i, j in np.argwhere(lay.maze_map == 1):
            cx, cy = lay.cell_to_xy((i, j))
            for sx in (-1.0, 1.0):
                for sy in (-1.0, 1.0):
                    cand.append((cx + sx * (a + r), cy + sy * (a + t)))
                    cand.append((cx + sx * (a + t), cy + sy * (a + r)))
        cand = np.array(cand)
        depth = np.array([_penetration(x, y, self.wall, self.x0, self.y0, unit, *self.lim)[0]
                          for x, y in cand])
        off_map = ((cand[:, 0] < self.x0 + unit) | (cand[:, 1] < self.y0 + unit)
                  | (cand[:, 0] > self.x0 + (self.wall.shape[1] - 1) * unit)
                  | (cand[:, 1] > self.y0 + (self.wall.shape[0] - 1) * unit))
        V = np.unique(cand[(depth < 1e-9) & ~off_map], axis=0)
        self.vertices = np.ascontiguousarray(V)
        G = self._seen(V)
        np.fill_diagonal(G, np.inf)
        G = np.minimum(G, G.T)  # visibility is symmetric; keep it so exactly
        from scipy.sparse.csgraph import csgraph_from_dense, shortest_path
        self.D = shortest_path(csgraph_from_dense(G, null_value=np.inf), method="D",
                               directed=False)

    def _seen(self, P):
        return _seen(P, self.vertices, self.wall, self.x0, self.y0, self.unit, self.r,
                     *self.lim_shrunk)

    def check(self, X, name):
        """``X`` as float64 (n, 2), points a little inside the clearance band moved onto it."""
        X = check_states(X, name, dim=2)
        lay = self.layout
        h, w = lay.maze_map.shape
        cells = lay.xy_to_cell(X)
        outside = (cells[:, 0] < 0) | (cells[:, 0] >= h) | (cells[:, 1] < 0) | (cells[:, 1] >= w)
        snapped, moved = _snap(np.where(outside[:, None], 0.0, X), self.wall, self.x0, self.y0,
                               self.unit, *self.lim, SNAP_TOLERANCE)
        bad = outside | ~np.isfinite(moved)
        if bad.any():
            row = int(np.argmax(bad))
            where = "outside the maze" if outside[row] else "inside a wall or too close to one"
            raise ValueError(
                f"{name} must hold positions the point can occupy in {lay.env_name} (at least "
                f"{self.r - SNAP_TOLERANCE:.2f} from every wall); row {row} is "
                f"{X[row].tolist()}, {where} ({int(bad.sum())} such rows)")
        return snapped

    def distances(self, X, Y):
        """L-infinity shortest path lengths, shape (len(X), len(Y))."""
        swap = len(X) > len(Y)  # the vertex routes are precomputed for the smaller side
        S, L = (Y, X) if swap else (X, Y)
        Av = _via(self._seen(S), self.D)
        out = _pair_distances(S, Av, L, self.vertices, self.wall, self.x0, self.y0, self.unit,
                              self.r, *self.lim_shrunk, 8 * get_num_threads())
        return out.T.copy() if swap else out


@functools.lru_cache(maxsize=None)
def _geometry(env_name):
    return _Geometry(env_name)


def shortest_steps(env_name, X, Y):
    """The fewest steps from every position in ``X`` to every position in ``Y``, walking.

    A step moves the point by at most :data:`STEP_SIZE` (0.2) along each axis, so the distance
    is the length of the shortest path in the L-infinity norm over 0.2, around the walls
    inflated by :data:`CLEARANCE` (see the notes above ``_hits_octagon``). The result is
    continuous (a length); the whole number of steps is ``ceil`` of it, exactly so in open
    space. With walls the physics can do slightly better: the soft contact at a convex corner
    pushes the body up to 0.03 further round it than a free step moves it, and an agent that
    picks each step by simulating 64 full-speed actions beat the value by up to 2 steps on
    OGBench's 400-step giant tasks (0.5 %). OGBench's oracle without noise takes 1.15-1.31 times
    the value. Against king-move BFS over fine grids with round corners it differs by at most
    0.21 steps at spacing 0.0125 (1500 pairs; the grid's own error: the worst pairs agree to
    0.03 steps at 0.005). It is symmetric. Cost on 2 cores, giant maze: 1000 x 1000 pairs in
    about 0.1-0.2 s, 5 x 100,000 in 1-2 s (one visibility test per position and vertex).

    Teleporters are ignored (the truth is walking only): the teleport maze's jumps are random,
    not paths. Positions that cannot reach each other (the teleport maze's walled-in cell) are
    ``inf``. Positions up to :data:`SNAP_TOLERANCE` inside the clearance band are moved onto
    its edge first.

    Parameters
    ----------
    env_name : str
        One of :data:`ENV_NAMES`.
    X, Y : float arrays of shape (n, 2) and (m, 2)
        ``xy`` positions, as in :func:`collect_dataset`'s observations.

    Returns
    -------
    steps : float array of shape (n, m)

    Raises
    ------
    ValueError
        If a position lies outside the maze, inside a wall or closer to one than the body can
        come (the message gives the row).

    Shape:
        X: (n, 2), Y: (m, 2) -> (n, m)
    """
    geo = _geometry(_check_env_name(env_name))
    X, Y = geo.check(X, "X"), geo.check(Y, "Y")
    return geo.distances(X, Y) / STEP_SIZE


#: OGBench's recipe of each published dataset: ``(n_episodes, episode_steps)`` by dataset type
#: (giant navigate: 500 episodes of 2001 steps), about 1M transitions each.
RECIPES = {"navigate": (1000, 1001), "stitch": (5000, 201)}
_GIANT_NAVIGATE = (500, 2001)

#: The recommended epsilon of each maze, in raw xy units, for the 1M-transition datasets of
#: either type, with :data:`N_NEIGHBORS` (the sweep against the truth that chose them,
#: ``bench/maze_epsilon.py``: docs/datasets.md).
#: Teleport's is smaller: one teleport exit is a walled-in cell that an episode never leaves
#: (367 of the 1,000 navigate episodes end there), so a quarter of the states crowd one cell,
#: where 0.01 gives about 1,000 neighbours each (out of memory at 1M states); 0.002 gives the
#: maze about the others' mean ball (9 neighbours).
EPSILON = {"pointmaze-medium-v0": 0.01, "pointmaze-large-v0": 0.01,
           "pointmaze-giant-v0": 0.01, "pointmaze-teleport-v0": 0.002}
#: The k-nearest neighbourhood added to the epsilon-ball (``TSDLGraph.build(n_neighbors=)``):
#: without it, states along the walls, where the oracle's data is thin, have no edges into them.
N_NEIGHBORS = 8


def graph_settings(env_name):
    """The recommended graph of a maze's datasets, as ``TSDLGraph.build``'s keywords:
    ``T.TSDLGraph.build(batch, **mazes.graph_settings(env_name))`` (Algorithm 1 with the
    maze's :data:`EPSILON` and the :data:`N_NEIGHBORS` rule; the build's own defaults stay the
    thesis's)."""
    return dict(epsilon=EPSILON[_check_env_name(env_name)], n_neighbors=N_NEIGHBORS)


def dataset_name(env_name, dataset_type):
    """OGBench's name of a dataset: ``pointmaze-medium-v0``, ``navigate`` ->
    ``pointmaze-medium-navigate-v0``."""
    _check_env_name(env_name)
    check_choice(dataset_type, "dataset_type", DATASET_TYPES)
    return env_name.replace("-v0", f"-{dataset_type}-v0")


def recipe(env_name, dataset_type):
    """``(n_episodes, episode_steps)`` of OGBench's published dataset."""
    if dataset_type == "navigate" and "giant" in _check_env_name(env_name):
        return _GIANT_NAVIGATE
    return RECIPES[check_choice(dataset_type, "dataset_type", DATASET_TYPES)]


@njit(parallel=True, cache=True)
def _crosses(X, Y, wall, x0, y0, unit, lim_a, lim_b):
    out = np.empty((X.shape[0], Y.shape[0]), np.bool_)
    for i in prange(X.shape[0]):
        for j in range(Y.shape[0]):
            out[i, j] = _blocked(X[i, 0], X[i, 1], Y[j, 0], Y[j, 1], wall, x0, y0, unit, 0.0,
                                 lim_a, lim_b)
    return out


def crosses_wall(env_name, X, Y):
    """Whether the straight segment from each position in ``X`` to each in ``Y`` passes
    through a wall cell (the bare walls, without the body's clearance): the pairs where L2
    cuts through a wall.

    Shape:
        X: (n, 2), Y: (m, 2) -> bool (n, m)
    """
    geo = _geometry(_check_env_name(env_name))
    X, Y = check_states(X, "X", dim=2), check_states(Y, "Y", dim=2)
    a = 0.5 * geo.unit
    return _crosses(X, Y, geo.wall, geo.x0, geo.y0, geo.unit, a - _EPS, 2 * a - _EPS)


def sample_free(env_name, n, rng):
    """``n`` positions drawn uniformly over the space the point can occupy (the free cells
    less the clearance band along the walls). ``rng``: a numpy Generator or a seed.

    Shape:
        -> (n, 2)
    """
    geo = _geometry(_check_env_name(env_name))
    check_scalar(n, "n", numbers.Integral, low=0)
    rng = np.random.default_rng(rng)
    lay = geo.layout
    out = np.empty((0, 2))
    while len(out) < n:  # uniform over the free cells, then reject the clearance band
        cells = lay.free_cells[rng.integers(len(lay.free_cells), size=2 * (n - len(out)) + 16)]
        xy = lay.cell_to_xy(cells) + rng.uniform(-0.5, 0.5, (len(cells), 2)) * lay.maze_unit
        depth = _depths(xy, geo)
        out = np.concatenate([out, xy[depth < 0]])
    return out[:n]


@njit(parallel=True, cache=True)
def _depths_kernel(P, wall, x0, y0, unit, lim_a, lim_b):
    out = np.empty(P.shape[0])
    for i in prange(P.shape[0]):
        out[i] = _penetration(P[i, 0], P[i, 1], wall, x0, y0, unit, lim_a, lim_b)[0]
    return out


def _depths(P, geo):
    return _depths_kernel(np.ascontiguousarray(P, np.float64), geo.wall, geo.x0, geo.y0,
                          geo.unit, *geo.lim)


def free_mask(env_name, X):
    """Whether each position is one the point can occupy (inside the maze, outside the walls
    and their clearance band).

    Shape:
        X: (n, 2) -> bool (n,)
    """
    geo = _geometry(_check_env_name(env_name))
    X = check_states(X, "X", dim=2)
    lay = geo.layout
    cells = lay.xy_to_cell(X)
    h, w = lay.maze_map.shape
    inside = (cells[:, 0] >= 0) & (cells[:, 0] < h) & (cells[:, 1] >= 0) & (cells[:, 1] < w)
    return inside & (_depths(np.where(inside[:, None], X, 0.0), geo) < 0)


def goal_check(env_name):
    """A ``goal_check`` for :class:`~tsdl_torch.GoalReacher`: raises ``ValueError`` for a goal
    the point cannot occupy (inside a wall, off the maze), saying what was given."""
    geo = _geometry(_check_env_name(env_name))

    def check(goals):
        geo.check(goals, "goal")
    return check
