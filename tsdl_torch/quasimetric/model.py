"""QuasimetricDistance: an encoder and a quasimetric head, behind the one distance interface."""
from __future__ import annotations

import numbers

import numpy as np
import torch
from torch import nn

from .._checks import check_choice, check_scalar
from ..checkpoint import load_checkpoint, save_checkpoint
from ..distances import Distance, NeighborIndex, _check_k
from ..graph import RowLookup
from . import _kernels
from .heads import HEADS, IQE

KIND = "QuasimetricDistance"


class _LatentSpace:
    """Distances between latents, for a module with a ``head``, a ``log_scale`` and a
    ``device``: the encoder's latent space and the state table's share them."""

    def latent_distance(self, zx, zy):
        """Distances between latents. Shape: ``(..., latent_dim)`` broadcastable -> ``(...)``."""
        return self.log_scale.exp() * self.head(zx, zy)

    def _iqe_fast(self):
        return isinstance(self.head, IQE) and self.device.type == "cpu"

    def _iqe_args(self):
        h = self.head
        mix = float(torch.sigmoid(h.mix_logit)) if h.reduction == "maxmean" else 1.0
        return h.n_components, h.component_size, mix, h.reduction == "maxmean"

    @torch.no_grad()
    def latent_pairwise(self, ZX, ZY, chunk=2048):
        """All distances between two sets of latents (numpy) -> ``(len(ZX), len(ZY))``."""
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
        """Distances of the listed pairs ``(ZX[q[p]], ZY[t[p]])`` -> ``(len(q),)``."""
        if self._iqe_fast():
            xs, xo = _kernels.sort_components(ZX, self.head.component_size)
            return float(self.log_scale.exp()) * _kernels.iqe_pairs(
                xs, xo, ZY, q.astype(np.int64), t.astype(np.int64), *self._iqe_args())
        out = []
        for i in range(0, len(q), chunk):
            zx = torch.as_tensor(ZX[q[i:i + chunk]], dtype=torch.float32, device=self.device)
            zy = torch.as_tensor(ZY[t[i:i + chunk]], dtype=torch.float32, device=self.device)
            out.append(self.latent_distance(zx, zy).double().cpu().numpy())
        return np.concatenate(out) if out else np.empty(0)


