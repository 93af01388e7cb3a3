"""The actuator model against the seed paper's open-loop numbers, and its two engines."""

import dataclasses

import numpy as np
import pytest

from bio2haptic.actuator.parameters import load_actuator_parameters
from bio2haptic.actuator.plant import ActuatorModel
from bio2haptic.identify import branches
from kernel.validation import ParameterError


@pytest.fixture(scope="module")
def knob():
    return load_actuator_parameters().values


def static_torque(model, levels, hold=300):
    run = model.simulate(np.repeat(levels, hold), seed=None)
    return run.T_true_Nmm.reshape(len(levels), hold)[:, -1], run.current_A.reshape(len(levels), hold)[:, -1]


def sweep_gap(model, frequency_Hz, alpha_level=0.5):
    t = np.arange(0.0, 3.0 / frequency_Hz, model.dt_s)
    alpha = 0.5 - 0.5 * np.cos(2 * np.pi * frequency_Hz * t)
    run = model.simulate(alpha, seed=None)
    sweep = branches(t, alpha, run.T_Nmm)
    index = np.argmin(np.abs(sweep.alpha - alpha_level))
    return sweep.falling_Nmm[index] - sweep.rising_Nmm[index]


def test_torque_at_zero_and_full_duty_and_peak_gain(knob):
    levels = np.linspace(0.0, 1.0, 41)
    torque, current = static_torque(ActuatorModel(knob), levels)
    assert torque[0] == pytest.approx(8.25, abs=0.1)  # seed paper: T_min = 8.25 N mm
    assert torque[-1] == pytest.approx(302.1, abs=3.0)  # about 300 N mm; T_min + 923.10/pi
    gain = np.diff(torque) / np.diff(current)
    assert 500.0 < gain.max() < 650.0  # "up to 600 N mm/A"
    assert np.all(np.diff(torque) > 0)


def test_residual_hysteresis_at_10_kHz_grows_with_input_rate(knob):
    model = ActuatorModel(knob, pwm_frequency_Hz=10_000)
    gaps = [sweep_gap(model, frequency) for frequency in (0.1, 0.5, 1.0)]
    assert 2.0 < gaps[0] < gaps[1] < gaps[2], gaps
    no_hysteresis = ActuatorModel(knob, mechanisms=set(model.mechanisms) - {"hysteresis"})
    assert sweep_gap(no_hysteresis, 0.1) < 0.5 * gaps[0]  # the slow loop is mostly magnetic hysteresis


def test_loop_is_distorted_after_the_turning_points(knob):
    def slope_ratio(model):
        t = np.arange(0.0, 30.0, 1e-3)
        alpha = 0.5 - 0.5 * np.cos(2 * np.pi * 0.1 * t)
        sweep = branches(t, alpha, model.simulate(alpha, seed=None).T_Nmm)
        top = (sweep.alpha > 0.9)[1:]
        return np.nanmean(np.diff(sweep.falling_Nmm)[top]) / np.nanmean(np.diff(sweep.rising_Nmm)[top])

    with_hysteresis = slope_ratio(ActuatorModel(knob))
    without = slope_ratio(ActuatorModel(knob, mechanisms=set(ActuatorModel(knob).mechanisms) - {"hysteresis"}))
    assert with_hysteresis < 0.8 < 0.9 < without  # plays release one by one after the reversal


def test_warm_coil_gives_less_torque(knob):
    cold = ActuatorModel(knob)
    state = cold.initial_state()
    state[cold_index("coil_C")] = knob.ambient_temperature_C + 30.0
    state[cold_index("housing_C")] = knob.ambient_temperature_C + 30.0
    warm = cold.simulate(np.full(300, 0.7), seed=None, state=state).T_true_Nmm[-1]
    reference = cold.simulate(np.full(300, 0.7), seed=None).T_true_Nmm[-1]
    assert 0.85 * reference < warm < 0.97 * reference  # copper +0.393 %/K: current falls by about 10 %


def cold_index(name):
    from bio2haptic.actuator.plant import STATE
    return STATE.index(name)


