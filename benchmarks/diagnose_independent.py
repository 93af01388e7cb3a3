"""The diagnosis on recordings its own models did not make: independent needle and infusion generators.

    python benchmarks/diagnose_independent.py [--kind needle|infusion] [--cases N] [--skip N] [--workers 2] [--save results.csv]

``--kind needle`` (default): null recordings of the Okamura-type generator
(``benchmarks/independent_needle.py``), diagnosed with interleaved held-out blocks; prints the
verdicts, the false-naming rate and the share of the variance the nominal refit explains.

``--kind infusion``: the method-of-lines generator (``benchmarks/independent_infusion.py``):
nulls and each concealed effect in another author's form, nominal parameters drawn over the
literature ranges; each recording is diagnosed against the nominal formulation (strain-dependent
permeability, elastic cavity wall) with a second run of the same tissue at another pump program
as held-out data. Prints top-1 at SNR >= 2 (SNR measured on the recording), false naming on
nulls, the median IoU of the top mismatch window with the effect's window and the median
held-out RMSE ratio of the effects. Both generators import nothing of the project.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np
import pandas as pd
from dask.distributed import Client, LocalCluster, as_completed

import independent_infusion
from bio2haptic.diagnose.engine import diagnose
from bio2haptic.diagnose.recording import check_recording
from bio2haptic.diagnose.subjects import subject_for
from independent_needle import Insertion, null_set, recording

GOALS = {"top1_snr_ge_2": ">= 0.85", "false_naming_null": "<= 0.05", "median_iou": ">= 0.5",
         "median_holdout_ratio": "<= 0.7"}


def run_needle(insertion: Insertion) -> dict:
    table = recording(insertion)
    d = diagnose(subject_for("needle"), check_recording(table, "needle"))
    measured = d.measured
    explained = 1.0 - np.sum((measured - d.baseline.prediction) ** 2) / np.sum((measured - measured.mean()) ** 2)
    return {"tissue": insertion.tissue, "seed": insertion.seed, "verdict": d.verdict,
            "explained_variance": float(explained), "peak_N": float(table.F_N.max()),
            "baseline_peak_N": float(d.baseline.prediction.max()), "seconds": d.seconds}


def run_infusion(case: independent_infusion.Case) -> dict:
    table, held, snr, window = independent_infusion.recordings(case)
    subject = subject_for("infusion")
    d = diagnose(subject, check_recording(table, "infusion"), nominal_mechanisms=subject.catalogue.nominal,
                 holdout=check_recording(held, "infusion"))
    iou = None
    if window is not None:
        iou = 0.0
        if d.mismatch:
            top = d.mismatch[0]
            overlap = max(0.0, min(window[1], top.t_end_s) - max(window[0], top.t_start_s))
            union = max(window[1], top.t_end_s) - min(window[0], top.t_start_s)
            iou = overlap / union if union > 0 else 0.0
    ratio = d.improved.rmse_holdout / d.baseline.rmse_holdout if d.improved is not None else 1.0
    return {"answer": case.answer, "seed": case.seed, "verdict": d.verdict, "correct": d.verdict == case.answer,
            "snr": snr, "iou": iou, "holdout_ratio": ratio, "baseline_holdout": d.baseline.rmse_holdout,
            "seconds": d.seconds}


def infusion_scores(frame: pd.DataFrame) -> dict:
    effects, nulls = frame[frame.answer != "none"], frame[frame.answer == "none"]
    strong = effects[effects.snr >= 2.0]
    named = ~nulls.verdict.isin(["none", "unexplained", "nominal_misfit"])  # a mechanism named on a null
    return {"cases": len(frame), "top1_snr_ge_2": strong.correct.mean(), "strong_cases": len(strong),
            "false_naming_null": named.mean() if len(nulls) else float("nan"), "nulls_named": int(named.sum()),
            "nulls_answered_none": int((nulls.verdict == "none").sum()),
            "effects_answered_none": int((effects.verdict == "none").sum()),
            "median_iou": effects.iou.median(), "median_holdout_ratio": effects.holdout_ratio.median(),
            "median_seconds": frame.seconds.median()}


def report_needle(frame: pd.DataFrame) -> None:
    named = ~frame.verdict.isin(["none", "unexplained", "nominal_misfit"])
    print(f"false naming (a mechanism named): {named.mean():.3f} ({int(named.sum())} of {len(frame)})")
    print("verdicts: " + ", ".join(f"{k} {v}" for k, v in frame.verdict.value_counts().items()))
    print(f"explained variance of the nominal refit: median {frame.explained_variance.median():.3f}, "
          f"min {frame.explained_variance.min():.3f}; >= 0.9 in {int((frame.explained_variance >= 0.9).sum())}")
    print(frame.groupby("tissue").explained_variance.median().round(3).to_string())


def report_infusion(frame: pd.DataFrame) -> None:
    print("\nscores:")
    for name, value in infusion_scores(frame).items():
        print(f"  {name:<24} {value:8.3f}  {GOALS.get(name, '')}")
    print("\nconfusion (rows truth, columns verdict):")
    with pd.option_context("display.width", 200, "display.max_columns", 20):
        print(pd.crosstab(frame.answer, frame.verdict).to_string())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--kind", choices=("needle", "infusion"), default="needle")
    parser.add_argument("--cases", type=int, default=None,
                        help="needle: null recordings (20); infusion: the first N of the fixed list (all 24)")
    parser.add_argument("--skip", type=int, default=0, metavar="N",
                        help="infusion: leave out the first N cases of the list (8 nulls come first)")
    parser.add_argument("--workers", type=int, default=2, help="worker processes of the local Dask cluster")
    parser.add_argument("--save")
    args = parser.parse_args()
    if args.kind == "needle":
        work, run = null_set(args.cases or 20), run_needle
    else:
        work, run = independent_infusion.case_set()[:args.cases][args.skip:], run_infusion
    started = time.perf_counter()
    results = []
    with LocalCluster(n_workers=args.workers, threads_per_worker=1, processes=True, dashboard_address=":0") as cluster, \
            Client(cluster) as client:
        for future in as_completed(client.map(run, work, pure=False)):
            result = future.result()
            future.release()
            results.append(result)
            if args.kind == "needle":
                print(f"{result['tissue']:<8} seed {result['seed']}  verdict {result['verdict']:<34} "
                      f"explained {result['explained_variance']:.3f}  peak {result['peak_N']:.3g} N "
                      f"(refit {result['baseline_peak_N']:.3g} N)  {result['seconds']:.0f} s", flush=True)
            else:
                print(f"{'ok  ' if result['correct'] else 'MISS'} seed {result['seed']} truth {result['answer']:<24} "
                      f"verdict {result['verdict']:<34} snr {result['snr']:.2f}  {result['seconds']:.0f} s", flush=True)
    frame = pd.DataFrame(results)
    print(f"\n{len(frame)} {args.kind} recordings in {time.perf_counter() - started:.0f} s")
    (report_needle if args.kind == "needle" else report_infusion)(frame)
    if args.save:
        frame.to_csv(args.save, index=False)


if __name__ == "__main__":
    sys.exit(main())
