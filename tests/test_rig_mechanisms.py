"""The test rig's mechanisms of the knob's twin: closed forms and invariants, and the calibrated set."""

import dataclasses
import math

import numpy as np
import pytest

from bio2haptic.actuator.parameters import ACTUATOR_SETS, load_actuator_mechanisms, load_actuator_parameters
from bio2haptic.actuator.plant import DEFAULT_MECHANISMS, ActuatorModel, load_actuator_model
from bio2haptic.tuning import simc_gains, step_test, StepModel
from kernel.validation import ParameterError

RIG = ("shaft_ripple", "drive_speed_ripple", "driver_dead_time", "duty_quantisation")


@pytest.fixture(scope="module")
def knob():
    return load_actuator_parameters().values


def duty_profile(n=1500):
    t = np.arange(n) * 1e-3
    return np.clip(0.5 + 0.4 * np.sin(2 * np.pi * 1.3 * t) + 0.05 * np.sign(np.sin(2 * np.pi * 7 * t)), 0.0, 1.0)


@pytest.mark.parametrize("mechanism, zero", [
    ("shaft_ripple", {"runout_torque_share": 0.0, "seal_ripple_Nmm": 0.0}),
    ("drive_speed_ripple", {"drive_speed_ripple_share": 0.0}),
    ("driver_dead_time", {"driver_dead_time_s": 0.0}),
])
def test_a_rig_mechanism_with_zero_amplitude_is_the_nominal_plant(knob, mechanism, zero):
    alpha = duty_profile()
    nominal = ActuatorModel(knob).simulate(alpha, 4.0, seed=3)
    switched = ActuatorModel(dataclasses.replace(knob, **zero), mechanisms=DEFAULT_MECHANISMS | {mechanism}).simulate(
        alpha, 4.0, seed=3)
    np.testing.assert_allclose(switched.T_Nmm, nominal.T_Nmm, rtol=0, atol=1e-12)
    np.testing.assert_allclose(switched.T_true_Nmm, nominal.T_true_Nmm, rtol=0, atol=1e-12)


def test_shaft_ripple_is_the_closed_form_locked_to_the_angle(knob):
    """Without fluid lag, T = T_y·(1 + m·cos θ) + T_seal + T_visc + a·sin θ with θ = ω·t (constant ω)."""
    mechanisms = (DEFAULT_MECHANISMS - {"fluid_lag", "thermal_drift"})
    omega, share, seal = 2.0 * math.pi * 2.0, 0.05, 1.5
    rippled = dataclasses.replace(knob, runout_torque_share=share, seal_ripple_Nmm=seal)
    alpha = np.full(1700, 0.6)
    plain = ActuatorModel(knob, mechanisms=mechanisms).simulate(alpha, omega, seed=None)
    run = ActuatorModel(rippled, mechanisms=mechanisms | {"shaft_ripple"}).simulate(alpha, omega, seed=None)
    # the angle used in period k is the one at its start, θ_k = ω·k·dt (wrapped)
    angle = omega * np.arange(alpha.size) * 1e-3
    fixed = knob.seal_torque_Nmm * math.tanh(omega / knob.speed_smoothing_rad_s) + (
        knob.viscous_torque_per_Pa_s_rad_s_Nmm * knob.fluid_viscosity_40C_Pa_s
        * math.exp(knob.viscosity_temperature_coefficient_1_K * (knob.ambient_temperature_C - 40.0)) * omega)
    field_torque = plain.T_true_Nmm - fixed
    expected = field_torque * (1.0 + share * np.cos(angle)) + fixed + seal * np.sin(angle)
    np.testing.assert_allclose(run.T_true_Nmm, expected, rtol=0, atol=1e-9)
    # the ripple repeats once per revolution: 2 Hz (500 periods) at 4π rad/s
    assert np.allclose(run.T_true_Nmm[700:1200], run.T_true_Nmm[1200:1700], atol=1e-6)


def test_drive_speed_ripple_modulates_only_the_speed_dependent_torque(knob):
    omega, share = 4.0 * math.pi, 0.1
    alpha = np.zeros(800)
    mechanisms = DEFAULT_MECHANISMS - {"thermal_drift"}
    plain = ActuatorModel(knob, mechanisms=mechanisms).simulate(alpha, omega, seed=None)
    run = ActuatorModel(dataclasses.replace(knob, drive_speed_ripple_share=share),
                        mechanisms=mechanisms | {"drive_speed_ripple"}).simulate(alpha, omega, seed=None)
    viscous = plain.T_true_Nmm[-1] - knob.seal_torque_Nmm * math.tanh(omega / knob.speed_smoothing_rad_s)
    swing = run.T_true_Nmm[300:] - plain.T_true_Nmm[300:]
    # viscous torque ∝ ω, so the ripple's amplitude is share·T_visc (the yield part is saturated in ω)
    assert np.max(np.abs(swing)) == pytest.approx(share * viscous, rel=0.02)


