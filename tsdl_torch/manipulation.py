"""OGBench's manipulation environments: datasets by OGBench's protocol, Lights Out's fewest
presses, and validation tasks.

Three parts:

* :func:`collect_dataset` and :func:`make_dataset`: a play or noisy dataset of OGBench's
  oracles, as ``data_gen_scripts/generate_manipspace.py`` and ``commands.sh`` collect it, with
  the seeding, chunks and workers of :mod:`tsdl_torch.collection`.
* :func:`fewest_presses` (and :func:`button_states`): the puzzles' ground truth, the fewest
  button presses between two configurations.
* :func:`task_infos` and :func:`validation_tasks`: OGBench's five evaluation tasks, and more
  tasks drawn like them, to choose settings on.

The environments (OGBench 1.2.2, ``ogbench.manipspace``): a UR5e arm with a gripper, 5-D
actions in ``[-1, 1]`` (relative effector position, yaw and gripper opening), one step 0.05 s.
Observations begin with the arm's 19 features (joint positions and velocities, effector
position, yaw as cos / sin, gripper opening and contact); then per cube its position, quaternion
and yaw (9); per puzzle button its state one-hot, position and velocity (4); scene holds a
cube, two buttons, a drawer and a window (40). ``ogbench`` and ``mujoco`` are imported only
inside the functions that need an environment.
"""
from __future__ import annotations

import contextlib
import copy
import functools
import itertools
import numbers

import numpy as np

from . import collection
from ._checks import check_choice, check_scalar, check_states
from .data import Transitions

__all__ = ["ENV_NAMES", "PUZZLE_ENV_NAMES", "DATASET_TYPES", "RECIPES", "NOISE",
           "NOISE_SMOOTHING", "MIN_NORM", "P_RANDOM_ACTION", "collect_dataset", "make_dataset",
           "dataset_name", "recipe", "EPSILON", "N_NEIGHBORS", "STANDARDIZE", "graph_settings",
           "cube_positions", "cube_travel", "object_xy", "button_states", "fewest_presses",
           "task_infos", "validation_tasks", "success"]

_FAMILY = {"cube-single-v0": "cube", "cube-double-v0": "cube", "cube-triple-v0": "cube",
           "cube-quadruple-v0": "cube", "scene-v0": "scene", "puzzle-3x3-v0": "puzzle",
           "puzzle-4x4-v0": "puzzle", "puzzle-4x5-v0": "puzzle", "puzzle-4x6-v0": "puzzle"}
ENV_NAMES = tuple(_FAMILY)
PUZZLE_ENV_NAMES = tuple(e for e in ENV_NAMES if _FAMILY[e] == "puzzle")
DATASET_TYPES = ("play", "noisy")

#: The action noise of OGBench's datasets (``--noise``): the plan oracles' correlated noise
#: (play), the largest per-episode Gaussian noise ``xi`` of the Markov oracles (noisy).
NOISE = 0.1
#: The plan oracles' noise smoothing (a Gaussian filter over time, in steps).
NOISE_SMOOTHING = 0.5
#: The Markov oracles' smallest relative move.
MIN_NORM = 0.4
#: The noisy datasets' probability of a uniformly random action, by family (``commands.sh``).
P_RANDOM_ACTION = {"cube": 0.1, "scene": 0.1, "puzzle": 0.2}
# The noisy oracles' noise per action dimension, in units of xi (position, yaw, gripper).
_NOISY_SCALE = np.array([1.0, 1.0, 1.0, 3.0, 10.0])
# The probability of stacking a cube at a new target, per episode: fixed, or uniform in a range.
_P_STACK = {"cube-single-v0": 0.0, "cube-double-v0": (0.0, 0.25), "cube-triple-v0": (0.05, 0.35),
            "cube-quadruple-v0": (0.1, 0.5)}
_EPISODES = {"cube-triple-v0": 3000, "cube-quadruple-v0": 5000, "puzzle-4x5-v0": 3000,
             "puzzle-4x6-v0": 5000}  # the others: 1000


def _check_env_name(env_name):
    return check_choice(env_name, "env_name", ENV_NAMES)


def dataset_name(env_name, dataset_type):
    """OGBench's name of a dataset: ``cube-single-v0``, ``play`` -> ``cube-single-play-v0``."""
    _check_env_name(env_name)
    check_choice(dataset_type, "dataset_type", DATASET_TYPES)
    return env_name.replace("-v0", f"-{dataset_type}-v0")


#: OGBench's recipe of each published dataset, ``(n_episodes, episode_steps)``: 1000 episodes of
#: 1001 steps (triple and 4x5: 3000, quadruple and 4x6: 5000), play and noisy alike.
RECIPES = {dataset_name(e, t): (_EPISODES.get(e, 1000), 1001) for e in ENV_NAMES
           for t in DATASET_TYPES}


def recipe(env_name, dataset_type):
    """``(n_episodes, episode_steps)`` of OGBench's published dataset."""
    return RECIPES[dataset_name(env_name, dataset_type)]


# --------------------------------------------------------------------------------------------
# Dataset collection
# --------------------------------------------------------------------------------------------

