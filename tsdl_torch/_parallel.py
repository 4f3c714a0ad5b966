"""One function over many argument tuples, on a local process pool or on Ray.

The sweeps of :mod:`tsdl_torch.experiments` (one call per cell) and the dataset collectors of
:mod:`tsdl_torch.collection` (one call per chunk of episodes) both run here. Results come back to
the caller, so a Ray cluster's workers need no shared filesystem. Workers run on one thread
(torch, numba, BLAS), so ``workers`` calls share the cores without oversubscribing them.
"""
from __future__ import annotations

import contextlib
import os

#: Thread limits for worker processes, set before they import numpy/torch/numba.
THREAD_ENV = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1",
              "NUMEXPR_NUM_THREADS": "1", "NUMBA_NUM_THREADS": "1"}
BACKENDS = ("process", "ray")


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
    # A worker whose driver was killed would finish its call for nobody: die with the driver.
    with contextlib.suppress(Exception):
        import ctypes
        import signal
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


def imap(fn, tasks, workers=None, backend="process", ray_address=None):
    """Call ``fn(*task)`` for every task; yield ``(i, error, result)`` as each call ends.

    In any order. ``error`` is None, or the exception that the call raised or that ended its
    worker (killed, out of memory); ``result`` is then None.

    * ``"process"``: a local ``ProcessPoolExecutor`` of ``workers`` spawned processes (no fork
      of a threaded parent). ``fn`` must be importable by name.
    * ``"ray"``: Ray tasks of one CPU each, on a running Ray instance (``ray.init`` called
      before, e.g. with a cluster's address), else on one started here with ``workers`` CPUs
      (or at ``ray_address``) and shut down at the end. Needs the ``[ray]`` extra.

    ``workers`` defaults to the machine's cores.
    """
    if backend == "ray":
        yield from _ray(fn, tasks, workers, ray_address)
    elif backend == "process":
        yield from _processes(fn, tasks, workers)
    else:
        raise ValueError(f"backend must be one of {list(BACKENDS)}; got {backend!r}")


def _processes(fn, tasks, workers):
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed

    tasks = list(tasks)
    if not tasks:
        return
    n = min(workers or os.cpu_count() or 1, len(tasks))
    with _thread_env():
        ex = ProcessPoolExecutor(max_workers=n, mp_context=mp.get_context("spawn"),
                                 initializer=_worker_init)
        try:
            futures = {ex.submit(fn, *task): i for i, task in enumerate(tasks)}
            for fut in as_completed(futures):
                try:
                    out = None, fut.result()
                except Exception as exc:
                    out = exc, None
                yield (futures[fut], *out)
        except BaseException:
            ex.shutdown(wait=False, cancel_futures=True)
            raise
        ex.shutdown(wait=True)


def _ray(fn, tasks, workers, ray_address):
    from ._extras import require
    ray = require("ray", "backend='ray'")

    tasks = list(tasks)
    if not tasks:
        return
    own = not ray.is_initialized()
    if own:
        kw = dict(num_cpus=workers or os.cpu_count()) if ray_address is None else {}
        ray.init(address=ray_address, include_dashboard=False, log_to_driver=False,
                 runtime_env={"env_vars": THREAD_ENV}, **kw)
    try:
        remote = ray.remote(num_cpus=1, max_retries=0)(fn)
        pending = {remote.remote(*task): i for i, task in enumerate(tasks)}
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                i = pending.pop(ref)
                try:
                    out = None, ray.get(ref)
                except Exception as exc:
                    out = exc, None
                yield (i, *out)
    finally:
        if own:
            ray.shutdown()
