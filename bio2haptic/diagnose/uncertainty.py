"""Standard errors of a fit's parameters from the Jacobian of its residual at the optimum.

The linearised least-squares covariance, for independent samples cov = σ² (JᵀJ)⁻¹ with
σ² = rᵀr / (n − p) (Seber & Wild, *Nonlinear Regression*, Wiley 1989, §2.1; scipy's
``curve_fit`` reports the same with ``absolute_sigma=False``), and under AR(1) noise as below.
It is taken where the fit works: on each parameter's
unit range (linear or logarithmic, :func:`~bio2haptic.diagnose.fit.to_unit`), with the
sensor's offset (and gain, where it is free) profiled out as in the fit and counted in n − p.

The residual's samples are not independent (AR(1) sensor noise, and a model's small misfit,
drift slowly), and taken as independent they give intervals too narrow: with ρ = 0.9 a 95 %
interval holds the true value about a third of the time. So the covariance is that of the
least-squares estimate under AR(1) noise, the sandwich σ² (JᵀJ)⁻¹ JᵀRJ (JᵀJ)⁻¹ with
R_ij = ρ^|i−j| (White 1980; Greene, *Econometric Analysis*, 7th ed., §20.5), ρ the
lag-1 autocorrelation of the fitted samples' residual (held-out blocks between them are
skipped), from the same noise model the evidence uses
(:func:`~bio2haptic.diagnose.locate.noise_model`); at ρ = 0 it is σ² (JᵀJ)⁻¹.

It is then mapped to physical units: a linear parameter gets a standard error in its own
unit and value ± 1.96 σ; a log-scaled one a multiplicative factor exp(σ_ln) and the
interval value ÷/× exp(1.96 σ_ln). Both describe the noise of this recording under the
model; a misfit that is not slow noise (a wrong law) is not in them.
"""

from __future__ import annotations

import numpy as np
from scipy.signal import lfilter

from kernel.validation import ParameterError

from .fit import FINITE_STEP, free_parameters, from_unit, late_scans, refine_flags, to_unit
from .locate import noise_model

Z95 = 1.959963984540054  # two-sided 95 % quantile of the standard normal distribution
# A direction of J whose singular value is below RCOND of the largest is not fixed by the data:
# finite differences of a simulation carry relative errors far above machine precision, so a
# smaller singular value is noise, and its variance would be too. Parameters with more than
# LOOSE of their weight on such a direction get an infinite standard error.
RCOND = 1e-9
LOOSE = 1e-6
LARGEST_LN = 700.0  # exp() of more overflows a float: such a factor is no bound at all


def covariance(jacobian, residual, profiled: int = 0, rho: float = 0.0) -> tuple[np.ndarray, float, int]:
    """σ² (JᵀJ)⁻¹ JᵀRJ (JᵀJ)⁻¹ of a least-squares fit under AR(1) noise, with σ² from the residual.

    Parameters
    ----------
    jacobian : array (n, p)
        d residual / d parameter at the optimum.
    residual : array (n,)
        The residual at the optimum.
    profiled : int
        Parameters solved in closed form inside the residual (an offset, a gain): they take
        degrees of freedom but are not in ``jacobian``.
    rho : float
        The noise's lag-1 autocorrelation, in [0, 1): R_ij = ρ^|i−j| (R = I at 0).

    Returns
    -------
    covariance : array (p, p)
        Infinite variance (and covariance) for a parameter the data do not fix (J rank-deficient).
    sigma2 : float
        The residual's variance estimate rᵀr / (n − p − profiled) [unit² of the residual].
    dof : int
        n − p − profiled.
    """
    J = np.asarray(jacobian, dtype=float)
    r = np.asarray(residual, dtype=float)
    n, p = J.shape
    dof = n - p - profiled
    if dof <= 0:
        raise ParameterError(f"standard errors need more samples than parameters: {n} samples, "
                             f"{p + profiled} parameters")
    sigma2 = float(r @ r) / dof
    if p == 0:
        return np.zeros((0, 0)), sigma2, dof
    _, singular, vt = np.linalg.svd(J, full_matrices=False)
    fixed = singular > RCOND * singular[0] if singular[0] > 0 else singular > 0
    inverse = (vt[fixed].T / singular[fixed] ** 2) @ vt[fixed]
    cov = sigma2 * (inverse if rho == 0.0 else inverse @ (J.T @ ar1_correlated(J, rho)) @ inverse)
    loose = np.any(np.abs(vt[~fixed]) > LOOSE, axis=0)  # parameters that move along an unfixed direction
    cov[loose, :] = np.inf
    cov[:, loose] = np.inf
    return cov, sigma2, dof


def ar1_correlated(series, rho: float) -> np.ndarray:
    """R·x for the AR(1) correlation matrix R_ij = ρ^|i−j| (samples along axis 0), in O(n):
    the causal and the anticausal first-order filters, less the sample they both count."""
    x = np.asarray(series, dtype=float)
    forward = lfilter([1.0], [1.0, -rho], x, axis=0)
    backward = lfilter([1.0], [1.0, -rho], x[::-1], axis=0)[::-1]
    return forward + backward - x