def test_dead_time_lowers_the_effective_duty_by_dead_time_times_carrier(knob):
    dead = 2e-6  # 2 µs of a 100 µs period: 2 % of duty
    levels = [0.1, 0.4, 0.8]
    shifted = ActuatorModel(dataclasses.replace(knob, driver_dead_time_s=dead),
                            mechanisms=DEFAULT_MECHANISMS - {"thermal_drift"} | {"driver_dead_time"})
    plain = ActuatorModel(knob, mechanisms=DEFAULT_MECHANISMS - {"thermal_drift"})
    for level in levels:
        a = shifted.simulate(np.full(600, level), seed=None).current_A[-1]
        b = plain.simulate(np.full(600, level - dead * 10_000.0), seed=None).current_A[-1]
        assert a == pytest.approx(b, rel=0, abs=1e-12)
    # full duty does not switch, so it loses nothing
    full = shifted.simulate(np.full(600, 1.0), seed=None).current_A[-1]
    assert full == pytest.approx(plain.simulate(np.full(600, 1.0), seed=None).current_A[-1], abs=1e-12)


def test_duty_quantisation_steps_the_steady_current_by_the_resolution(knob):
    resolution = 0.01
    quantised = ActuatorModel(dataclasses.replace(knob, duty_resolution=resolution),
                              mechanisms=DEFAULT_MECHANISMS - {"thermal_drift", "hysteresis"} | {"duty_quantisation"})
    levels = np.array([0.3012, 0.3049, 0.3051, 0.3138])
    currents = [quantised.simulate(np.full(400, level), seed=None).current_A[-1] for level in levels]
    volts_per_amp = knob.coil_resistance_20C_ohm * (1 + knob.copper_temperature_coefficient_1_K * (
        knob.ambient_temperature_C - 20.0))
    duty = np.array(currents) * volts_per_amp / knob.supply_voltage_V
    np.testing.assert_allclose(duty, [0.30, 0.30, 0.31, 0.31], atol=1e-9)


def test_sensor_first_order_lag_reaches_63_percent_at_its_time_constant(knob):
    """The DYN-200 output filter of sensor_dynamics: a first-order lag of bandwidth f_c, τ = 1/(2π f_c)."""
    bandwidth = 10.0
    slow = dataclasses.replace(knob, sensor_bandwidth_Hz=bandwidth, sensor_noise_Nmm=0.0, sensor_resolution_Nmm=1e-6)
    mechanisms = {"sensor_dynamics"}  # no coil dynamics beyond L/R; torque settles within a few ms
    model = ActuatorModel(slow, mechanisms=frozenset(mechanisms) | {"magnetic_saturation"})
    run = model.simulate(np.concatenate([np.zeros(200), np.full(600, 0.5)]), seed=None)
    start, final = run.T_Nmm[199], run.T_true_Nmm[-1]
    tau_samples = int(round(1.0 / (2 * math.pi * bandwidth) / 1e-3))
    reached = (run.T_Nmm[199 + tau_samples] - start) / (final - start)
    # the torque itself rises with L/R = 6.7 ms, which delays the sensor by about that much
    lag_only = 1.0 - math.exp(-1.0)
    assert 0.5 * lag_only < reached < lag_only + 0.01


