"""The diagnosis on recordings its own models did not make: independent needle and infusion generators.

    python benchmarks/diagnose_independent.py [--kind needle|infusion] [--cases N] [--skip N] [--workers 2]
                                              [--interleaved] [--unabsorbed] [--save results.csv]

Both generators import nothing of the project; each writes nulls and concealed effects in
other authors' forms, nominal parameters drawn over literature ranges, a second recording of
the same tissue under another program as held-out data, and the SNR measured on the
recording before any refit (effect RMS over the noise σ).

``--kind needle`` (default): the Okamura-type generator (``benchmarks/independent_needle.py``),
10 nulls, each library mechanism in another form at SNR 0.5, 1, 2, 4 and 8, and 3 pairs,
diagnosed against the base formulation; ``--kind infusion``: the method-of-lines generator
(``benchmarks/independent_infusion.py``), diagnosed against the nominal formulation
(strain-dependent permeability, elastic cavity wall). Prints per case the verdict, then
top-1 at SNR >= 2, false naming on nulls, the median IoU of the located window (where the named
mechanism acts, else the top mismatch window) with the effect's window, the median held-out RMSE
ratio of the effects, and the confusion table.
``--unabsorbed`` also refits the nominal model to each effect's noise-free recordings and scores
top-1 where at least 2 σ of the effect survive that refit (``unabsorbed_snr``).
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import sys
import time

import numpy as np
import pandas as pd
from dask.distributed import Client, LocalCluster, as_completed

import independent_infusion
import independent_needle
from bio2haptic import atomic
from bio2haptic.benchmarks.blind import LOCAL, window_iou
from bio2haptic.diagnose.engine import diagnose
from bio2haptic.diagnose.fit import Problem
from bio2haptic.diagnose.recording import check_recording
from bio2haptic.diagnose.subjects import subject_for

GOALS = {"top1_snr_ge_2": ">= 0.85", "false_naming_null": "<= 0.05", "median_iou": ">= 0.5",
         "median_iou_local": ">= 0.5", "median_holdout_ratio": "<= 0.7"}


def _iou(window, diagnosis) -> float | None:
    """Overlap of the located window with the effect's window (None for a null): where the named
    mechanism acts, or the top mismatch window where none is named."""
    if window is None:
        return None
    located = diagnosis.effect or (diagnosis.mismatch[0] if diagnosis.mismatch else None)
    return window_iou(window, None if located is None else located.as_dict())


def _outcome(case, diagnosis, snr, window) -> dict:
    d = diagnosis
    # a mechanism judged on every sample has no out-of-sample gain to show
    ratio = d.improved.rmse_holdout / d.baseline.rmse_holdout if d.improved is not None and not d.every_sample else 1.0
    tried = sorted(d.candidates, key=lambda c: -c.evidence_nats)
    return {"answer": case.answer, "seed": case.seed, "verdict": d.verdict, "correct": d.verdict == case.answer,
            "snr": snr, "iou": _iou(window, d), "holdout_ratio": ratio, "baseline_holdout": d.baseline.rmse_holdout,
            "candidates": "; ".join(f"{'+'.join(sorted(c.model.mechanisms - d.baseline.mechanisms))} "
                                    f"{c.evidence_nats:.1f} nats ratio {c.model.rmse_holdout / d.baseline.rmse_holdout:.2f}"
                                    f"{' accepted' if c.accepted else ''}" for c in tried[:4]),
            "seconds": d.seconds}


def unabsorbed_snr(generator, case, kind: str, nominal, interleaved: bool) -> float:
    """The effect's SNR after a nominal refit of the noise-free recordings.

    What the refit leaves (RMS over the usable samples of the recording and of the held-out one;
    with ``interleaved``, of the one recording) minus what it leaves on the same recordings
    without the effect (the nominal form's own misfit of the generator's), in quadrature, over
    the noise σ. An effect that a change of the nominal parameters draws is invisible as physics
    at any SNR measured before the refit. (The own blind benchmark also sets its SNR on the
    unabsorbed part, there averaged where that part exceeds a tenth of its peak.)
    """
    noisy = generator.recordings(case)
    column = {"needle": "F_N", "infusion": "p_Pa"}[kind]
    # the noisy recordings' usable samples for all: a noise-free hold at the peak reads as saturation
    usable = [check_recording(table, kind).usable for table in noisy[:2]]

    def checked(table, mask):
        return dataclasses.replace(check_recording(table, kind), usable=mask)

    def mean_square_left(which) -> tuple[float, pd.DataFrame]:
        """What the refit leaves on ``which``'s noise-free recordings, and its noise-free recording."""
        clean, clean_held, _, _ = generator.recordings(which, noiseless=True)
        recording = checked(clean, usable[0])
        problem = Problem(subject_for(kind), recording, None if interleaved else checked(clean_held, usable[1]))
        fit = problem.fit(nominal, {})
        left = (problem.measured - fit.prediction)[recording.usable]
        if not interleaved:
            left = np.concatenate([left, fit.holdout_residual])
        return float(np.mean(left**2)), clean

    with_effect, clean = mean_square_left(case)
    without, _ = mean_square_left(dataclasses.replace(case, label=(), effects=generator.Effects()))
    sigma = float(np.std(noisy[0][column].to_numpy() - clean[column].to_numpy()))
    return float(np.sqrt(max(with_effect - without, 0.0)) / sigma)