def test_compiled_and_plain_paths_agree(knob):
    for frequency in (10_000, 1_000, 16):
        model = ActuatorModel(knob, pwm_frequency_Hz=frequency)
        alpha = 0.5 - 0.5 * np.cos(2 * np.pi * np.arange(0.0, 0.5, 1e-3))
        fast, plain = model.simulate(alpha, seed=3), model.simulate(alpha, seed=3, engine="python")
        np.testing.assert_allclose(fast.T_Nmm, plain.T_Nmm, rtol=0, atol=1e-9)


def test_switching_simulation_converges_to_the_averaged_drive(knob):
    alpha = np.repeat([0.2, 0.6, 0.9], 300)
    averaged = ActuatorModel(knob, pwm_frequency_Hz=10_000).simulate(alpha, seed=None).T_true_Nmm
    switched = ActuatorModel(knob, pwm_frequency_Hz=4_000).simulate(alpha, seed=None).T_true_Nmm
    slow = ActuatorModel(knob, pwm_frequency_Hz=100).simulate(alpha, seed=None).T_true_Nmm
    settled = np.arange(alpha.size) % 300 > 250
    assert np.max(np.abs(switched - averaged)[settled]) < 2.0
    assert np.max(np.abs(slow - averaged)[settled]) > 2.0 * np.max(np.abs(switched - averaged)[settled])


@pytest.mark.parametrize("alpha", [[-0.1], [1.2], [float("nan")]])
def test_duty_outside_its_range_is_refused(knob, alpha):
    with pytest.raises(ParameterError, match=r"duty alpha \[-\] must lie in \[0, 1\]"):
        ActuatorModel(knob).simulate(alpha)


def test_bad_actuator_parameters_are_named(knob):
    with pytest.raises(ParameterError, match="coil resistance"):
        dataclasses.replace(knob, coil_resistance_20C_ohm=-1.0)
    with pytest.raises(ParameterError, match="PWM carrier frequency"):
        ActuatorModel(knob, pwm_frequency_Hz=0.0)
    with pytest.raises(ParameterError, match="unknown actuator mechanism"):
        ActuatorModel(knob, mechanisms={"backlash"})


def test_sensor_delay_shifts_the_reading_by_whole_periods(knob):
    base = ActuatorModel(knob)
    delayed = ActuatorModel(knob, mechanisms=base.mechanisms | {"sensor_delay"})
    assert delayed.delay_samples == 2 and "sensor_delay" not in base.mechanisms
    alpha = 0.5 - 0.5 * np.cos(2 * np.pi * np.arange(0.0, 0.5, 1e-3))
    plain, late = base.simulate(alpha, seed=None), delayed.simulate(alpha, seed=None)
    np.testing.assert_array_equal(late.T_Nmm[2:], plain.T_Nmm[:-2])
    np.testing.assert_array_equal(late.T_true_Nmm, plain.T_true_Nmm)  # only the reading is late
    np.testing.assert_allclose(delayed.simulate(alpha, seed=1, engine="python").T_Nmm,
                               delayed.simulate(alpha, seed=1).T_Nmm, atol=1e-9)


def test_rate_dependent_hysteresis_widens_fast_loops_more_than_slow_ones(knob):
    base = ActuatorModel(knob)
    rated = ActuatorModel(knob, mechanisms=base.mechanisms | {"rate_dependent_hysteresis"})
    assert "rate_dependent_hysteresis" not in base.mechanisms
    extra = [sweep_gap(rated, f) - sweep_gap(base, f) for f in (0.1, 1.0)]
    assert 0.0 <= extra[0] < extra[1], extra  # the widening grows with the rate of the current
    assert extra[1] > 2.0  # N mm: visible at 1 Hz
    # with the rate time at zero the rate form is the plain play model
    still = ActuatorModel(dataclasses.replace(knob, hysteresis_rate_time_s=0.0), mechanisms=rated.mechanisms)
    np.testing.assert_allclose(still.simulate(np.full(50, 0.4), seed=None).T_Nmm,
                               base.simulate(np.full(50, 0.4), seed=None).T_Nmm)
