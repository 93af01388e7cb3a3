"""The Dask cluster a batch runs on: a local one sized to the machine, or an existing scheduler.

A local cluster has one single-threaded worker process per core (``processes=True``,
``threads_per_worker=1``): the models hold the GIL and the compiled step functions are
not shared between threads. Every worker process, local or not, runs its BLAS and OpenMP
pools at one thread, and a local one runs without Dask's profiler (:mod:`.threads`). An existing cluster is reached by its scheduler's address
(``tcp://HOST:8786``, started with ``dask scheduler`` and ``dask worker``; see
``docs/batch.md``); its workers need bio2haptic installed, and nothing else of this
machine: the work they are sent carries its own inputs.
"""

from __future__ import annotations

import logging
import os
from contextlib import contextmanager

from kernel.validation import ParameterError

CONNECT_TIMEOUT_S = 10.0
# Memory of each local worker: Dask pauses a worker at 80 % of it and restarts one that passes 95 %
# (its task then fails and is reported in the table). One diagnosis of a 10-minute infusion recording
# peaks at 0.23 GB resident (measured with /usr/bin/time); 2 GiB leaves room for long 1 kHz recordings.
WORKER_MEMORY = "2GiB"


def require_dask(command: str) -> None:
    """Refuse a batch command in one line when Dask is not installed (it is the ``batch`` extra)."""
    try:
        import dask.distributed  # noqa: F401  (the batch commands load it next anyway)
    except ModuleNotFoundError:
        raise ParameterError(f"{command} runs on Dask, which is not installed: pip install 'bio2haptic[batch]'") \
            from None


def default_workers() -> int:
    """One worker per core this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def check_workers(workers: int | None) -> int | None:
    """``workers`` if it is None or a positive integer, else a ParameterError."""
    if workers is not None and workers < 1:
        raise ParameterError(f"--workers must be a positive number of worker processes, got {workers}")
    return workers


@contextmanager
def dask_client(scheduler: str | None = None, workers: int | None = None, *, processes: bool = True):
    """A ``dask.distributed.Client``, closed (with its local cluster, if it made one) on leaving.

    Parameters
    ----------
    scheduler : str, optional
        Address of a running scheduler, e.g. ``tcp://10.0.0.5:8786``. None: start a
        local cluster.
    workers : int, optional
        Worker processes of the local cluster (default: one per core). Refused with
        ``scheduler``: an existing cluster has the workers it has.
    processes : bool
        Local workers as processes (default) or as threads of this process (for tests).

    Yields
    ------
    dask.distributed.Client
    """
    import dask
    from dask.distributed import Client, LocalCluster

    from .threads import LOCAL_WORKER_CONFIG, PinThreads  # here: this module loads without Dask (require_dask)

    check_workers(workers)
    if scheduler is not None:
        if workers is not None:
            raise ParameterError("--workers sizes a local cluster; with --scheduler the cluster's own workers run")
        try:
            client = Client(scheduler, timeout=f"{CONNECT_TIMEOUT_S:g}s")
        except (OSError, TimeoutError, ValueError) as error:
            reason = str(error).splitlines()[0] if str(error) else type(error).__name__
            raise ParameterError(f"cannot reach the Dask scheduler at {scheduler!r}: {reason}") from None
        try:
            client.register_plugin(PinThreads())
            yield client
        finally:
            client.close()
        return
    count = workers or default_workers()
    with dask.config.set(LOCAL_WORKER_CONFIG):
        cluster = LocalCluster(n_workers=count, threads_per_worker=1, processes=processes, dashboard_address=":0",
                               memory_limit=WORKER_MEMORY, silence_logs=logging.ERROR)
    with cluster, Client(cluster) as client:
        if processes:  # threads of this process (tests) keep this process's pools as they are
            client.register_plugin(PinThreads())
        yield client


def worker_count(client) -> int:
    """How many workers the client's cluster has now (at least 1 for the arithmetic of an ETA)."""
    return max(1, len(client.scheduler_info(n_workers=-1).get("workers", {})))
