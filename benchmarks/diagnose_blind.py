"""Blind benchmark of `bio2haptic diagnose`: hidden effects, fixed seeds and labels, scores.

    python benchmarks/diagnose_blind.py [--workers 2] [--kinds infusion,needle,actuator,damper] [--skip N]
                                        [--out DIR] [--save FILE.csv]

The cases and their generator are in bio2haptic/benchmarks/blind.py; the case list and its
seeds are fixed before anything is diagnosed. Each case's recording and held-out recording
are written as Parquet files with a manifest (bio2haptic/benchmarks/blind_files.py; written
on the cluster's workers, in parallel), and diagnose-batch diagnoses them on a local Dask
cluster: the diagnosis sees only the files, never the labels. The results come from the
batch's reports. Prints per-kind accuracy, the scores against their goals and the confusion
matrix. With --out the files and reports are kept there, and a rerun with the same --out
reuses every report that is up to date (the generator is deterministic).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import pandas as pd

from bio2haptic.batch.cluster import dask_client
from bio2haptic.batch.diagnose import diagnose_batch, report_path
from bio2haptic.benchmarks.blind import case_result, cases, confusion, score
from bio2haptic.benchmarks.blind_files import case_name, write_case, write_manifest

GOALS = {"top1_single_snr_ge_2": ">= 0.85", "false_naming_null": "<= 0.05", "median_iou": ">= 0.5",
         "median_iou_local": ">= 0.5", "median_holdout_ratio_effects": "<= 0.7"}


def run(selected, folder: Path, workers: int) -> tuple[list[dict], float]:
    """(results in the selection's order, seconds of the diagnoses after the cluster started)."""
    starting = time.perf_counter()
    with dask_client(workers=workers) as client:
        client.wait_for_workers(workers)
        print(f"local Dask cluster of {workers} workers started in {time.perf_counter() - starting:.1f} s", flush=True)
        generating = time.perf_counter()
        windows = client.gather(client.map(write_case, selected, folder=str(folder), pure=False))
        manifest = write_manifest(folder, selected)
        print(f"{len(selected)} cases written in {time.perf_counter() - generating:.1f} s", flush=True)
        started = time.perf_counter()
        batch = diagnose_batch(None, folder / "batch", client=client, manifest=manifest)
        elapsed = time.perf_counter() - started
    failed = batch.table[batch.table["status"] == "failed"]
    if len(failed):
        raise SystemExit(f"{len(failed)} cases could not be diagnosed; the first: {failed['error'].iloc[0]}")
    results = []
    for case, window in zip(selected, windows):
        report = json.loads(report_path(folder / "batch", folder / f"{case_name(case)}.parquet").read_text())
        results.append(case_result(case, window, report))
    return results, elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workers", type=int, default=2, help="worker processes of the local Dask cluster")
    parser.add_argument("--kinds", default="infusion,needle,actuator,damper")
    parser.add_argument("--out", type=Path, help="keep the recordings, manifest and reports here (a rerun resumes)")
    parser.add_argument("--save", help="also write the per-case results as CSV here")
    parser.add_argument("--skip", type=int, default=0, metavar="N",
                        help="leave out the first N cases of the selection (scores cover the rest)")
    args = parser.parse_args()
    kinds = set(args.kinds.split(","))
    selected = [case for case in cases() if case.kind in kinds][args.skip:]
    print(f"{len(selected)} cases: " + ", ".join(f"{k} {sum(c.kind == k for c in selected)}" for k in sorted(kinds)))
    with tempfile.TemporaryDirectory(prefix="blind-") as scratch:
        folder = args.out or Path(scratch)
        folder.mkdir(parents=True, exist_ok=True)
        results, elapsed = run(selected, folder, args.workers)
    for index, result in enumerate(results, 1):
        mark = "ok " if result["correct"] else "MISS"
        print(f"[{index:3d}/{len(results)}] {mark} {result['kind']:<8} truth {result['answer']:<44} "
              f"verdict {result['verdict']:<44} snr {result['snr']}  {result['seconds']:.1f} s")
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
    print(f"\n{len(results)} cases diagnosed by diagnose-batch in {elapsed:.0f} s with {args.workers} workers "
          "(after the cluster started and the cases were written)")
    if args.save:
        frame.to_csv(args.save, index=False)
        print(f"wrote {args.save}")


if __name__ == "__main__":
    sys.exit(main())
