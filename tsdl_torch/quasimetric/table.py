"""The state table: a free latent per training state, with an IQE head of its own."""
from __future__ import annotations

import numbers

import numpy as np
import torch
from torch import nn

from .._checks import check_choice, check_scalar
from ..graph import RowLookup
from .heads import IQE
from .latent import LatentSpace


class StateTable(nn.Module, LatentSpace):
    """A free latent per state and an IQE head of its own: the fitted embedding of the training
    states, as Isomap keeps ``embedding_`` for its training points and ``transform``s new ones.

    A :class:`QuasimetricDistance` with a table measures a pair of two table states by the
    table and any other pair by its encoder. An encoder resolves states only to about the
    spacing of the samples; a table can tell apart the states it holds (docs/design.md, "The
    state table"). States are matched exactly, in float32 (-0.0 as 0.0).

    Parameters
    ----------
    states : array ``(n, state_dim)``
    latent_dim, component_size, reduction :
        The table's IQE head.

    Shape:
        ``rows(x)``: ``(..., state_dim)`` -> ``(...)``; ``latents``: ``(n, latent_dim)``.
    """

    def __init__(self, states, latent_dim=64, component_size=8, reduction="maxmean"):
        super().__init__()
        states = torch.as_tensor(states, dtype=torch.float32)
        if states.ndim != 2 or len(states) == 0:
            raise ValueError(f"states must be a non-empty (n, state_dim) array; got shape "
                             f"{tuple(states.shape)}")
        self.config = dict(
            latent_dim=check_scalar(latent_dim, "latent_dim", numbers.Integral, low=2),
            component_size=check_scalar(component_size, "component_size", numbers.Integral, low=1),
            reduction=check_choice(reduction, "reduction", ("maxmean", "sum")))
        self.dim = states.shape[1]
        self.register_buffer("states", states + 0.0)  # -0.0 -> 0.0
        self.latents = nn.Parameter(0.5 * torch.randn(len(states), latent_dim))
        self.head = IQE(latent_dim, component_size, reduction)
        self.log_scale = nn.Parameter(torch.zeros(()))
        self._lookup = None  # the graph's exact row lookup, built on first use

    def _load_from_state_dict(self, *args, **kwargs):
        super()._load_from_state_dict(*args, **kwargs)
        self._lookup = None

    def extra_repr(self):
        return f"n={len(self.states)}, " + ", ".join(f"{k}={v!r}" for k, v in self.config.items())

    @property
    def device(self):
        return self.states.device

    def rows(self, X):
        """Row of each state in the table, or -1, matched in float32 (the table's precision).

        Shape:
            X: numpy or torch ``(..., state_dim)`` -> numpy ``(...)``.
        """
        if torch.is_tensor(X):
            X = X.detach().cpu().numpy()
        X = np.asarray(X)
        if X.shape[-1] != self.dim:
            raise ValueError(f"states must have {self.dim} features (the table's state "
                             f"dimension); got shape {tuple(X.shape)}")
        if self._lookup is None:
            self._lookup = RowLookup(self.states.cpu().numpy(), np.arange(len(self.states)))
        flat = X.reshape(-1, self.dim).astype(np.float32)
        return self._lookup(flat).reshape(X.shape[:-1])

    def latents_numpy(self):
        """The table's latents as a float64 numpy array ``(n, latent_dim)``."""
        return self.latents.detach().double().cpu().numpy()
