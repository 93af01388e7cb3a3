"""Batch work on Dask: diagnose-batch's speed-up from 1 to 2 workers, and a 1000-point infusion sweep.

    python benchmarks/batch.py [--cases 46] [--points 1000]

1. The blind benchmark's damper recordings (bio2haptic.benchmarks.blind, fixed seeds) are
   written as CSV files and diagnosed by ``diagnose_batch`` on a local cluster of 1 and then
   2 worker processes: wall time of each, the speed-up (goal >= 1.8x on 2 cores) and whether
   both runs give the same verdicts.
2. ``run_sweep`` of the medium infusion case over a Latin hypercube of Q and kappa (tissue
   signal, reference and perceptual checks at every point) on 2 workers (goal <= 120 s for
   1000 points).
Times include starting the cluster; it is printed apart.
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
from bio2haptic.batch.sweep import parse_vary, run_sweep
from bio2haptic.benchmarks.blind import cases, generate
from bio2haptic.cases import load_case


def write_recordings(folder: Path, count: int) -> int:
    selected = [case for case in cases() if case.kind == "damper"][:count]
    for index, case in enumerate(selected):
        recording, _, _ = generate(case)
        recording.table.to_csv(folder / f"damper_{index:03d}.csv", index=False)
    return len(selected)


def timed_batch(folder: Path, workers: int) -> tuple[float, float, dict]:
    started = time.perf_counter()
    with dask_client(workers=workers) as client:
        client.wait_for_workers(workers)
        ready = time.perf_counter()
        result = diagnose_batch(folder, folder / f"out_{workers}", client=client, kind="damper",
                                progress_stream=io.StringIO())
        done = time.perf_counter()
    verdicts = dict(zip(result.table["file"], result.table["verdict"]))
    return ready - started, done - ready, verdicts


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", type=int, default=46, help="damper recordings of the blind benchmark (max 46)")
    parser.add_argument("--points", type=int, default=1000, help="points of the infusion sweep")
    args = parser.parse_args()
    print(f"{os.cpu_count()} cores; load average {os.getloadavg()[0]:.1f}")
    with tempfile.TemporaryDirectory() as scratch:
        folder = Path(scratch)
        count = write_recordings(folder, args.cases)
        runs = {workers: timed_batch(folder, workers) for workers in (1, 2)}
        for workers, (start_s, work_s, _) in runs.items():
            print(f"diagnose-batch, {count} damper recordings, {workers} worker(s): {work_s:.1f} s "
                  f"(+ {start_s:.1f} s to start the cluster)")
        speedup = runs[1][1] / runs[2][1]
        same = runs[1][2] == runs[2][2]
        print(f"speed-up 1 -> 2 workers: {speedup:.2f}x (goal >= 1.8x); same verdicts: {'yes' if same else 'NO'}")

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
              f"{elapsed:.1f} s including the cluster's start (goal <= 120 s); {failed} points failed")


if __name__ == "__main__":
    main()
