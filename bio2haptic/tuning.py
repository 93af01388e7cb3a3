"""Gains of the PID and FF-PI baselines: optimised on a training reference, or by rules from a step test.

The training reference (a staircase with ramps) is none of the test references of
Table III. The cost is the RMSE of the measured torque on it; the search is Nelder–Mead
over log10 of the gains (Kp, Ti and, for PID, Td), from Ziegler–Nichols-like starting
values. Same plant, seed and noise as the comparison.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize

from .actuator.plant import ActuatorModel
from .control.baselines import PIDGains
from .control.hhc import HHCParameters
from .control.tables import HHCTables
from .loop import ClosedLoop, make_controller
from .metrics import rmse

START = {"pid": (2e-3, 0.1, 0.005), "ffpi": (1e-3, 0.1)}


def training_reference(dt_s: float = 1e-3) -> np.ndarray:
    """Staircase 40 → 120 → 80 → 220 → 160 → 280 → 60 N·mm (0.6 s each) and a 2-s ramp up and down."""
    levels = [40.0, 120.0, 80.0, 220.0, 160.0, 280.0, 60.0]
    staircase = np.repeat(levels, int(round(0.6 / dt_s)))
    ramp = np.interp(np.arange(0.0, 2.0, dt_s), [0.0, 1.0, 2.0], [60.0, 260.0, 60.0])
    return np.concatenate([staircase, ramp])


@dataclass(frozen=True)
class TuningResult:
    """Gains tuned on the knob model and how well they track the training references.

    Attributes
    ----------
    gains : PIDGains
    training_rmse_Nmm, start_rmse_Nmm : float
        Tracking RMSE on the training references with the tuned and with the starting gains [N mm].
    evaluations : int
        Closed-loop simulations used.
    """

    gains: PIDGains
    training_rmse_Nmm: float
    start_rmse_Nmm: float
    evaluations: int


def tune(name: str, plant: ActuatorModel, parameters: HHCParameters, tables: HHCTables | None,
         *, seed: int = 0, max_evaluations: int = 80, slew_anti_windup: bool = False) -> TuningResult:
    """Nelder–Mead on the training RMSE for ``name`` in {"pid", "ffpi"}."""
    reference = training_reference(plant.dt_s)

    def gains_of(log_gains):
        values = 10.0 ** np.asarray(log_gains)
        return PIDGains(float(values[0]), float(values[1]), float(values[2]) if values.size > 2 else 0.0,
                        slew_anti_windup=slew_anti_windup)

    def cost(log_gains):
        try:
            gains = gains_of(log_gains)
        except ValueError:  # outside the gains' physical range
            return 1e6
        loop = ClosedLoop(make_controller(name, parameters, tables, gains), plant)
        run = loop.simulate(reference, seed=seed)
        return rmse(run.T_ref_Nmm, run.T_Nmm)

    start = np.log10(START[name])
    found = minimize(cost, start, method="Nelder-Mead",
                     options={"maxfev": max_evaluations, "xatol": 0.02, "fatol": 0.01})
    return TuningResult(gains_of(found.x), float(found.fun), float(cost(start)), int(found.nfev))


# --- Tuning as a lab does it on a noisy rig: an open-loop step test, a FOPDT fit, SIMC rules ---------------

SIMC_STEP_DUTY = (0.2, 0.6)  # the step test's duty levels: mid-range, clear of the ends (seed paper Fig. 4(c))
SIMC_STEP_S = 0.5  # each level is held this long


@dataclass(frozen=True)
class StepModel:
    """First-order-plus-dead-time model of the open-loop duty step: gain [N·mm per duty], τ [s], θ [s]."""

    gain_Nmm: float
    time_constant_s: float
    dead_time_s: float


def step_test(plant: ActuatorModel, *, seed: int = 0, omega_rad_s: float | None = None) -> StepModel:
    """Fit K·(1 − e^(−(t−θ)/τ)) for t > θ to the sensor's response to an open-loop duty step.

    The lab's experiment: hold 20 % duty, step to 60 %, record the (noisy) torque sensor at
    1 kHz; the FOPDT model is fitted by least squares to the whole response (scipy
    ``curve_fit``), which averages the noise out where a two-point reading (28 %/63 %
    times) would not.
    """
    from scipy.optimize import curve_fit

    low, high = SIMC_STEP_DUTY
    samples = int(round(SIMC_STEP_S / plant.dt_s))
    alpha = np.concatenate([np.full(samples, low), np.full(samples, high)])
    omega = plant.parameters.drive_speed_rad_s if omega_rad_s is None else omega_rad_s
    run = plant.simulate(alpha, omega, seed=seed)
    t = np.arange(samples) * plant.dt_s
    start = float(np.mean(run.T_Nmm[samples // 2: samples]))
    response = run.T_Nmm[samples:] - start

    def fopdt(time, gain, tau, theta):
        return np.where(time > theta, gain * (1.0 - np.exp(-(time - theta) / tau)), 0.0)

    final = float(np.mean(response[-samples // 4:]))
    found, _ = curve_fit(fopdt, t, response, p0=(final, 0.01, 0.002), bounds=([0.0, 1e-4, 0.0], [1e4, 1.0, 0.2]))
    return StepModel(float(found[0]) / (high - low), float(found[1]), float(found[2]))


def simc_gains(name: str, model: StepModel, *, closed_loop_time_s: float | None = None) -> PIDGains:
    """SIMC rules (Skogestad 2003, J Process Control 13:291, eqs. 3-4 and Sec. 5) for a FOPDT model.

    Kc = τ/(K·(τ_c + θ)), Ti = min(τ, 4(τ_c + θ)); τ_c = θ ("tight" control) unless given.
    For ``pid`` a derivative time Td = θ/3 is added (Skogestad 2003, Sec. 5.3: derivative action
    for time-delay-dominant processes); ``ffpi`` is PI (the feedforward carries the static part).
    The gain is in duty per N·mm, as the controllers use it.
    """
    tau, theta = model.time_constant_s, max(model.dead_time_s, 1e-3)  # at least one control period of delay
    tau_c = theta if closed_loop_time_s is None else closed_loop_time_s
    kc = tau / (model.gain_Nmm * (tau_c + theta))
    ti = min(tau, 4.0 * (tau_c + theta))
    td = theta / 3.0 if name == "pid" else 0.0
    return PIDGains(float(kc), float(ti), float(td))


def ziegler_nichols_gains(name: str, model: StepModel) -> PIDGains:
    """Ziegler–Nichols reaction-curve rules (Ziegler & Nichols 1942, Trans. ASME 64:759) for a FOPDT model.

    PID: Kc = 1.2·τ/(K·θ), Ti = 2θ, Td = θ/2; PI (``ffpi``): Kc = 0.9·τ/(K·θ), Ti = θ/0.3. The
    classical rule a lab applies to the same step test; it aims at quarter-amplitude decay, so
    it is far more aggressive than SIMC.
    """
    tau, theta = model.time_constant_s, max(model.dead_time_s, 1e-3)
    if name == "pid":
        return PIDGains(1.2 * tau / (model.gain_Nmm * theta), 2.0 * theta, 0.5 * theta)
    return PIDGains(0.9 * tau / (model.gain_Nmm * theta), theta / 0.3)
