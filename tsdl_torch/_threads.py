"""The threads torch and the compiled kernels (numba) use."""
from __future__ import annotations

import numbers

from ._checks import check_scalar


def set_threads(n):
    """Use ``n`` threads in torch and in numba's kernels (0 leaves both at their defaults)."""
    check_scalar(n, "threads", numbers.Integral, low=0)
    if n:
        import numba
        import torch
        torch.set_num_threads(n)
        numba.set_num_threads(min(n, numba.config.NUMBA_NUM_THREADS))
