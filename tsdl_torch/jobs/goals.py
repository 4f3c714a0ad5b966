"""The goal-reaching job: GoalReacher with the exact and the neural distance that the PointMaze
job saved, on OGBench's evaluation tasks.

It reads the PointMaze job's run folder for the same config (``graph.pt``, ``model.pt``, the
dataset), refitting nothing, and writes ``goals/`` in it (TensorBoard, ``goals.json``, the
policies), a row per distance in ``results/pointmaze/goals.csv`` and a picture of a few
trajectories over the maze per distance (``results/pointmaze/<dataset>_<distance>_goals.png``).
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
from ..waypoints import WaypointDistance
from .config import GoalJobConfig
from .mazes import dataset_files, saved_network
from .runlog import Run

#: the columns of goals.csv that name a policy: a new GoalReacher setting goes here only
_POLICY = ("distance", "rule", "k", "k_max", "horizon", "near_goal", "waypoints", "escape",
           "min_move")
_CSV = ("dataset", "seed", *_POLICY, "goal_seed", "episodes_per_task",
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
            dist = load(path, device=cfg.device) if name == "exact" else saved_network(path, cfg)
        if name != "exact" and cfg.waypoints:
            dist = WaypointDistance.from_transitions(dist, tr, cfg.waypoints, k=cfg.waypoint_k,
                                                     seed=cfg.seed)
        if name == "neural" and not cfg.waypoints:
            kw = dict(rule=cfg.neural_rule, k_max=cfg.neural_k_max, horizon=cfg.neural_horizon,
                      near_goal=cfg.neural_near_goal, escape_radius=cfg.neural_escape_radius,
                      min_move=cfg.neural_min_move)
        else:
            kw = dict(rule=cfg.rule, k_max=cfg.goal_k_max, horizon=cfg.horizon,
                      escape_radius=cfg.escape_radius, min_move=cfg.min_move)
        made[name] = GoalReacher(dist, tr, k=cfg.goal_k, goal_check=mazes.goal_check(cfg.env),
                                 **kw)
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
    made = policies(cfg, tr, maze_run)
    for dist_name, policy in made.items():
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
    if cfg.record:  # one picture per distance, so a run of one leaves the other's alone
        stem = name if cfg.seed == 0 else f"{name}-seed{cfg.seed}"
        for dist_name, rec in records.items():
            fig = trajectory_figure(cfg, {dist_name: rec})
            # a chained distance's picture beside the plain one's
            way = "_waypoints" if _waypoints(made[dist_name].distance) else ""
            fig.savefig(results / f"{stem}_{dist_name}{way}_goals.png", dpi=80)
            run.writer.add_figure(f"{dist_name}/trajectories", fig, 0)
    write_json(run.dir / "goals.json", out)
    append_rows(results / "goals.csv", [
        dict(dataset=name, seed=cfg.seed, distance=d, rule=made[d].rule, k=made[d].k,
             k_max=made[d].k_max, near_goal=made[d].near_goal, horizon=made[d].horizon,
             waypoints=_waypoints(made[d].distance), escape=made[d].escape_radius or 0,
             min_move=made[d].min_move or 0.0,
             goal_seed=cfg.goal_seed, episodes_per_task=cfg.episodes_per_task,
             ms_per_step=1000 * r["seconds_per_step"],
             **{k: r[k] for k in _CSV if k in r}) for d, r in out.items()])
    run.finish({f"hparam/{d}_success": r["success"] for d, r in out.items()})
    return out


def _waypoints(distance):
    return len(distance.waypoints_) if isinstance(distance, WaypointDistance) else 0


def _fill_old(row):
    """A row of goals.csv written before a column was: dataset seed 0, no widening, no near
    goal (GoalReacher then scored by the horizon everywhere), no waypoints, no escapes, every
    sample a candidate."""
    row["seed"] = row.get("seed") or "0"
    row["waypoints"] = row.get("waypoints") or "0"
    row["escape"] = row.get("escape") or "0"
    row["min_move"] = row.get("min_move") or "0.0"
    row["k_max"] = row.get("k_max") or row["k"]
    row["near_goal"] = row.get("near_goal") or "0.0"


def append_rows(path, rows):
    """Add ``rows`` to the CSV at ``path``, replacing earlier rows of the same dataset, seed,
    policy (``_POLICY``) and goal seed: the same policy on the same episodes."""
    key = ("dataset", "seed", *_POLICY, "goal_seed")
    old = []
    if path.exists():
        with open(path, newline="") as fh:
            old = list(csv.DictReader(fh))
    new_keys = {tuple(str(r[k]) for k in key) for r in rows}
    for r in old:  # rows written before a column was: seed 0, no widening, no near goal
        _fill_old(r)
    kept = [r for r in old if tuple(r[k] for k in key) not in new_keys]
    with atomic_path(path) as tmp:
        with open(tmp, "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=_CSV, extrasaction="ignore")
            w.writeheader()
            w.writerows(kept + rows)


#: Published success rates (%) on the full 1M OGBench datasets, state observations, 8 seeds:
#: the OGBench paper's reference methods (its Table 2).
ANCHORS = {
    "pointmaze-medium-navigate-v0": dict(GCBC=9, GCIVL=63, GCIQL=53, QRL=82, CRL=29, HIQL=79),
    "pointmaze-large-navigate-v0": dict(GCBC=29, GCIVL=45, GCIQL=34, QRL=86, CRL=39, HIQL=58),
    "pointmaze-giant-navigate-v0": dict(GCBC=1, GCIVL=0, GCIQL=0, QRL=68, CRL=27, HIQL=46),
    "pointmaze-teleport-navigate-v0": dict(GCBC=25, GCIVL=45, GCIQL=24, QRL=4, CRL=24, HIQL=18),
    "pointmaze-medium-stitch-v0": dict(GCBC=23, GCIVL=70, GCIQL=21, QRL=80, CRL=0, HIQL=74),
    "pointmaze-large-stitch-v0": dict(GCBC=7, GCIVL=12, GCIQL=31, QRL=84, CRL=0, HIQL=13),
    "pointmaze-giant-stitch-v0": dict(GCBC=0, GCIVL=0, GCIQL=0, QRL=50, CRL=0, HIQL=0),
    "pointmaze-teleport-stitch-v0": dict(GCBC=31, GCIVL=44, GCIQL=25, QRL=9, CRL=4, HIQL=34),
}


def write_report(results_root):
    """``results_root/goals.md``: the success of every row of goals.csv beside the published
    methods (mean over the goal seeds that ran, with their number)."""
    from collections import defaultdict
    root = Path(results_root)
    path = root / "goals.csv"
    if not path.exists():
        raise ValueError(f"no {path}: python -m train.goals writes it")
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    by = defaultdict(list)
    for r in rows:
        _fill_old(r)
        by[tuple(r[k] for k in ("dataset", *_POLICY))].append(r)
    methods = list(next(iter(ANCHORS.values())))
    out = ["# PointMaze goal reaching: success (%) on OGBench's five evaluation tasks", "",
           "Written by `python -m train.goals --report` from `results/pointmaze/goals.csv`. "
           "Ours: datasets regenerated by OGBench's protocol (tsdl_torch.mazes), 50 episodes a "
           "task, mean over the seeds that ran (dataset and evaluation seed; their number in "
           "brackets). The "
           "published methods: the full 1M OGBench datasets, 8 seeds (OGBench, Table 2).", "",
           "| dataset | distance (rule, k, k_max, horizon, near goal) | success | tasks 1-5 | "
           "steps to success | "
           "ms a step | " + " | ".join(methods) + " |",
           "|---|---|---|---|---|---|" + "---|" * len(methods)]
    for (dataset, dist, rule, k, k_max, horizon, near, way, escape,
         move), rs in sorted(by.items()):
        if way != "0":
            dist = f"{dist} + {way} waypoints"
        if float(escape):
            dist = f"{dist}, escapes within {float(escape):g}"
        if float(move):
            dist = f"{dist}, moving samples ({float(move):g})"
        mean = lambda key: np.mean([float(r[key]) for r in rs])  # noqa: E731
        anchors = ANCHORS.get(dataset, {})
        tasks = " ".join(f"{100 * mean(f'task{t}'):.0f}" for t in range(1, 6))
        out.append(f"| {dataset} | {dist} ({rule}, {k}, {k_max}, {horizon}, "
                   f"{float(near):g}) | "
                   f"{100 * mean('success'):.1f} ({len(rs)}) | {tasks} | "
                   f"{mean('steps_to_success'):.0f} | {mean('ms_per_step'):.2f} | "
                   + " | ".join(str(anchors.get(m, "")) for m in methods) + " |")
    report = root / "goals.md"
    with atomic_path(report) as tmp:
        tmp.write_text("\n".join(out) + "\n")
    return report
