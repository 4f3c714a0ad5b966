"""The goal-reaching job: the library's default goal policies on the exact and the neural
distance that the dataset job saved, on validation tasks and on OGBench's evaluation tasks.

It reads the dataset job's run folder for the same config (``graph.pt``, ``model.pt``, the
dataset), refitting none of them. The policies are ``GoalReacher`` ("reacher", nothing to
fit) and ``GoalPolicy`` ("network": fitted once per distance from those files, saved as
``goals/policy_<distance>.pt`` and reused on a rerun). It writes ``goals/`` in the run
folder (TensorBoard, ``goals.json``, the fitted policies), rows in
``results/<family>/goals.csv`` and a picture of a few trajectories per distance
(``results/<family>/<dataset>_<distance>_goals.png``: over the maze, or the objects' paths).
"""
from __future__ import annotations

import csv
import re
import time
from pathlib import Path

import numpy as np

from .._io import atomic_path, write_json
from .._threads import set_threads
from ..checkpoint import load
from ..config import default_of
from ..data import Transitions
from ..distances import GraphDistance, L2Distance
from ..goals import GoalReacher, evaluate_goals, waypoint_count
from ..policy import GoalPolicy
from ..quasimetric import QuasimetricDistance
from ..waypoints import WaypointDistance
from .config import GoalJobConfig
from .datasets import (dataset_files, family, results_dir, results_root, run_folder,
                       saved_network, tag, variant_of)
from .runlog import Run

#: the key of a goals.csv row: the same dataset, policy and distance on the same episodes
_KEY = ("dataset", "seed", "distance", "policy", "settings", "tasks", "n_tasks",
        "episodes_per_task", "goal_seed")
_CSV = _KEY + ("success", "detail", "steps_to_success", "ms_per_step", "seconds",
               "goal_seconds", "policy_ms_per_step")


#: the goal job's distance names, and the kind each loads as
_DISTANCE_KINDS = {"exact": GraphDistance, "neural": QuasimetricDistance, "l2": L2Distance}


def distances_of(cfg, tr, run_dir):
    """distance name -> Distance, from the PointMaze job's files (nothing is fitted)."""
    made = {}
    for name in cfg.distances:
        if name == "l2":
            dist = L2Distance()
        else:
            path = run_dir / ("graph.pt" if name == "exact" else "model.pt")
            if not path.exists():
                raise ValueError(f"the goal job needs {path}: run python -m train.datasets "
                                 f"with the same config first")
            dist = load(path, device=cfg.device) if name == "exact" else saved_network(path, cfg)
        if name != "exact" and cfg.waypoints:
            dist = WaypointDistance.from_transitions(dist, tr, cfg.waypoints, k=cfg.waypoint_k,
                                                     seed=cfg.seed)
        made[name] = dist
    return made


def policies(cfg, tr, run_dir):
    """distance name -> the library's default GoalReacher on it."""
    check = family(cfg).goal_check(cfg.env)
    return {name: GoalReacher(dist, tr, goal_check=check)
            for name, dist in distances_of(cfg, tr, run_dir).items()}


def network_policies(cfg, tr, dists, folder):
    """distance name -> the GoalPolicy fitted on it: ``folder/policy_<name>.pt`` (the goal
    run's folder) when there, refused when fitted with other settings than the config's;
    else fitted now (TensorBoard events in ``folder/policy_<name>``) and saved there."""
    made = {}
    want = GoalPolicy(**network_settings(cfg), device=cfg.device).settings
    for name, dist in dists.items():
        path = Path(folder) / f"policy_{name}{_file_tag(dist)}.pt"
        if path.exists():
            pol = load(path, device=cfg.device)
            changed = sorted(k for k, v in want.items()
                             if k != "device" and pol.settings.get(k) != v)
            if changed:
                raise ValueError(
                    f"{path} was fitted with "
                    f"{', '.join(f'{k}={pol.settings.get(k)!r}' for k in changed)}, but the "
                    f"config asks for {', '.join(f'{k}={want[k]!r}' for k in changed)}: "
                    f"delete it to fit the policy again")
        else:
            t0 = time.perf_counter()
            pol = GoalPolicy(**want).fit(dist, tr, log_dir=Path(folder) / f"policy_{name}",
                                         progress=cfg.progress)
            pol.save(path)
            print(f"GoalPolicy on {name}: {pol.steps_} steps in {time.perf_counter() - t0:.0f} "
                  f"s ({pol.search_seconds_:.0f} s of pool searches); saved to {path}",
                  flush=True)
        made[name] = pol
    return made