def _oracles(env, family, markov, noise):
    """The oracles of ``generate_manipspace.py``, by the task they serve."""
    if markov:
        from ogbench.manipspace.oracles.markov.button_markov import ButtonMarkovOracle
        from ogbench.manipspace.oracles.markov.cube_markov import CubeMarkovOracle
        from ogbench.manipspace.oracles.markov.drawer_markov import DrawerMarkovOracle
        from ogbench.manipspace.oracles.markov.window_markov import WindowMarkovOracle
        kw = dict(env=env, min_norm=MIN_NORM)
        if family == "cube":
            return {"cube": CubeMarkovOracle(**kw)}
        if family == "scene":
            # max_step=100 as OGBench passes it (its CubeMarkovOracle.reset sets 200 again)
            return {"cube": CubeMarkovOracle(max_step=100, **kw),
                    "button": ButtonMarkovOracle(**kw), "drawer": DrawerMarkovOracle(**kw),
                    "window": WindowMarkovOracle(**kw)}
        return {"button": ButtonMarkovOracle(gripper_always_closed=True, **kw)}
    from ogbench.manipspace.oracles.plan.button_plan import ButtonPlanOracle
    from ogbench.manipspace.oracles.plan.cube_plan import CubePlanOracle
    from ogbench.manipspace.oracles.plan.drawer_plan import DrawerPlanOracle
    from ogbench.manipspace.oracles.plan.window_plan import WindowPlanOracle
    kw = dict(env=env, noise=noise, noise_smoothing=NOISE_SMOOTHING)
    if family == "cube":
        return {"cube": CubePlanOracle(**kw)}
    if family == "scene":
        return {"cube": CubePlanOracle(**kw), "button": ButtonPlanOracle(**kw),
                "drawer": DrawerPlanOracle(**kw), "window": WindowPlanOracle(**kw)}
    return {"button": ButtonPlanOracle(gripper_always_closed=True, **kw)}


def _p_stack(env_name, uniform):
    """An episode's stacking probability, drawn by ``uniform(low, high)`` where it is drawn
    (scene and puzzle: 0.5, unused by puzzle)."""
    p = _P_STACK.get(env_name, 0.5)
    return uniform(*p) if isinstance(p, tuple) else p


def _healthy(qpos):
    """Scene's check of an episode (``generate_manipspace.py``): the cube never too far right,
    nor too far left outside the drawer (else a goal image could hide it)."""
    xyz = qpos[:, 14:17]
    return not ((xyz[:, 1] >= 0.29).any()
                or ((xyz[:, 1] <= -0.3) & ((xyz[:, 2] < 0.06) | (xyz[:, 2] > 0.08))).any())


_MAX_ATTEMPTS = 100  # scene retries about 1 episode in 100 (OGBench's data); more is a bug


