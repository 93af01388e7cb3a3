"""The driveline's torsional mode (driveline_mode): unit static gain, the mode's frequency and damping."""

import dataclasses
import math

import numpy as np
import pytest

from bio2haptic.actuator.parameters import load_actuator_parameters
from bio2haptic.actuator.plant import DEFAULT_MECHANISMS, ActuatorModel
from kernel.validation import ParameterError

# no sensor filter, so the reading is the sensor shaft's twist torque itself
BARE = (DEFAULT_MECHANISMS - {"sensor_dynamics"})


@pytest.fixture(scope="module")
def knob():
    values = load_actuator_parameters().values
    return dataclasses.replace(values, sensor_noise_Nmm=0.0, sensor_resolution_Nmm=1e-6, driveline_mode_Hz=30.0,
                               driveline_damping_ratio=0.05)


def step_duty(n=1500):
    return np.concatenate([np.full(500, 0.2), np.full(n - 500, 0.6)])


def test_the_mode_passes_a_steady_torque_unchanged(knob):
    alpha = step_duty()
    plain = ActuatorModel(knob, mechanisms=BARE).simulate(alpha, 1.0, seed=None)
    moded = ActuatorModel(knob, mechanisms=BARE | {"driveline_mode"}).simulate(alpha, 1.0, seed=None)
    np.testing.assert_allclose(moded.T_true_Nmm, plain.T_true_Nmm, rtol=0, atol=1e-9)  # the brake is untouched
    assert abs(moded.T_Nmm[-1] - plain.T_Nmm[-1]) < 0.01 * plain.T_Nmm[-1]
    assert np.max(np.abs(moded.T_Nmm - plain.T_Nmm)) > 1.0  # but the reading rings after the step


def test_the_reading_rings_at_the_mode_frequency_with_its_damping(knob):
    alpha = step_duty(3000)
    run = ActuatorModel(knob, mechanisms=BARE | {"driveline_mode"}).simulate(alpha, 1.0, seed=None)
    ringing = run.T_Nmm[500:] - run.T_true_Nmm[500:]  # the twist's deviation from the brake torque
    tail = ringing[200:]  # after the coil's fast part of the step
    spectrum = np.abs(np.fft.rfft(tail - tail.mean(), n=8 * tail.size))
    peak_Hz = np.fft.rfftfreq(8 * tail.size, 1e-3)[np.argmax(spectrum)]
    assert peak_Hz == pytest.approx(knob.driveline_mode_Hz, rel=0.05)
    # envelope decay over 10 periods of the free ringing: e^(-zeta*omega_n*t)
    period = int(round(1000 / knob.driveline_mode_Hz))
    first = np.max(np.abs(tail[:period]))
    later = np.max(np.abs(tail[10 * period: 11 * period]))
    zeta = -math.log(later / first) / (2 * math.pi * 10)
    assert zeta == pytest.approx(knob.driveline_damping_ratio, rel=0.35)


def test_python_and_casadi_agree_with_the_mode_on(knob):
    model = ActuatorModel(knob, mechanisms=DEFAULT_MECHANISMS | {"driveline_mode", "sensor_delay"})
    alpha = step_duty(800)
    a = model.simulate(alpha, 4.0, seed=2, engine="python")
    b = model.simulate(alpha, 4.0, seed=2, engine="casadi")
    np.testing.assert_allclose(a.T_Nmm, b.T_Nmm, rtol=0, atol=1e-9)


@pytest.mark.parametrize("field, value", [("driveline_mode_Hz", 0.5), ("driveline_damping_ratio", 0.0),
                                          ("driveline_damping_ratio", 1.5)])
def test_an_out_of_range_mode_value_is_refused_by_name(knob, field, value):
    with pytest.raises(ParameterError, match=field.split("_")[0]):
        dataclasses.replace(knob, **{field: value})


def test_the_mode_costs_the_high_gain_pid_its_plateau_and_leaves_the_hhc_alone():
    # the finding of benchmarks/plateau_hypotheses.py: on a quiet twin, a lightly damped driveline mode
    # raises the PID's plateau error (its loop gain at the mode is the highest) and hardly the HHC's
    from bio2haptic import table3
    from bio2haptic.actuator.parameters import load_baseline_setup
    from bio2haptic.actuator.plant import load_actuator_model
    from bio2haptic.control.hhc import load_hhc_parameters

    twin = load_actuator_model("mrf_knob_calibrated")  # its identified mode and baseline setup
    quiet = dataclasses.replace(twin, mechanisms=twin.mechanisms - {"driveline_mode"}, parameters=dataclasses.replace(
        twin.parameters, sensor_noise_Nmm=0.8, transducer_noise_Nmm=0.5, seal_ripple_Nmm=1.0,
        runout_torque_share=0.005))
    moded = dataclasses.replace(quiet, mechanisms=quiet.mechanisms | {"driveline_mode"})
    hhc = load_hhc_parameters().values
    setup = load_baseline_setup("mrf_knob_calibrated")
    options = dict(seed=7, controllers=("pid", "hhc"), only_squares=True, slew_anti_windup=setup["slew_anti_windup"],
                   closed_loop_factors=setup["closed_loop_factors"])
    steady = "square steady-state RMSE [N mm]"
    before = table3.evaluate(quiet, hhc, **options).cells
    after = table3.evaluate(moded, hhc, **options).cells
    assert after[(steady, "pid")] > 2.5 * before[(steady, "pid")]
    assert after[(steady, "hhc")] == pytest.approx(before[(steady, "hhc")], rel=0.2)
