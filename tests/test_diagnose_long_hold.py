"""A long relaxing hold outweighs the insertion in a nominal refit; the mechanism that draws it is still named."""

import dataclasses

import numpy as np
import pandas as pd

from bio2haptic.diagnose.engine import Problem, diagnose, fit_quality
from bio2haptic.diagnose.recording import check_recording
from bio2haptic.diagnose.subjects import subject_for
from tissue_models.needle import NeedleModel, NeedleMotion


def test_a_relaxing_hold_the_nominal_refit_cannot_draw_is_named_tissue_relaxation():
    """18 mm at 1.5 mm/s, held 60 s, at 100 Hz: a Prony relaxation away from the set's (τ2 20 s, not 50 s).

    Without relaxation the refit trades the puncture for the hold's level and fails the
    fit-quality gate; the candidates, started from the parameter set too, find the puncture
    again with the relaxation on, and that model passes the gate.
    """
    subject = subject_for("needle")
    relaxing = dataclasses.replace(subject.parameters, relaxation_g1=0.3, relaxation_tau1_s=1.0, relaxation_g2=0.5,
                                   relaxation_tau2_s=20.0)
    motion = NeedleMotion.standard(depth_m=18e-3, speed_m_s=1.5e-3, hold_s=60.0, dt_s=1e-2)
    force = NeedleModel(relaxing, mechanisms=subject.base | {"tissue_relaxation"}).simulate(motion).measured_force_N
    noisy = force + np.random.default_rng(7).normal(0.0, 0.002, force.size)
    recording = check_recording(pd.DataFrame({"t_s": motion.t_s, "z_m": motion.z_m, "F_N": noisy}), "needle")

    d = diagnose(subject, recording)
    assert d.verdict == "tissue_relaxation", [(sorted(c.model.mechanisms), c.evidence_nats) for c in d.candidates]
    assert d.misfit == []
    assert any("nominal model alone does not capture the recording" in warning for warning in d.warnings), d.warnings
    assert fit_quality(subject, Problem(subject, recording, None), d.improved)[1] == []
    assert d.improved.rmse_holdout < 0.7 * d.baseline.rmse_holdout