def collect_dataset(env_name, dataset_type="play", n_episodes=None, episode_steps=None,
                    noise=NOISE, seed=0, progress=False, *, first_episode=0, workers=1,
                    backend="process"):
    """A manipulation dataset of OGBench's oracles, by OGBench's protocol.

    As ``generate_manipspace.py`` does: the environment is made with
    ``terminate_at_goal=False``, ``mode='data_collection'`` and
    ``max_episode_steps=episode_steps``; each episode resets it (random arm pose, objects and
    target), and whenever the oracle is done a new target is set with
    ``env.unwrapped.set_new_target(p_stack=...)`` (the stacking probability per episode: single
    0, double ``U(0, 0.25)``, triple ``U(0.05, 0.35)``, quadruple ``U(0.1, 0.5)``, else 0.5).

    * ``"play"``: the plan oracles, which follow a plan through keyframes with temporally
      correlated noise (``noise``, smoothing :data:`NOISE_SMOOTHING`).
    * ``"noisy"``: the Markov oracles (``min_norm`` :data:`MIN_NORM`; scene's cube oracle made
      with ``max_step=100``) with Gaussian noise of std ``[xi, xi, xi, 3 xi, 10 xi]`` per action
      dimension, ``xi ~ U(0, noise)`` per episode, and a uniformly random action with
      probability :data:`P_RANDOM_ACTION` (0.1 cube and scene, 0.2 puzzle).

    Puzzle's oracles keep the gripper closed. Actions are clipped to ``[-1, 1]``. In scene an
    episode whose cube goes too far right, or too far left outside the drawer, is made again
    (OGBench's health check), with seeds of its own.

    Seeding (:func:`tsdl_torch.collection.episode_seeds`): episode ``k`` draws everything from
    ``np.random.SeedSequence(seed, spawn_key=(k,))`` (a retry from ``(k, 1 + attempt)``): it
    seeds the environment's generator, numpy's global generator (which OGBench's oracles and
    its script draw from: stacking probability, ``xi``, the noise, whether to act at random)
    and the generator of the random actions (OGBench draws them from an action space that is
    never seeded). An episode is a pure function of the arguments and its index: chunks made
    with ``first_episode``, on any number of workers, equal one call. The caller's global numpy
    state is restored on return.

    Rows: each episode gives ``episode_steps`` transitions ``(s_t, a_t, s_{t+1})``, as the maze
    collector does; :meth:`~tsdl_torch.Transitions.to_ogbench` writes the final next state as
    the episode's terminal row, so a file holds ``episode_steps + 1`` rows per episode. OGBench's
    own files hold ``episode_steps`` rows per episode (the last action is stored but its next
    state is not), which give ``episode_steps - 1`` transitions: its 1001-step recipe is 1000
    transitions an episode, ours 1001.

    Parameters
    ----------
    env_name : str
        One of :data:`ENV_NAMES`.
    dataset_type : str, default "play"
        ``"play"`` or ``"noisy"``.
    n_episodes, episode_steps : int, optional
        Number of episodes (>= 1) and steps per episode (>= 2, every episode runs to the time
        limit); default: OGBench's recipe (:data:`RECIPES`: 1000 x 1001 for cube-single,
        cube-double, scene, puzzle-3x3 and puzzle-4x4).
    noise : float, default 0.1
        The plan oracles' noise (play) or the largest ``xi`` (noisy), >= 0.
    seed : int, default 0
        Seed, >= 0.
    progress : bool, default False
        Show a progress bar over episodes (over chunks with several workers).
    first_episode : int, default 0
        Index of the first episode (for chunks), >= 0.
    workers : int, default 1
        Make the episodes in that many chunks at once, on spawned processes or on Ray
        (:func:`tsdl_torch.collection.collect_chunks`); the data does not change.
    backend : str, default "process"
        ``"process"`` or ``"ray"`` (the ``[ray]`` extra).

    Returns
    -------
    Transitions
        ``n_episodes * episode_steps`` transitions. Observations are the environment's state
        vectors (cube-single 28, cube-double 37, scene 40, puzzle-3x3 55, puzzle-4x4 83
        features); actions are continuous rows of shape ``(n, 5)`` in ``[-1, 1]``; rewards are
        zero; ``terminated`` is False and ``truncated`` True on each episode's last transition;
        ``episodes`` holds the episode indices. ``infos`` / ``next_infos`` hold OGBench's
        ``qpos`` and ``qvel`` (float64) and, for scene and puzzle, ``button_states`` (int64) of
        ``s_t`` / ``s_{t+1}``, which ``to_ogbench`` writes as the file's keys of those names.

    Measured on the 2-core machine beside another job (one core each): see docs/manipulation.md.
    """
    _check_env_name(env_name)
    check_choice(dataset_type, "dataset_type", DATASET_TYPES)
    n_default, steps_default = recipe(env_name, dataset_type)
    n_episodes = n_default if n_episodes is None else n_episodes
    episode_steps = steps_default if episode_steps is None else episode_steps
    check_scalar(n_episodes, "n_episodes", numbers.Integral, low=1)
    check_scalar(episode_steps, "episode_steps", numbers.Integral, low=2)
    check_scalar(noise, "noise", numbers.Real, low=0)
    check_scalar(seed, "seed", numbers.Integral, low=0)
    check_scalar(first_episode, "first_episode", numbers.Integral, low=0)
    check_scalar(workers, "workers", numbers.Integral, low=1)
    check_choice(backend, "backend", collection.BACKENDS)
    if workers > 1 or backend != "process":
        kwargs = dict(env_name=env_name, dataset_type=dataset_type, episode_steps=episode_steps,
                      noise=noise, seed=seed)
        return collection.collect_episodes(collect_dataset, kwargs, n_episodes, first_episode,
                                           workers, backend, progress=progress)
    return _collect(env_name, dataset_type, n_episodes, episode_steps, noise, seed, progress,
                    first_episode)


def _collect(env_name, dataset_type, n_episodes, episode_steps, noise, seed, progress,
             first_episode):
    import gymnasium
    import ogbench  # noqa: F401  (registers the manipulation ids)
    from tqdm.auto import tqdm

    family = _FAMILY[env_name]
    markov = dataset_type == "noisy"
    p_random = P_RANDOM_ACTION[family] if markov else 0.0
    n = n_episodes * episode_steps
    cols = None  # allocated at the first reset, when the sizes are known
    truncated = np.zeros(n, bool)
    episodes = np.repeat(np.arange(first_episode, first_episode + n_episodes), episode_steps)
    with collection.global_numpy_state(), contextlib.closing(gymnasium.make(
            env_name, terminate_at_goal=False, mode="data_collection",
            max_episode_steps=episode_steps)) as env:
        u = env.unwrapped
        has_buttons = hasattr(u, "_cur_button_states")  # as OGBench decides to keep them
        agents = _oracles(env, family, markov, noise)
        for k in tqdm(range(first_episode, first_episode + n_episodes), disable=not progress,
                      desc=f"collect {env_name} {dataset_type}", leave=False):
            base = (k - first_episode) * episode_steps
            for attempt in itertools.count():
                if attempt == _MAX_ATTEMPTS:
                    raise RuntimeError(f"episode {k} of {env_name} failed scene's health check "
                                       f"{_MAX_ATTEMPTS} times")
                rng, global_seed, env_seed, _ = collection.episode_seeds(seed, k, attempt)
                np.random.seed(global_seed)
                ob, info = env.reset(seed=env_seed)
                if cols is None:
                    cols = _columns(n, ob, info, has_buttons)
                p_stack = _p_stack(env_name, np.random.uniform)  # as OGBench's script draws
                if markov:
                    xi = np.random.uniform(0, noise)
                agent = agents[info["privileged/target_task"]]
                agent.reset(ob, info)
                for row in range(base, base + episode_steps):
                    if np.random.rand() < p_random:
                        # OGBench's env.action_space.sample(): uniform, float32
                        action = rng.uniform(-1.0, 1.0, 5).astype(np.float32)
                    else:
                        action = np.array(agent.select_action(ob, info))
                        if markov:
                            action = action + np.random.normal(0, xi * _NOISY_SCALE,
                                                               action.shape)
                    action = np.clip(action, -1, 1)
                    next_ob, _, term, trunc, info = env.step(action)
                    if agent.done:
                        agent_ob, agent_info = u.set_new_target(p_stack=p_stack)
                        agent = agents[agent_info["privileged/target_task"]]
                        agent.reset(agent_ob, agent_info)
                    cols["observations"][row], cols["actions"][row] = ob, action
                    cols["next_observations"][row] = next_ob
                    for key in cols["infos"]:
                        cols["infos"][key][row] = info[f"prev_{key}"]
                        cols["next_infos"][key][row] = info[key]
                    truncated[row] = trunc
                    ob = next_ob
                    if (term or trunc) != (row == base + episode_steps - 1):
                        raise RuntimeError(f"episode {k} of {env_name} ended after "
                                           f"{row - base + 1} steps, not {episode_steps}")
                if family != "scene" or _healthy(cols["infos"]["qpos"][base:row + 1]):
                    break
    return Transitions(cols["observations"], cols["actions"], np.zeros(n),
                       cols["next_observations"], np.zeros(n, bool), truncated,
                       episodes=episodes, infos=cols["infos"], next_infos=cols["next_infos"])


