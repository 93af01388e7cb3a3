"""Standard errors of fitted parameters against the closed form of linear regression, and their
coverage under correlated noise."""

import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest

from bio2haptic.diagnose.fit import Model, Problem
from bio2haptic.diagnose.subjects import Free
from bio2haptic.diagnose.locate import noise_model
from bio2haptic.diagnose.uncertainty import (Z95, covariance, diagnosis_uncertainty, physical, standard_errors,
                                             summary_line)
from kernel.validation import ParameterError

sys.path.insert(0, str(Path(__file__).parent))
from test_diagnose_locate import ar1_series  # noqa: E402  (the AR(1) noise the locating tests draw)


class Polynomial:
    """y = slope·x + curvature·x² (+ the sensor offset the fit profiles out): linear least squares."""

    kind = "test"
    free_mechanism = {}

    def __init__(self, log_slope: bool = False, hold_curvature: bool = False):
        self.free_nominal = (Free("slope_N_m", 0.1, 10.0, log=log_slope),
                             Free("curvature_N_m2", -5.0, 5.0, log=False, in_candidates=not hold_curvature))

    def prepare(self, recording):
        return recording.table["x_m"].to_numpy()

    def scans(self, prepared):
        return {}

    def predict(self, values, mechanisms, x):
        return values["slope_N_m"] * x + values["curvature_N_m2"] * x**2


def _recording(seed=3, n=400, rho=0.0):
    rng = np.random.default_rng(seed)
    x = np.linspace(0.0, 2.0, n)
    y = 0.7 + 2.5 * x - 0.8 * x**2 + (ar1_series(rng, n, 0.3, rho) if rho else rng.normal(0.0, 0.3, n))
    table = pd.DataFrame({"t_s": np.arange(n) * 1e-3, "x_m": x, "F_N": y})
    return SimpleNamespace(table=table, measured="F_N", usable=np.ones(n, dtype=bool), warnings=[])


def _least_squares(problem):
    """Closed form on the fitted samples: β = (XᵀX)⁻¹Xᵀy, and the covariance of slope and curvature
    with the offset profiled out (X's columns centred, X_c) under the residual's AR(1) noise:
    s² (X_cᵀX_c)⁻¹ X_cᵀRX_c (X_cᵀX_c)⁻¹, R_ij = ρ^|i−j| written out, s² = rᵀr / (n − 3)."""
    mask = problem.fit_mask
    x = problem.recording.table["x_m"].to_numpy()[mask]
    y = problem.measured[mask]
    design = np.column_stack([np.ones_like(x), x, x**2])
    beta, *_ = np.linalg.lstsq(design, y, rcond=None)
    residual = y - design @ beta
    _, rho = noise_model(residual)
    centred = design[:, 1:] - design[:, 1:].mean(axis=0)
    correlation = rho ** np.abs(np.subtract.outer(np.arange(x.size), np.arange(x.size)))
    bread = np.linalg.inv(centred.T @ centred)
    s2 = residual @ residual / (x.size - 3)
    cov = np.zeros((3, 3))
    cov[1:, 1:] = s2 * bread @ centred.T @ correlation @ centred @ bread
    return beta, cov, np.sqrt(s2)


def _fitted(problem, beta):
    values = {"slope_N_m": float(beta[1]), "curvature_N_m2": float(beta[2])}
    return Model(frozenset(), values, float(beta[0]), np.zeros(1), 0.0, 0.0, np.zeros(1), 0)


def test_linear_parameters_match_the_closed_form_covariance():
    problem = Problem(Polynomial(), _recording(), None)
    beta, cov, s = _least_squares(problem)
    found = standard_errors(problem, _fitted(problem, beta))
    assert found["dof"] == int(problem.fit_mask.sum()) - 3
    assert found["sigma"] == pytest.approx(s, rel=1e-10)
    slope, curvature = found["params"]["slope_N_m"], found["params"]["curvature_N_m2"]
    assert slope["standard_error"] == pytest.approx(np.sqrt(cov[1, 1]), rel=1e-8)
    assert curvature["standard_error"] == pytest.approx(np.sqrt(cov[2, 2]), rel=1e-8)
    low, high = slope["interval_95"]
    assert low == pytest.approx(beta[1] - Z95 * np.sqrt(cov[1, 1])) and high == pytest.approx(beta[1] + Z95 *
                                                                                                 np.sqrt(cov[1, 1]))
    assert not slope["at_bound"]


def test_intervals_hold_the_true_value_95_times_in_100_under_correlated_noise():
    """AR(1) noise of ρ = 0.9 over 2000 samples (about 100 independent ones): taken as independent,
    the 95 % interval of the slope would hold 2.5 about a third of the time (its error
    √((1 + ρ)/(1 − ρ)) ≈ 4.4 times too small)."""
    held = []
    for seed in range(200):
        problem = Problem(Polynomial(), _recording(seed, n=2000, rho=0.9), None)
        mask = problem.fit_mask
        x = problem.recording.table["x_m"].to_numpy()[mask]
        beta, *_ = np.linalg.lstsq(np.column_stack([np.ones_like(x), x, x**2]), problem.measured[mask], rcond=None)
        low, high = standard_errors(problem, _fitted(problem, beta))["params"]["slope_N_m"]["interval_95"]
        held.append(low <= 2.5 <= high)
    assert 0.90 <= np.mean(held) <= 0.99


