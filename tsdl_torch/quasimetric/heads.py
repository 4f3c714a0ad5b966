"""Distance heads on pairs of latents: IQE and MRN (quasimetrics), and two baselines.

Every head maps two broadcastable latents ``x`` ``[..., dim]`` and ``y`` ``[..., dim]`` to a
distance ``[...]``. :class:`Head` fixes ``forward`` (shape checks, broadcasting) and subclasses
implement ``_distance`` on broadcast tensors.

IQE and MRN are quasimetrics by construction: d(x, x) = 0, d >= 0 and the triangle inequality hold
for any weights and inputs. The MLP head (unconstrained) and the L2 head (symmetric) exist only
as baselines for comparison.
"""
from __future__ import annotations

import numbers

import torch
from torch import nn

from .._checks import check_choice, check_scalar


class Head(nn.Module):
    """Base class of distance heads.

    Shape:
        x: ``(..., dim)``, y: ``(..., dim)`` (broadcastable) -> ``(...)``.
    """

    quasimetric = False  # whether d(x,x)=0, d>=0 and the triangle inequality hold by construction

    def __init__(self, dim):
        super().__init__()
        self.dim = check_scalar(dim, "dim", numbers.Integral, low=1)

    def forward(self, x, y):
        if x.shape[-1] != self.dim or y.shape[-1] != self.dim:
            raise ValueError(f"{type(self).__name__} expects latents of size {self.dim}; got "
                             f"x {tuple(x.shape)} and y {tuple(y.shape)}")
        x, y = torch.broadcast_tensors(x, y)
        return self._distance(x, y)

    def _distance(self, x, y):
        raise NotImplementedError

    def extra_repr(self):
        return f"dim={self.dim}, quasimetric={self.quasimetric}"


def interval_union_length(x, y):
    """Total length of the union of the intervals ``[x_j, max(x_j, y_j)]`` over the last axis.

    Visited in order of their starts, an interval adds to the union only where its end is a new
    record, beyond every end before it: then it adds ``end - max(start, previous record)``. So
    the gradient is -1 on the start of every interval that opens a group (starts beyond every
    earlier end) and +1 on the end of each group's last record, as the CPU kernel computes it;
    the records are found under ``no_grad`` and the previous record's end is gathered by its
    index, so that no tie splits a gradient. An empty interval (``y_j <= x_j``) covers nothing
    and is moved past every end, where it is no record.

    Shape:
        x, y: ``(..., m)`` (same shape) -> ``(...)``.
    """
    live = y > x
    top = torch.where(live, y, x).amax(-1, keepdim=True).detach()
    xs, order = torch.where(live, x, top).sort(dim=-1, stable=True)
    end = torch.where(live, y, top).gather(-1, order)
    with torch.no_grad():
        run = torch.cummax(end, dim=-1).values
        prev = torch.cat([torch.full_like(run[..., :1], float("-inf")), run[..., :-1]], -1)
        opens = xs > prev  # a gap before: the interval starts a group
        record = opens | (end > prev)
        pos = torch.arange(end.shape[-1], device=end.device).expand(end.shape)
        last = torch.cummax(torch.where(record, pos, -1), dim=-1).values
        before = torch.cat([torch.zeros_like(last[..., :1]), last[..., :-1]], -1).clamp(min=0)
    lo = torch.where(opens, xs, end.gather(-1, before))
    return torch.where(record, end - lo, torch.zeros_like(end)).sum(-1)


class _IQEComponentsCPU(torch.autograd.Function):
    """IQE component lengths through the numba kernel, with its sparse +-1 gradient."""

    @staticmethod
    def forward(ctx, x, y, m):
        from . import _kernels
        comps, sx, sy = _kernels.iqe_components_grad(x.detach().numpy(), y.detach().numpy(), m)
        ctx.save_for_backward(torch.from_numpy(sx), torch.from_numpy(sy))
        ctx.m = m
        return torch.from_numpy(comps)

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad):
        sx, sy = ctx.saved_tensors
        n, dim = sx.shape
        g = grad[:, :, None]  # each component's gradient on its m coordinates
        return ((g * sx.view(n, -1, ctx.m)).view(n, dim), (g * sy.view(n, -1, ctx.m)).view(n, dim),
                None)


#: How IQE computes its components: "auto" (the numba kernel for float CPU tensors, torch's
#: sort elsewhere) or "torch" (torch's sort everywhere; the GPU path, also on the CPU).
IQE_BACKENDS = ("auto", "torch")


