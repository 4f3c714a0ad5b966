"""Held-out metrics of a fitted QuasimetricDistance against exact graph distances.

Two splits (see :class:`~tsdl_torch.quasimetric.targets.PairData`): ``pairs/`` (unseen pairs of
training states) and ``trajectories/`` (pairs with states of held-out episodes). Each gets the
loss, the mean absolute and median relative error, Spearman's rank correlation, the unreachable
pairs, and the recall of the true k nearest samples per action (through the candidate pool and
exhaustively). ``seen/`` measures rows the fit trains on; ``triangle_violations`` and
``asymmetry_error`` check the quasimetric's shape.
"""
from __future__ import annotations

import numpy as np
import torch
from scipy.stats import spearmanr

from .losses import pair_loss


def median_rel_error(pred, true):
    """Median of ``|pred - true| / true`` over the pairs with a finite, positive true distance
    (NaN when there is none)."""
    pos = np.isfinite(true) & (true > 0)
    return float(np.median(np.abs(pred[pos] - true[pos]) / true[pos])) if pos.any() else np.nan


def topk_hits(true_order, finite, found):
    """How many of each row's finite true neighbours (``true_order[finite]``) are among the
    ids ``found`` of that row, summed over rows: ``(hits, true neighbours)``.

    Shape:
        true_order, finite: ``(n, k)``; found: ``(n, k')``.
    """
    hit = (true_order[:, :, None] == found[:, None, :]).any(-1) & finite
    return int(hit.sum()), int(finite.sum())


@torch.no_grad()
def evaluate_model(model, data, d_hi, loss="log", loss_gamma=0.99, frozen=None):
    """Held-out metrics on both splits (prefixes ``pairs/`` and ``trajectories/``).

    Parameters
    ----------
    model : QuasimetricDistance
    data : PairData
        The splits, drawn when the fit started.
    d_hi : float
        The hinge level of the loss (:func:`~tsdl_torch.quasimetric.losses.hinge_level`).
    loss, loss_gamma :
        The loss the ``*/loss`` metrics use.
    frozen : dict, optional
        Kept across the evaluations of a stage that trains only the table: the encoder's
        latents and its k-nearest recalls (search never uses the table) are computed at the
        first call and read back from it at the others.

    Returns
    -------
    dict of floats
    """
    model.eval()
    frozen = {} if frozen is None else frozen
    # pairs of table states through the table
    ss = model.state_set(data.gd.graph.states_, frozen.get("Z"))
    frozen["Z"] = ss.Z
    out = {}
    for name, sp in data.splits.items():
        pred = ss.pairs(sp["src"], sp["dst"])
        true = sp["d"]
        out[f"{name}/loss"] = pair_loss(torch.as_tensor(pred), torch.as_tensor(true), loss, d_hi,
                                        loss_gamma).mean().item()
        fin = np.isfinite(true)
        out[f"{name}/mae"] = float(np.abs(pred[fin] - true[fin]).mean()) if fin.any() else np.nan
        out[f"{name}/median_rel_error"] = median_rel_error(pred, true)
        out[f"{name}/spearman"] = float(spearmanr(pred[fin], true[fin]).statistic)
        out[f"{name}/unreachable"] = int((~fin).sum())
        if (~fin).any():
            out[f"{name}/unreachable_above_max"] = float((pred[~fin] > d_hi).mean())
    out["loss/val"] = out["pairs/loss"]
    # the same error on rows the fit trains on (random destinations): near the held-out error
    # the fit is underfitting, far below it overfitting its sources
    rng = np.random.default_rng(0)
    r = rng.integers(len(data.pool_src), size=min(64, len(data.pool_src)))
    c = rng.integers(len(data.train_nodes), size=min(256, len(data.train_nodes)))
    out["seen/median_rel_error"] = median_rel_error(
        ss.pairwise(data.pool_src[r], data.train_nodes[c]),
        data.pool_rows[np.ix_(r, c)].astype(np.float64))
    if "knn" not in frozen:
        frozen["knn"] = _knn_metrics(model, ss, data, r)
    out.update(frozen["knn"])
    # triangle inequality on random triples, asymmetry error among the validation sources
    x, y, z = (rng.integers(len(ss.Z), size=2000) for _ in range(3))
    dxy, dyz, dxz = (ss.pairs(a, b) for a, b in ((x, y), (y, z), (x, z)))
    out["triangle_violations"] = float((dxz > dxy + dyz + 1e-4 * (1 + dxz)).mean())
    src, vv = data.asym
    P = ss.pairwise(src, src)
    both = np.isfinite(vv) & np.isfinite(vv.T)
    np.fill_diagonal(both, False)
    if both.any():
        err = (P - P.T)[both] - (vv[both] - vv.T[both])
        out["asymmetry_error"] = float(np.abs(err).mean())
    return {k: float(v) for k, v in out.items()}  # plain floats: checkpoints load weights_only


def _knn_metrics(model, ss, data, r):
    """The k-nearest recalls of both splits, and of the pool sources ``r`` (whose near pairs
    the fit trains on)."""
    out = {}
    for name in data.splits:
        out[f"{name}/knn_recall"], out[f"{name}/knn_recall_exhaustive"] = knn_recall(
            model, ss, data, data.knn_queries[name][0], data.knn_truth[name])
    rows = np.full((len(r), data.n), np.inf)
    rows[:, data.train_nodes] = data.pool_rows[r]
    out["seen/knn_recall_exhaustive"] = knn_recall(
        model, ss, data, data.pool_src[r], data.true_knn(data.pool_src[r], rows, data.knn_k),
        pooled=False)[1]
    return out


def knn_recall(model, ss, data, src, truth, pooled=True):
    """Recall of the true k nearest training samples (per action) of the graph nodes ``src``:
    ``(through the pool search, exhaustive over all samples)``. ``ss`` is the model's
    :meth:`~QuasimetricDistance.state_set` over the graph's states, ``truth`` from
    :meth:`PairData.true_knn`. Both searches are the k-nearest index's, which searches with
    the encoder even where a table is set; ``pooled=False`` skips the pool search."""
    states = data.gd.graph.states_
    k = data.knn_k
    hits = np.zeros(2)
    total = 0
    for nodes, true_order, finite in truth:
        kk = min(k, len(nodes))
        exhaustive = np.argsort(model.latent_pairwise(ss.Z[src], ss.Z[nodes]), axis=1,
                                kind="stable")[:, :kk]
        pool = (model.index(states[nodes], search="pool").query(states[src], kk)[1] if pooled
                else exhaustive)
        (hp, n), (he, _) = (topk_hits(true_order, finite, f) for f in (pool, exhaustive))
        hits += [hp, he]
        total += n
    return tuple(hits / total) if total else (float("nan"), float("nan"))
