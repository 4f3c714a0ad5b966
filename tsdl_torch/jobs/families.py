"""What the dataset and goal jobs ask of a family of OGBench environments.

One job serves every OGBench dataset (:mod:`tsdl_torch.jobs.datasets`,
:mod:`tsdl_torch.jobs.goals`); what differs between the mazes and the manipulation
environments lives here, one class per family: the environments and their datasets, the
collector, the recommended graph, the ground truth and its pair sets, the pictures, the goal
checks, the validation tasks and the published figures. :func:`family_of` finds an
environment's family.
"""
from __future__ import annotations

import numpy as np

#: Published success rates (%) on OGBench's datasets, state observations, 8 seeds: the OGBench
#: paper's reference methods (its Table 2); the manipulation sets also the best later figure
#: as reported (issue 33).
MAZE_ANCHORS = {
    "pointmaze-medium-navigate-v0": dict(GCBC=9, GCIVL=63, GCIQL=53, QRL=82, CRL=29, HIQL=79),
    "pointmaze-large-navigate-v0": dict(GCBC=29, GCIVL=45, GCIQL=34, QRL=86, CRL=39, HIQL=58),
    "pointmaze-giant-navigate-v0": dict(GCBC=1, GCIVL=0, GCIQL=0, QRL=68, CRL=27, HIQL=46),
    "pointmaze-teleport-navigate-v0": dict(GCBC=25, GCIVL=45, GCIQL=24, QRL=4, CRL=24, HIQL=18),
    "pointmaze-medium-stitch-v0": dict(GCBC=23, GCIVL=70, GCIQL=21, QRL=80, CRL=0, HIQL=74),
    "pointmaze-large-stitch-v0": dict(GCBC=7, GCIVL=12, GCIQL=31, QRL=84, CRL=0, HIQL=13),
    "pointmaze-giant-stitch-v0": dict(GCBC=0, GCIVL=0, GCIQL=0, QRL=50, CRL=0, HIQL=0),
    "pointmaze-teleport-stitch-v0": dict(GCBC=31, GCIVL=44, GCIQL=25, QRL=9, CRL=4, HIQL=34),
}
MANIPULATION_ANCHORS = {
    "cube-single-play-v0": dict(GCBC=6, GCIVL=53, GCIQL=68, QRL=5, CRL=19, HIQL=15,
                                best="S2AW 86"),
    "cube-double-play-v0": dict(GCBC=1, GCIVL=36, GCIQL=40, QRL=1, CRL=10, HIQL=6,
                                best="S2AW 57"),
    "scene-play-v0": dict(GCBC=5, GCIVL=42, GCIQL=51, QRL=5, CRL=19, HIQL=38, best="ORS 80"),
    "puzzle-3x3-play-v0": dict(GCBC=2, GCIVL=6, GCIQL=95, QRL=1, CRL=3, HIQL=12,
                               best="GCIQL 95"),
    "puzzle-4x4-play-v0": dict(GCBC=0, GCIVL=13, GCIQL=26, QRL=0, CRL=0, HIQL=7,
                               best="GCIQL-OTA 85"),
    "cube-single-noisy-v0": dict(GCIQL=99),
    "puzzle-3x3-noisy-v0": dict(GCIQL=94),
}


