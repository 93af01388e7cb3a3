"""Blind benchmark of `bio2haptic diagnose`: hidden effects, fixed seeds and labels, scores.

    python benchmarks/diagnose_blind.py [--workers 2] [--kinds infusion,needle,actuator,damper] [--skip N]

The cases and their generator are in bio2haptic/benchmarks/blind.py; the case list and its
seeds are fixed before anything is diagnosed, and the diagnosis sees only the recordings.
Prints per-kind accuracy, the scores against their goals and the confusion matrix.
"""

from __future__ import annotations

import argparse
import sys
import time

import pandas as pd
from dask.distributed import Client, LocalCluster, as_completed

from bio2haptic.benchmarks.blind import cases, confusion, run_case, score

GOALS = {"top1_single_snr_ge_2": ">= 0.85", "false_naming_null": "<= 0.05", "median_iou_local": ">= 0.5",
         "median_holdout_ratio_effects": "<= 0.7"}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workers", type=int, default=2, help="worker processes of the local Dask cluster")
    parser.add_argument("--kinds", default="infusion,needle,actuator,damper")
    parser.add_argument("--save", help="also write the per-case results as CSV here")
    parser.add_argument("--skip", type=int, default=0, metavar="N",
                        help="leave out the first N cases of the selection (to resume a run; scores cover the rest)")
    args = parser.parse_args()
    kinds = set(args.kinds.split(","))
    selected = [case for case in cases() if case.kind in kinds][args.skip:]
    print(f"{len(selected)} cases: " + ", ".join(f"{k} {sum(c.kind == k for c in selected)}" for k in sorted(kinds)))
    results = []
    starting = time.perf_counter()
    with LocalCluster(n_workers=args.workers, threads_per_worker=1, processes=True, dashboard_address=":0") as cluster, \
            Client(cluster) as client:
        print(f"local Dask cluster of {args.workers} workers started in {time.perf_counter() - starting:.1f} s",
              flush=True)
        started = time.perf_counter()
        futures = client.map(run_case, selected, pure=False)
        for index, future in enumerate(as_completed(futures), 1):
            result = future.result()
            future.release()
            results.append(result)
            mark = "ok " if result["correct"] else "MISS"
            print(f"[{index:3d}/{len(selected)}] {mark} {result['kind']:<8} truth {result['answer']:<44} "
                  f"verdict {result['verdict']:<44} snr {result['snr']}  {result['seconds']:.1f} s", flush=True)
        elapsed = time.perf_counter() - started
    frame = pd.DataFrame(results)
    print("\naccuracy by kind (all cases):")
    print(frame.groupby("kind")["correct"].mean().round(3).to_string())
    print("\naccuracy on single mechanisms by SNR:")
    singles = frame[~frame.answer.isin(["none", "unexplained"]) & ~frame.answer.str.contains(r"\+")]
    print(singles.groupby("snr")["correct"].mean().round(3).to_string())
    print("\nscores:")
    for name, value in score(results).items():
        print(f"  {name:<30} {value:8.3f}  {GOALS.get(name, '')}")
    print("\nconfusion matrix (rows truth, columns verdict):")
    with pd.option_context("display.width", 250, "display.max_columns", 40):
        print(confusion(results).to_string())
    print(f"\n{len(results)} cases in {elapsed:.0f} s with {args.workers} workers (after the cluster started)")
    if args.save:
        frame.to_csv(args.save, index=False)
        print(f"wrote {args.save}")


if __name__ == "__main__":
    sys.exit(main())