def _columns(n, ob, info, has_buttons):
    """Empty arrays of ``n`` rows for the observations, actions and OGBench's extra keys."""
    keys = {"qpos": np.float64, "qvel": np.float64}
    if has_buttons:
        keys["button_states"] = np.int64
    return dict(observations=np.empty((n, len(ob))), actions=np.empty((n, 5)),
                next_observations=np.empty((n, len(ob))),
                **{which: {k: np.empty((n, len(info[k])), dt) for k, dt in keys.items()}
                   for which in ("infos", "next_infos")})


def make_dataset(env_name, dataset_type="play", n_episodes=None, episode_steps=None,
                 noise=NOISE, seed=0, *, data_dir=None, chunk_episodes=50, workers=1,
                 backend="process", progress=False):
    """The dataset of :func:`collect_dataset` as OGBench's files, made in resumable chunks.

    ``<data_dir>/<stem>.npz`` and ``<stem>-val.npz`` (``max(1, n_episodes // 10)`` validation
    episodes, made after the training episodes), from chunk files of ``chunk_episodes``
    episodes under ``<data_dir>/<stem>/`` (:func:`tsdl_torch.collection.make_dataset`): a killed
    collection resumes from its chunks, and existing files are returned as they are. The stem
    is OGBench's name (``cube-single-play-v0``) for its recipe at seed 0, with
    ``-<n>x<steps>``, ``-noise<x>`` and ``-seed<s>`` where those differ
    (:func:`tsdl_torch.collection.dataset_stem`). ``data_dir`` defaults to ``$TSDL_DATA_DIR``,
    else ``./data``; ``workers`` and ``backend`` as for :func:`collect_dataset`.

    Returns
    -------
    train, val : Path
    """
    name = dataset_name(env_name, dataset_type)
    size = recipe(env_name, dataset_type)
    n_episodes = size[0] if n_episodes is None else n_episodes
    episode_steps = size[1] if episode_steps is None else episode_steps
    # the collector checks the rest before a file is written; these decide the file names
    check_scalar(n_episodes, "n_episodes", numbers.Integral, low=1)
    check_scalar(episode_steps, "episode_steps", numbers.Integral, low=2)
    check_scalar(noise, "noise", numbers.Real, low=0)
    check_scalar(seed, "seed", numbers.Integral, low=0)
    stem = collection.dataset_stem(name, seed, (n_episodes, episode_steps), size, noise, NOISE)
    kwargs = dict(env_name=env_name, dataset_type=dataset_type, episode_steps=episode_steps,
                  noise=noise, seed=seed)
    return collection.make_dataset(collect_dataset, kwargs, n_episodes,
                                   collection.data_dir(data_dir), stem, chunk_episodes, workers,
                                   backend, progress)


# --------------------------------------------------------------------------------------------
# The graph, and the cubes' travel
# --------------------------------------------------------------------------------------------