class Family:
    """The interface; the subclasses below are the two families. What the family's module
    (``module_name``, imported when first asked: it needs the ``datasets`` extra) holds under
    the same name, the base class reads from it."""

    name = None          #: results/<name>/ holds the family's result files
    module_name = None   #: the family's module in tsdl_torch
    anchors = {}

    @property
    def module(self):
        import importlib
        return importlib.import_module(f"tsdl_torch.{self.module_name}")

    @property
    def env_names(self):
        return self.module.ENV_NAMES

    @property
    def dataset_types(self):
        return self.module.DATASET_TYPES

    @property
    def recipe_noise(self):
        """The noise of OGBench's recipe (another noise keys the dataset file)."""
        return self.module.NOISE

    def dataset_name(self, env, dataset_type):
        return self.module.dataset_name(env, dataset_type)

    def recipe(self, env, dataset_type):
        return self.module.recipe(env, dataset_type)

    def collector(self):
        """The collector ``collect(env_name, dataset_type, n_episodes, episode_steps, noise,
        seed, progress, first_episode=...)`` of :func:`tsdl_torch.collection.make_dataset`."""
        return self.module.collect_dataset

    def validation_tasks(self, env, n, seed):
        return self.module.validation_tasks(env, n, seed=seed)

    def graph_settings(self, env):
        """The recommended ``TSDLGraph.build`` keywords (epsilon, n_neighbors, standardize)."""
        raise NotImplementedError

    def pair_sets(self, cfg, tr, rng):
        """name -> (sources, targets): the pairs the distances are measured on."""
        raise NotImplementedError

    def truth(self, env, X, Y):
        """``(truth, splits)``: the true distances (n, m) and name -> bool mask (n, m); None
        where the family has no ground truth."""
        return None

    def field_figure(self, cfg, distances, scales):
        return None

    def goal_check(self, env):
        return None

    def landmarks(self, cfg, tr, distances):
        """What the goals' landmarks mean (issue 33, item 5), or None where a goal is a place."""
        return None

    def trajectory_figure(self, cfg, records):
        raise NotImplementedError


class Mazes(Family):
    """OGBench's PointMazes (:mod:`tsdl_torch.mazes`)."""

    name = "pointmaze"
    module_name = "mazes"
    anchors = MAZE_ANCHORS
    #: a pair is near when its true distance is at most this many cells
    near_cells = 2

    def graph_settings(self, env):
        from .. import mazes
        return dict(mazes.graph_settings(env), standardize=False)

    def pair_sets(self, cfg, tr, rng):
        """Dataset states, novel positions uniform over the free space, and OGBench's five
        task starts and goals to novel positions."""
        from .. import mazes
        obs = tr.observations
        starts, goals = mazes.task_goals(cfg.env)
        return {
            "dataset": (obs[rng.choice(len(obs), cfg.pair_sources, replace=False)],
                        obs[rng.choice(len(obs), cfg.pair_targets, replace=False)]),
            "novel": (mazes.sample_free(cfg.env, cfg.pair_sources, rng),
                      mazes.sample_free(cfg.env, cfg.pair_targets, rng)),
            "tasks": (np.concatenate([starts, goals]),
                      mazes.sample_free(cfg.env, cfg.pair_targets, rng)),
        }

    def truth(self, env, X, Y):
        """The fewest steps walking, split near / far (two cells) and through a wall / not."""
        from .. import mazes
        truth = mazes.shortest_steps(env, X, Y)
        wall = mazes.crosses_wall(env, X, Y)
        near = truth <= self.near_cells * mazes.maze_layout(env).maze_unit / mazes.STEP_SIZE
        return truth, dict(all=np.ones_like(near), near=near, far=~near, wall=wall, open=~wall)

    def field_figure(self, cfg, distances, scales):
        """The distance field to one task goal over the maze: truth and each distance."""
        from .. import mazes
        from .._extras import require
        Figure = require("matplotlib.figure", "the distance-field image").Figure
        lay = mazes.maze_layout(cfg.env)
        _, goals = mazes.task_goals(cfg.env)
        goal = goals[cfg.field_task - 1][None]
        h, w = lay.maze_map.shape
        step = lay.maze_unit / 8
        xs = np.arange(-lay.offset[0] - lay.maze_unit / 2,
                       -lay.offset[0] + (w - 0.5) * lay.maze_unit, step) + step / 2
        ys = np.arange(-lay.offset[1] - lay.maze_unit / 2,
                       -lay.offset[1] + (h - 0.5) * lay.maze_unit, step) + step / 2
        gx, gy = np.meshgrid(xs, ys)
        P = np.stack([gx.ravel(), gy.ravel()], 1)
        free = mazes.free_mask(cfg.env, P)
        panels = {"truth": np.full(len(P), np.nan)}
        panels["truth"][free] = mazes.shortest_steps(cfg.env, P[free], goal)[:, 0]
        for name, dist in distances.items():
            v = np.full(len(P), np.nan)
            v[free] = scales.get(name, 1.0) * dist.pairwise(P[free], goal)[:, 0]
            panels[name] = v
        hi = np.nanpercentile(panels["truth"], 99)
        fig = Figure(figsize=(4 * len(panels), 4), layout="constrained")
        axes = fig.subplots(1, len(panels))
        for ax, (name, v) in zip(np.atleast_1d(axes), panels.items()):
            im = ax.imshow(np.minimum(v, hi).reshape(gx.shape), origin="lower", cmap="viridis",
                           vmin=0, vmax=hi, extent=(xs[0], xs[-1], ys[0], ys[-1]))
            ax.plot(*goal[0], marker="*", color="red", ms=12)
            ax.set_title(name if name == "truth" else f"{name} (x{scales.get(name, 1.0):.2f})")
            ax.set_xticks([])
            ax.set_yticks([])
        fig.colorbar(im, ax=axes, shrink=0.8, label=f"steps to task {cfg.field_task}'s goal")
        return fig

    def goal_check(self, env):
        from .. import mazes
        return mazes.goal_check(env)

    def trajectory_figure(self, cfg, records):
        """A few trajectories per distance over the maze's walls."""
        from .. import mazes
        from .._extras import require
        Figure = require("matplotlib.figure", "the trajectory picture").Figure
        lay = mazes.maze_layout(cfg.env)
        h, w = lay.maze_map.shape
        u = lay.maze_unit
        extent = (-lay.offset[0] - u / 2, -lay.offset[0] + (w - 0.5) * u,
                  -lay.offset[1] - u / 2, -lay.offset[1] + (h - 0.5) * u)
        fig = Figure(figsize=(5 * len(records), 5), layout="constrained")
        axes = np.atleast_1d(fig.subplots(1, len(records)))
        for ax, (name, trajectories) in zip(axes, records.items()):
            ax.imshow(lay.maze_map, origin="lower", cmap="Greys", extent=extent, vmin=0,
                      vmax=1.5)
            _paths(ax, trajectories, lambda p: p[:, :2])
            ax.set_title(f"{name} (solid: reached, dotted: not)")
            ax.set_xticks([])
            ax.set_yticks([])
        return fig


