"""Process settings of the jobs: the threads torch and the compiled kernels (numba) use, and
the allocator's bound on heap growth."""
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


_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3  # glibc's mallopt parameters


def bound_heap(threshold=1 << 20):
    """Serve every allocation of ``threshold`` bytes or more by its own mapping, returned to the
    system when freed (glibc's ``mallopt``; elsewhere nothing). Returns whether it applied.

    glibc raises its mmap threshold each time a large block is freed, so that later large
    temporaries (a fit's Dijkstra rows, 8 MB each at 1M states) come from the heap, which
    fragments and does not shrink: the 1M-state PointMaze fits grew to 11-12 GB over 25
    minutes and were killed beside other jobs; with a fixed threshold of 1 MiB the same fit
    held 4.1 GB, flat from minute 13 to 16 (heap 177 MB)."""
    import ctypes
    import ctypes.util
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    return bool(mallopt(_M_MMAP_THRESHOLD, int(threshold))) and bool(
        mallopt(_M_TRIM_THRESHOLD, int(threshold)))
