"""The sweep: series x training episodes x seeds x parameter grids, resumable, on any backend.

Layout of ``results/<domain>/``:

* ``cells/<cell_id>.json``: one file per finished cell (the cell and its result), written
  atomically the moment the cell finishes. A rerun skips every cell whose file exists, so a
  killed sweep loses only the cells that were running. Cell ids are deterministic (a hash of
  domain, method, n, seed, params and the test episodes), so the same cell is never run twice,
  even by two series or two profiles that share it.
* ``failed/<cell_id>.txt``: the traceback of a cell that raised (it is retried by the next run).
  ``cells/`` and ``failed/`` are not committed; instead a sweep first imports every row of an
  existing ``runs.csv`` whose cell has no file (:meth:`ResultStore.import_csv`), so a fresh
  clone extends the committed results rather than rerunning them.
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
    """A cell as seen by one series: ``setting`` identifies the values of its swept parameters.
    ``competes`` is False for a cell of the k stage (a k other than the series's chosen one):
    it is in runs.csv, but its setting is never the series's chosen one."""

    label: str
    setting: str
    cell: Cell
    competes: bool = True


def _grid(cfg, profile, domain, s):
    """(fixed params, {param: values}) of series ``s`` on ``domain``: the series's own, then the
    profile's override for it, then the config's ``method_params``, each winning over the last."""
    method = get_method(s.method)
    override = profile.override(domain, s.label)
    over = dict(override.params)
    if cfg.epsilon_factors:  # a grid the config asks for beats the profile's fixed value
        over.pop("epsilon", None)
    if cfg.ks:
        over.pop("k", None)
    fixed, grid = dict(s.fixed, **over), {}
    factors = cfg.epsilon_factors or override.epsilon_factors or profile.epsilon_factors
    if "epsilon" in method.defaults and "epsilon" not in fixed and domain in THESIS_EPSILON:
        eps = [round(THESIS_EPSILON[domain] * f, 6) for f in factors]
        extra = () if cfg.epsilon_factors else override.epsilons
        grid["epsilon"] = sorted(set(eps) | {round(float(e), 6) for e in extra})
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


def plan(cfg, domain, store=None):
    """Every (series, cell) of the sweep on ``domain``, in a deterministic order.

    Where the profile chooses k at one size (``k_size``, n = 100 in the full profile) and a
    series sweeps several k, the plan has three stages, each planned once the one before has
    finished in ``store``: (1) the middle k of the grid (the base) over the rest of the grid at
    every size; (2) the other k at ``k_size``, with the setting that was best there in stage 1;
    (3) if another k beat the base at ``k_size``, that k over the rest of the grid at every
    size. Only the chosen k's cells compete for the series's chosen setting. Without a store
    (an estimate) the plan stops after stage 2, as if the base k won.
    """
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
    k_size = profile.k_size if cfg.k_size is None else (cfg.k_size or None)
    entries = []
    for label in labels:
        s = series(label)
        method = get_method(s.method)
        fixed, grid = _grid(cfg, profile, domain, s)
        over = profile.override(domain, label)
        sizes = [int(n) for n in cfg.sizes or over.sizes or profile.sizes[domain]]
        n_seeds = cfg.n_seeds or over.n_seeds or profile.n_seeds
        seeds = range(cfg.first_seed, cfg.first_seed + n_seeds)
        keys = sorted(grid)

        def add(values, ns, competes=True):
            swept = dict(zip(keys, values))
            params = method.resolve(dict(fixed, **swept), domain)
            setting = ",".join(f"{k}={_text(swept[k])}" for k in keys)
            new = [Entry(label, setting, Cell(domain, s.method, n, int(seed), params,
                                              int(test_episodes), int(cfg.test_seed)), competes)
                   for n, seed in itertools.product(ns, seeds)]
            entries.extend(new)
            return new

        ks = grid.get("k", [])
        if not (k_size and len(ks) > 1 and k_size in sizes):
            for values in itertools.product(*(grid[k] for k in keys)):
                add(values, sizes)
            continue
        at = keys.index("k")
        combos = list(itertools.product(*(grid[k] for k in keys)))
        base = ks[len(ks) // 2]
        stage1 = {v: add(v, sizes) for v in combos if v[at] == base}
        best = _best_at(stage1, k_size, store)
        if best is None and store is not None:
            continue
        best = best or next(iter(stage1))
        stage2 = {best: stage1[best]}
        stage2.update({v: add(v, [k_size], competes=False) for v in combos
                       if v[at] != base and all(v[i] == best[i] for i in range(len(v)) if i != at)})
        if store is None:
            continue
        won = _best_at(stage2, k_size, store)
        if won is None or won[at] == base:
            continue
        for e in entries:  # the base k's cells stay, but no longer compete
            if e.label == label and e.cell.params["k"] == base:
                e.competes = False
        for e in stage2[won]:
            e.competes = True
        for v in combos:
            if v[at] == won[at]:
                ns = [n for n in sizes if n != k_size] if v == won else sizes
                add(v, ns)
    return entries


def _best_at(groups, n, store):
    """The key of ``groups`` ({values: entries}) whose finished cells at size ``n`` have the best
    mean return (ties to the first); None without a store or while one of them is unfinished."""
    if store is None:
        return None
    means = {}
    for key, group in groups.items():
        recs = [store.load(e.cell.id) for e in group if e.cell.n_episodes == n]
        if not recs or any(r is None for r in recs):
            return None
        means[key] = float(np.mean([r["result"]["mean"] for r in recs]))
    return max(means, key=means.get)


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

    def import_csv(self, path=None):
        """Write a cell file for every row of ``runs.csv`` (default: the one in this folder)
        whose cell has none; returns how many. Such a record holds the row's scalars only (the
        per-episode lists stay with whoever ran the cell) and says ``imported="runs.csv"``."""
        path = Path(path) if path is not None else self.root / "runs.csv"
        if not path.exists():
            return 0
        with open(path, newline="") as fh:
            rows = list(csv.DictReader(fh))
        count = 0
        for row in rows:
            cid = row.get("cell_id")
            if not cid or self.path(cid).exists():
                continue
            result = {_UNNAME.get(k, k): _parse(v) for k, v in row.items()
                      if v != "" and k not in _ROW_ONLY and not k.startswith("param_")}
            write_json(self.path(cid), dict(id=cid, result=result, imported="runs.csv",
                                            finished=time.time()))
            count += 1
        return count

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
          "test_seconds", "seconds_per_test_episode", "chosen", "competes", "setting",
          "test_episodes", "cell_id", "profile")
_RENAME = dict(mean="mean_return", std="std_return", max="max_return", min="min_return",
               seconds_per_episode="seconds_per_test_episode")
_UNNAME = {v: k for k, v in _RENAME.items()}
#: Columns of runs.csv that describe the row (series, cell), not the cell's result.
_ROW_ONLY = ("label", "method", "n_episodes", "seed", "setting", "test_episodes", "cell_id",
             "profile", "chosen", "competes")


def _parse(text):
    """A runs.csv value back to a number or a bool where it is one."""
    if text in ("True", "False"):
        return text == "True"
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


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
                   cell_id=e.cell.id, profile=profile, competes=e.competes)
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
    Rows with ``competes`` False (the k stage's other k) never do.
    """
    by = defaultdict(lambda: defaultdict(list))
    for row in rows:
        if row.get("competes", True):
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


def _stores(cfg):
    """The domains of ``cfg`` and their ResultStores, with runs.csv imported (``resume``) and the
    resolved config written beside the results it produces."""
    domains = list(DOMAIN_ORDER) if cfg.domain == "all" else [cfg.domain]
    stores = {d: ResultStore(Path(cfg.results_root) / d) for d in domains}
    for d in domains:
        stores[d].root.mkdir(parents=True, exist_ok=True)
        if cfg.resume:
            stores[d].import_csv()
        with atomic_path(stores[d].root / "config.yaml") as tmp:
            tmp.write_text(yaml.safe_dump(config_dict(cfg), sort_keys=True))
    return domains, stores


def _write_tables(cfg, plans, stores):
    """runs.csv and the figures of every domain, from its finished cells."""
    out = {}
    for d, entries in plans.items():
        rows = table(entries, stores[d], cfg.profile)
        write_csv(stores[d].root / "runs.csv", rows)
        figures = []
        if cfg.plots and rows:
            from .plots import plot_domain
            figures = plot_domain(rows, stores[d].root, d)
        out[d] = dict(cells=len({e.cell.id for e in entries}), rows=len(rows),
                      csv=str(stores[d].root / "runs.csv"), figures=figures)
    return out


def write_tables(cfg):
    """Rewrite runs.csv and the figures of ``cfg``'s sweep from the cells already finished,
    running none (after a killed sweep, or to publish part of one); returns a summary."""
    check(cfg)
    domains, stores = _stores(cfg)
    return dict(domains=_write_tables(cfg, {d: plan(cfg, d, stores[d]) for d in domains},
                                      stores))


def run_sweep(cfg):
    """Run the sweep of ``cfg`` (an ExperimentConfig); returns a summary per domain.

    Finished cells are skipped (``resume``), failed ones are reported in the summary (and in
    ``results/<domain>/failed/``) without stopping the others.
    """
    check(cfg)
    domains, stores = _stores(cfg)
    plans = {d: plan(cfg, d, stores[d]) for d in domains}

    last = {}

    def refresh(domain):  # at most every few seconds: a sweep may finish several cells a second
        if time.monotonic() - last.get(domain, -1e9) >= _CSV_EVERY_S:
            write_csv(stores[domain].root / "runs.csv",
                      table(plans[domain], stores[domain], cfg.profile))
            last[domain] = time.monotonic()

    # The k stages (plan's docstring): plan again after each run until the plan stops growing.
    ran, skipped, failures = 0, None, []
    while True:
        entries = [e for d in domains for e in plans[d]]
        r, sk, f = execute(entries, cfg, stores.__getitem__, refresh)
        ran, failures = ran + r, failures + f
        skipped = sk if skipped is None else skipped  # those finished before this run
        again = {d: plan(cfg, d, stores[d]) for d in domains}
        if all(len(again[d]) == len(plans[d]) for d in domains):
            plans.update(again)  # the competes flags may have changed with the last stage
            break
        plans.update(again)
    summary = dict(ran=ran, skipped=skipped, failed=failures,
                   domains=_write_tables(cfg, plans, stores))
    if failures:
        warnings.warn(f"{len(failures)} cell(s) failed; see results/<domain>/failed/ and rerun "
                      f"to retry them", RuntimeWarning, stacklevel=2)
    return summary
