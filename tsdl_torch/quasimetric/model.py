"""QuasimetricDistance: an encoder and a quasimetric head, behind the one distance interface,
with the routing of pairs between the encoder and an optional state table."""
from __future__ import annotations

import math
import numbers

import numpy as np
import torch
from torch import nn

from .._checks import check_choice, check_scalar
from ..checkpoint import load_checkpoint, register, save_checkpoint
from ..distances import Distance, SourceSet
from . import _kernels
from .heads import HEADS, IQE
from .latent import LatentSpace
from .search import SEARCHES, LatentIndex
from .table import StateTable
from .trainer import Trainer

KIND = "QuasimetricDistance"


@register(KIND)
class QuasimetricDistance(nn.Module, Distance, LatentSpace):
    """A neural (quasi)metric ``d(x, y) = scale * head(encoder(x), encoder(y))`` on states.

    The encoder is an MLP on standardised states; the head is one of ``"iqe"`` (default),
    ``"mrn"`` (quasimetrics by construction), or the baselines ``"mlp"`` (unconstrained) and
    ``"l2"`` (symmetric). It is trained with :meth:`fit` to regress exact TSDL graph distances,
    and then answers the same ``pairwise`` / ``index`` interface as ``GraphDistance``, for any
    state, without a graph.

    k-nearest queries (``index(targets).query(X, k)``) re-rank a candidate pool: the ``pool``
    targets nearest to the query's latent in L2 (found exactly by matrix products), since the
    quasimetric heads are bounded above by a multiple of the latent distance.
    ``index(targets, search="exhaustive")`` (and, by default, a small target set of at most
    ``exhaustive_targets`` states) evaluates the head on every pair instead: the reference the
    pool is measured against. On the CPU the IQE head runs through compiled kernels (numba),
    for inference and, with its gradient, for training.

    An optional :class:`StateTable` (``fit(..., table=True)`` or :meth:`set_table`) measures
    pairs of two states it holds; every other pair, and every k-nearest search, stays the
    encoder's.

    Parameters
    ----------
    state_dim : int
    head : {"iqe", "mrn", "mlp", "l2"}
    latent_dim : int
    hidden : int
        Width of the encoder's hidden layers.
    n_layers : int
        Number of hidden layers.
    component_size : int
        IQE coordinates per component.
    reduction : {"maxmean", "sum"}
        IQE component reduction.
    pool : int
        Candidate pool size per query for k-nearest queries (docs/design.md, "Pool 512").
    exhaustive_targets : int
        Target sets of at most this many states are searched exhaustively by default.
    fourier : int >= 0
        Random Fourier features of the standardised state fed to the encoder beside it:
        ``sin`` and ``cos`` of ``2 pi B x`` for ``fourier`` fixed random frequency rows ``B``
        (drawn once from torch's generator and saved). An MLP on a few raw coordinates is
        smooth, so it cuts across a thin wall between states near in space; the features let
        it change fast there (Tancik et al., 2020). Default 0 (none).
    fourier_scale : float > 0
        The std of the frequencies, in cycles per standard deviation of the states.

    Shape:
        ``forward(x, y)``: states ``(..., state_dim)`` broadcastable -> ``(...)``.
    """

    #: GoalReacher chains the network through 4096 waypoints by default: its long hops err
    #: where its short ones do not (giant stitch's validation tasks: 92 % against 75 %;
    #: docs/goals.md)
    goal_waypoints = 4096

    def __init__(self, state_dim, head="iqe", latent_dim=256, hidden=256, n_layers=3,
                 component_size=8, reduction="maxmean", pool=512, exhaustive_targets=1024,
                 fourier=0, fourier_scale=1.0):
        super().__init__()
        self.config = dict(
            state_dim=check_scalar(state_dim, "state_dim", numbers.Integral, low=1),
            head=check_choice(head, "head", HEADS),
            latent_dim=check_scalar(latent_dim, "latent_dim", numbers.Integral, low=2),
            hidden=check_scalar(hidden, "hidden", numbers.Integral, low=1),
            n_layers=check_scalar(n_layers, "n_layers", numbers.Integral, low=1),
            component_size=check_scalar(component_size, "component_size", numbers.Integral, low=1),
            reduction=check_choice(reduction, "reduction", ("maxmean", "sum")),
            pool=check_scalar(pool, "pool", numbers.Integral, low=1),
            exhaustive_targets=check_scalar(exhaustive_targets, "exhaustive_targets",
                                            numbers.Integral, low=0),
            fourier=check_scalar(fourier, "fourier", numbers.Integral, low=0),
            fourier_scale=check_scalar(fourier_scale, "fourier_scale", numbers.Real, low=0,
                                       low_inclusive=False))
        self.dim = state_dim
        if fourier:  # a buffer only when used: checkpoints without the features load as before
            self.register_buffer("frequencies", fourier_scale * torch.randn(fourier, state_dim))
        else:
            self.frequencies = None
        layers, width = [], state_dim + 2 * fourier
        for _ in range(n_layers):
            layers += [nn.Linear(width, hidden), nn.SiLU()]
            width = hidden
        layers.append(nn.Linear(width, latent_dim))
        self.encoder = nn.Sequential(*layers)
        if head == "iqe":
            self.head = IQE(latent_dim, component_size, reduction)
        else:
            self.head = HEADS[head](latent_dim)
        self.register_buffer("state_mean", torch.zeros(state_dim))
        self.register_buffer("state_std", torch.ones(state_dim))
        self.log_scale = nn.Parameter(torch.zeros(()))  # a positive scale keeps the axioms
        self.table = None  # a StateTable, set by fit(table=True) or set_table

    def extra_repr(self):
        return ", ".join(f"{k}={v!r}" for k, v in self.config.items())

    def set_table(self, table):
        """Attach a :class:`StateTable` (or ``None`` to remove it): a pair of two states the
        table holds is then measured by the table, every other pair by the encoder. The table's
        latents are rounded to float16 precision, the precision the checkpoint keeps."""
        if table is not None:
            if not isinstance(table, StateTable):
                raise ValueError(f"table must be a StateTable or None; got {type(table).__name__}")
            if table.dim != self.dim:
                raise ValueError(f"the table's states have {table.dim} features but the model "
                                 f"expects state_dim={self.dim}")
            with torch.no_grad():
                table.latents.copy_(table.latents.half().float())
            table.to(self.device)
        self.table = table
        return self

    @property
    def device(self):
        return self.state_mean.device

    def set_normalization(self, states):
        """Standardise inputs with the mean and std of ``states`` (constant features keep std 1)."""
        s = torch.as_tensor(np.asarray(states), dtype=torch.float32)
        std = s.std(0)
        self.state_mean.copy_(s.mean(0))
        self.state_std.copy_(torch.where(std > 0, std, torch.ones_like(std)))

    # -- torch side ------------------------------------------------------------------------------
    def encode(self, x):
        """Latents of states. Shape: ``(..., state_dim)`` -> ``(..., latent_dim)``."""
        if x.shape[-1] != self.dim:
            raise ValueError(f"states must have {self.dim} features (the state dimension); got "
                             f"shape {tuple(x.shape)}")
        x = (x - self.state_mean) / self.state_std
        if self.frequencies is not None:
            # in float32 under a bf16 autocast too: phases of tens of radians need the mantissa
            with torch.autocast(x.device.type, enabled=False):
                phase = 2 * math.pi * x.float() @ self.frequencies.T
                x = torch.cat([x.float(), torch.sin(phase), torch.cos(phase)], dim=-1)
        return self.encoder(x)

    def forward(self, x, y):
        d = self.latent_distance(self.encode(x), self.encode(y))
        if self.table is None:
            return d
        rx, ry = (torch.as_tensor(self.table.rows(v), device=d.device) for v in (x, y))
        rx, ry = torch.broadcast_tensors(rx, ry)
        both = (rx >= 0) & (ry >= 0)  # pairs of table states: the table's distance
        T = self.table.latents
        return torch.where(both, self.table.latent_distance(T[rx.clamp(min=0)],
                                                            T[ry.clamp(min=0)]), d)

    # -- numpy side: the distance interface ------------------------------------------------------
    @torch.no_grad()
    def latents(self, X, chunk=65536):
        """Encode states (numpy ``(n, d)``) into a float64 numpy array ``(n, latent_dim)``."""
        X = self._states(X, "X")
        out = np.empty((len(X), self.config["latent_dim"]))  # filled in place: no second copy
        for i in range(0, len(X), chunk):
            out[i:i + chunk] = self.encode(torch.as_tensor(
                X[i:i + chunk], dtype=torch.float32, device=self.device)).cpu().numpy()
        return out

    def table_rows(self, X):
        """Row of each state (numpy ``(n, d)``) in the table, -1 where it holds none."""
        X = self._states(X, "X")
        if self.table is None:
            return np.full(len(X), -1, np.int64)
        return self.table.rows(X)

    def pairwise(self, X, Y):
        X, Y = self._states(X, "X"), self._states(Y, "Y")
        return _routed_pairwise(self, self.latents(X), self.latents(Y), self.table_rows(X),
                                self.table_rows(Y))

    def sources(self, X):
        """Fixed sources for targets given later: X is encoded (and, for the IQE head on the
        CPU, its coordinates sorted) once, so ``to(Y)`` is one batched head call."""
        return LatentSources(self, self._states(X, "X"))

    def state_set(self, states, latents=None):
        """Distances among a fixed set of ``states`` ``(n, d)``, each encoded (or looked up)
        once: ``.pairs(q, t)`` and ``.pairwise(q, t)`` take index arrays into ``states``.
        ``latents``: their encoder latents (``.Z`` of an earlier set), when the encoder has not
        changed since."""
        return StateSet(self, self._states(states, "states"), latents)

    def index(self, targets, search="auto", pool=None):
        """k-nearest search over ``targets``; ``search`` is "auto", "pool" or "exhaustive";
        ``pool``: the candidate pool of this index (default: the model's ``pool``).

        The search, and the distances it returns, are the encoder's even for states a table
        holds: the table has no cheap candidate bound (docs/design.md, "The state table"), so
        DkNN is unchanged by it."""
        check_choice(search, "search", SEARCHES)
        pool = self.config["pool"] if pool is None else check_scalar(pool, "pool",
                                                                      numbers.Integral, low=1)
        return LatentIndex(self, self._states(targets, "targets"), search, pool)

    # -- training and files ----------------------------------------------------------------------
    def fit(self, graph_distance, transitions=None, *, callback=None, progress=True,
            **train_options):
        """Train on the exact distances of ``graph_distance``; returns ``self``.

        Parameters
        ----------
        graph_distance : GraphDistance
        transitions : Transitions, optional
            The batch the graph was built from: its episodes give the held-out trajectory
            split, its actions the groups of the k-nearest recall.
        callback : FitCallback, optional
            Receives every step and evaluation (the training jobs log and checkpoint through
            it).
        progress : bool
            Show a progress bar.
        **train_options
            ``cfg=`` a :class:`TrainConfig`, or its fields (``steps=``, ``lr=``, ...).

        After the fit, ``fit_history_`` holds the evaluations (a list of dicts) and
        ``fit_precision_`` the arithmetic the encoder trained in. :class:`Trainer` runs the
        same fit one stage or one step at a time.
        """
        Trainer(self, graph_distance, transitions, callback=callback, **train_options).fit(
            progress=progress)
        return self

    def _payload(self):
        sd = {k: v.detach().cpu() for k, v in self.state_dict().items()}
        table = None
        if self.table is not None:
            table = dict(self.table.config)
            sd["table.latents"] = sd["table.latents"].half()
        return dict(config=dict(self.config), state_dict=sd, table=table,
                    extra=getattr(self, "checkpoint_extra_", {}))

    def save(self, path, extra=None):
        """Write config, state normalisation, weights and the table (if any; its latents in
        float16) to one checkpoint file. ``extra``: plain data stored beside them (read back as
        ``checkpoint_extra_``)."""
        payload = self._payload()
        payload["extra"] = extra or {}
        save_checkpoint(path, KIND, payload)

    @classmethod
    def _from_payload(cls, data, device=None):
        model = cls(**data["config"])
        sd = dict(data["state_dict"])
        if data.get("table") is not None:
            n = sd["table.states"].shape[0]
            model.set_table(StateTable(torch.zeros(n, model.dim), **data["table"]))
            sd["table.latents"] = sd["table.latents"].float()
        model.load_state_dict(sd)
        model.eval()
        model.checkpoint_extra_ = data.get("extra", {})
        if device is not None:
            model.to(device)
        return model

    @classmethod
    def load(cls, path, device=None):
        """Read a model written by :meth:`save` (on the CPU when no GPU is there)."""
        data = load_checkpoint(path, KIND)
        try:
            return cls._from_payload(data, device)
        except (KeyError, TypeError, RuntimeError, ValueError) as exc:
            raise ValueError(f"checkpoint {str(path)!r} does not match QuasimetricDistance: "
                             f"{exc}") from exc


