"""Table 6.1: cost of the exact distance, unsparsified vs sparsified (Acrobot, 100 episodes).

Two series of the ``tsdl`` method on the same training sets, without and with Algorithm 2
(``sparsify_eta``), run through the sweep's resumable machinery. Reported per series:

* learning time: graph build (and sparsification) + DkNN neighbour tables, in seconds, the part
  that replaces the thesis's all-pairs distance matrix (value iteration is not included);
* run time per test episode: mean and std over all test episodes, in seconds;
* states: nodes of the graph the distance is computed on;
* test return: mean and std over all test episodes.

Writes ``results/<domain>/table61.csv`` and ``table61.md``.
"""
from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from .._io import atomic_path
from .config import check
from .methods import Cell, get_method
from .sweep import Entry, ResultStore, execute

THESIS = dict(unsparsified=dict(learn="4074.53", run="36.70 ± 14.59", states="49620"),
              sparsified=dict(learn="684.57", run="6.27 ± 2.58", states="13860"))


def _cells(cfg):
    method = get_method("tsdl")
    out = []
    for name, eta in (("unsparsified", None), ("sparsified", cfg.eta)):
        params = dict(k=cfg.k, sparsify_eta=eta)
        if cfg.epsilon is not None:
            params["epsilon"] = cfg.epsilon
        params = method.resolve(params, cfg.domain)
        for seed in range(cfg.first_seed, cfg.first_seed + cfg.n_seeds):
            cell = Cell(cfg.domain, "tsdl", cfg.n_episodes, seed, params, cfg.test_episodes,
                        cfg.test_seed)
            out.append(Entry(name, f"sparsify_eta={eta}", cell))
    return out


def _pm(values, digits=2):
    v = np.asarray(values, dtype=float)
    return f"{v.mean():.{digits}f} ± {v.std():.{digits}f}"


def run_table61(cfg):
    """Run (or resume) the Table 6.1 cells of ``cfg`` (a Table61Config) and write the table."""
    check(cfg)
    store = ResultStore(Path(cfg.results_root) / cfg.domain)
    entries = _cells(cfg)
    ran, skipped, failures = execute(entries, cfg, lambda d: store)
    rows = []
    for name in ("unsparsified", "sparsified"):
        recs = [store.load(e.cell.id) for e in entries if e.label == name]
        recs = [r["result"] for r in recs if r is not None]
        if not recs:
            continue
        episode_s = [s for r in recs for s in r["test_episode_seconds"]]
        returns = [x for r in recs for x in r["returns"]]
        rows.append(dict(
            variant=name, training_sets=len(recs), n_episodes=cfg.n_episodes,
            learn_seconds_mean=float(np.mean([r["learn_seconds"] for r in recs])),
            learn_seconds_std=float(np.std([r["learn_seconds"] for r in recs])),
            run_seconds_per_episode_mean=float(np.mean(episode_s)),
            run_seconds_per_episode_std=float(np.std(episode_s)),
            states=float(np.mean([r["states"] for r in recs])),
            graph_nodes_before=float(np.mean([r["graph_nodes"] for r in recs])),
            return_mean=float(np.mean(returns)), return_std=float(np.std(returns)),
            test_episodes=len(returns),
            _learn=[r["learn_seconds"] for r in recs], _run=episode_s, _returns=returns))
    root = store.root
    with atomic_path(root / "table61.csv") as tmp:
        with open(tmp, "w", newline="") as fh:
            cols = [k for k in rows[0] if not k.startswith("_")] if rows else ["variant"]
            w = csv.DictWriter(fh, fieldnames=cols, extrasaction="ignore")
            w.writeheader()
            w.writerows(rows)
    names = [r["variant"] for r in rows]
    by = {r["variant"]: r for r in rows}

    def line(title, fmt, thesis_key=None):
        cells = [fmt(by[n]) for n in names]
        if thesis_key:
            cells += [THESIS[n][thesis_key] for n in names]
        return f"| {title} | " + " | ".join(cells) + " |"

    head = names + [f"thesis, {n}" for n in names]
    md = [f"# Table 6.1: {cfg.domain}, {cfg.n_episodes} random episodes, epsilon "
          f"{entries[0].cell.params['epsilon']}, eta {cfg.eta}, k {cfg.k}",
          "",
          "| | " + " | ".join(head) + " |",
          "|---|" + "---|" * len(head),
          line("Learning time (s)", lambda r: _pm(r["_learn"]), "learn"),
          line("Run time per test episode (s)", lambda r: _pm(r["_run"], 3), "run"),
          line("Number of states", lambda r: f"{r['states']:.0f}", "states"),
          "| Test return | " + " | ".join(_pm(by[n]["_returns"], 1) for n in names)
          + " | " + " | ".join("" for _ in names) + " |",
          "",
          f"Learning time: graph build (+ sparsification) + DkNN neighbour tables (bounded "
          f"search), the thesis's column: all-pairs distances. Means and stds over "
          f"{cfg.n_seeds} training set(s) (learning time) and over all test episodes (run "
          f"time, return); {cfg.test_episodes} test episodes per policy."]
    with atomic_path(root / "table61.md") as tmp:
        tmp.write_text("\n".join(md) + "\n")
    return dict(ran=ran, skipped=skipped, failed=failures, csv=str(root / "table61.csv"),
                md=str(root / "table61.md"),
                rows=[{k: v for k, v in r.items() if not k.startswith("_")} for r in rows])