#: The recommended graph of each environment's datasets (play and noisy), by environment id,
#: with :data:`N_NEIGHBORS` and :data:`STANDARDIZE` (``bench/manipulation_epsilon.py`` sweeps
#: them against the truths; docs/manipulation.md, "Graph settings"). Epsilon is in the graph's
#: units. The puzzles: each feature over its mean change per transition ("transitions"), an
#: epsilon-ball of 50 (about 8 median transitions) and no k-nearest rule: a button that rarely
#: changes then weighs so much that a ball never joins two button configurations, and only the
#: data's presses change them (100k puzzle-3x3: Spearman against the fewest presses 0.74 against
#: -0.005 with the standardised k-nearest graph). The cubes: standardised, a ball of 0.5 with the
#: 8 nearest (in transition units the cubes' rarely turning orientation splits the graph:
#: Spearman 0.06-0.13, up to 29 % of pairs unreachable). Scene: the cubes' (not swept).
EPSILON = {env: 50.0 if env in PUZZLE_ENV_NAMES else 0.5 for env in ENV_NAMES}
#: The k-nearest rule added to the epsilon-ball (0: none): in 28-40 standardised dimensions a
#: ball of radius 0.5 holds about one other state, so the k nearest give the graph its edges.
N_NEIGHBORS = {env: 0 if env in PUZZLE_ENV_NAMES else 8 for env in ENV_NAMES}
#: The graph's feature units (``TSDLGraph.build``'s ``standardize``).
STANDARDIZE = {env: "transitions" if env in PUZZLE_ENV_NAMES else True for env in ENV_NAMES}


def graph_settings(env_name):
    """The recommended graph of an environment's datasets, as ``TSDLGraph.build``'s keywords:
    ``T.TSDLGraph.build(batch, **manipulation.graph_settings(env_name))``."""
    env = _check_env_name(env_name)
    return dict(epsilon=EPSILON[env], n_neighbors=N_NEIGHBORS[env] or None,
                standardize=STANDARDIZE[env])


_ARM_FEATURES = 19  # the observation's arm part, before the objects'
# the observation holds positions as (xyz - _CENTER) * _XYZ_SCALE (CubeEnv.compute_observation)
_CENTER, _XYZ_SCALE = np.array([0.425, 0.0, 0.0]), 10.0
_EFFECTOR = slice(12, 15)  # the effector's position among the arm's features
_CUBE_FEATURES = 9  # position, quaternion, yaw as cos / sin


def _n_cubes(env_name):
    return {"cube-single-v0": 1, "cube-double-v0": 2, "cube-triple-v0": 3,
            "cube-quadruple-v0": 4}[check_choice(env_name, "env_name", tuple(
                e for e in ENV_NAMES if _FAMILY[e] == "cube"))]


def cube_positions(env_name, X):
    """Each cube's position (metres) in cube observations: ``(n, n_cubes, 3)``."""
    k = _n_cubes(env_name)
    X = check_states(X, "X", dim=_ARM_FEATURES + _CUBE_FEATURES * k)
    cols = _ARM_FEATURES + _CUBE_FEATURES * np.arange(k)[:, None] + np.arange(3)
    return X[:, cols] / _XYZ_SCALE + _CENTER


def cube_travel(env_name, X, Y):
    """The sum over cubes of the distance (metres) each must travel from its place in a row of
    ``X`` to its place in a row of ``Y``: a lower bound on the steps between them, at the
    arm's top speed of 5 cm a step (``action_range``), ignoring the arm's own travel.

    Shape:
        X: (n, d), Y: (m, d) -> (n, m)
    """
    P, Q = cube_positions(env_name, X), cube_positions(env_name, Y)
    return np.sqrt(((P[:, None] - Q[None]) ** 2).sum(-1)).sum(-1)


def object_xy(env_name):
    """A function from observations ``(n, d)`` to the tracks a picture draws, each ``(n, 2)``
    xy in metres: every cube's (cube sets), else the effector's (puzzle, scene)."""
    _check_env_name(env_name)
    if _FAMILY[env_name] == "cube":
        return lambda X: list(np.moveaxis(cube_positions(env_name, X)[:, :, :2], 1, 0))
    return lambda X: (np.asarray(X)[:, _EFFECTOR] / _XYZ_SCALE + _CENTER)[:, :2]


# scene's observation after the arm's features: the cube (9), two buttons (state one-hot,
# position, velocity: 4 each), the drawer's slide x 18 and velocity, the window's x 15 and
# velocity (SceneEnv.compute_observation)
_SCENE_CUBE, _SCENE_BUTTONS = slice(19, 22), 28
_SCENE_SLIDES = {36: 18.0, 38: 15.0}  # column: scale (drawer, window)


def success(env_name, X, goal):
    """The environment's success test of each row of ``X`` against one goal observation, as
    ``CubeEnv``, ``PuzzleEnv`` and ``SceneEnv`` score ``info["success"]``: every cube within
    4 cm of its place in the goal (the cube sets); every button as in the goal (the puzzles);
    in scene the cube within 4 cm, both buttons as in the goal, and the drawer and the window
    within 4 cm of their slides' places (read back from the observation's scaled joints).

    Shape:
        X: (n, d), goal: (d,) -> (n,) bool

    Raises ``ValueError`` for unknown environments.
    """
    env = _check_env_name(env_name)
    goal = check_states(np.asarray(goal, np.float64).reshape(1, -1), "goal")
    if _FAMILY[env] == "puzzle":
        return (button_states(env, X) == button_states(env, goal)).all(axis=1)
    if _FAMILY[env] == "cube":
        P, Q = cube_positions(env, X), cube_positions(env, goal)
        return (np.linalg.norm(P - Q, axis=-1) <= _CUBE).all(axis=1)
    X = check_states(X, "X", dim=40)
    goal = check_states(goal, "goal", dim=40)
    ok = np.linalg.norm(X[:, _SCENE_CUBE] - goal[:, _SCENE_CUBE], axis=1) / _XYZ_SCALE <= _CUBE
    for b in (_SCENE_BUTTONS, _SCENE_BUTTONS + 4):  # the state one-hot's larger entry
        ok &= (X[:, b + 1] > X[:, b]) == (goal[:, b + 1] > goal[:, b])
    for col, scale in _SCENE_SLIDES.items():
        ok &= np.abs(X[:, col] - goal[:, col]) / scale <= _CUBE
    return ok