def physical(item, value: float, se_unit: float) -> dict:
    """One parameter's standard error on its unit range mapped to its own unit.

    Returns ``{"value", "standard_error", "interval_95"}`` for a linear parameter and
    ``{"value", "standard_error_ln", "factor", "interval_95"}`` for a log-scaled one
    (``factor`` = exp(σ_ln): one standard error multiplies or divides the value by it).
    A parameter the data do not fix (an infinite or overflowing error) has ``None`` for
    the error and the interval, and ``"fixed": False``.
    """
    if item.log:
        se_ln = se_unit * (np.log(item.high) - np.log(item.low))
        if not np.isfinite(se_ln) or Z95 * se_ln > LARGEST_LN:
            return {"value": value, "standard_error_ln": None, "factor": None, "interval_95": None, "fixed": False}
        spread = float(np.exp(Z95 * se_ln))
        return {"value": value, "standard_error_ln": float(se_ln), "factor": float(np.exp(se_ln)),
                "interval_95": [value / spread, value * spread], "fixed": True}
    se = float(se_unit * (item.high - item.low))
    if not np.isfinite(se):
        return {"value": value, "standard_error": None, "interval_95": None, "fixed": False}
    return {"value": value, "standard_error": se, "interval_95": [value - Z95 * se, value + Z95 * se], "fixed": True}


def fitted_items(problem, model) -> list:
    """The parameters of ``model`` that its fit moved smoothly: not event scans, not switched off."""
    refined = refine_flags(problem.subject.scans(problem.prepared), late_scans(problem.subject, problem.prepared, {}))
    return [item for item in free_parameters(problem.subject, model.mechanisms)
            if refined.get(item.name, True)
            and not (getattr(item, "vanish", False) and model.values.get(item.name, 1.0) == 0.0)]


def standard_errors(problem, model, rho: float | None = None) -> dict:
    """Standard errors of ``model``'s fitted parameters on ``problem``'s fitted samples.

    Parameters
    ----------
    problem : bio2haptic.diagnose.fit.Problem
        The recording the model was fitted to.
    model : bio2haptic.diagnose.fit.Model
        The fit at its optimum.
    rho : float, optional
        The noise's lag-1 autocorrelation; by default the residual's (0: independent samples).

    Returns
    -------
    dict
        ``{"sigma": residual standard deviation [unit of the recording], "rho": the residual's
        lag-1 autocorrelation, "dof": n − p,
        "params": {name: physical(...) plus "at_bound"}}``; ``{}`` if the model cannot be
        simulated near its optimum. The Jacobian costs 2 simulations per parameter (central
        differences with the fit's own step, one-sided at a bound).
    """
    items = fitted_items(problem, model)
    mask = problem.fit_mask

    def residual(x):
        trial = dict(model.values, **{item.name: from_unit(item, xi) for item, xi in zip(items, x)})
        predicted = problem.simulate(trial, model.mechanisms)
        return None if predicted is None else problem._error(predicted, mask)

    x0 = np.array([to_unit(item, model.values[item.name]) for item in items], dtype=float)
    r0 = residual(x0)
    if r0 is None:
        return {}
    columns = []
    for index in range(len(items)):
        low, high = max(x0[index] - FINITE_STEP, 0.0), min(x0[index] + FINITE_STEP, 1.0)
        below, above = x0.copy(), x0.copy()
        below[index], above[index] = low, high
        r_low, r_high = residual(below), residual(above)
        if r_low is None or r_high is None:
            return {}
        columns.append((r_high - r_low) / (high - low))
    jacobian = np.column_stack(columns) if columns else np.zeros((r0.size, 0))
    profiled = 1 + (problem.gain_range[1] > problem.gain_range[0])
    rho = noise_model(r0)[1] if rho is None else rho
    cov, sigma2, dof = covariance(jacobian, r0, profiled, rho)
    params = {}
    for index, item in enumerate(items):
        entry = physical(item, float(model.values[item.name]), float(np.sqrt(cov[index, index])))
        entry["at_bound"] = bool(x0[index] < FINITE_STEP or x0[index] > 1.0 - FINITE_STEP)  # one-sided there
        params[item.name] = entry
    return {"sigma": float(np.sqrt(sigma2)), "rho": rho, "dof": dof, "params": params}


def summary_line(name: str, entry: dict) -> str:
    """``name = value ± se`` (linear) or ``name = value ×/÷ factor`` (log), with the 95 % interval."""
    if not entry.get("fixed", True):
        return f"{name} = {entry['value']:.4g}  (not fixed by this recording: it trades off with another parameter " \
               "or does not act)"
    low, high = entry["interval_95"]
    spread = (f"± {entry['standard_error']:.3g}" if "standard_error" in entry
              else f"×/÷ {entry['factor']:.4f}")
    bound = "  (near a bound of its range: the interval is rough)" if entry.get("at_bound") else ""
    return f"{name} = {entry['value']:.4g} {spread}  (95 %: {low:.4g} to {high:.4g}){bound}"


def diagnosis_uncertainty(problem, baseline, improved=None) -> dict:
    """Standard errors of a diagnosis' refitted nominal model and, if any, of its improved model.

    The improved model's fit held the nominal shape parameters (``in_candidates=False``) at
    the nominal refit's values. They are in its Jacobian all the same, so its intervals are
    marginal over them; left out, the magnitudes' intervals came out as if the shape were known
    (independent needle 7122: shaft friction ×/÷ 1.0023 against 1.036).
    """
    result = {"baseline": standard_errors(problem, baseline)}
    if improved is not None:
        result["improved"] = standard_errors(problem, improved)
    return result