class LatentSources(SourceSet):
    """See :meth:`QuasimetricDistance.sources`."""

    def __init__(self, model, X):
        super().__init__(model, X)
        self.Z, self.rows = model.latents(X), model.table_rows(X)
        self._sorted = (_kernels.sort_components(self.Z, model.head.component_size)
                        if model._iqe_fast() else None)

    @torch.no_grad()
    def to(self, Y):
        model = self.distance
        Y = model._states(Y, "Y")
        ZY, ry = model.latents(Y), model.table_rows(Y)
        if self._sorted is not None and not ((self.rows >= 0).any() and (ry >= 0).any()):
            return float(model.log_scale.exp()) * _kernels.iqe_matrix(*self._sorted, ZY,
                                                                      *model._iqe_args())
        return _routed_pairwise(model, self.Z, ZY, self.rows, ry)

    @torch.no_grad()
    def pairs(self, rows, Y, cols):
        """Pair by pair through the head on the sources' latents (see ``SourceSet.pairs``);
        through the table where both ends are table states."""
        rows, cols, Y = self._pair_args(rows, Y, cols)
        model = self.distance
        ZY, ry = model.latents(Y), model.table_rows(Y)
        both = (self.rows[rows] >= 0) & (ry[cols] >= 0)
        out = np.empty(len(rows))
        if both.any():
            T = model.table.latents_numpy()
            out[both] = model.table.latent_pairs(T, T, self.rows[rows[both]],
                                                 ry[cols[both]])
        rest = ~both
        if self._sorted is not None:  # the sorted coordinates, as in `to`
            out[rest] = float(model.log_scale.exp()) * _kernels.iqe_pairs(
                *self._sorted, ZY, rows[rest], cols[rest], *model._iqe_args())
        else:
            out[rest] = model.latent_pairs(self.Z, ZY, rows[rest], cols[rest])
        return out