class Manipulation(Family):
    """OGBench's manipulation environments (:mod:`tsdl_torch.manipulation`)."""

    name = "manipulation"
    module_name = "manipulation"
    anchors = MANIPULATION_ANCHORS

    def graph_settings(self, env):
        from .. import manipulation
        return manipulation.graph_settings(env)

    def pair_sets(self, cfg, tr, rng):
        """Dataset states to dataset states, and dataset states to the goal observations of
        validation tasks (the goals a policy is given, with their random arm pose)."""
        obs = tr.observations
        goals = _goal_observations(cfg.env, self.validation_tasks(cfg.env, 5, cfg.pair_seed),
                                   cfg.pair_seed)
        return {
            "dataset": (obs[rng.choice(len(obs), cfg.pair_sources, replace=False)],
                        obs[rng.choice(len(obs), cfg.pair_targets, replace=False)]),
            "goals": (obs[rng.choice(len(obs), cfg.pair_targets, replace=False)], goals),
        }

    def truth(self, env, X, Y):
        """Puzzles: the fewest presses (``inf`` where none reaches), near within 2 presses.
        Cubes: the sum over cubes of the distance each must travel (metres: the steps at the
        arm's top speed bound it from below), near within 10 cm. Scene: none."""
        from .. import manipulation
        if env in manipulation.PUZZLE_ENV_NAMES:
            truth = manipulation.fewest_presses(env, X, Y)
            near = truth <= 2
        elif env.startswith("cube"):
            truth = manipulation.cube_travel(env, X, Y)
            near = truth <= 0.1
        else:
            return None
        return truth, dict(all=np.ones_like(near), near=near, far=~near)

    def landmarks(self, cfg, tr, distances):
        """For each evaluation task's goal and 20 validation goals: how
        many of the states that stand for the goal pass its success test. ``exact``: the
        graph's ``k_landmark`` landmarks (the nearest nodes in its units); ``neural``: the
        ``k_landmark`` dataset states the network puts nearest to the goal (of at most 200,000
        drawn); ``dataset``: all dataset states."""
        from .. import manipulation
        tasks = {f"task{i + 1}": t for i, t in enumerate(manipulation.task_infos(cfg.env))}
        val = self.validation_tasks(cfg.env, 20, cfg.pair_seed)
        goals = _goal_observations(cfg.env, list(tasks.values()) + val, cfg.pair_seed)
        obs = tr.observations
        rng = np.random.default_rng(cfg.pair_seed)
        pool = obs if len(obs) <= 200_000 else obs[rng.choice(len(obs), 200_000, replace=False)]
        counts = {}
        gd = distances["exact"]
        _, nodes = gd.search_.query(goals / gd.graph.scale_, k=gd.k_landmark)
        counts["exact"] = [int(manipulation.success(cfg.env, gd.graph.states_[i], g).sum())
                           for g, i in zip(goals, nodes)]
        if "neural" in distances:
            D = distances["neural"].pairwise(pool, goals)
            # the k nearest of each column, unordered: a partition, not a sort of 200k rows
            near = np.argpartition(D, min(gd.k_landmark, len(pool)) - 1, axis=0)[
                :gd.k_landmark].T
            counts["neural"] = [int(manipulation.success(cfg.env, pool[i], g).sum())
                                for g, i in zip(goals, near)]
        counts["dataset"] = [int(manipulation.success(cfg.env, obs, g).sum()) for g in goals]
        out = {"k": gd.k_landmark, "validation_goals": len(val)}
        for name, c in counts.items():
            out[name] = {**dict(zip(tasks, c[:5])),
                         "validation_median": float(np.median(c[5:])),
                         "validation_none": float(np.mean(np.array(c[5:]) == 0))}
        return out

    def trajectory_figure(self, cfg, records):
        """The objects' paths over the table, seen from above: the cubes' (cube sets) or the
        effector's (puzzle, scene), per distance; start dots, goal stars."""
        from .. import manipulation
        from .._extras import require
        Figure = require("matplotlib.figure", "the trajectory picture").Figure
        fig = Figure(figsize=(5 * len(records), 5), layout="constrained")
        axes = np.atleast_1d(fig.subplots(1, len(records)))
        where = manipulation.object_xy(cfg.env)
        for ax, (name, trajectories) in zip(axes, records.items()):
            _paths(ax, trajectories, where)
            ax.set_title(f"{name} (solid: reached, dotted: not)")
            ax.set_aspect("equal")
        return fig


