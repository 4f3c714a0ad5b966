"""Estimated cost of a sweep before it runs, from cell costs measured on the 2-core machine.

A cell with n training episodes and T test episodes costs about ``a * n + b * T + OVERHEAD_S``
CPU seconds (one thread), with ``a`` and ``b`` per domain and method measured by
``bench/experiment_cells.py`` (the table in ``docs/experiments.md``; "assumed" there where not
measured). A neural cell also pays its fit (to its ``fit_seconds`` time limit, or its
``fit_steps`` at the measured seconds per step where it has no limit) and the set-up of its
training pairs. Sparsification (Algorithm 2, ``sparsify_eta``) is not in the
measured costs. ``python -m train.experiments --estimate [--quick] ...`` prints
the estimate of any sweep config, so the profile sizes in the docs can be checked rather than
trusted.
"""
from __future__ import annotations

from collections import defaultdict

#: CPU seconds per training episode (a) and per test episode (b): domain -> cost key -> (a, b).
#: PPO/TRPO's b at n = 100-200 includes the long episodes of a trained agent. The zoo presets'
#: b is the thesis preset's (not measured), as are Catcher's and Pendulum's zoo a. The neural
#: distance's b was measured on CartPole (0.18 s for a 159-step episode, scaled to 200 steps);
#: elsewhere it is assumed to be 5 times the exact distance's.
CELL_COST = {
    "cartpole": dict(tsdl=(0.014, 0.04), l2=(0.004, 0.03), ppo=(0.10, 0.05), trpo=(0.085, 0.05),
                     ppo_zoo=(0.013, 0.05), trpo_zoo=(0.010, 0.05), tsdl_neural=(0.014, 0.23)),
    "catcher": dict(tsdl=(0.008, 0.02), l2=(0.002, 0.008), ppo=(0.03, 0.015),
                    trpo=(0.025, 0.012), ppo_zoo=(0.015, 0.015), trpo_zoo=(0.015, 0.012),
                    tsdl_neural=(0.008, 0.10)),
    "acrobot": dict(tsdl=(0.053, 0.18), l2=(0.11, 0.035), ppo=(0.22, 0.15), trpo=(0.16, 0.15),
                    ppo_zoo=(0.09, 0.15), trpo_zoo=(0.145, 0.15), tsdl_neural=(0.053, 0.90)),
    "pendulum": dict(tsdl=(0.038, 0.10), l2=(0.045, 0.09), ppo=(0.16, 0.06), trpo=(0.11, 0.06),
                     ppo_zoo=(0.1, 0.06), trpo_zoo=(0.1, 0.06), tsdl_neural=(0.038, 0.50)),
    "lunarlander": dict(tsdl=(0.03, 0.08), l2=(0.028, 0.06), ppo=(0.15, 0.06),
                        trpo=(0.07, 0.06), ppo_zoo=(0.02, 0.06), trpo_zoo=(0.05, 0.06),
                        tsdl_neural=(0.03, 0.40)),
}
#: CPU seconds per optimisation step of a neural fit (one thread), for fits without a time limit
#: (measured: a CartPole cell at n = 100, 4,000 steps, 649 CPU s in all).
NEURAL_STEP_S = 0.15
#: Start-up of a worker's cell (imports are shared, the env and the logger are not).
OVERHEAD_S = 0.5
#: A neural cell's training-pair set-up and network-based DkNN tables, beyond its fit (measured:
#: 14 s at CartPole n = 50, 50 fit steps included).
NEURAL_SETUP_S = 15.0


def cost_key(cell):
    """The CELL_COST entry of a cell: its method, with ``_zoo`` for PPO/TRPO's zoo preset."""
    if cell.method in ("ppo", "trpo") and cell.params.get("preset") == "zoo":
        return f"{cell.method}_zoo"
    return cell.method


def cell_seconds(cell):
    """Estimated CPU seconds of one cell; None for a method without measured costs."""
    a, b = CELL_COST.get(cell.domain, {}).get(cost_key(cell), (None, None))
    if a is None:
        return None
    seconds = a * cell.n_episodes + b * cell.test_episodes + OVERHEAD_S
    if cell.method == "tsdl_neural":  # a time limit is reached before fit_steps, if there is one
        limit = cell.params["fit_seconds"]
        fit = cell.params["fit_steps"] * NEURAL_STEP_S
        seconds += (fit if limit is None else min(limit, fit)) + NEURAL_SETUP_S
    return seconds


def estimate(entries, n_cores=2):
    """CPU seconds per (domain, series) and in all for the distinct cells of ``entries``, and the
    minutes on ``n_cores`` cores; methods without measured costs are listed under ``unknown``."""
    seen, series, unknown = set(), defaultdict(lambda: [0, 0.0]), set()
    for e in entries:
        if e.cell.id in seen:
            continue
        seen.add(e.cell.id)
        seconds = cell_seconds(e.cell)
        if seconds is None:
            unknown.add(e.cell.method)
            seconds = OVERHEAD_S
        row = series[(e.cell.domain, e.label)]
        row[0] += 1
        row[1] += seconds
    domains = defaultdict(float)
    for (domain, _), (_, seconds) in series.items():
        domains[domain] += seconds
    total = sum(domains.values())
    return dict(cpu_seconds=total, minutes=total / n_cores / 60, n_cores=n_cores,
                cells=len(seen), domains=dict(domains),
                series={f"{d}/{lab}": dict(cells=c, cpu_seconds=s)
                        for (d, lab), (c, s) in series.items()},
                unknown=sorted(unknown))
