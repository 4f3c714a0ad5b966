"""The sweep: series x training episodes x seeds x parameter grids, resumable, on any backend.

Layout of ``results/<domain>/``:

* ``cells/<cell_id>.json``: one file per finished cell (the cell and its result), written
  atomically the moment the cell finishes. A rerun skips every cell whose file exists, so a
  killed sweep loses only the cells that were running. Cell ids are deterministic (a hash of
  domain, method, n, seed, params and the test episodes), so the same cell is never run twice,
  even by two series or two profiles that share it.
* ``failed/<cell_id>.txt``: the traceback of a cell that raised (it is retried by the next run).
* ``runs.csv``: one row per (series, cell) of this sweep, rewritten atomically after every
  finished cell; ``chosen`` marks the setting of each series's swept parameters with the best
  mean return over all its cells (the thesis's "best-performing parameter set").
* the figures (:mod:`.plots`), after the sweep.

TensorBoard events of every cell go to ``runs/<domain>/<cell_id>/``.
"""
from __future__ import annotations

import csv
import itertools
import json
import time
import warnings
from collections import defaultdict
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import yaml

from .._io import atomic_path, write_json
from ..config import config_dict
from . import rl  # noqa: F401  (registers ppo and trpo)
from .backends import BACKEND_FUNCS
from .config import check
from .cost import OVERHEAD_S, cell_seconds
from .methods import THESIS_EPSILON, Cell, get_method
from .profiles import DOMAIN_ORDER, PROFILES, series


@dataclass
class Entry:
    """A cell as seen by one series: ``setting`` identifies the values of its swept parameters."""

    label: str
    setting: str
    cell: Cell


def _grid(cfg, profile, domain, s):
    """(fixed params, {param: values}) of series ``s`` on ``domain``: the series's own, then the
    profile's override for it, then the config's ``method_params``, each winning over the last."""
    method = get_method(s.method)
    over = dict(profile.override(domain, s.label).params)
    if cfg.epsilon_factors:  # a grid the config asks for beats the profile's fixed value
        over.pop("epsilon", None)
    if cfg.ks:
        over.pop("k", None)
    fixed, grid = dict(s.fixed, **over), {}
    factors = cfg.epsilon_factors or profile.override(domain, s.label).epsilon_factors \
        or profile.epsilon_factors
    if "epsilon" in method.defaults and "epsilon" not in fixed and domain in THESIS_EPSILON:
        grid["epsilon"] = [round(THESIS_EPSILON[domain] * f, 6) for f in factors]
    if "k" in method.defaults and "k" not in fixed:
        grid["k"] = list(cfg.ks or profile.ks)
    for key, value in ((cfg.method_params or {}).get(s.label) or {}).items():
        grid.pop(key, None)
        fixed.pop(key, None)
        if isinstance(value, list):
            if not value:
                raise ValueError(f"config key 'method_params': the values of {s.label}.{key} "
                                 f"must not be empty")
            grid[key] = value
        else:
            fixed[key] = value
    method.resolve(fixed, domain)  # unknown names and wrong types fail before any cell runs
    return fixed, grid


def _labels(cfg, profile, domain):
    labels = list(cfg.methods or profile.methods[domain])
    return labels + [lab for lab in cfg.add_methods or () if lab not in labels]


def plan(cfg, domain):
    """Every (series, cell) of the sweep on ``domain``, in a deterministic order."""
    profile = PROFILES[cfg.profile]
    labels = _labels(cfg, profile, domain)
    test_episodes = cfg.test_episodes or profile.test_episodes[domain]
    # With domain=all, method_params may name a series that only some domains run.
    domains = DOMAIN_ORDER if cfg.domain == "all" else [domain]
    run = sorted({lab for d in domains for lab in _labels(cfg, profile, d)})
    unknown = sorted(set(cfg.method_params or {}) - set(run))
    if unknown:
        raise ValueError(f"config key 'method_params' names series {unknown} that this sweep "
                         f"does not run; it runs {run}")
    entries = []
    for label in labels:
        s = series(label)
        method = get_method(s.method)
        fixed, grid = _grid(cfg, profile, domain, s)
        over = profile.override(domain, label)
        sizes = cfg.sizes or list(over.sizes or profile.sizes[domain])
        n_seeds = cfg.n_seeds or over.n_seeds or profile.n_seeds
        seeds = range(cfg.first_seed, cfg.first_seed + n_seeds)
        keys = sorted(grid)
        for values in itertools.product(*(grid[k] for k in keys)):
            swept = dict(zip(keys, values))
            params = method.resolve(dict(fixed, **swept), domain)
            setting = ",".join(f"{k}={_text(swept[k])}" for k in keys)
            for n, seed in itertools.product(sizes, seeds):
                cell = Cell(domain, s.method, int(n), int(seed), params, int(test_episodes),
                            int(cfg.test_seed))
                entries.append(Entry(label, setting, cell))
    return entries


