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
from kernel.validation import ParameterError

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
    # The geometry is free too, and one constant-flow step does not separate it from the tissue:
    # the plateau fixes κ0·a (p ≈ Qμ/(4πκ0·a) for a ≪ b), the transient only combinations of the
    # wall's compliance πa³/G (G from E, ν) with the storage 1/H and M. The refit stops on that
    # valley, not for want of simulations: 120 and 400 give the same optimum (measured: κ0·a
    # +4.4 %, κ0 +9 %, a −4 %, E −12 %, M −16 %, ν −0.011). Where on the valley it stops
    # depends on the floating point of the libraries: with numpy 2.4.6 / scipy 1.17.1,
    # κ0·a +4.6 %, κ0 +10 %, a −5 %, E −15 %, ν −0.009; so E is held to 20 %.
    kappa_a = fit.values["permeability_m2"] * fit.values["cavity_radius_m"]
    assert kappa_a == pytest.approx(1.3e-17 * white_matter.cavity_radius_m, rel=0.06)
    assert fit.values["permeability_m2"] == pytest.approx(1.3e-17, rel=0.15)
    assert fit.values["youngs_modulus_Pa"] == pytest.approx(2400.0, rel=0.2)
    assert fit.values["cavity_radius_m"] == pytest.approx(white_matter.cavity_radius_m, rel=0.1)
    assert fit.values["poisson_ratio"] == pytest.approx(white_matter.poisson_ratio, abs=0.03)
    # the offset trades off against the level M sets (the pressure never returns to zero here),
    # but together they give the true sensor reading, to within the noise (the fits use a
    # coarser radial grid than the recording was made with)
    true_reading = InfusionModel(truth).solve(FlowSchedule.constant(1e-10, 600.0, 600.0),
                                              recording.table.t_s.to_numpy()).tip_pressure_Pa + 40.0
    assert np.sqrt(np.mean((fit.prediction - true_reading) ** 2)) < 1.5 * NOISE_PA  # measured 1.12 σ
    assert fit.rmse_fit < 2.0 * NOISE_PA and fit.rmse_holdout < 2.0 * NOISE_PA  # noise plus the coarse grid
    start = subject.predict({}, DEFAULT_MECHANISMS, subject.prepare(recording))
    start_rmse = np.sqrt(np.mean((recording.table.p_Pa.to_numpy() - start - 40.0) ** 2))
    assert start_rmse > 5 * fit.rmse_fit  # the nominal values were really off


def test_unknown_kind_is_refused():
    with pytest.raises(ParameterError, match="kind must be one of"):
        subject_for("ultrasound")


def _held_out(residual):
    from bio2haptic.diagnose.fit import Model
    return Model(frozenset(), {}, 0.0, residual, 0.0, float(np.sqrt(np.mean(residual**2))), residual, 0)


def test_a_second_mechanism_must_be_of_comparable_weight():
    from bio2haptic.diagnose.engine import _clear_win, _second_shortfall
    noise = np.random.default_rng(3).normal(0.0, 1.0, 4000)
    t = np.linspace(0.0, 1.0, noise.size)
    first = 6.0 * np.sin(2 * np.pi * 3 * t)  # removes 18 per sample of squared error
    # 8 per sample (44 % of 18); 1.1 (6 %), though the single's held-out RMSE falls by 31 %
    for amplitude, accepted in ((4.0, True), (1.5, False)):
        second = amplitude * np.cos(2 * np.pi * 5 * t)
        baseline, single, pair = _held_out(noise + first + second), _held_out(noise + second), _held_out(noise)
        assert _clear_win(single, pair, (1.0, 0.0))[1]  # on its own terms, each is a clear win
        assert (_second_shortfall(baseline, single, pair, (1.0, 0.0)) == "") is accepted
    # acting apart from the first, it is of weight if it lowers the RMSE it is given by a quarter:
    # the single's (1.46 -> 1.0) yes; its own values' where those were already 1.2, no
    assert _second_shortfall(baseline, single, pair, (1.0, 0.0), apart=lambda: single.rmse_holdout) == ""
    assert "removes 6 % of the held-out squared error" in _second_shortfall(baseline, single, pair, (1.0, 0.0),
                                                                             apart=lambda: 1.2)
    assert _second_shortfall(baseline, single, pair, (1.0, 0.0), apart=lambda: None)  # it acts where the first does
    # of weight by its share: 0.5 per sample, 44 % of a first of 1.1, with the single's RMSE down by 18 %
    first, second = 1.5 * np.sin(2 * np.pi * 3 * t), 1.0 * np.cos(2 * np.pi * 5 * t)
    baseline, single, pair = _held_out(noise + first + second), _held_out(noise + second), _held_out(noise)
    assert _second_shortfall(baseline, single, pair, (1.0, 0.0)) == ""


