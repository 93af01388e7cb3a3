"""Diagnosis: where a recording departs from its model, which physics is missing, and the refit with it.

Public names (imported on first use)::

    from bio2haptic.diagnose import read_recording, subject_for, diagnose
    d = diagnose(subject_for("damper"), read_recording("damper_test.csv", "damper"))
    d.verdict, d.mismatch[0].t_start_s, d.candidates[0].evidence_nats
"""

from kernel.exports import lazy_exports

_WHERE = {
    "diagnose": ".engine", "Diagnosis": ".engine", "Model": ".engine",
    "Window": ".results", "Candidate": ".results",
    "read_recording": ".recording", "check_recording": ".recording", "Recording": ".recording",
    "subject_for": ".subjects", "run_diagnosis": ".report", "report_dict": ".report",
}
__all__ = sorted(_WHERE)
__getattr__, __dir__ = lazy_exports(__name__, _WHERE)