def _paths(ax, trajectories, xy):
    """Draw each recorded path (``xy`` maps observations to one or more (n, 2) tracks)."""
    for task, paths in sorted(trajectories.items()):
        for path, goal, success in paths:
            tracks, goal_tracks = xy(path), xy(goal[None])
            tracks = tracks if isinstance(tracks, list) else [tracks]
            goal_tracks = goal_tracks if isinstance(goal_tracks, list) else [goal_tracks]
            color = None
            for track, g in zip(tracks, goal_tracks):
                line, = ax.plot(track[:, 0], track[:, 1], lw=1, alpha=0.8, color=color,
                                ls="-" if success else ":")
                color = line.get_color()
                ax.plot(*track[0], "o", color=color, ms=4)
                ax.plot(*g[0], "*", color=color, ms=12)


def _goal_observations(env_name, tasks, seed):
    """The goal observations OGBench's env renders for ``tasks`` (``info["goal"]``)."""
    import gymnasium

    from .._extras import require
    from ..goals import seed_action_space
    require("ogbench", "the goal observations")
    env = gymnasium.make(env_name)
    try:
        out = []
        for i, t in enumerate(tasks):
            seed_action_space(env, seed + i)  # its samples settle the goal's scene
            _, info = env.reset(seed=seed + i, options=dict(task_info=t))
            out.append(np.asarray(info["goal"], np.float64))
    finally:
        env.close()
    return np.stack(out)


FAMILIES = (Mazes(), Manipulation())


def family_of(env):
    """The family of environment ``env`` (a ``ValueError`` naming the known ones)."""
    for f in FAMILIES:
        if env in f.env_names:
            return f
    known = [e for f in FAMILIES for e in f.env_names]
    raise ValueError(f"env must be one of {known}; got {env!r}")