class QuasimetricDistance(nn.Module, Distance, _LatentSpace):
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
    pairs of two states it holds, more finely than the encoder can; every other pair, and every
    k-nearest search, stays the encoder's.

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
        Candidate pool size per query for k-nearest queries. 512 keeps the pool's recall of
        the exhaustive top 5 at 0.965 or more on every Acrobot fit measured (128 fell to 0.89
        on a 10-minute fit) for up to about 0.5 ms more a query (docs/quasimetric.md).
    exhaustive_targets : int
        Target sets of at most this many states are searched exhaustively by default.

    Shape:
        ``forward(x, y)``: states ``(..., state_dim)`` broadcastable -> ``(...)``.
    """

    def __init__(self, state_dim, head="iqe", latent_dim=256, hidden=256, n_layers=3,
                 component_size=8, reduction="maxmean", pool=512, exhaustive_targets=1024):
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
                                            numbers.Integral, low=0))
        self.dim = state_dim
        layers, width = [], state_dim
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
        return self.encoder((x - self.state_mean) / self.state_std)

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
        out = [self.encode(torch.as_tensor(X[i:i + chunk], dtype=torch.float32,
                                           device=self.device)).double().cpu().numpy()
               for i in range(0, len(X), chunk)]
        return np.concatenate(out) if out else np.empty((0, self.config["latent_dim"]))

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

    def state_set(self, states, latents=None):
        """Distances among a fixed set of ``states`` ``(n, d)``, each encoded (or looked up)
        once: ``.pairs(q, t)`` and ``.pairwise(q, t)`` take index arrays into ``states``.
        ``latents``: their encoder latents (``.Z`` of an earlier set), when the encoder has not
        changed since."""
        return _StateSet(self, self._states(states, "states"), latents)

    def index(self, targets, search="auto", pool=None):
        """k-nearest search over ``targets``; ``search`` is "auto", "pool" or "exhaustive";
        ``pool``: the candidate pool of this index (default: the model's ``pool``).

        The search, and the distances it returns, are the encoder's even for states a table
        holds: the table ranks near neighbours worse than the encoder and has no cheap
        candidate bound (docs/quasimetric.md, "The state table"), so DkNN is unchanged by it."""
        check_choice(search, "search", ("auto", "pool", "exhaustive"))
        pool = self.config["pool"] if pool is None else check_scalar(pool, "pool",
                                                                      numbers.Integral, low=1)
        return _LatentIndex(self, self._states(targets, "targets"), search, pool)

    # -- training and files ----------------------------------------------------------------------
    def fit(self, graph_distance, transitions=None, **train_options):
        # options: cfg (a TrainConfig) or its fields, writer, run_dir, resume, progress
        """Train on exact distances of ``graph_distance``; see :func:`tsdl_torch.quasimetric.fit`."""
        from .fit import fit
        fit(self, graph_distance, transitions=transitions, **train_options)
        return self

    def save(self, path, extra=None):
        """Write config, state normalisation, weights and the table (if any; its latents in
        float16) to one checkpoint file."""
        sd = {k: v.detach().cpu() for k, v in self.state_dict().items()}
        table = None
        if self.table is not None:
            table = dict(self.table.config)
            sd["table.latents"] = sd["table.latents"].half()
        save_checkpoint(path, KIND, dict(config=dict(self.config), state_dict=sd, table=table,
                                         extra=extra or {}))

    @classmethod
    def load(cls, path, device=None):
        data = load_checkpoint(path, KIND)
        try:
            model = cls(**data["config"])
            sd = dict(data["state_dict"])
            if data.get("table") is not None:
                n = sd["table.states"].shape[0]
                model.set_table(StateTable(torch.zeros(n, model.dim), **data["table"]))
                sd["table.latents"] = sd["table.latents"].float()
            model.load_state_dict(sd)
        except (KeyError, TypeError, RuntimeError, ValueError) as exc:
            raise ValueError(f"checkpoint {str(path)!r} does not match QuasimetricDistance: {exc}") from exc
        model.eval()
        model.checkpoint_extra_ = data.get("extra", {})
        if device is not None:
            model.to(device)
        return model


class StateTable(nn.Module, _LatentSpace):
    """A free latent per state and an IQE head of its own: the fitted embedding of the training
    states, as Isomap keeps ``embedding_`` for its training points and ``transform``s new ones.

    A :class:`QuasimetricDistance` with a table measures a pair of two table states by the
    table and any other pair by its encoder. A graph whose neighbouring samples are many
    transitions apart cannot be resolved state by state by an encoder; a table can, on the
    states it holds (docs/quasimetric.md). States are matched exactly, in float32 (-0.0 as 0.0).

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
        Shape: numpy or torch ``(..., state_dim)`` -> numpy ``(...)``."""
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


class _StateSet:
    """See :meth:`QuasimetricDistance.state_set`."""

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


def load(path, device=None):
    """Load a :class:`QuasimetricDistance` saved by ``save`` (CPU when no GPU is present)."""
    return QuasimetricDistance.load(path, device=device)


class _LatentIndex(NeighborIndex):
    """Targets encoded once; queries re-rank a latent-space candidate pool (or go exhaustive)."""

    def __init__(self, model, targets, search, pool):
        self.model = model
        self.n_targets = len(targets)
        self.search, self.pool = search, pool
        self.latents_ = model.latents(targets)
        # the candidate space: the principal axes of the target latents that hold all but 1e-4
        # of their variance (a trained encoder's latents are nearly flat: 41 of 256 axes on
        # Acrobot), so a query reads a few MB instead of the whole latent table
        self._mean = self.latents_.mean(0) if len(targets) else np.zeros(self.latents_.shape[1])
        centred = self.latents_ - self._mean
        w, V = np.linalg.eigh(centred.T @ centred)
        w, V = w[::-1], V[:, ::-1]
        total = w.sum()
        r = int(np.searchsorted(np.cumsum(w) / total, 1 - 1e-4) + 1) if total > 0 else 1
        self._axes = np.ascontiguousarray(V[:, :min(r, len(w))])
        self._z = torch.as_tensor(centred @ self._axes, dtype=torch.float32, device=model.device)
        self._z_sq = (self._z * self._z).sum(1)

    def candidates(self, ZX, c, chunk_entries=1 << 24):
        """The ``c`` targets nearest to each query latent in L2 (on the principal axes of the
        target latents): ``(len(ZX), c)`` target ids.

        IQE and MRN are bounded above by a multiple of the latent L1 (and so L2) distance, and
        a trained encoder places a state's nearest targets among its latent L2 neighbours; one
        matrix product per chunk of queries finds those, on the model's device.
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
                d[s:s + rows], i[s:s + rows] = _topk(D, kk)
        else:
            c = min(max(self.pool, kk), m)
            cand = self.candidates(ZX, c)
            q = np.repeat(np.arange(n), c)
            D = self.model.latent_pairs(ZX, self.latents_, q, cand.ravel()).reshape(n, c)
            dd, jj = _topk(D, kk)
            d, i = dd, np.take_along_axis(cand, jj, 1)
        if kk < k:  # fewer targets than k: pad as the interface says
            d = np.concatenate([d, np.full((n, k - kk), np.inf)], 1)
            i = np.concatenate([i, np.full((n, k - kk), -1, np.int64)], 1)
        return d, i


def _topk(D, k):
    """The k smallest entries of each row, sorted (ties by column)."""
    if k < D.shape[1]:
        part = np.argpartition(D, k - 1, axis=1)[:, :k]
    else:
        part = np.broadcast_to(np.arange(D.shape[1]), D.shape).copy()
    vals = np.take_along_axis(D, part, 1)
    order = np.argsort(vals, axis=1, kind="stable")
    idx = np.take_along_axis(part, order, 1)
    return np.take_along_axis(D, idx, 1), idx
