"""The seed paper's Table III on a twin of the knob: references, metrics, the paper's values, the split.

One function, :func:`evaluate`, runs PID, FF-PI and HHC on the same plant, seed and noise
over the paper's four kinds of reference and returns the 27 cells (9 metrics x 3
controllers). HHC tables are identified from the plant's own 0.1/0.5/1 Hz sweeps (the
paper's procedure); PID and FF-PI gains come from a tuning procedure (``tuning``):
``"simc"`` (a step test on the noisy plant and SIMC rules, what a lab does on a rig) or
``"optimised"`` (Nelder-Mead on a training reference's RMSE, :func:`bio2haptic.tuning.tune`) or
``"ziegler-nichols"`` (the classical reaction-curve rules on the same step test). With
``ff_pi="hhc_ablation"`` the FF-PI is not tuned: it is the HHC without its hysteresis and
sliding-mode layers (``bio2haptic.control.baselines.hhc_ablation``), the paper's ablation reading;
``"hhc_ablation_full_backbone"`` the same with the whole inverse backbone (η_ff = 1).

Calibration split (docs/actuator-model.md, "Closed-loop calibration"): the square-wave rows
of PID and FF-PI (10 cells) calibrate the rig mechanisms; the HHC's square-wave cells and
every sinusoid and biomechanics cell (17) are held out and predicted with nothing refitted.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from kernel.validation import ParameterError
from tissue_models.needle import NeedleModel, NeedleMotion, load_needle_parameters

from . import metrics, table3_profile
from .actuator.parameters import load_baseline_setup
from .actuator.plant import ActuatorModel, load_actuator_model
from .control.registry import FF_PI_READINGS, check_ff_pi_reading  # noqa: F401  (the names: the benchmarks' choices)
from .control.hhc import HHCParameters, load_hhc_parameters
from .identify import identify_tables, model_sweeps
from .loop import ClosedLoop, make_controller
from .progress import Progress
from .tuning import simc_gains, step_test, tune, ziegler_nichols_gains

DT_S = 1e-3
CONTROLLERS = ("pid", "ffpi", "hhc")
LABELS = {"pid": "PID", "ffpi": "FF-PI", "hhc": "HHC"}
PAPER = {  # seed paper, Table III: PID / FF-PI / HHC
    "square RMSE [N mm]": (34.69, 32.54, 31.32),
    "square response time [s]": (0.102, 0.082, 0.080),
    "square overshoot [N mm]": (22.35, 19.75, 5.05),
    "square undershoot [N mm]": (19.53, 21.30, 7.43),
    "square steady-state RMSE [N mm]": (6.39, 4.68, 2.02),
    "sinusoid RMSE [N mm]": (14.43, 16.59, 15.95),
    "biomechanics RMSE [N mm]": (14.61, 13.15, 12.32),
    "biomechanics event-window RMSE [N mm]": (49.81, 40.73, 38.29),
    "biomechanics hold RMSE [N mm]": (9.74, 6.55, 4.83),
}
METRICS = tuple(PAPER)
TOLERANCE = 0.30  # a cell "matches" within +-30 % of the paper's value
CALIBRATION = frozenset((metric, name) for metric in METRICS if metric.startswith("square")
                        for name in ("pid", "ffpi"))
TUNINGS = ("simc", "optimised", "ziegler-nichols")


def square(low, high, plateau_s, cycles, dt_s=DT_S):
    """A square-wave reference alternating ``low`` and ``high`` plateaus.

    Parameters
    ----------
    low, high : float
        Plateau torques [N mm].
    plateau_s : float
        Length of each plateau [s].
    cycles : int
    dt_s : float
        Sample period [s].

    Returns
    -------
    numpy.ndarray
    """
    samples = int(round(plateau_s / dt_s))
    return np.tile(np.concatenate([np.full(samples, low), np.full(samples, high)]), cycles)


def needle_reference(dt_s=DT_S, drop_s: float = 0.0, drop_to: str = "model"):
    """The biomechanics-inspired profile: brain needle force, |F| mapped to 20-280 N mm.

    ``drop_to`` and ``drop_s`` are the puncture drop's readings (``table3_profile.BiomechanicsReading``):
    where it ends and how long it takes (0: the needle model's own one-sample drop).
    """
    result = NeedleModel(load_needle_parameters("needle_brain").values).simulate(
        NeedleMotion.standard(depth_m=15e-3, speed_m_s=2e-3, hold_s=5.0, dt_s=dt_s))
    magnitude = np.abs(result.force_N)
    torque = 20.0 + 260.0 * magnitude / magnitude.max()
    puncture_s = result.events_of("puncture")[0].t_s
    if drop_to == "insertion":
        torque = table3_profile.floor_drop(torque, result.phase)
    torque = table3_profile.spread_drop(torque, np.arange(len(torque)) * dt_s, puncture_s, drop_s)
    return torque, result.phase, puncture_s


def references(dt_s=DT_S, drop_s: float = 0.0, drop_to: str = "model") -> dict:
    """The test references (none of them is the tuning's training reference)."""
    needle, phases, puncture_s = needle_reference(dt_s, drop_s, drop_to)
    return {
        "large square": square(30.0, 270.0, 1.0, 4, dt_s),
        "repeated square": square(100.0, 200.0, 0.5, 8, dt_s),
        "sinusoid": 150.0 + 100.0 * np.sin(2 * np.pi * 0.5 * np.arange(0.0, 10.0, dt_s)),
        "biomechanics": needle,
        "_phases": phases,
        "_puncture_s": puncture_s,
    }


@dataclass(frozen=True, eq=False)
class Table3:
    """The 27 cells, the gains used and the runs (for figures)."""

    cells: dict  # (metric, controller) -> value
    gains: dict  # controller -> PIDGains (pid, ffpi)
    runs: dict  # controller -> {reference label -> DataFrame}
    seed: int
    tuning: str

    def row(self, metric: str) -> tuple[float, float, float]:
        return tuple(self.cells[(metric, name)] for name in CONTROLLERS)


def baseline_gains(plant: ActuatorModel, parameters: HHCParameters, tables, tuning: str, *,
                   closed_loop_time_s: float | None = None, closed_loop_factors: dict | None = None,
                   slew_anti_windup: bool = False, ff_pi: str = "simc") -> dict:
    """PID and FF-PI gains by the named tuning procedure (see the module docstring).

    ``closed_loop_factors`` (SIMC only): τ_c of each baseline as a multiple of the step test's θ.
    ``slew_anti_windup``: the baselines also hold their integral while slew-limited (``PIDGains``).
    ``ff_pi`` other than ``"simc"`` (an ablation of the HHC): the FF-PI runs on Table II's PI, so only
    the PID gets gains.
    """
    tuned = ("pid", "ffpi") if check_ff_pi_reading(ff_pi) == "simc" else ("pid",)
    if tuning == "simc":
        model = step_test(plant)
        theta = max(model.dead_time_s, 1e-3)
        factors = closed_loop_factors or {}
        gains = {name: simc_gains(name, model, closed_loop_time_s=factors[name] * theta if name in factors
                                  else closed_loop_time_s) for name in tuned}
    elif tuning == "ziegler-nichols":
        model = step_test(plant)
        gains = {name: ziegler_nichols_gains(name, model) for name in tuned}
    elif tuning == "optimised":
        gains = {name: tune(name, plant, parameters, tables, slew_anti_windup=slew_anti_windup).gains
                 for name in tuned}
    else:
        raise ValueError(f"tuning must be one of {list(TUNINGS)}, got {tuning!r}")
    return {name: dataclasses.replace(value, slew_anti_windup=slew_anti_windup) for name, value in gains.items()}


def baseline_options(setup: dict, tuning: str = "simc", ff_pi: str | None = None,
                     slew_anti_windup: bool = False) -> dict:
    """:func:`evaluate`'s options for the baselines as a set's ``[baselines]`` (``setup``) says the rig ran them.

    The SIMC closed-loop factors apply to SIMC tuning only; an ablation FF-PI runs on Table
    II's PI, so it takes no tuning factor.
    """
    factors = setup.get("closed_loop_factors") if tuning == "simc" else None
    ff_pi = ff_pi or setup.get("ff_pi", "simc")
    if ff_pi != "simc" and factors:
        factors = {name: value for name, value in factors.items() if name != "ffpi"}
    return {"tuning": tuning, "closed_loop_factors": factors, "ff_pi": ff_pi,
            "slew_anti_windup": slew_anti_windup or setup.get("slew_anti_windup", False)}


class Study(NamedTuple):
    """What a Table III study script runs: its arguments, the twin, the HHC's parameters and
    :func:`evaluate`'s options (the seed and the baselines as the set's ``[baselines]`` says)."""

    args: argparse.Namespace
    plant: ActuatorModel
    hhc: HHCParameters
    options: dict


def study_from_command_line(description: str, program: str, argv: list[str] | None = None) -> Study:
    """Parse ``--actuator`` (default the calibrated twin), ``--hhc`` and ``--seed`` and load them.

    A parameter set that is missing or bad ends the script with one line on stderr
    (``program: error: ...``) and exit code 2.
    """
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--actuator", default="mrf_knob_calibrated")
    parser.add_argument("--hhc", default="hhc_table2_zero_rate")
    parser.add_argument("--seed", type=int, default=7)
    args = parser.parse_args(argv)
    try:
        plant = load_actuator_model(args.actuator)
        setup = load_baseline_setup(args.actuator)
        hhc = load_hhc_parameters(args.hhc).values
    except (ParameterError, OSError) as error:
        print(f"{program}: error: {error}", file=sys.stderr)
        raise SystemExit(2) from None
    return Study(args, plant, hhc, {"seed": args.seed, **baseline_options(setup)})


def evaluate(plant: ActuatorModel, parameters: HHCParameters, *, seed: int = 7, tuning: str = "simc",
             gains: dict | None = None, controllers=CONTROLLERS, only_squares: bool = False,
             closed_loop_time_s: float | None = None, closed_loop_factors: dict | None = None,
             hhc_parameters: HHCParameters | None = None, slew_anti_windup: bool = False,
             ff_pi: str = "simc", reading: table3_profile.BiomechanicsReading = table3_profile.DEFAULT) -> Table3:
    """Run the controllers on ``plant`` and compute the Table III cells.

    ``only_squares`` runs only the square-wave references (the calibration rows);
    ``hhc_parameters`` replaces Table II for the HHC alone (layer ablations); ``ff_pi`` is the
    FF-PI's reading (``FF_PI_READINGS``; an ablation runs on ``parameters``); ``reading`` the
    biomechanics profile's open readings (drop duration, event and hold windows).
    """
    check_ff_pi_reading(ff_pi)
    tables = identify_tables(model_sweeps(plant, omega_rad_s=plant.parameters.drive_speed_rad_s),
                             torque_min_Nmm=parameters.torque_min_Nmm, source="model sweeps")
    if gains is None:
        gains = baseline_gains(plant, parameters, tables, tuning, closed_loop_time_s=closed_loop_time_s,
                               closed_loop_factors=closed_loop_factors, slew_anti_windup=slew_anti_windup,
                               ff_pi=ff_pi)
    refs = references(plant.dt_s, reading.drop_s, reading.drop_to)
    phases, puncture_s = refs.pop("_phases"), refs.pop("_puncture_s")
    if only_squares:
        refs = {label: value for label, value in refs.items() if "square" in label}
    omega = plant.parameters.drive_speed_rad_s
    cells, runs = {}, {}
    for name in controllers:
        own = hhc_parameters if (name == "hhc" and hhc_parameters is not None) else parameters
        loop = ClosedLoop(make_controller(name, own, tables, gains.get(name), ff_pi=ff_pi), plant)
        with Progress(len(refs), f"Table III {name}") as progress:
            runs[name] = {}
            for label, reference in refs.items():
                runs[name][label] = loop.simulate(reference, omega, seed=seed)
                progress.step(label)
        squares = [metrics.step_metrics(run.t_s, run.T_ref_Nmm, run.T_Nmm)
                   for label, run in runs[name].items() if "square" in label]
        cells[("square RMSE [N mm]", name)] = float(np.mean([m.rmse_Nmm for m in squares]))
        cells[("square response time [s]", name)] = float(np.mean([m.response_time_s for m in squares]))
        cells[("square overshoot [N mm]", name)] = float(np.mean([m.overshoot_Nmm for m in squares]))
        cells[("square undershoot [N mm]", name)] = float(np.mean([m.undershoot_Nmm for m in squares]))
        cells[("square steady-state RMSE [N mm]", name)] = float(np.mean([m.steady_state_rmse_Nmm for m in squares]))
        if only_squares:
            continue
        sine = runs[name]["sinusoid"]
        cells[("sinusoid RMSE [N mm]", name)] = metrics.rmse(sine.T_ref_Nmm, sine.T_Nmm)
        bio = runs[name]["biomechanics"]
        cells[("biomechanics RMSE [N mm]", name)] = metrics.rmse(bio.T_ref_Nmm, bio.T_Nmm)
        event, hold = table3_profile.cells(bio.t_s, bio.T_ref_Nmm, bio.T_Nmm, phases, puncture_s, reading)
        cells[("biomechanics event-window RMSE [N mm]", name)] = event
        cells[("biomechanics hold RMSE [N mm]", name)] = hold
    return Table3(cells, {name: gains[name] for name in gains}, runs, seed, tuning if gains is None else tuning)


def paper(metric: str, name: str) -> float:
    """The seed paper's Table III value of ``metric`` for controller ``name`` (unit as in the metric's name)."""
    return PAPER[metric][CONTROLLERS.index(name)]


def within(value: float, metric: str, name: str, tolerance: float = TOLERANCE) -> bool:
    """Whether ``value`` lies within ``tolerance`` (relative) of the paper's Table III cell.

    Parameters
    ----------
    value : float
    metric, name : str
        The row and the controller.
    tolerance : float
        Relative tolerance (default ±30 %).

    Returns
    -------
    bool
    """
    target = paper(metric, name)
    return bool(np.isfinite(value) and abs(value - target) <= tolerance * abs(target))


@dataclass(frozen=True)
class Score:
    """How many Table III cells the model reproduces (within ±30 %), overall and by group.

    Attributes
    ----------
    matched, total : int
    calibration_matched, calibration_total : int
        The cells the twin was calibrated on.
    held_out_matched, held_out_total : int
        The others.
    sign_matches, sign_rows : int
        Rows where "HHC better than PID" has the paper's sign.
    response_times_within : int
        Response-time cells within tolerance (of three).
    """

    matched: int  # cells within +-30 %
    total: int
    calibration_matched: int
    calibration_total: int
    held_out_matched: int
    held_out_total: int
    sign_matches: int  # rows where "HHC better than PID" has the paper's sign
    sign_rows: int
    response_times_within: int  # of the three response-time cells


def hhc_vs_pid_sign_matches(cells: dict, metric: str) -> bool:
    """Does the HHC beat PID (lower is better for every metric) exactly where the paper says it does?"""
    twin = cells[(metric, "hhc")] < cells[(metric, "pid")]
    return twin == (paper(metric, "hhc") < paper(metric, "pid"))


def score(cells: dict) -> Score:
    """Score a Table III of cells against the paper.

    Parameters
    ----------
    cells : dict
        ``(metric, controller) -> value``.

    Returns
    -------
    Score
    """
    keys = [key for key in cells if key[1] in CONTROLLERS]
    ok = {key: within(cells[key], *key) for key in keys}
    calibration = [key for key in keys if key in CALIBRATION]
    held = [key for key in keys if key not in CALIBRATION]
    rows = [metric for metric in METRICS if (metric, "hhc") in cells and (metric, "pid") in cells]
    return Score(sum(ok.values()), len(keys), sum(ok[key] for key in calibration), len(calibration),
                 sum(ok[key] for key in held), len(held), sum(hhc_vs_pid_sign_matches(cells, m) for m in rows),
                 len(rows), sum(ok.get(("square response time [s]", name), False) for name in CONTROLLERS))


def calibration_loss(cells: dict) -> float:
    """Mean squared log-ratio twin/paper over the calibration cells present in ``cells``."""
    logs = [np.log(max(cells[key], 1e-6) / paper(*key)) for key in CALIBRATION if key in cells]
    return float(np.mean(np.square(logs)))