# --------------------------------------------------------------------------------------------
# Lights Out: the fewest presses
# --------------------------------------------------------------------------------------------

def _grid(env_name):
    check_choice(env_name, "env_name", PUZZLE_ENV_NAMES)
    rows, cols = env_name.split("-")[1].split("x")
    return int(rows), int(cols)


def button_states(env_name, X):
    """The button configuration in puzzle observations.

    Button ``i`` (row ``i // cols``, column ``i % cols``) fills features ``19 + 4 i`` to
    ``19 + 4 i + 3`` of the observation: its state one-hot, then its position and velocity.

    Parameters
    ----------
    env_name : str
        One of :data:`PUZZLE_ENV_NAMES`.
    X : float array of shape (n, 19 + 4 * n_buttons)
        Full observations, as the environment gives them (not standardised).

    Returns
    -------
    states : int array of shape (n, n_buttons)
        0 or 1 per button.

    Raises
    ------
    ValueError
        If a row's one-hot features are not exactly one 1 and one 0 (the message gives it).
    """
    rows, cols = _grid(env_name)
    nb = rows * cols
    X = check_states(X, "X", dim=_ARM_FEATURES + 4 * nb)
    onehot = X[:, _ARM_FEATURES:].reshape(len(X), nb, 4)[:, :, :2]
    bad = ~(((onehot == 0) | (onehot == 1)).all(axis=2) & (onehot.sum(axis=2) == 1)).all(axis=1)
    if bad.any():
        row = int(np.argmax(bad))
        raise ValueError(f"X must hold {env_name}'s raw observations, each button's state "
                         f"one-hot at features 19 + 4 i and 20 + 4 i; row {row} has "
                         f"{onehot[row].tolist()} ({int(bad.sum())} such rows)")
    return onehot[:, :, 1].astype(np.int64)


def _press_codes(rows, cols):
    """Each button's press as a bit mask of the buttons it toggles: itself and its four
    neighbours in the grid (``PuzzleEnv.post_step``)."""
    codes = []
    for r in range(rows):
        for c in range(cols):
            code = 0
            for dr, dc in ((0, 0), (1, 0), (-1, 0), (0, 1), (0, -1)):
                if 0 <= r + dr < rows and 0 <= c + dc < cols:
                    code |= 1 << ((r + dr) * cols + c + dc)
            codes.append(code)
    return codes


@functools.lru_cache(maxsize=None)
def _presses(rows, cols):
    """The fewest presses that toggle each of the ``2^n`` difference patterns (inf where none
    does): the smallest set of presses over all ``2^n`` sets of presses, enumerated once (two
    presses of a button cancel, and presses commute, so a set is a solution)."""
    patterns = np.zeros(1, np.uint32)
    weights = np.zeros(1, np.uint8)
    for code in _press_codes(rows, cols):
        patterns = np.concatenate([patterns, patterns ^ np.uint32(code)])
        weights = np.concatenate([weights, weights + 1])
    table = np.full(1 << (rows * cols), np.inf)
    np.minimum.at(table, patterns, weights.astype(np.float64))
    table.flags.writeable = False  # cached: shared by every caller
    return table


def fewest_presses(env_name, X, Y):
    """The fewest button presses that turn the configuration of each row of ``X`` into that of
    each row of ``Y``: the puzzles' ground truth (Lights Out).

    A press toggles the button and its four neighbours in the grid (row-major buttons, as
    ``PuzzleEnv`` numbers them). Presses commute and two presses of one button cancel, so the
    answer is the fewest buttons whose toggles add up, over GF(2), to the difference of the two
    configurations. On 3x3 the press matrix is invertible: one solution. On 4x4 its null space
    has 16 members: the smallest of those solutions, and only 1 in 16 differences has any
    (the others are ``inf``). A table over every difference pattern, made once per grid by
    enumerating all sets of presses (4x4: 65,536), answers each pair by one lookup. The arm's
    state and the buttons' motion are ignored.

    Parameters
    ----------
    env_name : str
        One of :data:`PUZZLE_ENV_NAMES`.
    X, Y : float arrays of shape (n, d) and (m, d)
        Full observations (``d`` = 19 + 4 * buttons: 55 on 3x3, 83 on 4x4).

    Returns
    -------
    presses : float array of shape (n, m)
        Whole numbers, or ``inf``.

    Shape:
        X: (n, d), Y: (m, d) -> (n, m)
    """
    return _fewest(env_name, button_states(env_name, X), button_states(env_name, Y))


def _fewest(env_name, A, B):
    """:func:`fewest_presses` between button configurations ``A`` (n, buttons) and ``B`` (m,
    buttons), 0/1 arrays: one lookup a pair in the table of difference patterns."""
    rows, cols = _grid(env_name)
    weights = 1 << np.arange(rows * cols, dtype=np.int64)
    ca, cb = np.atleast_2d(A) @ weights, np.atleast_2d(B) @ weights
    return _presses(rows, cols)[ca[:, None] ^ cb[None, :]]