def network_settings(cfg):
    """The GoalPolicy settings of a config: the library's defaults, the budget the config's."""
    return dict(steps=cfg.policy_steps, time_limit=cfg.policy_time_limit, seed=cfg.seed)


def _file_tag(dist):
    return f"_waypoints{len(dist.waypoints_)}" if isinstance(dist, WaypointDistance) else ""


def _network_settings(s):
    """GoalPolicy settings (its ``settings`` dict) as one short string."""
    return (f"{s['hidden']}x{s['n_layers']} T{s['temperature']:g} h{s['lookahead']} "
            f"fut{s['p_future']:g} rnd{s['p_random']:g}")


def network_settings_of(policy):
    """A fitted GoalPolicy's settings and its step count as one short string (a goals.csv
    column)."""
    return f"{_network_settings(policy.settings)} steps{policy.steps_}"


def _goal_seconds(policy):
    """Seconds a policy has spent preparing goals (a GoalPolicy needs none)."""
    return policy.goal_seconds_ if isinstance(policy, GoalReacher) else 0.0


def settings_of(policy):
    """A GoalReacher's settings as one short string (a goals.csv column)."""
    p = policy
    parts = [f"k{p.k}", f"kmax{p.k_max}", f"h{p.horizon}",
             "esc-" if p.escape_radius is None else f"esc{p.escape_radius:g}"]
    if p.follow:
        parts.append("follow")
    n = waypoint_count(p.distance, p.waypoints)  # asked for: the chain draws about as many
    if n:
        parts.append(f"wp{n}")
    if not (isinstance(p.scale, str) and p.scale == "transitions"):
        parts.append(f"scale{p.scale if p.scale is None or isinstance(p.scale, str) else '*'}")
    return " ".join(parts)


def goal_folder(cfg):
    """``<maze run folder>/goals``, tagged with the goal keys the command line changed."""
    import dataclasses
    from .config import DatasetJobConfig
    keys = ({f.name for f in dataclasses.fields(GoalJobConfig)}
            - {f.name for f in dataclasses.fields(DatasetJobConfig)})
    return run_folder(cfg) / f"goals{tag(variant_of(cfg, keys))}"


