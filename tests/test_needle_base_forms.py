"""The needle base nests the Okamura-type forms: a Kelvin-Voigt contact, an abrupt Karnopp reversal, an immediate tip."""

import dataclasses

import numpy as np
import pandas as pd
import pytest

from bio2haptic.diagnose.fit import Problem
from bio2haptic.diagnose.needle_events import TRANSITION_GRID_M, contact_fit, moving_mean, viscous_identifiable
from bio2haptic.diagnose.recording import check_recording
from bio2haptic.diagnose.subjects import subject_for
from tissue_models.needle import NeedleModel, NeedleMotion, load_needle_parameters

MOTION = NeedleMotion.standard(depth_m=12e-3, speed_m_s=2e-3, hold_s=1.0, dt_s=2e-3)
KV_TIME_S, KV_DAMPING_N_S_M2 = 1e-4, 800.0  # the Maxwell branch far below a sample: c = K'·τ


def okamura_limits(tissue):
    """The set with an abrupt reversal, an immediate tip and a Kelvin-Voigt contact on its membrane."""
    pia = dataclasses.replace(tissue.layers[0], maxwell_time_s=KV_TIME_S,
                              maxwell_stiffness_N_m2=KV_DAMPING_N_S_M2 / KV_TIME_S)
    return dataclasses.replace(tissue, layers=(pia, *tissue.layers[1:]), presliding_distance_m=1e-8,
                               tip_engagement_distance_m=1e-8)


def test_the_limits_run_alike_on_every_engine_and_are_the_okamura_forms():
    tissue = okamura_limits(load_needle_parameters("needle_brain").values)
    model = NeedleModel(tissue, mechanisms=frozenset({"contact_viscoelasticity", "rate_dependent_rupture"}))
    python, compiled = model.simulate(MOTION, engine="python"), model.simulate(MOTION, engine="compiled")
    assert np.max(np.abs(python.force_N - compiled.force_N)) <= 1e-12
    assert (python.phase == compiled.phase).all()
    # Kelvin-Voigt contact: a1·δ + a2·δ² + c·δ·δ̇ with δ̇ the depth step over the sample
    pia = tissue.layers[0]
    contact = python.phase == "contact"
    deflection = MOTION.z_m[contact]
    expected = (pia.stiffness_a1_N_m * deflection + pia.stiffness_a2_N_m2 * deflection**2
                + KV_DAMPING_N_S_M2 * deflection * python.velocity_m_s[contact])
    assert contact.sum() > 100
    assert np.max(np.abs(python.contact_N[contact] - expected)) <= 1e-6 * np.max(expected)
    # Karnopp reversal and Okamura's tip: at the first retracting sample the friction has changed sign
    # (the shaft's force, no transition) and the tip force is gone (e^(-10) of it after the 0.1 µm first step)
    first = int(np.argmax(python.velocity_m_s < -tissue.stick_speed_m_s))
    before, after = python.friction_N[first - 1], python.friction_N[first]
    assert before > 0.0 and after < 0.0 and abs(after + before) <= 0.02 * before
    assert python.tip_N[first - 1] > 0.01 and python.tip_N[first] <= 1e-4 * python.tip_N[first - 1]
    # Okamura's tip after a rupture: the cutting force at the rupture's own sample, not a sample
    # of friction alone (which left a one-sample dip of the whole cutting force in a refit's residual)
    ruptured = int(np.flatnonzero(python.phase == "puncture")[0])
    cutting = [layer.cutting_force_N for layer in tissue.layers if layer.top_m <= MOTION.z_m[ruptured]][-1]
    assert python.contact_N[ruptured] == 0.0 and cutting > 0.0
    assert python.tip_N[ruptured] >= (1.0 - 1e-6) * cutting
    assert python.tip_N[ruptured] == compiled.tip_N[ruptured]


def test_contact_fit_recovers_a_kelvin_voigt_contact_and_its_onset():
    rng = np.random.default_rng(3)
    t = np.arange(0.0, 3.0, 0.01)
    z = -1e-3 + 0.5 * 0.02 * np.minimum(t, 0.1) ** 2 + 2e-3 * np.clip(t - 0.1, 0.0, None)  # 20 mm/s² to 2 mm/s
    v = np.gradient(z, t)
    onset, a1, a2, c = 0.7e-3, 20.0, 8e3, 2e3
    deflection = np.clip(z - onset, 0.0, None)
    force = a1 * deflection + a2 * deflection**2 + c * deflection * v + rng.normal(0.0, 1e-3, t.size)
    found = contact_fit(z, v, force, z_puncture_m=float(z[-1]))
    assert abs(found[0] - onset) <= 0.1e-3
    law = lambda d, coefficients: coefficients[0] * d + coefficients[1] * d**2 + coefficients[2] * d * 2e-3
    assert abs(law(4e-3, found[1:]) - law(4e-3, (a1, a2, c))) <= 0.02 * law(4e-3, (a1, a2, c))


def recording_of(tissue, noise_N=1e-3, seed=5):
    motion = NeedleMotion.standard(depth_m=12e-3, speed_m_s=2e-3, hold_s=2.0, dt_s=1e-2)
    force = NeedleModel(tissue, mechanisms=frozenset({"contact_viscoelasticity", "rate_dependent_rupture"})) \
        .simulate(motion).force_N
    measured = force + np.random.default_rng(seed).normal(0.0, noise_N, force.size)
    return check_recording(pd.DataFrame({"t_s": motion.t_s, "z_m": motion.z_m, "F_N": measured}), "needle")


