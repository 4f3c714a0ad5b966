"""Distances between latents, shared by the encoder's latent space and the state table's."""
from __future__ import annotations

import numpy as np
import torch

from . import _kernels
from .heads import IQE


class LatentSpace:
    """Mixin for a module with a ``head``, a ``log_scale`` parameter and a ``device``: the
    distance between two latents is ``exp(log_scale) * head(zx, zy)``.

    The numpy methods run the IQE head through the compiled kernels on the CPU (unless the
    head asks for torch with ``backend="torch"``) and through torch elsewhere.
    """

    def latent_distance(self, zx, zy):
        """Distances between latents (torch).

        Shape:
            zx, zy: ``(..., latent_dim)`` broadcastable -> ``(...)``.
        """
        return self.log_scale.exp() * self.head(zx, zy)

    def _iqe_fast(self):
        return (isinstance(self.head, IQE) and self.head.backend != "torch"
                and self.device.type == "cpu")

    def _iqe_args(self):
        h = self.head
        mix = float(torch.sigmoid(h.mix_logit)) if h.reduction == "maxmean" else 1.0
        return h.n_components, h.component_size, mix, h.reduction == "maxmean"

    @torch.no_grad()
    def latent_pairwise(self, ZX, ZY, chunk=2048):
        """All distances between two sets of latents (numpy).

        Shape:
            ZX: ``(n, latent_dim)``, ZY: ``(m, latent_dim)`` -> ``(n, m)`` float64.
        """
        scale = float(self.log_scale.exp())
        if self._iqe_fast():
            xs, xo = _kernels.sort_components(ZX, self.head.component_size)
            return scale * _kernels.iqe_matrix(xs, xo, ZY, *self._iqe_args())
        zy = torch.as_tensor(ZY, dtype=torch.float32, device=self.device)
        rows = max(1, chunk * 256 // max(1, len(ZY)))
        out = []
        for i in range(0, len(ZX), rows):
            zx = torch.as_tensor(ZX[i:i + rows], dtype=torch.float32, device=self.device)
            out.append(self.latent_distance(zx[:, None], zy[None]).double().cpu().numpy())
        return np.concatenate(out) if out else np.empty((0, len(ZY)))

    @torch.no_grad()
    def latent_pairs(self, ZX, ZY, q, t, chunk=65536):
        """Distances of the listed pairs ``(ZX[q[p]], ZY[t[p]])`` (numpy).

        Shape:
            q, t: ``(p,)`` int -> ``(p,)`` float64.
        """
        if self._iqe_fast():
            # sort only the rows the pairs read: a state set's latents hold every state (a
            # million at 1M), and sorting them all took three times their size
            rows, q = np.unique(q, return_inverse=True)
            xs, xo = _kernels.sort_components(ZX[rows], self.head.component_size)
            return float(self.log_scale.exp()) * _kernels.iqe_pairs(
                xs, xo, ZY, q.astype(np.int64).reshape(-1), t.astype(np.int64),
                *self._iqe_args())
        out = []
        for i in range(0, len(q), chunk):
            zx = torch.as_tensor(ZX[q[i:i + chunk]], dtype=torch.float32, device=self.device)
            zy = torch.as_tensor(ZY[t[i:i + chunk]], dtype=torch.float32, device=self.device)
            out.append(self.latent_distance(zx, zy).double().cpu().numpy())
        return np.concatenate(out) if out else np.empty(0)
