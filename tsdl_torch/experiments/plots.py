"""The figures of chapter 6 from the rows of runs.csv (the chosen setting of each series).

Each point is the mean over seeds (training sets) of a per-cell value, with a band of one
standard deviation over seeds, as in figures 6.1-6.5:

* ``learning_curve.png``: mean test return against training episodes (figs 6.1-6.4, 6.5b);
* ``learning_curve_steps.png``: the same against environment steps used for training (random
  transitions for DkNN, all interaction for PPO/TRPO): the fair axis when episode lengths differ;
* ``max_return.png``: the best test episode's return (fig 6.5c);
* ``ablation.png``: the TSDL weighting schemes and L2 (fig 6.5a), where the sweep ran them;
* ``variants.png``: the remedies for negative rewards beside TSDL and L2, where the sweep ran them;
* ``mean_return.png``: fig 6.5b's name for the learning curve (Lunar Lander).

Matplotlib draws with the Agg canvas (``Figure`` without pyplot): no display, no global state.
"""
from __future__ import annotations

from collections import defaultdict

import numpy as np

from .._io import atomic_path
from .profiles import ABLATION, MAIN, PENDULUM_REWARD_OFFSET, VARIANTS

#: Display names of the series (the report uses them too).
NAMES = dict(tsdl="TSDL-DkNN", l2="L2-DkNN", ppo="PPO", trpo="TRPO", ppo_zoo="PPO (zoo)",
             trpo_zoo="TRPO (zoo)", tsdl_undirected="proportional, undirected",
             tsdl_binary="binary, directed", tsdl_binary_undirected="binary, undirected",
             tsdl_neural="neural TSDL-DkNN", tsdl_normalized="TSDL-DkNN, normalized",
             l2_normalized="L2-DkNN, normalized",
             tsdl_offset=f"TSDL-DkNN, reward + {PENDULUM_REWARD_OFFSET:.2f}")
_ABLATION_NAMES = dict(tsdl="proportional, directed (TSDL)", l2="L2")


def curves(rows, labels, y="mean_return", x="n_episodes"):
    """{label: (x, mean of y over seeds, std of y over seeds)} of the chosen rows, sorted by n."""
    out = {}
    for label in labels:
        by_n = defaultdict(list)
        for row in rows:
            if row["label"] == label and row["chosen"]:
                by_n[row["n_episodes"]].append((row[x], row[y]))
        if not by_n:
            continue
        ns = sorted(by_n)
        xs = np.array([np.mean([p[0] for p in by_n[n]]) for n in ns], dtype=float)
        ys = [np.array([p[1] for p in by_n[n]], dtype=float) for n in ns]
        out[label] = (xs, np.array([v.mean() for v in ys]), np.array([v.std() for v in ys]))
    return out


def _figure(path, data, title, xlabel, ylabel, names, logx=False):
    from .._extras import require
    Figure = require("matplotlib.figure", "the experiment figures").Figure

    fig = Figure(figsize=(6.4, 4.4), layout="constrained")
    ax = fig.subplots()
    for label, (xs, mean, std) in data.items():
        (line,) = ax.plot(xs, mean, marker="o", ms=3, label=names.get(label, label))
        ax.fill_between(xs, mean - std, mean + std, color=line.get_color(), alpha=0.2, lw=0)
        if len(xs) == 1:  # a band of one point is invisible: draw its std as an error bar
            ax.errorbar(xs, mean, yerr=std, color=line.get_color(), capsize=3, lw=1)
    if logx:
        ax.set_xscale("log")
    ax.set(xlabel=xlabel, ylabel=ylabel)
    ax.set_title(title, fontsize=10, wrap=True)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=120)
    return str(path)


def plot_domain(rows, folder, domain):
    """Write the figures of one domain into ``folder``; returns their paths."""
    present = {row["label"] for row in rows}
    main = [lab for lab in MAIN if lab in present] + sorted(
        present - set(MAIN) - set(ABLATION) - set(VARIANTS))  # methods without a fixed place
    band = "mean and std over training sets"
    out = []
    data = curves(rows, main)
    if data:
        out.append(_figure(folder / "learning_curve.png", data, f"{domain}: test return ({band})",
                           "training episodes", "mean test return", NAMES))
        out.append(_figure(folder / "learning_curve_steps.png",
                           curves(rows, main, x="train_env_steps"),
                           f"{domain}: test return ({band})", "environment steps (training)",
                           "mean test return", NAMES, logx=True))
        out.append(_figure(folder / "max_return.png", curves(rows, main, y="max_return"),
                           f"{domain}: best test episode ({band})", "training episodes",
                           "max test return", NAMES))
        if domain == "lunarlander":
            out.append(_figure(folder / "mean_return.png", data,
                               f"{domain}: test return ({band})", "training episodes",
                               "mean test return", NAMES))
    variants = [lab for lab in ABLATION if lab in present]
    if len(set(variants) - {"tsdl", "l2"}) > 0:
        out.append(_figure(folder / "ablation.png", curves(rows, variants),
                           f"{domain}: adjacency and weighting schemes ({band})",
                           "training episodes", "mean test return",
                           dict(NAMES, **_ABLATION_NAMES)))
    variants = [lab for lab in VARIANTS if lab in present]
    if variants:
        out.append(_figure(folder / "variants.png",
                           curves(rows, [lab for lab in ("tsdl", "l2") if lab in present]
                                  + variants),
                           f"{domain}: variants for negative rewards ({band})",
                           "training episodes", "mean test return", NAMES))
    return out