def run_needle(case: independent_needle.Case, interleaved: bool = False, unabsorbed: bool = False) -> dict:
    table, held, snr, window = independent_needle.recordings(case)
    holdout = None if interleaved else check_recording(held, "needle")
    d = diagnose(subject_for("needle"), check_recording(table, "needle"), holdout=holdout)
    measured = d.measured
    explained = 1.0 - np.sum((measured - d.baseline.prediction) ** 2) / np.sum((measured - measured.mean()) ** 2)
    refit = " ".join(f"{name}={value:.3g}" for name, value in sorted(d.baseline.values.items()))
    out = {**_outcome(case, d, snr, window), "tissue": case.insertion.tissue,
           "explained_variance": float(explained), "peak_N": float(table.F_N.max()),
           "baseline_peak_N": float(d.baseline.prediction.max()), "refit": refit}
    if unabsorbed and case.label:
        out["snr_unabsorbed"] = unabsorbed_snr(independent_needle, case, "needle", subject_for("needle").base,
                                               interleaved)
    return out


def run_infusion(case: independent_infusion.Case, interleaved: bool = False, unabsorbed: bool = False) -> dict:
    table, held, snr, window = independent_infusion.recordings(case)
    subject = subject_for("infusion")
    d = diagnose(subject, check_recording(table, "infusion"), nominal_mechanisms=subject.catalogue.nominal,
                 holdout=None if interleaved else check_recording(held, "infusion"))
    out = _outcome(case, d, snr, window)
    if unabsorbed and case.label:
        out["snr_unabsorbed"] = unabsorbed_snr(independent_infusion, case, "infusion",
                                               subject.catalogue.nominal, interleaved)
    return out


def scores(frame: pd.DataFrame) -> dict:
    """The four scores of both independent benchmarks (and the counts behind them)."""
    effects, nulls = frame[frame.answer != "none"], frame[frame.answer == "none"]
    strong, pairs = effects[effects.snr >= 2.0], effects[effects.answer.str.contains("+", regex=False)]
    named = ~nulls.verdict.isin(["none", "unexplained", "nominal_misfit"])  # a mechanism named on a null
    return {"cases": len(frame), "top1_snr_ge_2": strong.correct.mean(), "strong_cases": len(strong),
            "false_naming_null": named.mean() if len(nulls) else float("nan"), "nulls_named": int(named.sum()),
            "nulls_answered_none": int((nulls.verdict == "none").sum()),
            "effects_answered_none": int((effects.verdict == "none").sum()),
            "pairs_right": int(pairs.correct.sum()), "pair_cases": len(pairs),
            "median_iou": effects.iou.median(),
            # as the own blind benchmark scores it: the effects with a mechanism confined to a window
            "median_iou_local": effects[effects.answer.map(lambda answer: bool(set(answer.split("+")) & LOCAL))
                                        ].iou.median(),
            "median_holdout_ratio": effects.holdout_ratio.median(),
            "median_seconds": frame.seconds.median(),
            **(_unabsorbed_scores(effects) if "snr_unabsorbed" in frame else {})}