def _text(value):
    return json.dumps(value, sort_keys=True) if isinstance(value, (dict, list)) else str(value)


class ResultStore:
    """``results/<domain>/cells/<cell_id>.json``: one atomically written file per finished cell."""

    def __init__(self, root):
        self.root = Path(root)
        self.cells = self.root / "cells"
        self.failed = self.root / "failed"
        self._cache = {}  # id -> record: runs.csv is rebuilt often, the files are read once

    def path(self, cell_id):
        return self.cells / f"{cell_id}.json"

    def load(self, cell_id):
        """The stored record of a cell; None if it has not finished (or its file is unreadable)."""
        if cell_id not in self._cache:
            try:
                self._cache[cell_id] = json.loads(self.path(cell_id).read_text())
            except (OSError, ValueError):
                return None
        return self._cache[cell_id]

    def write(self, cell, result):
        record = dict(id=cell.id, cell=asdict(cell), result=result, finished=time.time())
        write_json(self.path(cell.id), record)
        self._cache.pop(cell.id, None)  # load() reads it back as any later run will
        (self.failed / f"{cell.id}.txt").unlink(missing_ok=True)
        return record

    def write_failure(self, cell, text):
        self.failed.mkdir(parents=True, exist_ok=True)
        with atomic_path(self.failed / f"{cell.id}.txt") as tmp:
            tmp.write_text(text)


def execute(entries, runner, store_of, on_result=None):
    """Run the cells of ``entries`` not yet stored; returns (ran, skipped, failures).

    ``runner`` is a RunnerConfig, ``store_of(domain)`` the ResultStore of a domain and
    ``on_result(domain)`` is called after each stored cell (to refresh that domain's CSV).
    """
    from tqdm.auto import tqdm

    cells = {}
    for e in entries:
        cells.setdefault(e.cell.id, e.cell)
    todo = [c for cid, c in cells.items()
            if not runner.resume or store_of(c.domain).load(cid) is None]
    # Largest budgets first: the pool then ends with short cells and its workers finish together.
    todo.sort(key=lambda c: -c.n_episodes)
    tasks = [(c, get_method(c.method),
              Path(runner.run_root) / c.domain / c.id if runner.tensorboard else None)
             for c in todo]
    failures = []
    # The bar advances by each cell's estimated cost, not by one: cells differ 100-fold in cost
    # and run largest first, so a count-based time left would be far off for most of the sweep.
    cost = {cid: cell_seconds(c) or OVERHEAD_S for cid, c in cells.items()}
    done = len(cells) - len(todo)

    def desc():
        return f"sweep {done}/{len(cells)} cells" + (f", {len(failures)} failed" if failures else "")

    bar = tqdm(total=sum(cost.values()), initial=sum(cost.values()) - sum(cost[c.id] for c in todo),
               desc=desc(), disable=not runner.progress, dynamic_ncols=True,
               bar_format="{desc}: {percentage:3.0f}%|{bar}| [{elapsed}<{remaining}]")
    try:
        backend = BACKEND_FUNCS[runner.backend]
        for (cell, _, _), status, payload in backend(tasks, runner.n_workers, runner.ray_address):
            store = store_of(cell.domain)
            if status == "ok":
                store.write(cell, payload)
                if on_result is not None:
                    on_result(cell.domain)
            else:
                store.write_failure(cell, payload)
                failures.append(dict(id=cell.id, domain=cell.domain, error=payload))
                bar.write(f"cell {cell.id} ({cell.domain}) failed:\n{payload}")
            done += 1
            bar.set_description_str(desc(), refresh=False)
            bar.update(cost[cell.id])
    finally:
        bar.close()
    return len(todo), len(cells) - len(todo), failures


# -- the table of results ---------------------------------------------------------------------
_FIRST = ("label", "method", "n_episodes", "seed", "mean_return", "std_return", "max_return",
          "min_return", "train_env_steps", "train_episodes", "wall_seconds", "cpu_seconds",
          "train_seconds",
          "test_seconds", "seconds_per_test_episode", "chosen", "setting", "test_episodes",
          "cell_id", "profile")