# --------------------------------------------------------------------------------------------
# Tasks
# --------------------------------------------------------------------------------------------

@functools.lru_cache(maxsize=None)
def _env_facts(env_name):
    """What one environment instance (evaluation mode) tells about its tasks."""
    import gymnasium
    import ogbench  # noqa: F401

    env = gymnasium.make(env_name)
    try:
        u = env.unwrapped
        return dict(tasks=copy.deepcopy(u.task_infos),
                    object_bounds=np.array(u._object_sampling_bounds, float),
                    target_bounds=np.array(u._target_sampling_bounds, float),
                    n_cubes=getattr(u, "_num_cubes", 0))
    finally:
        env.close()


def task_infos(env_name):
    """OGBench's five evaluation tasks of an environment (copies of ``env.unwrapped.task_infos``:
    task ``k`` is ``task_id=k + 1``)."""
    return copy.deepcopy(_env_facts(_check_env_name(env_name))["tasks"])


_CUBE = 0.04  # a cube's side, the height of a stack's step and the env's success radius
_GAP = 0.06  # cubes side by side at least this far apart: no overlap at any yaw (0.04 * 2^0.5)
_DRAWER_XYZ = (0.33, -0.356, 0.065986)  # a cube in the closed drawer (scene's tasks 4 and 5)
_P_PUT_IN_DRAWER = 0.3  # scene's set_new_target puts the cube in the drawer this often
_DRAWER_POS, _WINDOW_POS = (0.0, -0.16), (0.0, 0.2)  # closed, open


def _cubes(rng, n, bounds, p_stack):
    """``n`` cube positions on the table in ``bounds``, ``_GAP`` apart, each stacked on a top cube
    with probability ``p_stack`` (``set_new_target``'s rule), in random order."""
    xyz = np.zeros((n, 3))
    tops = []
    for i in range(n):
        if tops and rng.uniform() < p_stack:
            below = tops.pop(rng.integers(len(tops)))
            xyz[i] = xyz[below] + (0.0, 0.0, _CUBE)
        else:
            while True:  # the bounds hold far more than four cubes: this ends quickly
                xy = rng.uniform(bounds[0], bounds[1])
                if all(np.linalg.norm(xy - xyz[j, :2]) >= _GAP for j in range(i)
                       if xyz[j, 2] == 0.02):
                    break
            xyz[i] = (*xy, 0.02)
        tops.append(i)
    return xyz[rng.permutation(n)]


def _draw_task(env_name, facts, rng):
    family = _FAMILY[env_name]
    if family == "puzzle":
        rows, cols = _grid(env_name)
        nb = rows * cols
        init = rng.integers(0, 2, nb)
        presses = [c for c, on in zip(_press_codes(rows, cols), rng.integers(0, 2, nb)) if on]
        toggled = functools.reduce(lambda a, b: a ^ b, presses, 0)
        goal = init ^ ((toggled >> np.arange(nb)) & 1)  # reachable: the env's puzzle is solvable
        return dict(init_button_states=init, goal_button_states=goal)
    if family == "cube":
        p = _p_stack(env_name, rng.uniform)
        return dict(init_xyzs=_cubes(rng, facts["n_cubes"], facts["object_bounds"], p),
                    goal_xyzs=_cubes(rng, facts["n_cubes"], facts["target_bounds"], p))
    init = dict(block_xyzs=_cubes(rng, 1, facts["object_bounds"], 0.0),
                button_states=rng.integers(0, 2, 2), drawer_pos=_DRAWER_POS[rng.integers(2)],
                window_pos=_WINDOW_POS[rng.integers(2)])
    in_drawer = rng.uniform() < _P_PUT_IN_DRAWER
    goal = dict(block_xyzs=(np.array([_DRAWER_XYZ]) if in_drawer else
                            _cubes(rng, 1, facts["target_bounds"], 0.0)),
                button_states=rng.integers(0, 2, 2),
                drawer_pos=0.0 if in_drawer else _DRAWER_POS[rng.integers(2)],
                window_pos=_WINDOW_POS[rng.integers(2)])
    return dict(init=init, goal=goal)


def _near(pairs):
    """Whether, in one order of the cubes (the env permutes a task's cubes), every cube of each
    ``(a, b)`` pair of position arrays is within the success radius."""
    return any(all(np.all(np.linalg.norm(a[list(p)] - b, axis=1) <= _CUBE) for a, b in pairs)
               for p in itertools.permutations(range(len(pairs[0][0]))))


def _scene_match(a, b):
    """Whether scene configuration ``a`` passes the success test of goal ``b``."""
    return (_near([(a["block_xyzs"], b["block_xyzs"])])
            and np.array_equal(a["button_states"], b["button_states"])
            and abs(a["drawer_pos"] - b["drawer_pos"]) <= _CUBE
            and abs(a["window_pos"] - b["window_pos"]) <= _CUBE)