def iqe_components(x, y, m, backend="auto"):
    """Component lengths of IQE: ``(..., dim)`` x2 -> ``(..., dim // m)``.

    ``backend="auto"`` runs the numba kernel for float CPU tensors and torch's sort elsewhere
    (the GPU); ``"torch"`` runs torch's sort everywhere. Both give the same values and
    gradients.
    """
    check_choice(backend, "backend", IQE_BACKENDS)
    if (backend == "auto" and x.device.type == "cpu" and x.dtype in (torch.float32, torch.float64)
            and y.dtype == x.dtype):
        lead = x.shape[:-1]
        flat = (-1, x.shape[-1])
        c = _IQEComponentsCPU.apply(x.reshape(flat).contiguous(), y.reshape(flat).contiguous(), m)
        return c.reshape(*lead, x.shape[-1] // m)
    shape = (*x.shape[:-1], x.shape[-1] // m, m)
    return interval_union_length(x.reshape(shape), y.reshape(shape))


class IQE(Head):
    """Interval quasimetric embedding (Wang & Isola, 2022).

    The latent is split into ``dim // component_size`` components; component i of d(x, y) is the
    length of the union of the intervals ``[x_j, max(x_j, y_j)]`` over its coordinates. Components
    are reduced by ``"sum"`` or ``"maxmean"`` (``a * max + (1 - a) * mean`` with a learned
    ``a`` in (0, 1)). Both reductions keep the quasimetric properties.

    ``backend`` (see :func:`iqe_components`) chooses how the components are computed, not what
    they are: "auto" (default) uses the compiled CPU kernels where it can.

    Shape:
        x, y: ``(..., dim)`` -> ``(...)``.
    """

    quasimetric = True

    def __init__(self, dim, component_size=8, reduction="maxmean", backend="auto"):
        super().__init__(dim)
        self.backend = check_choice(backend, "backend", IQE_BACKENDS)
        self.component_size = check_scalar(component_size, "component_size", numbers.Integral,
                                           low=1, high=dim)
        if dim % component_size:
            raise ValueError(f"dim must be a multiple of component_size={component_size}; "
                             f"got dim={dim}")
        self.reduction = check_choice(reduction, "reduction", ("sum", "maxmean"))
        self.n_components = dim // component_size
        if reduction == "maxmean":
            self.mix_logit = nn.Parameter(torch.zeros(()))

    def components(self, x, y):
        return iqe_components(x, y, self.component_size, self.backend)

    def _distance(self, x, y):
        return self.reduce(self.components(x, y))

    def reduce(self, c):
        """Components ``(..., n_components)`` -> distances ``(...)``."""
        if self.reduction == "sum":
            return c.sum(-1)
        a = torch.sigmoid(self.mix_logit)
        return a * c.amax(-1) + (1 - a) * c.mean(-1)

    def extra_repr(self):
        return (f"{super().extra_repr()}, n_components={self.n_components}, "
                f"component_size={self.component_size}, reduction={self.reduction!r}, "
                f"backend={self.backend!r}")


class MRN(Head):
    """A metric-residual head: an L1 distance on the first coordinates plus a max-ReLU part.

    ``d(x, y) = |x_s - y_s|_1 + max_j relu(x_a,j - y_a,j)``, with ``x_s`` the first ``sym_dim``
    coordinates (default half) and ``x_a`` the rest: a symmetric L1 part and an asymmetric part,
    both quasimetrics, so their sum is one. This is not torchqmet's ``MRN`` (whose symmetric part
    is an L2 norm of projected latents and whose ``p`` is another parameter); it is the MRN idea
    of Liu et al. (2023) with an L1 symmetric part. A squared symmetric part (MRN's original
    ``p = 2``) breaks the triangle inequality and is not offered.

    Shape:
        x, y: ``(..., dim)`` -> ``(...)``.
    """

    quasimetric = True

    def __init__(self, dim, sym_dim=None):
        super().__init__(dim)
        if dim < 2:
            raise ValueError(f"dim must be >= 2 for MRN (a symmetric and an asymmetric part); got {dim}")
        self.sym_dim = dim // 2 if sym_dim is None else check_scalar(
            sym_dim, "sym_dim", numbers.Integral, low=1, high=dim - 1)

    def _distance(self, x, y):
        s = self.sym_dim
        sym = (x[..., :s] - y[..., :s]).abs().sum(-1)
        asym = torch.relu(x[..., s:] - y[..., s:]).amax(-1)
        return sym + asym

    def extra_repr(self):
        return f"{super().extra_repr()}, sym_dim={self.sym_dim}"


class MLPHead(Head):
    """Baseline: an unconstrained MLP on ``(x, y)`` with a softplus output (d >= 0 only)."""

    def __init__(self, dim, hidden=256):
        super().__init__(dim)
        self.hidden = check_scalar(hidden, "hidden", numbers.Integral, low=1)
        self.net = nn.Sequential(nn.Linear(2 * dim, hidden), nn.SiLU(), nn.Linear(hidden, hidden),
                                 nn.SiLU(), nn.Linear(hidden, 1), nn.Softplus())

    def _distance(self, x, y):
        return self.net(torch.cat([x, y], -1)).squeeze(-1)


class L2Head(Head):
    """Baseline: the symmetric embedding distance ``|x - y|_2``."""

    def _distance(self, x, y):
        # the epsilon keeps the gradient finite at x == y
        return ((x - y).pow(2).sum(-1) + 1e-12).sqrt() - 1e-6


HEADS = {"iqe": IQE, "mrn": MRN, "mlp": MLPHead, "l2": L2Head}
