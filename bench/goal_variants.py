"""Benchmark: GoalReacher's settings against each other, on validation or evaluation tasks.

    python bench/goal_variants.py --config configs/pointmaze_medium_navigate.yaml
        [--distance exact] [--tasks validation] [--n-tasks 50] [--episodes 1]
        [--variants default horizon=1 "rule=successor,k_max=null" ...] [--seeds 0 1 2]

The policy of each variant is ``GoalReacher(distance, transitions, **changes)``: ``default``
changes nothing (the library's defaults), and ``key=value[,key=value]`` sets GoalReacher's
parameters (values read as YAML: ``null`` turns a knob off). Without ``--variants`` the
script runs the ablation of the defaults: the defaults, then each heuristic off, one at a
time (the look-ahead ``horizon=1``, the widening ``k_max=null``). The distance is the one
``python -m train.mazes`` saved for the config (``exact``: graph.pt, ``neural``: model.pt;
``l2``: plain L2); ``waypoints=N`` chains the neural or L2 distance through N waypoints as
the goal job does.

``--tasks validation`` (the default) runs ``--n-tasks`` tasks of
``tsdl_torch.mazes.validation_tasks`` (seed ``--task-seed``), on which settings are chosen;
``--tasks evaluation`` OGBench's five evaluation tasks, which only report a chosen setting.
Every variant runs the same episodes (``--seeds``: evaluation seeds; several estimate the noise
between reruns). Each row goes to ``results/pointmaze/ablation.csv`` (replacing an earlier row
of the same key) and is printed: success, per length band (validation) or task (evaluation),
steps to success and milliseconds a step. ``--report`` writes ``results/pointmaze/ablation.md``
from the CSV.
"""
import argparse
import csv
import inspect
import time
from pathlib import Path

import numpy as np
import yaml

import tsdl_torch as T
from tsdl_torch import mazes
from tsdl_torch.config import load_config
from tsdl_torch.jobs.config import GoalJobConfig
from tsdl_torch.jobs.goals import policies
from tsdl_torch.jobs.datasets import dataset_files, run_folder

KEY = ("dataset", "seed", "distance", "variant", "tasks", "n_tasks", "task_seed", "episodes",
       "goal_seed")
COLUMNS = KEY + ("success", "detail", "steps_to_success", "ms_per_step", "seconds")
#: (parameter, its "off" value) of each heuristic, as the ablation turns it off
KNOBS = {"horizon": 1, "k_max": None, "escape_radius": None, "follow": False}


def _yaml(value):
    return yaml.safe_dump(value).splitlines()[0]


def ablation():
    """The default variant list: the defaults, then each heuristic off, one at a time."""
    return ["default"] + [f"{name}={_yaml(off)}" for name, off in KNOBS.items()]


def parse_variant(text):
    if text == "default":
        return {}
    changes = {}
    for item in text.split(","):
        key, sep, value = item.partition("=")
        if not sep:
            raise SystemExit(f"a variant is 'default' or key=value[,key=value]; got {text!r}")
        changes[key.strip()] = yaml.safe_load(value)
    return changes


def write_rows(path, rows):
    old = []
    if path.exists():
        with open(path, newline="") as fh:
            old = list(csv.DictReader(fh))
    new = {tuple(str(r[k]) for k in KEY) for r in rows}
    kept = [r for r in old if tuple(r[k] for k in KEY) not in new]
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=COLUMNS, extrasaction="ignore")
        w.writeheader()
        w.writerows(kept + rows)


