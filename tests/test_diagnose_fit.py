"""The nominal refit recovers a model's own parameters from a noisy recording."""

import dataclasses

import numpy as np
import pandas as pd
import pytest

from bio2haptic.diagnose.engine import Problem
from bio2haptic.diagnose.recording import check_recording
from bio2haptic.diagnose.subjects import InfusionSubject, subject_for
from tissue_models.infusion import DEFAULT_MECHANISMS, InfusionModel
from tissue_models.schedules import FlowSchedule
from tissue_models.validation import ParameterError

NOISE_PA = 5.0


def synthetic_recording(parameters, seed=0):
    t = np.arange(0.0, 1200.0, 2.0)
    schedule = FlowSchedule.constant(1e-10, 600.0, 600.0)
    pressure = InfusionModel(parameters).solve(schedule, t).tip_pressure_Pa
    noisy = pressure + 40.0 + np.random.default_rng(seed).normal(0.0, NOISE_PA, t.size)  # with a sensor offset
    return check_recording(pd.DataFrame({"t_s": t, "Q_m3_s": schedule.flow_at(t), "p_Pa": noisy}))


def test_refit_recovers_permeability_stiffness_and_the_reading(white_matter):
    truth = dataclasses.replace(white_matter, permeability_m2=1.3e-17, youngs_modulus_Pa=2400.0)
    recording = synthetic_recording(truth)
    subject = InfusionSubject(white_matter)
    fit = Problem(subject, recording, None).fit(DEFAULT_MECHANISMS, {})
    assert fit.values["permeability_m2"] == pytest.approx(1.3e-17, rel=0.05)
    assert fit.values["youngs_modulus_Pa"] == pytest.approx(2400.0, rel=0.05)
    # the offset trades off against the level M sets (the pressure never returns to zero here),
    # but together they give the true sensor reading, to within the noise (the fits use a
    # coarser radial grid than the recording was made with)
    true_reading = InfusionModel(truth).solve(FlowSchedule.constant(1e-10, 600.0, 600.0),
                                              recording.table.t_s.to_numpy()).tip_pressure_Pa + 40.0
    assert np.sqrt(np.mean((fit.prediction - true_reading) ** 2)) < 1.5 * NOISE_PA
    assert fit.rmse_fit < 2.0 * NOISE_PA and fit.rmse_holdout < 2.0 * NOISE_PA  # noise plus the coarse grid
    start = subject.predict({}, DEFAULT_MECHANISMS, subject.prepare(recording))
    start_rmse = np.sqrt(np.mean((recording.table.p_Pa.to_numpy() - start - 40.0) ** 2))
    assert start_rmse > 5 * fit.rmse_fit  # the nominal values were really off


def test_unknown_kind_is_refused():
    with pytest.raises(ParameterError, match="kind must be one of"):
        subject_for("ultrasound")


def _held_out(residual):
    from bio2haptic.diagnose.engine import Model
    return Model(frozenset(), {}, 0.0, residual, 0.0, float(np.sqrt(np.mean(residual**2))), residual, 0)


def test_a_second_mechanism_must_be_of_comparable_weight():
    from bio2haptic.diagnose.engine import _clear_win, _second_wins
    noise = np.random.default_rng(3).normal(0.0, 1.0, 4000)
    t = np.linspace(0.0, 1.0, noise.size)
    first = 6.0 * np.sin(2 * np.pi * 3 * t)  # removes 18 per sample of squared error
    for amplitude, accepted in ((4.0, True), (1.5, False)):  # 8 (44 % of 18) and 1.1 (6 %) per sample
        second = amplitude * np.cos(2 * np.pi * 5 * t)
        baseline, single, pair = _held_out(noise + first + second), _held_out(noise + second), _held_out(noise)
        assert _clear_win(single, pair, (1.0, 0.0))[1]  # on its own terms, each is a clear win
        assert _second_wins(baseline, single, pair, (1.0, 0.0)) is accepted


def test_a_nominal_parameter_left_at_its_bound_is_warned():
    from bio2haptic.diagnose.engine import _at_bounds
    subject = subject_for("needle")
    values = {item.name: 1.0 for item in subject.free_nominal}
    assert _at_bounds(subject, dataclasses.replace(_held_out(np.zeros(3)), values=values)) == []
    values["friction_scale"] = 5.0  # the top of its range
    (warning,) = _at_bounds(subject, dataclasses.replace(_held_out(np.zeros(3)), values=values))
    assert "friction_scale at the upper end of its range" in warning
