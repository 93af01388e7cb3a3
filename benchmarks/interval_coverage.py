"""Do the 95 % intervals hold the true values on recordings this project did not make?

    python benchmarks/interval_coverage.py [--workers 2]

The independent infusion generator's nulls (``benchmarks/independent_infusion.py``: another
solver, parameters drawn over the literature's range, white + AR(1) noise) know the tissue they
were made with. Each is diagnosed as ``diagnose_independent.py --kind infusion`` does; its
nominal refit's intervals for the five fitted tissue parameters are then checked against the
truth, with the AR(1) covariance the diagnosis reports and with the samples taken as
independent (ρ = 0). The permeability is compared as κ·μ_held/μ_true: the fit holds the fluid
viscosity, so it can only find κ/μ. Prints per null and parameter whether each interval holds
the truth, and the counts.
"""

from __future__ import annotations

import argparse
import sys

import pandas as pd
from dask.distributed import Client, LocalCluster

import independent_infusion
from bio2haptic.diagnose.engine import diagnose
from bio2haptic.diagnose.fit import Problem
from bio2haptic.diagnose.recording import check_recording
from bio2haptic.diagnose.subjects import subject_for
from bio2haptic.diagnose.uncertainty import standard_errors

FITTED = ("permeability_m2", "youngs_modulus_Pa", "cavity_radius_m", "poisson_ratio", "strain_coefficient_M")


def run_null(case: independent_infusion.Case) -> list[dict]:
    """One row per fitted parameter: the truth, the fit, and whether each interval holds the truth."""
    table, held, _, _ = independent_infusion.recordings(case)
    subject = subject_for("infusion")
    recording, holdout = check_recording(table, "infusion"), check_recording(held, "infusion")
    diagnosis = diagnose(subject, recording, nominal_mechanisms=subject.catalogue.nominal, holdout=holdout)
    problem = Problem(subject, recording, holdout)
    correlated = standard_errors(problem, diagnosis.baseline)
    independent = standard_errors(problem, diagnosis.baseline, rho=0.0)
    tissue = case.tissue
    truth = {name: getattr(tissue, name) for name in FITTED}
    truth["permeability_m2"] *= subject.parameters.fluid_viscosity_Pa_s / tissue.fluid_viscosity_Pa_s
    rows = []
    for name, value in truth.items():
        row = {"seed": case.seed, "verdict": diagnosis.verdict, "rho": correlated["rho"], "parameter": name,
               "fit_over_truth": diagnosis.baseline.values[name] / value}
        for column, errors in (("held_ar1", correlated), ("held_independent", independent)):
            interval = errors["params"][name]["interval_95"]
            row[column] = None if interval is None else bool(interval[0] <= value <= interval[1])
        rows.append(row)
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workers", type=int, default=2, help="worker processes of the local Dask cluster")
    args = parser.parse_args()
    nulls = [case for case in independent_infusion.case_set() if not case.label]
    with LocalCluster(n_workers=args.workers, threads_per_worker=1, processes=True, dashboard_address=":0") as cluster, \
            Client(cluster) as client:
        frame = pd.DataFrame([row for rows in client.gather(client.map(run_null, nulls, pure=False)) for row in rows])
    with pd.option_context("display.width", 200, "display.max_rows", 100):
        print(frame.to_string(index=False, float_format=lambda v: f"{v:.3g}"))
    for column in ("held_ar1", "held_independent"):
        given = frame[column].dropna()
        print(f"{column:<18} {int(given.sum())} of {len(given)} intervals hold the truth ({given.mean():.0%}; "
              f"a 95 % interval should hold it 95 % of the time)")


if __name__ == "__main__":
    sys.exit(main())
