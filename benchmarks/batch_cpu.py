"""Where a batch worker's time goes: wall time, CPU time and time waiting for a core, per damper recording.

    python benchmarks/batch_cpu.py [--cases 16] [--workers 1 2] [--profiler on off] [--blas-threads 1]

The blind benchmark's damper recordings (as benchmarks/batch.py writes them) are diagnosed
by ``diagnose_bytes`` on the local cluster the commands build (bio2haptic.batch.cluster:
single-threaded worker processes, BLAS pools pinned at one thread), with Dask's profiler
on or off, after the warm-up; ``--blas-threads 2`` also runs it with the workers' BLAS and
OpenMP pools at two threads (not pinned), to see what they cost. For each recording, inside its task: the wall time, the
worker process's CPU time (all its threads), its task thread's CPU time, and the time the
task thread spent runnable but waiting for a core (Linux's /proc/thread-self/schedstat).
Printed: the medians, the threads and BLAS pools of each worker, the CPU time of this
process (client and scheduler), the machine's steal time and load average. Wall time
that is neither the task thread's CPU time nor its wait for a core is time it was blocked
(the GIL held by another thread of its worker, the disk).

Linux only (/proc). The workers re-import this script as they start (spawn): the models
are imported inside the functions.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

THREADS = "int(open('/proc/self/status').read().split('Threads:')[1].split()[0])"
POOLS = "[pool['num_threads'] for pool in __import__('threadpoolctl').threadpool_info()]"


def _thread_clock() -> tuple[float, float]:
    """This thread's seconds on a core and seconds runnable but waiting for one."""
    on_core_ns, waiting_ns, _ = open("/proc/thread-self/schedstat").read().split()
    return int(on_core_ns) / 1e9, int(waiting_ns) / 1e9


def timed_diagnosis(name: str, data: bytes) -> dict:
    """A worker's task: diagnose one damper recording and say where its time went."""
    from bio2haptic.batch.diagnose import diagnose_bytes

    wall, thread_cpu, (_, waited) = time.perf_counter(), time.thread_time(), _thread_clock()
    outcome = diagnose_bytes(name, data, kind="damper", case=None)
    return {"wall_s": time.perf_counter() - wall, "process_cpu_s": outcome["cpu_seconds"],
            "thread_cpu_s": time.thread_time() - thread_cpu, "wait_s": _thread_clock()[1] - waited,
            "error": outcome["error"]}


def steal_s() -> float:
    """Seconds the hypervisor ran other guests on this machine's cores (all cores, since boot)."""
    return int(open("/proc/stat").readline().split()[8]) / os.sysconf("SC_CLK_TCK")


def run(folder: Path, workers: int, profiler: bool, blas_threads: int) -> str:
    import logging

    import dask
    from dask.distributed import Client, LocalCluster

    from bio2haptic.batch.cluster import WORKER_MEMORY
    from bio2haptic.batch.threads import LOCAL_WORKER_CONFIG, PinThreads
    from bio2haptic.batch.warmup import warm_up

    from bio2haptic.batch.threads import THREAD_VARIABLES

    # the command's local cluster (cluster.dask_client), with the profiler and the pools as chosen; the
    # workers' pools come from this process's environment (it wins over Dask's pre-spawn-environ)
    os.environ.update(dict.fromkeys(THREAD_VARIABLES, str(blas_threads)))
    with dask.config.set({**LOCAL_WORKER_CONFIG, "distributed.worker.profile.enabled": profiler}):
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, dashboard_address=":0",
                               memory_limit=WORKER_MEMORY, silence_logs=logging.ERROR)
    with cluster, Client(cluster) as client:
        client.wait_for_workers(workers)
        if blas_threads == 1:
            client.register_plugin(PinThreads())
        warm_up(client, "diagnosis")
        files = sorted(folder.glob("*.csv"))
        load, steal, started, cpu = os.getloadavg()[0], steal_s(), time.perf_counter(), time.process_time()
        results = client.gather([client.submit(timed_diagnosis, path.name, path.read_bytes(), pure=False)
                                 for path in files])
        elapsed, cpu, steal = time.perf_counter() - started, time.process_time() - cpu, steal_s() - steal
        threads, pools = sorted(client.run(eval, THREADS).values()), list(client.run(eval, POOLS).values())
    median = {key: statistics.median(result[key] for result in results)
              for key in ("wall_s", "process_cpu_s", "thread_cpu_s", "wait_s")}
    failed = sum(result["error"] is not None for result in results)
    return (f"{workers} worker(s), profiler {'on' if profiler else 'off'}, BLAS at {blas_threads}: {len(files)} recordings in {elapsed:.1f} s; "
            f"per recording (median) wall {median['wall_s']:.3f} s = task thread's CPU {median['thread_cpu_s']:.3f} s "
            f"+ waiting for a core {median['wait_s']:.3f} s + blocked "
            f"{median['wall_s'] - median['thread_cpu_s'] - median['wait_s']:.3f} s; worker process's CPU "
            f"{median['process_cpu_s']:.3f} s (its other threads {median['process_cpu_s'] - median['thread_cpu_s']:.3f} s); "
            f"threads per worker {threads}, BLAS pools' threads {pools}; this process's CPU {cpu:.1f} s; "
            f"steal {steal:.1f} s; {failed} failed; load average {load:.1f} -> {os.getloadavg()[0]:.1f} (1 min)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", type=int, default=16, help="damper recordings of the blind benchmark (max 46)")
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2], help="local workers, one run each")
    parser.add_argument("--profiler", choices=("on", "off"), nargs="+", default=["on", "off"],
                        help="Dask's profiler in the workers, one run each")
    parser.add_argument("--blas-threads", type=int, nargs="+", default=[1], help="threads of the workers' BLAS pools")
    args = parser.parse_args()
    sys.path.insert(0, str(Path(__file__).parent))
    from batch import write_recordings  # the same recordings as benchmarks/batch.py

    print(f"{os.cpu_count()} cores; load average {os.getloadavg()[0]:.1f} (1 min)", flush=True)
    with tempfile.TemporaryDirectory() as scratch:
        folder = Path(scratch)
        write_recordings(folder, args.cases)
        for blas_threads in args.blas_threads:
            for profiler in args.profiler:
                for workers in args.workers:
                    print(run(folder, workers, profiler == "on", blas_threads), flush=True)


if __name__ == "__main__":
    main()
