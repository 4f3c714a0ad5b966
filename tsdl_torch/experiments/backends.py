"""Where cells run: in this process, a local process pool, or Ray; the same cell function for all.

Each backend takes tasks ``(cell, method, tb_dir)`` and yields ``(task, status, payload)`` as cells
finish, in any order: ``("ok", result_dict)`` or ``("error", traceback_text)``. Results are
written by the caller (the driver), so a Ray cluster's workers need no shared filesystem for
them. Workers run each cell on one thread (torch, numba, BLAS), so ``n_workers`` cells share the
cores without oversubscribing them.
"""
from __future__ import annotations

import contextlib
import os
import time
import traceback
import warnings

from .methods import CellLog

#: Thread limits for worker processes, set before they import numpy/torch/numba.
THREAD_ENV = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1",
              "NUMEXPR_NUM_THREADS": "1", "NUMBA_NUM_THREADS": "1"}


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


@contextlib.contextmanager
def _thread_env():
    """THREAD_ENV in os.environ while worker processes are started (they inherit it)."""
    old = {k: os.environ.get(k) for k in THREAD_ENV}
    os.environ.update(THREAD_ENV)
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _worker_init():
    # A worker whose driver was killed would finish its cell for nobody: die with the driver.
    with contextlib.suppress(Exception):
        import ctypes
        import signal
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


def process_pool(tasks, n_workers=None, ray_address=None):
    """A local ``ProcessPoolExecutor`` (spawned workers: no fork of a threaded parent)."""
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed

    tasks = list(tasks)
    if not tasks:
        return
    n = min(n_workers or os.cpu_count() or 1, len(tasks))
    with _thread_env():
        ex = ProcessPoolExecutor(max_workers=n, mp_context=mp.get_context("spawn"),
                                 initializer=_worker_init)
        try:
            futures = {ex.submit(execute_cell, *task): task for task in tasks}
            for fut in as_completed(futures):
                try:
                    status, payload = fut.result()
                except Exception as exc:  # the worker died (killed, out of memory)
                    status, payload = "error", f"{type(exc).__name__}: {exc}"
                yield futures[fut], status, payload
        except BaseException:
            ex.shutdown(wait=False, cancel_futures=True)
            raise
        ex.shutdown(wait=True)


def ray_backend(tasks, n_workers=None, ray_address=None):
    """Ray tasks of one CPU each; starts a local instance unless one runs or an address is given."""
    from .._extras import require
    ray = require("ray", "backend='ray'")

    tasks = list(tasks)
    if not tasks:
        return
    own = not ray.is_initialized()
    if own:
        kw = dict(num_cpus=n_workers or os.cpu_count()) if ray_address is None else {}
        ray.init(address=ray_address, include_dashboard=False, log_to_driver=False,
                 runtime_env={"env_vars": THREAD_ENV}, **kw)
    try:
        remote = ray.remote(num_cpus=1, max_retries=0)(execute_cell)
        pending = {remote.remote(*task): task for task in tasks}
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                task = pending.pop(ref)
                try:
                    status, payload = ray.get(ref)
                except Exception as exc:  # the worker died
                    status, payload = "error", f"{type(exc).__name__}: {exc}"
                yield task, status, payload
    finally:
        if own:
            ray.shutdown()


BACKEND_FUNCS = {"serial": serial, "process": process_pool, "ray": ray_backend}
