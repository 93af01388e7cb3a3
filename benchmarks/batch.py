"""Batch work on Dask: diagnose-batch's speed-up from 1 to 2 workers, and a 1000-point infusion sweep.

    python benchmarks/batch.py [--cases 46] [--points 1000] [--repeats 1]

1. The blind benchmark's damper recordings (bio2haptic.benchmarks.blind, fixed seeds) are
   written as CSV files and diagnosed by ``diagnose_batch`` on a local cluster of 1 and then
   2 worker processes: the time of each after its workers were warmed up (bio2haptic.batch.warmup,
   timed apart), the speed-up (goal >= 1.8x on 2 cores) with and without the warm-up, and
   whether both runs give the same verdicts, and the CPU time this process (which also
   runs the local scheduler) spent meanwhile, and the median recording's time and its worker's
   CPU time (the table's seconds and cpu_seconds; benchmarks/batch_cpu.py splits the rest
   into waiting for a core and blocked). The machine's load average is printed with each
   number; --repeats N runs the pair N times.
2. ``run_sweep`` of the medium infusion case over a Latin hypercube of Q and kappa (tissue
   signal, reference and perceptual checks at every point) on 2 workers (goal <= 120 s for
   1000 points).
Starting the cluster is timed apart.
"""

from __future__ import annotations

import argparse
import io
import os
import tempfile
import time
from pathlib import Path

from bio2haptic.batch.cluster import dask_client
from bio2haptic.batch.diagnose import diagnose_batch
from bio2haptic.batch.warmup import warm_up

# The models are imported inside the functions: a local cluster's workers re-import this script
# as they start (multiprocessing's spawn), and would otherwise start with the diagnosis imported,
# which the command's workers do not.


def write_recordings(folder: Path, count: int) -> int:
    from bio2haptic.benchmarks.blind import cases, generate

    selected = [case for case in cases() if case.kind == "damper"][:count]
    for index, case in enumerate(selected):
        recording, _, _ = generate(case)
        recording.table.to_csv(folder / f"damper_{index:03d}.csv", index=False)
    return len(selected)


def load() -> str:
    return "load average {:.1f}/{:.1f}/{:.1f} (1/5/15 min)".format(*os.getloadavg())


def timed_batch(folder: Path, workers: int) -> dict:
    """Seconds to start the cluster, to warm its workers up and to diagnose, with the verdicts."""
    started = time.perf_counter()
    with dask_client(workers=workers) as client:
        client.wait_for_workers(workers)
        ready = time.perf_counter()
        warm_s = warm_up(client, "diagnosis")  # diagnose_batch warms up too; then it finds the work done
        warmed, cpu = time.perf_counter(), time.process_time()
        result = diagnose_batch(folder, folder / f"out_{workers}", client=client, kind="damper", force=True,
                                progress_stream=io.StringIO())  # force: a repeat diagnoses again, never reuses
        done, cpu = time.perf_counter(), time.process_time() - cpu
    # cpu: this process's CPU time in the batch (reading, hashing, sending, reports, and the local scheduler)
    return {"start_s": ready - started, "warm_s": warm_s, "work_s": done - warmed, "cpu_s": cpu, "load": load(),
            "verdicts": dict(zip(result.table["file"], result.table["verdict"])),
            "per_recording": (result.table["seconds"].median(), result.table["cpu_seconds"].median())}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", type=int, default=46, help="damper recordings of the blind benchmark (max 46)")
    parser.add_argument("--points", type=int, default=1000, help="points of the infusion sweep (0: no sweep)")
    parser.add_argument("--repeats", type=int, default=1, help="times the 1- and 2-worker batches are run")
    args = parser.parse_args()
    print(f"{os.cpu_count()} cores; {load()}")
    with tempfile.TemporaryDirectory() as scratch:
        folder = Path(scratch)
        count = write_recordings(folder, args.cases)
        runs = {}
        for _ in range(args.repeats):
            for workers in (1, 2):
                runs.setdefault(workers, []).append(timed_batch(folder, workers))
                run = runs[workers][-1]
                print(f"diagnose-batch, {count} damper recordings, {workers} worker(s): {run['work_s']:.1f} s after "
                      f"the warm-up ({run['warm_s']:.1f} s; {run['start_s']:.1f} s to start the cluster; "
                      f"{run['cpu_s']:.1f} s CPU in this process: files, reports, the local scheduler); "
                      f"per recording (median) {run['per_recording'][0]:.2f} s, of which the worker's CPU "
                      f"{run['per_recording'][1]:.2f} s; {run['load']}", flush=True)
            one, two = runs[1][-1], runs[2][-1]
            print(f"speed-up 1 -> 2 workers: {one['work_s'] / two['work_s']:.2f}x after the warm-up (goal >= 1.8x), "
                  f"{(one['work_s'] + one['warm_s']) / (two['work_s'] + two['warm_s']):.2f}x with it; same verdicts: "
                  f"{'yes' if one['verdicts'] == two['verdicts'] else 'NO'}", flush=True)

        if not args.points:
            return
        from bio2haptic.batch.sweep import parse_vary, run_sweep
        from bio2haptic.cases import load_case

        case = load_case("infusion_medium")
        axes = [parse_vary("Q=5e-11:1.5e-10", case, samples=args.points),
                parse_vary("kappa=1e-18:1e-16:log", case, samples=args.points)]
        started = time.perf_counter()
        with dask_client(workers=2) as client:
            table, _ = run_sweep(case, axes, folder / "sweep", client=client, samples=args.points,
                                 progress_stream=io.StringIO())
        elapsed = time.perf_counter() - started
        failed = int(table["error"].notna().sum()) if "error" in table else 0
        print(f"sweep of infusion_medium, {len(table)} Latin-hypercube points of Q and kappa, 2 workers: "
              f"{elapsed:.1f} s including the cluster's start and warm-up (goal <= 120 s); {failed} points failed; "
              f"{load()}")


if __name__ == "__main__":
    main()
