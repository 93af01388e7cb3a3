"""What the standard errors add to a diagnosis: their time against the diagnosis' own.

    python benchmarks/uncertainty_cost.py

Diagnoses the example recordings (``bio2haptic example-data``: the damper run at 0.5 A
with ``--kind damper``, the creeping infusion with ``--case infusion_medium``), then times
:func:`bio2haptic.diagnose.uncertainty.diagnosis_uncertainty` again on the same fits (the
Jacobian: 2 simulations per fitted parameter and model). Prints both and their ratio.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

from bio2haptic.diagnose.fit import Problem
from bio2haptic.diagnose.recording import read_recording
from bio2haptic.diagnose.report import run_diagnosis, subject_from_case
from bio2haptic.diagnose.subjects import subject_for
from bio2haptic.diagnose.uncertainty import diagnosis_uncertainty
from bio2haptic.example_data import write_example_data


def main() -> None:
    with tempfile.TemporaryDirectory() as folder:
        write_example_data(folder)
        runs = [("damper", Path(folder, "damper_runs", "damper_0.5A.csv"), None),
                ("infusion", Path(folder, "infusion_creep.csv"), "infusion_medium")]
        print(f"{'recording':<10} {'verdict':<24} {'diagnosis [s]':>14} {'standard errors [s]':>20} {'share':>7}"
              f"  fitted parameters")
        for kind, path, case in runs:
            diagnosis = run_diagnosis(path, kind=None if case else kind, case=case)
            subject = subject_from_case(case)[0] if case else subject_for(kind)
            problem = Problem(subject, read_recording(path, kind), None)
            started = time.perf_counter()
            errors = diagnosis_uncertainty(problem, diagnosis.baseline, diagnosis.improved)
            seconds = time.perf_counter() - started
            counted = sum(len(fit.get("params", {})) for fit in errors.values())
            print(f"{kind:<10} {diagnosis.verdict:<24} {diagnosis.seconds:14.1f} {seconds:20.2f} "
                  f"{seconds / diagnosis.seconds:7.1%}  {counted}")


if __name__ == "__main__":
    main()