def report(path):
    """ablation.md: per distance and task set, one row per dataset (and data seed) and one
    column per variant: mean success (%) over the evaluation seeds that ran (their number),
    then the mean over the datasets and its difference from the default's."""
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    tables = {}
    for r in rows:
        tables.setdefault((r["tasks"], r["distance"]), {}).setdefault(
            (r["dataset"], r["seed"]), {}).setdefault(r["variant"], []).append(
            100 * float(r["success"]))
    out = ["# GoalReacher's heuristics, one at a time", "",
           f"Written by `python bench/goal_variants.py --report --results {path}`: success (%) "
           "of each variant, mean over the evaluation seeds that ran (their number). The "
           "spread of the default over seeds is the noise between reruns; the last rows are "
           "the mean over the datasets where every variant ran, and its difference from the "
           "default.", ""]
    for (tasks, dist), sets in sorted(tables.items()):
        variants = sorted({v for vs in sets.values() for v in vs},
                          key=lambda v: (v != "default", v))
        out += [f"## {dist} distance, {tasks} tasks", "",
                "| dataset (data seed) | " + " | ".join(variants) + " | default's spread |",
                "|---|" + "---|" * (len(variants) + 1)]
        full = []
        for (dataset, seed), vs in sorted(sets.items()):
            cells = [f"{np.mean(vs[v]):.1f} ({len(vs[v])})" if v in vs else "" for v in variants]
            d = vs.get("default", [])
            spread = f"{np.ptp(d):.0f}" if len(d) > 1 else ""
            out.append(f"| {dataset} ({seed}) | " + " | ".join(cells) + f" | {spread} |")
            if all(v in vs for v in variants):
                full.append([np.mean(vs[v]) for v in variants])
        if full:
            mean = np.mean(full, axis=0)
            out.append(f"| mean of {len(full)} | " + " | ".join(f"{m:.1f}" for m in mean)
                       + " | |")
            if variants[0] == "default":
                out.append("| - default | " + " | ".join(f"{m - mean[0]:+.1f}" for m in mean)
                           + " | |")
        out.append("")
    md = path.with_suffix(".md")
    md.write_text("\n".join(out))
    return md


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--config", help="a PointMaze config (train.mazes ran on it)")
    p.add_argument("--distance", default="exact", choices=("exact", "neural", "l2"))
    p.add_argument("--tasks", default="validation", choices=("validation", "evaluation"))
    p.add_argument("--n-tasks", type=int, default=50, help="validation tasks")
    p.add_argument("--task-seed", type=int, default=0, help="seed of the validation tasks")
    p.add_argument("--episodes", type=int, default=1, help="episodes per task")
    p.add_argument("--seeds", type=int, nargs="+", default=[0], help="evaluation seeds")
    p.add_argument("--variants", nargs="+", help="default, or key=value[,key=value]")
    p.add_argument("--results", default="results/pointmaze/ablation.csv")
    p.add_argument("--report", action="store_true", help="write ablation.md from the CSV")
    p.add_argument("overrides", nargs="*", metavar="key=value", help="config overrides")
    a = p.parse_args()
    path = Path(a.results)
    if a.report:
        print(report(path))
        return
    if a.variants:  # argparse hands overrides written after --variants to --variants
        known = set(inspect.signature(T.GoalReacher).parameters) - {"distance", "transitions"}
        a.overrides += [v for v in a.variants if "=" in v and v.split("=")[0] not in known]
        a.variants = [v for v in a.variants if v not in a.overrides]
    cfg = load_config(GoalJobConfig, a.config, a.overrides)
    T.set_threads(cfg.threads)
    _, train, _, _ = dataset_files(cfg)
    tr = T.Transitions.from_ogbench(train)
    cfg.distances = [a.distance]
    base = policies(cfg, tr, run_folder(cfg))[a.distance]
    variants = a.variants or ablation()
    if a.tasks == "validation":
        tasks = mazes.validation_tasks(cfg.env, a.n_tasks, seed=a.task_seed)
    else:
        tasks = (1, 2, 3, 4, 5)
    name = mazes.dataset_name(cfg.env, cfg.dataset_type)
    # the distance the default acts by (a network: chained through its waypoints)
    dist = a.distance + (f"+{len(base.distance_.waypoints_)}wp"
                         if isinstance(base.distance_, T.WaypointDistance) else "")
    print(f"{train.name}, {dist}, {a.tasks} tasks "
          f"({len(tasks)} x {a.episodes} episodes), seeds {a.seeds}", flush=True)
    # every variant shares the default's prepared goals: one search per goal in all
    base = base.variant(cache=len(tasks) * len(a.seeds) + 1)
    for v in variants:
        policy = base.variant(**parse_variant(v))
        for seed in a.seeds:
            t0 = time.perf_counter()
            r = T.evaluate_goals(policy, cfg.env, a.episodes, seed, tasks=tasks)
            if a.tasks == "validation":
                detail = " ".join(f"{b}: {100 * s:.0f}" for b, s in r["bands"].items())
            else:
                detail = " ".join(f"{100 * r[f'task{i}']:.0f}" for i in tasks)
            row = dict(dataset=name, seed=cfg.seed, distance=dist, variant=v, tasks=a.tasks,
                       n_tasks=len(tasks), task_seed=a.task_seed if a.tasks == "validation"
                       else "", episodes=a.episodes, goal_seed=seed, success=r["success"],
                       detail=detail, steps_to_success=r["steps_to_success"],
                       ms_per_step=1000 * r["seconds_per_step"],
                       seconds=time.perf_counter() - t0)
            write_rows(path, [row])
            print(f"{v:<60} seed {seed}: {100 * r['success']:5.1f}  ({detail})  "
                  f"{r['steps_to_success']:.0f} steps, {row['ms_per_step']:.2f} ms a step, "
                  f"{row['seconds']:.0f} s", flush=True)


if __name__ == "__main__":
    main()
