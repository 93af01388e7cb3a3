"""The linear MR damper model: Bingham nominal and its mechanisms against closed forms."""

import dataclasses

import numpy as np
import pytest

from bio2haptic.actuator.damper import damper_force, kinematics, load_damper_parameters
from kernel.validation import ParameterError


@pytest.fixture(scope="module")
def parameters():
    return load_damper_parameters().values


def test_bingham_force_at_constant_speed(parameters):
    t = np.linspace(0.0, 1.0, 101)
    v = np.full_like(t, 0.04)
    force = damper_force(parameters, (), t, np.full_like(t, 0.5), v * t, v)
    p = parameters
    expected = p.viscous_N_s_m * 0.04 + (p.yield_force_N + p.yield_force_per_command_N * 0.5) * np.tanh(0.04 / p.smoothing_speed_m_s)
    np.testing.assert_allclose(force, expected)


def test_dahl_hysteresis_builds_up_over_the_preyield_displacement(parameters):
    p = dataclasses.replace(parameters, viscous_N_s_m=0.0, yield_force_N=0.0)
    x = np.concatenate([np.linspace(0.0, 0.01, 501), np.linspace(0.01, 0.0, 501)[1:]])
    t = np.arange(x.size) * 1e-3
    v = np.gradient(x, t)
    force = damper_force(p, ("hysteresis",), t, np.ones_like(t), x, v)
    yield_force = p.yield_force_per_command_N
    after = 500 + 50  # 50 samples (1 mm) after the reversal at 10 mm
    z_reversal = force[500] / yield_force
    expected = -1.0 + (z_reversal + 1.0) * np.exp(-abs(x[after] - x[500]) / p.preyield_displacement_m)
    assert force[after] / yield_force == pytest.approx(expected, rel=1e-9)
    assert force[499] > 0.99 * yield_force and force[-1] < -0.99 * yield_force


def test_saturation_lag_and_delay(parameters):
    t = np.arange(0.0, 0.5, 1e-3)
    v = np.full_like(t, 0.05)
    command = (t > 0.1).astype(float) * 10.0  # far beyond saturation
    saturated = damper_force(parameters, ("magnetic_saturation",), t, command, v * t, v)
    p = parameters
    assert saturated.max() < p.viscous_N_s_m * 0.05 + p.yield_force_N + p.saturation_force_N + 1e-6
    lagged = damper_force(parameters, ("field_lag",), t, command, v * t, v)
    plain = damper_force(parameters, (), t, command, v * t, v)
    step = plain[-1] - plain[0]
    one_tau = int(round((0.1 + p.field_time_s) / 1e-3))
    assert (lagged[one_tau] - plain[0]) / step == pytest.approx(1 - np.exp(-1), abs=0.05)
    delayed = damper_force(dataclasses.replace(p, sensor_delay_s=0.01), ("sensor_delay",), t, command, v * t, v)
    np.testing.assert_allclose(delayed[20:], plain[10:-10])


def test_kinematics_derive_what_is_missing():
    import pandas as pd

    t = np.linspace(0.0, 1.0, 1001)
    x, v = kinematics(pd.DataFrame({"t_s": t, "v_m_s": np.cos(t)}))
    np.testing.assert_allclose(x, np.sin(t), atol=1e-6)
    _, v = kinematics(pd.DataFrame({"t_s": t, "x_m": np.sin(t)}))
    np.testing.assert_allclose(v[1:-1], np.cos(t)[1:-1], atol=1e-5)


def test_unknown_mechanism_is_named(parameters):
    with pytest.raises(ParameterError, match="damper"):
        damper_force(parameters, ("cogging",), [0.0, 1.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0])
