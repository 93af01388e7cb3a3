"""Metrics against signals whose answers are known in closed form."""

import math

import numpy as np
import pytest

from bio2haptic import metrics
from kernel.validation import ParameterError


def first_order_square(tau_s=0.02, low=50.0, high=250.0, plateau_s=1.0, cycles=3, dt=1e-3):
    t = np.arange(0.0, 2 * plateau_s * cycles, dt)
    reference = np.where((t // plateau_s) % 2 == 0, low, high)
    torque = np.empty_like(t)
    torque[0] = low
    decay = math.exp(-dt / tau_s)
    for k in range(1, t.size):  # exact discretisation of a first-order lag with input held over the sample
        torque[k] = torque[k - 1] * decay + reference[k] * (1 - decay)
    return t, reference, torque


def test_response_time_of_a_first_order_lag_is_tau_ln10():
    t, reference, torque = first_order_square(tau_s=0.02)
    result = metrics.step_metrics(t, reference, torque)
    assert result.steps == 5
    assert result.response_time_s == pytest.approx(0.02 * math.log(10.0), abs=1.5e-3)
    assert result.overshoot_Nmm == 0.0 and result.undershoot_Nmm == 0.0
    assert result.steady_state_rmse_Nmm < 1e-6  # exp(-25) of the step on the second half


def test_overshoot_and_undershoot_are_measured_per_direction():
    t, reference, torque = first_order_square(tau_s=0.01)
    bump = np.zeros_like(t)
    rising = np.flatnonzero(np.diff(reference) > 0) + 1
    falling = np.flatnonzero(np.diff(reference) < 0) + 1
    bump[rising + 300] = 12.0
    bump[falling + 300] = -7.0
    result = metrics.step_metrics(t, reference, torque + bump)
    assert result.overshoot_Nmm == pytest.approx(12.0, abs=1e-3)
    assert result.undershoot_Nmm == pytest.approx(7.0, abs=1e-3)


def test_rmse_and_windows():
    t = np.arange(0.0, 1.0, 1e-3)
    reference = np.full_like(t, 100.0)
    torque = reference + np.where(t < 0.5, 3.0, -4.0)
    assert metrics.rmse(reference, torque) == pytest.approx(math.sqrt((9 + 16) / 2))
    assert metrics.event_window_rmse(t, reference, torque, 0.2, before_s=0.1, after_s=0.1) == pytest.approx(3.0)
    with pytest.raises(ParameterError, match="empty"):
        metrics.rmse(reference, torque, np.zeros_like(t, dtype=bool))
    with pytest.raises(ParameterError, match="no steps"):
        metrics.step_metrics(t, reference, torque)