def test_a_second_mechanism_acts_apart_when_most_of_its_window_is_outside_the_first_ones():
    from bio2haptic.diagnose.engine import mostly_outside
    from bio2haptic.diagnose.results import Window
    membrane, relaxation = Window(12.35, 12.75, "insertion", 0.7), Window(16.08, 24.29, "hold", 0.2)
    assert mostly_outside(membrane, relaxation)  # independent needle 7131
    assert not mostly_outside(relaxation, Window(16.0, 20.0, "hold", 0.1))  # inside it
    assert not mostly_outside(Window(3.0, 1199.0, "ramp", 0.9), Window(2.0, 599.0, "ramp", 0.5))  # own blind 1028
    assert mostly_outside(Window(0.0, 10.0, "a", 0.5), Window(5.0, 20.0, "b", 0.5))  # half inside
    assert not mostly_outside(Window(0.0, 10.0, "a", 0.5), Window(4.0, 14.0, "b", 0.5))


def test_a_candidate_that_fits_the_fitted_data_worse_never_wins():
    """It nests its reference: a worse fit is a failed fit, whatever it does on held-out data."""
    from bio2haptic.diagnose.engine import _clear_win, _shortfall
    noise = np.random.default_rng(4).normal(0.0, 1.0, 2000)
    reference = dataclasses.replace(_held_out(noise + 3.0), rmse_fit=1.0)
    candidate = _held_out(noise)
    evidence, win = _clear_win(reference, dataclasses.replace(candidate, rmse_fit=0.99), (1.0, 0.0))
    assert win and evidence > 1000.0
    evidence, win = _clear_win(reference, dataclasses.replace(candidate, rmse_fit=1.01), (1.0, 0.0))
    assert not win and evidence > 1000.0  # the evidence is still reported
    assert _shortfall(reference, dataclasses.replace(candidate, rmse_fit=1.01), (1.0, 0.0))[1] == \
        "fits the fitted data worse than the model it extends"


def test_a_nominal_parameter_left_at_its_bound_is_warned():
    from bio2haptic.diagnose.quality import at_bounds as _at_bounds
    subject = subject_for("needle")
    values = {item.name: subject.initial(item.name) for item in subject.free_nominal}
    values["maxwell_stiffness_N_m2"] = 0.0  # a viscous branch switched off is not a bound
    assert _at_bounds(subject, dataclasses.replace(_held_out(np.zeros(3)), values=values)) == []
    values["friction_N_m"] = 1e3  # the top of its physical range
    (warning,) = _at_bounds(subject, dataclasses.replace(_held_out(np.zeros(3)), values=values))
    assert "friction_N_m at the upper end of its range" in warning


