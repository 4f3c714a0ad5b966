"""Where cells run: in this process, a local process pool, or Ray; the same cell function for all.

Each backend takes tasks ``(cell, method, tb_dir)`` and yields ``(task, status, payload)`` as cells
finish, in any order: ``("ok", result_dict)`` or ``("error", traceback_text)``. Results are
written by the caller (the driver), so a Ray cluster's workers need no shared filesystem for
them. Workers run each cell on one thread (torch, numba, BLAS), so ``n_workers`` cells share the
cores without oversubscribing them.
"""
from __future__ import annotations

import time
import traceback
import warnings

from .._parallel import imap
from .methods import CellLog


def limit_threads():
    """One thread for torch and numba in this process (BLAS reads THREAD_ENV at start-up)."""
    import numba
    import torch
    torch.set_num_threads(1)
    numba.set_num_threads(1)


def execute_cell(cell, method, tb_dir, limit=True):
    """Run one cell; never raises: returns ("ok", result) or ("error", traceback)."""
    log = None
    try:
        if limit:
            limit_threads()
        t0, c0 = time.perf_counter(), time.process_time()
        log = CellLog(tb_dir)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # SB3 and DkNN warnings; counts are in the result
            res = method.run(cell, log)
        for key in ("mean", "std", "max", "min", "returns", "train_env_steps", "train_episodes"):
            if key not in res:
                raise RuntimeError(f"method {cell.method!r} returned no {key!r}")
        res["wall_seconds"] = time.perf_counter() - t0
        res["cpu_seconds"] = time.process_time() - c0  # what contention for the cores leaves alone
        log.scalar("time/wall_seconds", res["wall_seconds"])
        log.close(cell, res)
        return "ok", res
    except Exception:
        if log is not None:
            log.abort()
        return "error", traceback.format_exc()


def serial(tasks, n_workers=None, ray_address=None):
    for task in tasks:
        yield (task, *execute_cell(*task, limit=False))


def _pooled(tasks, n_workers, backend, ray_address=None):
    tasks = list(tasks)
    for i, error, out in imap(execute_cell, tasks, n_workers, backend, ray_address):
        # execute_cell never raises: an error is a worker that died (killed, out of memory)
        yield (tasks[i], *(out if error is None else ("error", f"{type(error).__name__}: {error}")))


def process_pool(tasks, n_workers=None, ray_address=None):
    """A local process pool (spawned workers: no fork of a threaded parent)."""
    yield from _pooled(tasks, n_workers, "process")


def ray_backend(tasks, n_workers=None, ray_address=None):
    """Ray tasks of one CPU each; starts a local instance unless one runs or an address is given."""
    yield from _pooled(tasks, n_workers, "ray", ray_address)


BACKEND_FUNCS = {"serial": serial, "process": process_pool, "ray": ray_backend}