def test_flux_inductance_is_the_gap_flux_linkage_and_leaves_the_static_torque_alone(knob):
    """L(i) = L_0 + N²·A·(B_s/Θ_s)·sech²(N·i/Θ_s); the small-current step rises with τ = L(0)/R."""
    from bio2haptic.actuator.plant import coil_inductance_H
    from kernel.ops import PythonMath

    area = math.pi * (knob.disk_outer_radius_m ** 2 - knob.disk_inner_radius_m ** 2)
    unsaturated = knob.coil_inductance_H + knob.coil_turns ** 2 * area * knob.gap_field_saturation_T \
        / knob.saturation_ampere_turns
    on = frozenset({"flux_inductance", "magnetic_saturation"})
    assert coil_inductance_H(0.0, knob, on, PythonMath) == pytest.approx(unsaturated, rel=1e-12)
    assert coil_inductance_H(0.0, knob, frozenset(), PythonMath) == knob.coil_inductance_H
    assert coil_inductance_H(0.8, knob, on, PythonMath) < 0.2 * unsaturated  # saturated: sech²(1.9) = 0.09
    linear = frozenset({"flux_inductance"})  # a linear field gives a constant inductance
    assert coil_inductance_H(0.8, knob, linear, PythonMath) == pytest.approx(unsaturated, rel=1e-12)
    # a small duty keeps N·i/Θ_s below 0.05: the current is first order with τ = L(0)/R at 1e-3 accuracy
    model = ActuatorModel(knob, mechanisms=on)
    run = model.simulate(np.full(1500, 0.01), seed=None)
    resistance = knob.coil_resistance_20C_ohm * (1 + knob.copper_temperature_coefficient_1_K
                                                 * (knob.ambient_temperature_C - 20.0))
    tau_samples = int(round(unsaturated / resistance / 1e-3))
    assert run.current_A[tau_samples - 1] / run.current_A[-1] == pytest.approx(1 - math.exp(-1), abs=0.01)
    # static torque: the same backbone with and without it (only the current's dynamics change)
    levels = np.repeat([0.2, 0.6, 1.0], 1500)
    plain = ActuatorModel(knob, mechanisms=frozenset({"magnetic_saturation"})).simulate(levels, seed=None)
    slow = model.simulate(levels, seed=None)
    ends = [1499, 2999, 4499]
    assert slow.T_true_Nmm[ends] == pytest.approx(plain.T_true_Nmm[ends], rel=1e-3)
    # the gap flux linkage makes the coil several times slower than L_0/R alone
    assert np.argmax(slow.current_A[:1500] > 0.63 * slow.current_A[1499]) > \
        np.argmax(plain.current_A[:1500] > 0.63 * plain.current_A[1499]) * 5


def test_calibrated_set_is_loadable_by_name_and_the_original_stays(knob):
    calibrated = load_actuator_model("mrf_knob_calibrated")
    assert {"shaft_ripple", "sensor_delay", "drive_speed_ripple"} <= calibrated.mechanisms
    assert load_actuator_mechanisms("mrf_knob") is None
    assert load_actuator_model("mrf_knob").mechanisms == DEFAULT_MECHANISMS
    assert load_actuator_model("mrf_knob").parameters == knob
    # T_min = 8.25 N mm at zero duty also at the rig's 2 Hz, averaged over one revolution (500 periods), but for
    # the seal ripple a·sin θ: with the drive's speed ω0(1 + s·sin θ) the shaft dwells where sin θ < 0, and the time
    # average of sin θ is −(1 − √(1 − s²))/s
    p = calibrated.parameters
    run = calibrated.simulate(np.zeros(1000), p.drive_speed_rad_s, seed=None)
    s = p.drive_speed_ripple_share
    dwell = -p.seal_ripple_Nmm * (1.0 - math.sqrt(1.0 - s * s)) / s
    assert np.mean(run.T_true_Nmm[-500:]) == pytest.approx(8.25 + dwell, abs=0.05)


def test_a_bad_mechanisms_table_is_refused(tmp_path):
    text = ACTUATOR_SETS.resolve("mrf_knob").read_text()
    bad = tmp_path / "bad.toml"
    bad.write_text(text + '\n[mechanisms]\nswitched = ["shaft_ripple"]\n')
    with pytest.raises(ParameterError, match="mechanisms"):
        load_actuator_mechanisms(bad)
    unknown = tmp_path / "unknown.toml"
    unknown.write_text(text + '\n[mechanisms]\non = ["no_such_thing"]\n')
    with pytest.raises(ParameterError):
        load_actuator_model(unknown)


def test_simc_rules_and_step_test(knob):
    gains = simc_gains("pid", StepModel(400.0, 0.02, 0.005))
    assert gains.proportional_per_Nmm == pytest.approx(0.02 / (400.0 * 0.01))
    assert gains.integral_time_s == pytest.approx(0.02)  # min(τ, 4(τc + θ)) = τ
    assert gains.derivative_time_s == pytest.approx(0.005 / 3)
    assert simc_gains("ffpi", StepModel(400.0, 0.1, 0.005)).integral_time_s == pytest.approx(0.04)
    # the step test recovers a sensor delay added to the plant (whole periods)
    plain = step_test(ActuatorModel(knob))
    delayed = step_test(ActuatorModel(dataclasses.replace(knob, sensor_delay_s=0.01),
                                      mechanisms=DEFAULT_MECHANISMS | {"sensor_delay"}))
    assert delayed.dead_time_s - plain.dead_time_s == pytest.approx(0.01, abs=1.5e-3)
