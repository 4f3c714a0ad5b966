"""Figures for TensorBoard: the learned distance field next to the exact one."""
from __future__ import annotations

import numpy as np


def distance_field_figure(model, graph_distance, source_node, max_points=20000, seed=0):
    """Distances from one state to the others, learned vs exact, on a 2-D PCA projection."""
    from .._extras import require
    matplotlib = require("matplotlib", "the distance-field figure")
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    g = graph_distance.graph
    rng = np.random.default_rng(seed)
    idx = rng.choice(g.n_nodes, min(max_points, g.n_nodes), replace=False)
    z = (g.states_ - g.states_.mean(0)) / np.where(g.states_.std(0) > 0, g.states_.std(0), 1)
    _, _, vt = np.linalg.svd(z[idx], full_matrices=False)
    xy = z @ vt[:2].T
    src = g.states_[[source_node]]
    learned = model.pairwise(src, g.states_[idx])[0]
    exact = graph_distance.pairwise(src, g.states_[idx])[0]
    finite = np.isfinite(exact)
    hi = np.percentile(exact[finite], 95) if finite.any() else 1.0
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.2), constrained_layout=True)
    for ax, vals, title in ((axes[0], learned, "learned"), (axes[1], exact, "exact (graph)")):
        shown = np.where(np.isfinite(vals), vals, hi)
        sc = ax.scatter(xy[idx, 0], xy[idx, 1], c=np.minimum(shown, hi), s=2, cmap="viridis",
                        vmin=0, vmax=hi)
        ax.scatter(xy[source_node, 0], xy[source_node, 1], marker="*", s=200, c="red")
        ax.set_title(f"{title} distance from the red state")
        ax.set_xlabel("PC 1")
        ax.set_ylabel("PC 2")
    fig.colorbar(sc, ax=axes, shrink=0.9, label="transitions (unreachable at the top)")
    return fig