def test_an_improved_fits_intervals_are_marginal_over_the_shape_it_held():
    """A candidate's fit holds the nominal shape (here the curvature) at the nominal refit's value;
    its slope's interval must still carry the curvature's uncertainty, which it trades off with."""
    problem = Problem(Polynomial(hold_curvature=True), _recording(), None)
    beta, cov, _ = _least_squares(problem)
    model = _fitted(problem, beta)
    errors = diagnosis_uncertainty(problem, model, model)
    improved, baseline = errors["improved"]["params"], errors["baseline"]["params"]
    assert set(improved) == {"slope_N_m", "curvature_N_m2"}
    assert improved["slope_N_m"]["standard_error"] == pytest.approx(np.sqrt(cov[1, 1]), rel=1e-8)
    assert improved["slope_N_m"] == baseline["slope_N_m"]


def test_a_log_scaled_parameter_gets_the_delta_method_factor():
    """On a log range, σ_ln = σ/value to first order: the factor is exp(σ/value)."""
    problem = Problem(Polynomial(log_slope=True), _recording(), None)
    beta, cov, _ = _least_squares(problem)
    slope = standard_errors(problem, _fitted(problem, beta))["params"]["slope_N_m"]
    se_ln = np.sqrt(cov[1, 1]) / beta[1]
    # central differences of exp() over 1 % of a ln(100) range: second-order error ~ 1e-4
    assert slope["standard_error_ln"] == pytest.approx(se_ln, rel=1e-3)
    assert slope["factor"] == pytest.approx(np.exp(se_ln), rel=1e-4)
    low, high = slope["interval_95"]
    assert low * high == pytest.approx(beta[1] ** 2) and high / beta[1] == pytest.approx(np.exp(Z95 * se_ln),
                                                                                           rel=1e-3)
    assert "×/÷" in summary_line("slope_N_m", slope)


def test_covariance_of_a_design_that_does_not_fix_a_parameter_is_infinite_there():
    x = np.linspace(0.0, 1.0, 50)
    jacobian = np.column_stack([x, 2.0 * x, x**2])  # the first two columns move together
    cov, _, dof = covariance(jacobian, np.sin(7 * x), profiled=1)
    assert dof == 46
    assert np.isinf(cov[0, 0]) and np.isinf(cov[1, 1]) and np.isfinite(cov[2, 2])
    loose = physical(Free("a_m", 0.0, 1.0, log=False), 0.5, np.inf)
    assert loose["interval_95"] is None and loose["standard_error"] is None and not loose["fixed"]
    assert physical(Free("b_Pa", 1.0, 1e6), 3.0, 1e3)["factor"] is None  # exp() would overflow
    assert "not fixed by this recording" in summary_line("a_m", loose)


def test_too_few_samples_are_refused_in_one_line():
    with pytest.raises(ParameterError, match="3 samples, 4 parameters"):
        covariance(np.ones((3, 2)), np.zeros(3), profiled=2)


def test_identify_bin_errors_are_the_regression_errors_of_each_bins_mean():
    """Each bin's mean torque, an intercept of a line in duty: its error is s/√n with s about the line."""
    from bio2haptic.identify import BINS, branches

    rng = np.random.default_rng(5)
    t = np.arange(0.0, 30.0, 1e-3)
    alpha = 0.5 - 0.5 * np.cos(2 * np.pi * 0.1 * t)
    torque = 8.0 + 290.0 * alpha**1.3 + rng.normal(0.0, 0.4, t.size)  # N mm, sensor noise 0.4 N mm
    sweep = branches(t, alpha, torque)
    keep = t >= t[0] + 10.0  # the first period is skipped
    a, T = alpha[keep], torque[keep]
    rising = np.gradient(a, t[keep]) > 0
    index = np.clip(np.digitize(a, np.linspace(0.0, 1.0, BINS + 1)) - 1, 0, BINS - 1)
    inside = rising & (index == 7)
    slope, intercept = np.polyfit(a[inside] - a[inside].mean(), T[inside], 1)
    assert intercept == pytest.approx(sweep.rising_Nmm[7], rel=1e-12)
    residual = T[inside] - (intercept + slope * (a[inside] - a[inside].mean()))
    expected = np.sqrt(residual @ residual / (inside.sum() - 2) / inside.sum())
    assert sweep.rising_se_Nmm[7] == pytest.approx(expected, rel=1e-10)
    assert np.nanmedian(sweep.rising_se_Nmm * np.sqrt(np.bincount(index[rising], minlength=BINS))) == \
        pytest.approx(0.4, rel=0.1)  # the noise put in, recovered
    assert np.all(np.isfinite(sweep.backbone_se_Nmm))