def _unabsorbed_scores(effects: pd.DataFrame) -> dict:
    """Top-1 where at least 2 σ of the effect survive a nominal refit of the noise-free recordings."""
    survive = effects[effects.snr_unabsorbed >= 2.0]
    return {"top1_unabsorbed_ge_2": survive.correct.mean(), "unabsorbed_ge_2_cases": len(survive),
            "strong_but_absorbed": int(((effects.snr >= 2.0) & (effects.snr_unabsorbed < 2.0)).sum())}


def report(frame: pd.DataFrame) -> None:
    print("\nscores:")
    for name, value in scores(frame).items():
        print(f"  {name:<24} {value:8.3f}  {GOALS.get(name, '')}")
    print("\nconfusion (rows truth, columns verdict):")
    with pd.option_context("display.width", 200, "display.max_columns", 20):
        print(pd.crosstab(frame.answer, frame.verdict).to_string())
    if "explained_variance" in frame:
        print(f"\nexplained variance of the nominal refit: median {frame.explained_variance.median():.3f}, "
              f"min {frame.explained_variance.min():.3f}; >= 0.9 in {int((frame.explained_variance >= 0.9).sum())}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--kind", choices=("needle", "infusion"), default="needle")
    parser.add_argument("--cases", type=int, default=None,
                        help="the first N cases of the fixed list (needle: 10 nulls, 20 single effects, 3 pairs; "
                             "infusion: 8 nulls, then 16 effects)")
    parser.add_argument("--skip", type=int, default=0, metavar="N", help="leave out the first N cases of the list")
    parser.add_argument("--workers", type=int, default=2, help="worker processes of the local Dask cluster")
    parser.add_argument("--interleaved", action="store_true",
                        help="score on the recording's interleaved held-out blocks instead of the second recording")
    parser.add_argument("--unabsorbed", action="store_true",
                        help="also refit each effect's noise-free recordings and score top-1 where at least 2 noise "
                             "sigma of the effect survive the refit (the own blind benchmark's SNR)")
    parser.add_argument("--save")
    args = parser.parse_args()
    generator = independent_needle if args.kind == "needle" else independent_infusion
    work = generator.case_set()[:args.cases][args.skip:]
    if not work:  # --cases counts from the list's start, --skip within those
        parser.error(f"no cases left: --skip {args.skip} leaves none of the first {args.cases} cases")
    run = functools.partial(run_needle if args.kind == "needle" else run_infusion, interleaved=args.interleaved,
                            unabsorbed=args.unabsorbed)
    started = time.perf_counter()
    results = []
    with LocalCluster(n_workers=args.workers, threads_per_worker=1, processes=True, dashboard_address=":0") as cluster, \
            Client(cluster) as client:
        for future in as_completed(client.map(run, work, pure=False)):
            result = future.result()
            future.release()
            results.append(result)
            after = f" (after refit {result['snr_unabsorbed']:.2f})" if "snr_unabsorbed" in result else ""
            print(f"{'ok  ' if result['correct'] else 'MISS'} seed {result['seed']} truth {result['answer']:<28} "
                  f"verdict {result['verdict']:<34} snr {result['snr']:.2f}{after}  {result['seconds']:.0f} s",
                  flush=True)
            if args.kind == "needle":
                print(f"     {result['tissue']}, explained {result['explained_variance']:.3f}, peak "
                      f"{result['peak_N']:.3g} N (refit {result['baseline_peak_N']:.3g} N); {result['candidates']}",
                      flush=True)
    frame = pd.DataFrame(results).sort_values("seed")
    print(f"\n{len(frame)} {args.kind} recordings in {time.perf_counter() - started:.0f} s")
    report(frame)
    if args.save:
        with atomic.outputs() as staging:
            frame.to_csv(staging.file(args.save), index=False)


if __name__ == "__main__":
    sys.exit(main())