def _same(env_name, s, t):
    """Whether tasks ``s`` and ``t`` have the same start and the same goal."""
    family = _FAMILY[env_name]
    if family == "puzzle":
        return all(np.array_equal(s[k], t[k]) for k in ("init_button_states",
                                                         "goal_button_states"))
    if family == "cube":
        return _near([(s["init_xyzs"], t["init_xyzs"]), (s["goal_xyzs"], t["goal_xyzs"])])
    return _scene_match(s["init"], t["init"]) and _scene_match(s["goal"], t["goal"])


def _trivial(env_name, t):
    """Whether the start already passes the goal's success test."""
    family = _FAMILY[env_name]
    if family == "puzzle":
        return np.array_equal(t["init_button_states"], t["goal_button_states"])
    if family == "cube":
        return bool(np.all(np.linalg.norm(t["init_xyzs"] - t["goal_xyzs"], axis=1) <= _CUBE))
    return _scene_match(t["init"], t["goal"])


def _band(env_name, t):
    """A task's difficulty band, for :func:`~tsdl_torch.evaluate_goals`'s success per band: the
    fewest presses (puzzles), the cubes' travel (cube sets), the objects to change (scene)."""
    family = _FAMILY[env_name]
    if family == "puzzle":
        p = _fewest(env_name, t["init_button_states"], t["goal_button_states"])[0, 0]
        return "1-3 presses" if p <= 3 else "4-5 presses" if p <= 5 else "6+ presses"
    if family == "cube":  # the least travel over the env's orders of the cubes
        a, b = np.asarray(t["init_xyzs"]), np.asarray(t["goal_xyzs"])
        cm = 100 * min(np.linalg.norm(a[list(p)] - b, axis=1).sum()
                       for p in itertools.permutations(range(len(a))))
        return "0-20 cm" if cm < 20 else "20-40 cm" if cm < 40 else "40+ cm"
    a, b = t["init"], t["goal"]
    k = (int(not _near([(a["block_xyzs"], b["block_xyzs"])]))
         + int(np.sum(np.asarray(a["button_states"]) != np.asarray(b["button_states"])))
         + int(abs(a["drawer_pos"] - b["drawer_pos"]) > _CUBE)
         + int(abs(a["window_pos"] - b["window_pos"]) > _CUBE))
    return "1-2 objects" if k <= 2 else "3 objects" if k == 3 else "4-5 objects"


def validation_tasks(env_name, n, seed=0):
    """``n`` tasks drawn like the environment's own, none of them one of its five evaluation
    tasks: to choose settings on without looking at the evaluation tasks.

    Each is a ``task_info`` dict of the form of ``env.unwrapped.task_infos`` (with
    ``task_name`` ``"validation<i>"``), for ``env.reset(options=dict(task_info=...))`` in
    evaluation mode (the default ``gymnasium.make(env_name)``): the env places the objects at
    the start (cubes with its small random offsets and yaw), renders the goal observation
    ``info["goal"]`` from the goal configuration, and scores ``info["success"]`` against it.
    The configurations are drawn as the data-collection mode draws starts and targets:

    * cubes: positions uniform over the env's object (start) or target (goal) bounds on the
      table, at least 6 cm apart, each stacked on a random top cube with the dataset's
      stacking probability (single 0, double ``U(0, 0.25)``, ...);
    * scene: the cube as above, or (goal, with probability 0.3 as ``set_new_target`` puts it
      there) in the closed drawer; the two buttons' states uniform; the drawer and the window
      closed or open (the ends the env's tasks use);
    * puzzle: the start uniform over all configurations, the goal the start after a uniform
      random set of presses (so it can be reached: on 4x4 only 1 in 16 configurations can).

    A task whose start already passes its goal's test is drawn again, and so is one that
    matches an evaluation task (every object within the success radius, 4 cm, of that task's
    start and goal: a validation task may share a start or a goal with one, not both) or an
    earlier validation task.

    Each also carries its difficulty, ``band`` (the env ignores it; ``evaluate_goals``
    reports success per band): the fewest presses (puzzles: ``"1-3 presses"``, ``"4-5
    presses"``, ``"6+ presses"``), the cubes' travel (``"0-20 cm"``, ``"20-40 cm"``,
    ``"40+ cm"``) or the objects to change (scene: ``"1-2 objects"``, ``"3 objects"``,
    ``"4-5 objects"``). The draws do not depend on it.

    Parameters
    ----------
    env_name : str
        One of :data:`ENV_NAMES`.
    n : int
        Number of tasks, >= 1.
    seed : int, default 0
        Seed, >= 0.

    Returns
    -------
    list of dict
    """
    _check_env_name(env_name)
    check_scalar(n, "n", numbers.Integral, low=1)
    check_scalar(seed, "seed", numbers.Integral, low=0)
    if env_name == "puzzle-3x3-v0" and n > 512 * 511 - 5:
        raise ValueError(f"n must be at most {512 * 511 - 5} on {env_name} (its distinct "
                         f"tasks less the evaluation tasks); got {n}")
    facts = _env_facts(env_name)
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        t = _draw_task(env_name, facts, rng)
        if _trivial(env_name, t) or any(_same(env_name, t, e) for e in facts["tasks"] + out):
            continue
        out.append(dict(task_name=f"validation{len(out) + 1}", **t, band=_band(env_name, t)))
    return out