def run_goals(cfg: GoalJobConfig):
    """Evaluate each distance's default GoalReacher on the validation tasks, then on the five
    evaluation tasks; returns {distance: {"validation": result, "evaluation": result}}."""
    set_threads(cfg.threads)
    fam = family(cfg)
    name = fam.dataset_name(cfg.env, cfg.dataset_type)
    maze_run = run_folder(cfg)
    _, train, _, _ = dataset_files(cfg)
    if not train.exists():
        raise ValueError(f"the goal job needs the dataset {train}: run python -m "
                         f"train.datasets with the same config first")
    tr = Transitions.from_ogbench(train)
    # before any file is written: a missing file stops it
    dists = distances_of(cfg, tr, maze_run)
    tasks = (fam.validation_tasks(cfg.env, cfg.validation_tasks, cfg.task_seed)
             if cfg.validation_tasks else None)
    folder = goal_folder(cfg)
    cfg.run_name, cfg.run_root = folder.name, str(folder.parent)
    run = Run(cfg, name, "goals")
    results = results_dir(cfg, run.dir)
    results.mkdir(parents=True, exist_ok=True)
    if results != results_root(cfg):
        print(f"a variant of the config ({variant_of(cfg)}): its results go to {results}, not "
              f"{results_root(cfg)}", flush=True)
    check = fam.goal_check(cfg.env)
    made = {}  # (policy kind, distance name) -> policy
    if "reacher" in cfg.policies:
        made.update({("reacher", n): GoalReacher(d, tr, goal_check=check)
                     for n, d in dists.items()})
    if "network" in cfg.policies:
        made.update({("network", n): p for n, p in network_policies(
            cfg, tr, dists, run.dir).items()})
    out, records, rows = {}, {}, []
    for (kind, dist_name), policy in made.items():
        label = dist_name if kind == "reacher" else f"{dist_name}_network"
        out[label] = {}
        for split in (("validation", "evaluation") if tasks else ("evaluation",)):
            t0 = time.perf_counter()
            before = _goal_seconds(policy)
            if split == "validation":
                res = evaluate_goals(policy, cfg.env, cfg.validation_episodes, cfg.goal_seed,
                                     tasks=tasks, progress=cfg.progress)
                detail = (" ".join(f"{b}: {100 * v:.0f}" for b, v in res["bands"].items())
                          if "bands" in res else "")
            else:
                res = evaluate_goals(policy, cfg.env, cfg.episodes_per_task, cfg.goal_seed,
                                     progress=cfg.progress, record=cfg.record)
                detail = " ".join(f"{100 * res[f'task{t}']:.0f}" for t in range(1, 6))
                records[label] = res.pop("trajectories", {})
                for t in range(1, 6):
                    run.scalar(f"{label}/task{t}_success", res[f"task{t}"])
                    run.scalar(f"{label}/task{t}_steps_to_success", res[f"task{t}_steps"])
            res["goal_seconds"] = _goal_seconds(policy) - before
            res["wall_seconds"] = time.perf_counter() - t0
            out[label][split] = res
            run.scalar(f"{label}/{split}_success", res["success"])
            run.scalar(f"{label}/{split}_steps_to_success", res["steps_to_success"])
            print(f"{name} {label} {split}: success {res['success']:.3f} ({detail}); "
                  f"{res['seconds']:.0f} s, {1000 * res['seconds_per_step']:.2f} ms a step "
                  f"({1000 * res['policy_seconds_per_step']:.2f} the policy's)", flush=True)
            rows.append(dict(
                dataset=name, seed=cfg.seed, distance=dist_name + _chained(dists[dist_name]),
                policy=kind, settings=(settings_of(policy) if kind == "reacher"
                                       else network_settings_of(policy)), tasks=split,
                n_tasks=len(tasks) if split == "validation" else 5,
                episodes_per_task=(cfg.validation_episodes if split == "validation"
                                   else cfg.episodes_per_task),
                goal_seed=cfg.goal_seed, success=res["success"], detail=detail,
                steps_to_success=res["steps_to_success"],
                ms_per_step=1000 * res["seconds_per_step"], seconds=res["seconds"],
                goal_seconds=res["goal_seconds"],
                policy_ms_per_step=1000 * res["policy_seconds_per_step"]))
    run.metrics.update(dataset=name, results=out)
    if cfg.record:  # one picture per distance, so a run of one leaves the other's alone
        stem = dataset_files(cfg)[3].name  # the dataset file's stem: size and seed
        for label, rec in records.items():
            fig = fam.trajectory_figure(cfg, {label: rec})
            way = "_waypoints" if _chained(dists[label.split("_")[0]]) else ""
            fig.savefig(results / f"{stem}_{label}{way}_goals.png", dpi=80)
            run.writer.add_figure(f"{label}/trajectories", fig, 0)
    write_json(run.dir / "goals.json", out)
    append_rows(results / "goals.csv", rows)
    run.finish({f"hparam/{d}_{split}_success": r[split]["success"]
                for d, r in out.items() for split in r})
    return out


def _chained(distance):
    return (f" + {len(distance.waypoints_)} waypoints"
            if isinstance(distance, WaypointDistance) else "")