class StateSet:
    """Distances among a fixed set of states; see :meth:`QuasimetricDistance.state_set`."""

    def __init__(self, model, states, Z=None):
        self.model, self.Z = model, model.latents(states) if Z is None else Z
        self.rows = model.table_rows(states)
        self.T = model.table.latents_numpy() if model.table is not None else None

    def pairs(self, q, t):
        """Distances of the listed pairs ``states[q[p]] -> states[t[p]]`` -> ``(len(q),)``."""
        q, t = np.asarray(q, np.int64), np.asarray(t, np.int64)
        both = (self.rows[q] >= 0) & (self.rows[t] >= 0)
        if not both.any():
            return self.model.latent_pairs(self.Z, self.Z, q, t)
        out = np.empty(len(q))
        out[both] = self.model.table.latent_pairs(self.T, self.T, self.rows[q[both]],
                                                  self.rows[t[both]])
        out[~both] = self.model.latent_pairs(self.Z, self.Z, q[~both], t[~both])
        return out

    def pairwise(self, q, t):
        """All distances ``states[q] -> states[t]`` -> ``(len(q), len(t))``."""
        q, t = np.asarray(q, np.int64), np.asarray(t, np.int64)
        return _routed_pairwise(self.model, self.Z[q], self.Z[t], self.rows[q], self.rows[t],
                                self.T)


def _routed_pairwise(model, ZX, ZY, rx, ry, T=None):
    """Distances between two sets of states given their encoder latents ``ZX``, ``ZY`` and
    their table rows ``rx``, ``ry`` (-1 off the table): the block of table states through the
    table, every other entry through the encoder, each computed once."""
    fx, fy = rx >= 0, ry >= 0
    if not (fx.any() and fy.any()):
        return model.latent_pairwise(ZX, ZY)
    T = model.table.latents_numpy() if T is None else T
    D = np.empty((len(ZX), len(ZY)))
    D[np.ix_(fx, fy)] = model.table.latent_pairwise(T[rx[fx]], T[ry[fy]])
    if not fx.all():
        D[~fx] = model.latent_pairwise(ZX[~fx], ZY)
    if not fy.all():
        D[np.ix_(fx, ~fy)] = model.latent_pairwise(ZX[fx], ZY[~fy])
    return D


