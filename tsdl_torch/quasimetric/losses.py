"""The regression losses of the neural quasimetric, with their treatment of unreachable pairs."""
from __future__ import annotations

import math

import numpy as np
import torch

#: "log" (default): MSE of log(1 + d) on finite pairs; "mse": MSE of d on finite pairs (both
#: with a hinge pushing unreachable pairs above the largest finite distance); "discounted": MSE
#: of gamma^d, unreachable pairs have target 0.
LOSSES = ("discounted", "mse", "log")


def pair_loss(pred, true, loss="log", d_hi=1.0, gamma=0.99):
    """Per-pair loss of predicted distances against exact ones.

    Parameters
    ----------
    pred, true : torch tensors of one shape
        ``true`` is ``inf`` for an unreachable pair.
    loss : {"log", "mse", "discounted"}
    d_hi : float
        The hinge level: the largest finite distance (see :func:`hinge_level`).
    gamma : float in (0, 1)
        The base of the discounted loss.

    Shape:
        pred, true: ``(...)`` -> ``(...)``.
    """
    finite = torch.isfinite(true)
    if loss == "discounted":
        return (gamma ** pred - torch.where(finite, gamma ** torch.where(finite, true, 0.0),
                                            0.0)) ** 2
    t = torch.where(finite, true, 0.0)
    if loss == "mse":
        err = (pred - t) ** 2
        hinge = torch.relu(d_hi - pred) ** 2
    else:
        err = (torch.log1p(pred) - torch.log1p(t)) ** 2
        hinge = torch.relu(math.log1p(d_hi) - torch.log1p(pred)) ** 2
    return torch.where(finite, err, hinge)


def hinge_level(data):
    """The hinge level for unreachable pairs: the largest finite distance among the pool rows
    and the local pairs of ``data`` (a :class:`~tsdl_torch.quasimetric.targets.PairData` with
    its pool filled)."""
    rows = data.pool_rows[np.isfinite(data.pool_rows)]
    local = data.local_d[np.isfinite(data.local_d)]
    return float(max(rows.max() if len(rows) else -np.inf, local.max() if len(local) else 1.0))