def append_rows(path, rows):
    """Add ``rows`` to the CSV at ``path``, replacing earlier rows of the same key (``_KEY``):
    the same policy on the same episodes."""
    old = []
    if path.exists():
        with open(path, newline="") as fh:
            old = list(csv.DictReader(fh))
    new_keys = {tuple(str(r[k]) for k in _KEY) for r in rows}
    kept = [r for r in old if tuple(r.get(k, "") for k in _KEY) not in new_keys]
    with atomic_path(path) as tmp:
        with open(tmp, "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=_CSV, extrasaction="ignore")
            w.writeheader()
            w.writerows(kept + rows)


def default_settings():
    """The settings strings (goals.csv's column) of the library's default policies, by
    policy kind and distance name: the rows of the report's main table. The reacher's depend
    on the distance, which says how many waypoints it is chained through by default."""
    from types import SimpleNamespace
    reacher = {k: default_of(GoalReacher, k) for k in (
        "k", "k_max", "horizon", "escape_radius", "scale", "follow", "waypoints")}
    network = _network_settings(GoalPolicy().settings)
    out = {}
    for name, kind in _DISTANCE_KINDS.items():
        out["reacher", name] = settings_of(SimpleNamespace(**reacher, distance=kind))
        out["network", name] = network
    return out


#: a network row's fitted step count, the end of its settings string
_STEPS = re.compile(r" steps(\d+)$")


def _settings_key(settings):
    """A settings string without the fitted step count: the steps a fit made within its time
    budget vary from run to run, so seeds of one setting share a row."""
    return _STEPS.sub("", settings)


def write_report(results_root):
    """``results_root/goals.md``: per dataset, distance and policy, the success on the
    validation and on the evaluation tasks, mean over the seeds that ran (dataset seed with
    evaluation seed; their number in brackets), beside the published methods. The library's
    default settings make the main table; other settings (earlier versions, variants) a second
    one."""
    from .families import FAMILIES
    root = Path(results_root)
    path = root / "goals.csv"
    if not path.exists():
        raise ValueError(f"no {path}: python -m train.goals writes it")
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    by = {}
    for r in rows:
        by.setdefault((r["dataset"], r["distance"], r["policy"], _settings_key(r["settings"])),
                      {}).setdefault(r["tasks"], []).append(r)
    anchors_of = {d: a for f in FAMILIES for d, a in f.anchors.items()}
    methods = list(dict.fromkeys(m for (d, *_) in by for m in anchors_of.get(d, {})))
    defaults = default_settings()
    head = ["| dataset | distance | policy | validation | evaluation | tasks 1-5 | "
            "ms a step: the policy's (with the simulator) | "
            "steps fitted | " + " | ".join(methods) + " |",
            "|---|---|---|---|---|---|---|---|" + "---|" * len(methods)]
    main, other = list(head), [h.replace("| policy |", "| policy (settings) |") for h in head]
    for (dataset, dist, policy, settings), splits in sorted(by.items()):
        def mean(split, key):  # over the rows that have it (older rows lack some columns)
            rs = [r for r in splits.get(split, []) if r.get(key)]
            return np.mean([float(r[key]) for r in rs]) if rs else float("nan")
        def ms(split):  # the policy's own, then with the simulator's steps
            own, whole = mean(split, "policy_ms_per_step"), mean(split, "ms_per_step")
            return f"{whole:.2f}" if np.isnan(own) else f"{own:.2f} ({whole:.2f})"
        ev = splits.get("evaluation", [])
        tasks = ""
        if ev:
            per = np.mean([[float(x) for x in r["detail"].split()] for r in ev], axis=0)
            tasks = " ".join(f"{v:.0f}" for v in per)
        cell = {s: (f"{100 * mean(s, 'success'):.1f} ({len(splits[s])})" if s in splits
                    else "") for s in ("validation", "evaluation")}
        fitted = sorted({m.group(1) for r in ev for m in [_STEPS.search(r["settings"])] if m})
        anchors = anchors_of.get(dataset, {})
        is_default = defaults.get((policy, dist)) == settings
        name = policy if is_default else f"{policy} ({settings})"
        (main if is_default else other).append(
            f"| {dataset} | {dist} | {name} | {cell['validation']} | {cell['evaluation']} | "
            f"{tasks} | {ms('evaluation')} | {', '.join(fitted)} | "
            + " | ".join(str(anchors.get(m, "")) for m in methods) + " |")
    out = [f"# {root.name} goal reaching: success (%) of the library's default policies", "",
           f"Written by `python -m train.goals --report` from `{root}/goals.csv`. Ours: "
           "datasets regenerated by OGBench's protocol, the policies as the library's defaults "
           "give them (reacher: `GoalReacher(distance, transitions)`, "
           f"{defaults['reacher', 'exact']}, the network chained through its waypoints: "
           f"{defaults['reacher', 'neural']}; "
           "network: `GoalPolicy().fit(distance, transitions)` with the job's budget, "
           f"{defaults['network', 'exact']}); validation: the family's `validation_tasks` (none an "
           "evaluation task; the settings were chosen on them), evaluation: OGBench's five "
           "tasks, 50 episodes each. Mean over the seeds that ran (dataset seed with evaluation "
           "seed; their number in brackets). Steps fitted: a network's training steps within "
           "its time budget, per seed. The published methods: OGBench's datasets, 8 seeds "
           "(OGBench, Table 2; best later as reported).", ""] + main
    if len(other) > 2:
        out += ["", "## Other settings: earlier versions of the defaults and variants", ""] + other
    report = root / "goals.md"
    with atomic_path(report) as tmp:
        tmp.write_text("\n".join(out) + "\n")
    return report