def test_needle_base_nests_the_forms_without_viscous_branches_and_with_a_fixed_rupture():
    """Every term of the base can switch itself off: K' and the cutting force reach 0, n reaches 0."""
    from bio2haptic.diagnose.fit import from_unit
    subject = subject_for("needle")
    free = {item.name: item for item in subject.free_nominal}
    for name in ("maxwell_stiffness_N_m2", "cutting_force_N", "friction_N_m"):
        assert from_unit(free[name], 0.0) == 0.0
    assert free["rupture_speed_exponent"].low == 0.0 and free["contact_linear_share"].low == 0.0
    values = {"rupture_force_N": 0.18, "puncture_depth_m": 4e-3, "contact_linear_share": 1.0,
              "maxwell_stiffness_N_m2": 0.0, "rupture_speed_exponent": 0.0, "friction_N_m": 7.0}
    tissue = subject.parameters_with(values)
    membrane = tissue.layers[0]
    assert membrane.stiffness_a1_N_m == pytest.approx(0.18 / 4e-3) and membrane.stiffness_a2_N_m2 == 0.0
    assert membrane.maxwell_stiffness_N_m2 == 0.0 and tissue.rupture_speed_exponent == 0.0
    assert [layer.friction_N_m for layer in tissue.layers[:2]] == pytest.approx([7.0, 7.0])  # pia and grey as in the set
    # the bounds span the brain set and a liver an order of magnitude stronger, and beyond
    assert free["friction_N_m"].low <= 0.15 / 10 and free["friction_N_m"].high >= 40.0 * 10
    assert free["rupture_force_N"].low <= 0.03 / 10 and free["rupture_force_N"].high >= 1.5 * 10


def test_a_backflow_candidate_reaches_its_truth_from_a_refit_that_absorbed_it(white_matter):
    """Opening 1000 Pa, conductance 1e-13 (the set has 2000 Pa, 2e-14), Q = 1e-10 m^3/s, noise 10 Pa.

    The nominal refit absorbs part of the leak (measured: κ 5.4e-17, E 3.0 kPa, M 16.5); one
    parameter at a time the candidate's scan settled on the smallest conductance, where the
    opening has no gradient, and stayed at the nominal RMSE (86 Pa). The joint grid over the
    leak's two parameters reaches the noise.
    """
    truth = dataclasses.replace(white_matter, backflow_opening_Pa=1000.0, backflow_conductance_m3_Pa_s=1e-13)
    t = np.arange(0.0, 1200.0, 2.0)
    schedule = FlowSchedule.constant(1e-10, 600.0, 600.0)
    clean = InfusionModel(truth, mechanisms=DEFAULT_MECHANISMS | {"backflow"}).solve(schedule, t).measured_pressure_Pa
    noisy = clean + np.random.default_rng(0).normal(0.0, 10.0, t.size)
    recording = check_recording(pd.DataFrame({"t_s": t, "Q_m3_s": schedule.flow_at(t), "p_Pa": noisy}))
    subject = InfusionSubject(white_matter)
    absorbed = {"permeability_m2": 5.36e-17, "youngs_modulus_Pa": 3030.0, "strain_coefficient_M": 16.5}
    fit = Problem(subject, recording, None).fit(DEFAULT_MECHANISMS | {"backflow"}, absorbed,
                                                subject.candidate_evaluations, hold=True)
    assert fit.rmse_fit < 15.0 and fit.rmse_holdout < 15.0  # noise 10 Pa plus the coarse grid
    assert fit.values["backflow_opening_Pa"] == pytest.approx(1000.0, rel=0.3)
    assert fit.values["backflow_conductance_m3_Pa_s"] == pytest.approx(1e-13, rel=0.5)


def test_a_term_the_refit_switched_off_has_moved_far():
    """A vanishing parameter at 0 (a needle's cutting force) is as far as a parameter can move, not a division by 0."""
    from bio2haptic.diagnose.engine import _moved_far
    subject = subject_for("needle")
    values = {item.name: subject.initial(item.name) for item in subject.free_nominal}
    assert not _moved_far(subject, values)
    assert _moved_far(subject, dict(values, cutting_force_N=0.0))


