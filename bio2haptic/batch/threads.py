"""One computing thread per worker process: BLAS and OpenMP pools at one thread, Dask's profiler off.

A batch runs one single-threaded worker process per core, so every core already has its
diagnosis or sweep point; a BLAS pool of several threads in each worker would only make
the workers' threads queue for the same cores. Dask's nanny starts a local worker with
``OMP_NUM_THREADS``, ``OPENBLAS_NUM_THREADS`` and ``MKL_NUM_THREADS`` at 1
(``distributed.nanny.pre-spawn-environ``), but a value in the environment of the command
wins over it, and a ``dask worker`` on another host has whatever its own environment and
configuration say. :class:`PinThreads` therefore sets the pools to one thread inside each
worker as it registers (``threadpoolctl`` for the libraries already loaded, the
environment for those loaded later, such as CasADi's own OpenBLAS).

Dask's statistical profiler samples every worker's task thread every 10 ms and, on this
project's 2-core machine, spent 0.07 to 0.18 s of CPU per 0.3 to 0.45 s damper diagnosis
(the worker process's CPU time against its task thread's, docs/batch.md "Speed"): CPU a
second worker competes for. The local cluster starts its workers without it
(:data:`LOCAL_WORKER_CONFIG`); cluster workers are started with it off in docs/batch.md.
"""

from __future__ import annotations

import os

from distributed import WorkerPlugin

THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
# Dask configuration for the local cluster's workers (set while it is started; the nanny passes it on)
LOCAL_WORKER_CONFIG = {**{f"distributed.nanny.pre-spawn-environ.{name}": 1 for name in THREAD_VARIABLES},
                       "distributed.worker.profile.enabled": False}


def pin_thread_pools() -> list[dict]:
    """Set this process's BLAS and OpenMP pools to one thread; the pools found (threadpoolctl's info)."""
    os.environ.update(dict.fromkeys(THREAD_VARIABLES, "1"))  # libraries loaded from now on start with one thread
    try:
        from threadpoolctl import threadpool_info, threadpool_limits
    except ModuleNotFoundError:  # a cluster worker installed without the batch extra: the environment only
        return []
    threadpool_limits(limits=1)  # those loaded already: the limit stays set (no context manager)
    return threadpool_info()


class PinThreads(WorkerPlugin):
    """Runs :func:`pin_thread_pools` on each worker, as the plugin is registered or the worker joins."""

    name = "bio2haptic-one-thread-pools"

    def setup(self, worker) -> None:
        pin_thread_pools()