_RENAME = dict(mean="mean_return", std="std_return", max="max_return", min="min_return",
               seconds_per_episode="seconds_per_test_episode")


def table(entries, store, profile=""):
    """The rows of runs.csv for the finished cells of ``entries``, with the ``chosen`` flag and
    the name of the sweep's ``profile`` (the report says which profile produced its numbers)."""
    rows = []
    for e in entries:
        rec = store.load(e.cell.id)
        if rec is None:
            continue
        res = rec["result"]
        row = dict(label=e.label, method=e.cell.method, n_episodes=e.cell.n_episodes,
                   seed=e.cell.seed, setting=e.setting, test_episodes=e.cell.test_episodes,
                   cell_id=e.cell.id, profile=profile)
        for key, value in res.items():
            if isinstance(value, (list, dict)):
                continue  # per-episode lists stay in the cell's JSON
            row[_RENAME.get(key, key)] = value
        for key, value in e.cell.params.items():
            row[f"param_{key}"] = value if not isinstance(value, dict) else json.dumps(value)
        rows.append(row)
    chosen = choose(rows)
    for row in rows:
        row["chosen"] = (row["label"], row["setting"]) in chosen
    return rows


def choose(rows):
    """{(label, setting)}: per series, the setting with the best mean return over its cells.

    Only settings with the most finished cells of their series compete, so a partly finished
    sweep does not prefer a setting for having run only its easy cells; ties go to the first.
    """
    by = defaultdict(lambda: defaultdict(list))
    for row in rows:
        by[row["label"]][row["setting"]].append(row["mean_return"])
    out = set()
    for label, settings in by.items():
        most = max(len(v) for v in settings.values())
        best = max((s for s, v in settings.items() if len(v) == most),
                   key=lambda s: np.mean(settings[s]))
        out.add((label, best))
    return out


def write_csv(path, rows):
    cols = list(_FIRST)
    for row in rows:
        cols += [k for k in row if k not in cols and not k.startswith("param_")]
    for row in rows:
        cols += [k for k in row if k not in cols]
    with atomic_path(path) as tmp:
        with open(tmp, "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=cols, restval="")
            w.writeheader()
            w.writerows(rows)


# -- the job ----------------------------------------------------------------------------------
_CSV_EVERY_S = 5.0


def run_sweep(cfg):
    """Run the sweep of ``cfg`` (an ExperimentConfig); returns a summary per domain.

    Finished cells are skipped (``resume``), failed ones are reported in the summary (and in
    ``results/<domain>/failed/``) without stopping the others.
    """
    check(cfg)
    domains = list(DOMAIN_ORDER) if cfg.domain == "all" else [cfg.domain]
    plans = {d: plan(cfg, d) for d in domains}
    stores = {d: ResultStore(Path(cfg.results_root) / d) for d in domains}
    for d in domains:  # the resolved config beside the results it produced
        stores[d].root.mkdir(parents=True, exist_ok=True)
        with atomic_path(stores[d].root / "config.yaml") as tmp:
            tmp.write_text(yaml.safe_dump(config_dict(cfg), sort_keys=True))

    last = {}

    def refresh(domain):  # at most every few seconds: a sweep may finish several cells a second
        if time.monotonic() - last.get(domain, -1e9) >= _CSV_EVERY_S:
            write_csv(stores[domain].root / "runs.csv",
                      table(plans[domain], stores[domain], cfg.profile))
            last[domain] = time.monotonic()

    entries = [e for d in domains for e in plans[d]]
    ran, skipped, failures = execute(entries, cfg, stores.__getitem__, refresh)
    summary = dict(ran=ran, skipped=skipped, failed=failures, domains={})
    for d in domains:
        rows = table(plans[d], stores[d], cfg.profile)
        write_csv(stores[d].root / "runs.csv", rows)
        figures = []
        if cfg.plots and rows:
            from .plots import plot_domain
            figures = plot_domain(rows, stores[d].root, d)
        summary["domains"][d] = dict(cells=len({e.cell.id for e in plans[d]}), rows=len(rows),
                                     csv=str(stores[d].root / "runs.csv"), figures=figures)
    if failures:
        warnings.warn(f"{len(failures)} cell(s) failed; see results/<domain>/failed/ and rerun "
                      f"to retry them", RuntimeWarning, stacklevel=2)
    return summary