def test_a_decisive_win_is_ahead_of_every_other_physics():
    """Under the 10 % held-out gain but with far more evidence than any null gave: named only if no
    other physics explains the same held-out data nearly as well."""
    from bio2haptic.diagnose.engine import DECISIVE_NATS, _clear_win, _judged
    subject = subject_for("needle")
    noise = np.random.default_rng(5).normal(0.0, 1.0, 4000)
    misfit = 0.47 * np.sin(2 * np.pi * 4 * np.linspace(0.0, 1.0, noise.size))  # 5 % of the held-out RMSE
    reference = dataclasses.replace(_held_out(noise + misfit), rmse_fit=1.0)

    def fitted(mechanism, residual, rmse_fit=0.99):
        return dataclasses.replace(_held_out(residual), mechanisms=frozenset({mechanism}), rmse_fit=rmse_fit)

    drift = fitted("sensor_drift", noise)
    evidence, win = _clear_win(reference, drift, (1.0, 0.0))
    assert not win and evidence > DECISIVE_NATS  # no clear win, but decisive evidence
    for rival, named in ((fitted("tissue_relaxation", noise + 0.9 * misfit), True),  # explains a fifth
                         (fitted("tissue_relaxation", noise + 0.1 * misfit), False)):  # explains as much
        judged = {c.model.mechanisms: c for c in _judged(subject, reference, [drift, rival], (1.0, 0.0), None)}
        assert judged[frozenset({"sensor_drift"})].accepted is named
        assert judged[frozenset({"sensor_drift"})].reason == ("decisive evidence (67.4 nats or more, ahead of the rest)"
                                                              if named else "held-out RMSE not 10 % lower")
        assert judged[frozenset({"tissue_relaxation"})].accepted is False
    worse_fit = fitted("sensor_drift", noise, rmse_fit=1.01)  # nests the reference and fits it worse
    assert not _judged(subject, reference, [worse_fit], (1.0, 0.0), None)[0].accepted


def test_the_infusion_has_no_decisive_wins():
    """An independent infusion null (9003) gave line compliance 178 nats ahead of every other physics."""
    from bio2haptic.diagnose.engine import _judged
    noise = np.random.default_rng(6).normal(0.0, 1.0, 4000)
    misfit = 0.47 * np.sin(2 * np.pi * 4 * np.linspace(0.0, 1.0, noise.size))
    reference = dataclasses.replace(_held_out(noise + misfit), rmse_fit=1.0)
    compliance = dataclasses.replace(_held_out(noise), mechanisms=frozenset({"line_compliance"}), rmse_fit=0.99)
    (judged,) = _judged(subject_for("infusion"), reference, [compliance], (1.0, 0.0), None)
    assert not judged.accepted
    (judged,) = _judged(subject_for("needle"), reference, [dataclasses.replace(
        compliance, mechanisms=frozenset({"sensor_drift"}))], (1.0, 0.0), None)
    assert judged.accepted


def test_a_gain_its_values_keep_with_the_mechanism_off_is_not_the_mechanisms():
    """A candidate whose nominal values alone predict the held-out data as well wins nothing of its own."""
    from bio2haptic.diagnose.engine import DECISIVE_NATS, _clear_win, _judged
    subject = subject_for("needle")
    noise = np.random.default_rng(7).normal(0.0, 1.0, 4000)
    misfit = 1.5 * np.sin(2 * np.pi * 3 * np.linspace(0.0, 1.0, noise.size))
    reference = dataclasses.replace(_held_out(noise + misfit), rmse_fit=1.0)
    drift = dataclasses.replace(_held_out(noise), mechanisms=frozenset({"sensor_drift"}), rmse_fit=0.99)
    (alone,) = _judged(subject, reference, [drift], (1.0, 0.0), None)
    assert alone.accepted
    # a share of the misfit that the candidate's values keep with the mechanism off: nearly all of it,
    # none (0.9: a clear win over them), 0.3 (under 10 % of their RMSE but over 67.4 nats: decisive), and
    # values that predict worse than the reference (1.2: not a rival, the candidate wins over the reference)
    for share_left, accepted in ((0.05, False), (0.9, True), (0.3, True), (1.2, True)):
        without = dataclasses.replace(_held_out(noise + share_left * misfit), rmse_fit=1.0)
        (judged,) = _judged(subject, reference, [drift], (1.0, 0.0), None, lambda model, off=without: off)
        assert judged.accepted is accepted, share_left
        assert ("the gain is the nominal parameters'" in judged.reason) is not accepted
        assert judged.evidence_nats == alone.evidence_nats  # the ranking stays the gain over the reference
    third = dataclasses.replace(_held_out(noise + 0.3 * misfit), rmse_fit=1.0)
    evidence, win = _clear_win(third, drift, (1.0, 0.0))
    assert not win and evidence >= DECISIVE_NATS  # the 0.3 case is the decisive branch's
