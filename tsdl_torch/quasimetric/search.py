"""k-nearest search over a fixed set of targets in a learned latent space: a candidate pool
found by matrix products in latent L2, re-ranked by the head (or an exhaustive pass)."""
from __future__ import annotations

import numpy as np
import torch

from ..distances import NeighborIndex, _check_k

SEARCHES = ("auto", "pool", "exhaustive")


class LatentIndex(NeighborIndex):
    """Targets encoded once; queries re-rank a latent-space candidate pool (or go exhaustive).

    Made by :meth:`QuasimetricDistance.index`; see there for ``search`` and ``pool``.
    """

    def __init__(self, model, targets, search, pool):
        self.model = model
        self.n_targets = len(targets)
        self.search, self.pool = search, pool
        self.latents_ = model.latents(targets)
        # the candidate space: the principal axes of the target latents that hold all but 1e-4
        # of their variance (a trained encoder's latents are nearly flat), so a query reads a
        # few MB instead of the whole latent table
        Z = self.latents_
        self._mean = Z.mean(0) if len(targets) else np.zeros(Z.shape[1])
        # the scatter matrix and the projection in chunks: no centred copy of a table that
        # holds a million latents
        chunks = range(0, len(Z), 65536)
        scatter = sum((Z[i:i + 65536] - self._mean).T @ (Z[i:i + 65536] - self._mean)
                      for i in chunks) if len(Z) else np.zeros((Z.shape[1],) * 2)
        w, V = np.linalg.eigh(scatter)
        w, V = w[::-1], V[:, ::-1]
        total = w.sum()
        r = int(np.searchsorted(np.cumsum(w) / total, 1 - 1e-4) + 1) if total > 0 else 1
        self._axes = np.ascontiguousarray(V[:, :min(r, len(w))])
        proj = np.concatenate([(Z[i:i + 65536] - self._mean) @ self._axes for i in chunks]) \
            if len(Z) else np.zeros((0, self._axes.shape[1]))
        self._z = torch.as_tensor(proj, dtype=torch.float32, device=model.device)
        self._z_sq = (self._z * self._z).sum(1)

    def candidates(self, ZX, c, chunk_entries=1 << 24):
        """The ``c`` targets nearest to each query latent in L2 (on the principal axes of the
        target latents).

        IQE and MRN are bounded above by a multiple of the latent L1 (and so L2) distance, and
        a trained encoder places a state's nearest targets among its latent L2 neighbours; one
        matrix product per chunk of queries finds those, on the model's device.

        Shape:
            ZX: ``(n, latent_dim)`` -> ``(n, c)`` target ids.
        """
        rows = max(1, chunk_entries // max(1, self.n_targets))
        P = (ZX - self._mean) @ self._axes
        out = []
        for s in range(0, len(ZX), rows):
            q = torch.as_tensor(P[s:s + rows], dtype=torch.float32, device=self._z.device)
            # |q|^2 is the same along a row and does not change the ranking
            d2 = self._z_sq[None] - 2.0 * (q @ self._z.T)
            out.append(torch.topk(d2, c, dim=1, largest=False, sorted=False).indices.cpu().numpy())
        return np.concatenate(out).astype(np.int64) if out else np.empty((0, c), np.int64)

    def query(self, X, k):
        _check_k(k)
        X = self.model._states(X, "X")
        ZX = self.model.latents(X)
        n, m = len(X), self.n_targets
        kk = min(k, m)
        # a query costs a pass over every target exhaustively, over `pool` of them otherwise
        small = m <= max(self.model.config["exhaustive_targets"], self.pool)
        if self.search == "exhaustive" or (self.search == "auto" and small):
            d = np.empty((n, kk))
            i = np.empty((n, kk), np.int64)
            rows = max(1, 2_000_000 // max(m, 1))
            for s in range(0, n, rows):
                D = self.model.latent_pairwise(ZX[s:s + rows], self.latents_)
                d[s:s + rows], i[s:s + rows] = topk(D, kk)
        else:
            c = min(max(self.pool, kk), m)
            cand = self.candidates(ZX, c)
            q = np.repeat(np.arange(n), c)
            D = self.model.latent_pairs(ZX, self.latents_, q, cand.ravel()).reshape(n, c)
            dd, jj = topk(D, kk)
            d, i = dd, np.take_along_axis(cand, jj, 1)
        if kk < k:  # fewer targets than k: pad as the interface says
            d = np.concatenate([d, np.full((n, k - kk), np.inf)], 1)
            i = np.concatenate([i, np.full((n, k - kk), -1, np.int64)], 1)
        return d, i


def topk(D, k):
    """The k smallest entries of each row, sorted (ties by column).

    Shape:
        D: ``(n, m)``, ``k <= m`` -> values ``(n, k)``, columns ``(n, k)``.
    """
    if k < D.shape[1]:
        part = np.argpartition(D, k - 1, axis=1)[:, :k]
    else:
        part = np.broadcast_to(np.arange(D.shape[1]), D.shape).copy()
    vals = np.take_along_axis(D, part, 1)
    order = np.argsort(vals, axis=1, kind="stable")
    idx = np.take_along_axis(part, order, 1)
    return np.take_along_axis(D, idx, 1), idx
