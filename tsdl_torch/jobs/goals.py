"""The goal-reaching job: GoalReacher with the exact and the neural distance that the PointMaze
job saved, on OGBench's evaluation tasks.

It reads the PointMaze job's run folder for the same config (``graph.pt``, ``model.pt``, the
dataset), refitting nothing, and writes ``goals/`` in it (TensorBoard, ``goals.json``, the
policies), a row per distance in ``results/pointmaze/goals.csv`` and a picture of a few
trajectories over the maze (``results/pointmaze/<dataset>_goals.png``).
"""
from __future__ import annotations

import csv
import time
from pathlib import Path

import numpy as np

from .._io import atomic_path, write_json
from .._threads import set_threads
from ..checkpoint import load
from ..data import Transitions
from ..distances import L2Distance
from ..goals import GoalReacher, evaluate_goals
from .config import GoalJobConfig
from .mazes import dataset_files
from .runlog import Run

_CSV = ("dataset", "distance", "rule", "k", "horizon", "goal_seed", "episodes_per_task",
        "success", "task1", "task2", "task3", "task4", "task5", "steps_to_success",
        "seconds", "ms_per_step", "goal_seconds")


def policies(cfg, tr, run_dir):
    """distance name -> GoalReacher, from the PointMaze job's files."""
    from .. import mazes
    made = {}
    for name in cfg.distances:
        if name == "l2":
            dist = L2Distance()
        else:
            path = run_dir / ("graph.pt" if name == "exact" else "model.pt")
            if not path.exists():
                raise ValueError(f"the goal job needs {path}: run python -m train.mazes with "
                                 f"the same config first")
            dist = load(path, device=cfg.device)
        made[name] = GoalReacher(dist, tr, k=cfg.goal_k, rule=cfg.rule, horizon=cfg.horizon,
                                 goal_check=mazes.goal_check(cfg.env))
    return made


def trajectory_figure(cfg, records):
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
        ax.imshow(lay.maze_map, origin="lower", cmap="Greys", extent=extent, vmin=0, vmax=1.5)
        for task, paths in sorted(trajectories.items()):
            for path, goal, success in paths:
                line, = ax.plot(path[:, 0], path[:, 1], lw=1, alpha=0.8,
                                ls="-" if success else ":")
                ax.plot(*path[0], "o", color=line.get_color(), ms=4)
                ax.plot(*goal, "*", color=line.get_color(), ms=12)
        ax.set_title(f"{name} (solid: reached, dotted: not)")
        ax.set_xticks([])
        ax.set_yticks([])
    return fig


def run_goals(cfg: GoalJobConfig):
    """Evaluate a GoalReacher per distance on the five tasks; returns {distance: result}."""
    from .. import mazes
    set_threads(cfg.threads)
    name = mazes.dataset_name(cfg.env, cfg.dataset_type)
    maze_run = Path(cfg.run_root) / (cfg.run_name or f"{name}__mazes__{cfg.seed}")
    _, train, _, _ = dataset_files(cfg)
    if not train.exists():
        raise ValueError(f"the goal job needs the dataset {train}: run python -m train.mazes "
                         f"with the same config first")
    tr = Transitions.from_ogbench(train)
    cfg.run_name = f"{maze_run.name}/goals"
    run = Run(cfg, name, "goals")
    out, records = {}, {}
    for dist_name, policy in policies(cfg, tr, maze_run).items():
        t0 = time.perf_counter()
        res = evaluate_goals(policy, cfg.env, cfg.episodes_per_task, cfg.goal_seed,
                             progress=cfg.progress, record=cfg.record)
        res["goal_seconds"] = policy.goal_seconds_
        res["wall_seconds"] = time.perf_counter() - t0
        records[dist_name] = res.pop("trajectories", {})
        out[dist_name] = res
        for t in range(1, 6):
            run.scalar(f"{dist_name}/task{t}_success", res[f"task{t}"])
            run.scalar(f"{dist_name}/task{t}_steps_to_success", res[f"task{t}_steps"])
        run.scalar(f"{dist_name}/success", res["success"])
        run.scalar(f"{dist_name}/steps_to_success", res["steps_to_success"])
        print(f"{name} {dist_name}: success {res['success']:.3f} "
              + " ".join(f"{res[f'task{t}']:.2f}" for t in range(1, 6))
              + f"; {res['seconds']:.0f} s, {1000 * res['seconds_per_step']:.2f} ms a step",
              flush=True)
    run.metrics.update(dataset=name, results=out)
    results = Path(cfg.results_root)
    results.mkdir(parents=True, exist_ok=True)
    if cfg.record:
        fig = trajectory_figure(cfg, records)
        fig.savefig(results / f"{name}_goals.png", dpi=80)
        run.writer.add_figure("trajectories", fig, 0)
    write_json(run.dir / "goals.json", out)
    append_rows(results / "goals.csv", [
        dict(dataset=name, distance=d, rule=cfg.rule, k=cfg.goal_k, horizon=cfg.horizon,
             goal_seed=cfg.goal_seed, episodes_per_task=cfg.episodes_per_task,
             ms_per_step=1000 * r["seconds_per_step"],
             **{k: r[k] for k in _CSV if k in r}) for d, r in out.items()])
    run.finish({f"hparam/{d}_success": r["success"] for d, r in out.items()})
    return out


def append_rows(path, rows):
    """Add ``rows`` to the CSV at ``path``, replacing earlier rows of the same (dataset,
    distance, rule, k, horizon, goal seed)."""
    key = ("dataset", "distance", "rule", "k", "horizon", "goal_seed")
    old = []
    if path.exists():
        with open(path, newline="") as fh:
            old = list(csv.DictReader(fh))
    new_keys = {tuple(str(r[k]) for k in key) for r in rows}
    kept = [r for r in old if tuple(r[k] for k in key) not in new_keys]
    with atomic_path(path) as tmp:
        with open(tmp, "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=_CSV, extrasaction="ignore")
            w.writeheader()
            w.writerows(kept + rows)