def refit(recording):
    subject = subject_for("needle")
    return Problem(subject, recording, None).fit(subject.base, {})


def test_the_refit_reaches_the_abrupt_limits_and_keeps_the_set_s_transitions_where_they_hold():
    brain = load_needle_parameters("needle_brain").values
    abrupt = refit(recording_of(dataclasses.replace(brain, presliding_distance_m=1e-8,
                                                    tip_engagement_distance_m=1e-8)))
    assert abrupt.values["presliding_distance_m"] <= 1e-5  # the Karnopp end of the grid
    assert abrupt.values["tip_engagement_distance_m"] <= 1e-5
    assert abrupt.rmse_fit <= 1.5e-3  # the noise is 1 mN
    # A recording of the set itself: the grid does not win on the noise alone (12 nats)
    own = refit(recording_of(brain))
    assert own.values["presliding_distance_m"] == brain.presliding_distance_m
    assert own.values["tip_engagement_distance_m"] == brain.tip_engagement_distance_m
    assert min(TRANSITION_GRID_M) <= 1e-8


def _contact_at(speeds_m_s, onset_m=0.5e-3, law=(20.0, 8e3, 2e3), seed=4):
    """A Kelvin-Voigt contact f = a1·δ + a2·δ² + c·δ·v pressed at each speed in turn (1 s each), 100 Hz."""
    t = np.arange(0.0, len(speeds_m_s), 0.01)
    v = np.asarray(speeds_m_s)[np.minimum(t.astype(int), len(speeds_m_s) - 1)]
    z = np.concatenate([[0.0], np.cumsum(v[:-1] * 0.01)])
    deflection = np.clip(z - onset_m, 0.0, None)
    a1, a2, c = law
    force = a1 * deflection + a2 * deflection**2 + c * deflection * v
    return z, v, force + np.random.default_rng(seed).normal(0.0, 1e-4, t.size)


def test_a_viscous_contact_term_is_told_from_the_spring_only_where_the_speed_varies():
    z, v, _ = _contact_at([2e-3, 2e-3, 2e-3])
    assert not viscous_identifiable(z - z[0], v)
    z, v, _ = _contact_at([1e-3, 3e-3, 2e-3])
    assert viscous_identifiable(z - z[0], v)


def test_contact_fit_at_one_speed_leaves_a_spring_a_spring_and_finds_a_viscous_term_at_several():
    """At one speed v0 a viscous term c·δ·v0 is a spring c·v0·δ. A linear spring pressed at 2 mm/s
    (independent needle 7128's symptom): the fit without the check drew it as c = 2.5e4 N s/m² and
    a1 = 0 on this noise, and the held-out run at another speed then ruptured millimetres early."""
    t = np.arange(0.0, 4.0, 0.01)
    z = -2e-3 + 0.5 * 0.02 * np.minimum(t, 0.1) ** 2 + 2e-3 * np.clip(t - 0.1, 0.0, None)  # 20 mm/s² to 2 mm/s
    v = np.gradient(z, t)
    force = 50.0 * np.clip(z - 1e-3, 0.0, None) + np.random.default_rng(6).normal(0.0, 1e-3, t.size)
    onset, a1, a2, c = contact_fit(z, v, force, z_puncture_m=float(z[-1]))
    assert c == 0.0 and a1 == pytest.approx(50.0, rel=0.02) and onset == pytest.approx(1e-3, abs=0.1e-3)
    law = (20.0, 8e3, 2e3)
    z, v, force = _contact_at([1e-3, 3e-3, 2e-3], law=law)
    onset, a1, a2, c = contact_fit(z, v, force, z_puncture_m=float(z[-1]))
    assert c == pytest.approx(law[2], rel=0.1) and a1 == pytest.approx(law[0], rel=0.25)


def test_a_position_noise_of_a_micrometre_does_not_make_one_speed_look_like_several():
    """Differentiated, 1 µm of position noise at 100 Hz is ±0.14 mm/s of speed noise: raw, it makes δ·δ̇ look
    independent of the spring; smoothed over 5 % of the samples, the contact is seen pressed at one speed."""
    t = np.arange(0.0, 4.0, 0.01)
    z = 2e-3 * t + np.random.default_rng(8).normal(0.0, 1e-6, t.size)
    v = np.gradient(z, t)
    assert viscous_identifiable(z - z[0], v)  # the raw speed's noise alone
    assert not viscous_identifiable(z - z[0], moving_mean(v, int(0.05 * t.size)))
    force = 50.0 * np.clip(z - 1e-3, 0.0, None) + np.random.default_rng(9).normal(0.0, 1e-3, t.size)
    assert contact_fit(z, v, force, z_puncture_m=float(z[-1]))[3] == 0.0


def test_moving_mean_is_the_mean_over_its_window_cut_at_the_ends():
    x = np.random.default_rng(10).normal(size=50)
    for width in (1, 4, 7, 50):
        expected = [x[max(i - width // 2, 0):min(i - width // 2 + width, x.size)].mean() for i in range(x.size)]
        assert np.allclose(moving_mean(x, width), expected)
