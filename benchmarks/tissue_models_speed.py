"""Speed of the two tissue models, measured in one run.

    python benchmarks/tissue_models_speed.py

Prints, for each case, the median wall time of several runs on this machine, the ratio of
simulated to wall time, and for the needle model the ratio of the plain Python loop to
the compiled CasADi path (the two give the same forces to 1e-12 N). The infusion
accuracy is measured in the same run against the closed form (linear model, rigid wall).
A fit's infusion solves (a new tissue each, the diagnosis's 60 cells and tolerances) are
timed through ``InfusionModel.solve`` and through the compiled reading built once
(:mod:`tissue_models.infusion_compiled`).
"""

from __future__ import annotations

import dataclasses
import statistics
import time

import numpy as np

from tissue_models import analytic
from tissue_models.infusion import DEFAULT_MECHANISMS, InfusionModel, InfusionParameters
from tissue_models.infusion_compiled import CompiledReading
from tissue_models.needle import NeedleModel, NeedleMotion, load_needle_parameters
from tissue_models.parameter_sets import load_parameter_set
from tissue_models.schedules import FlowSchedule

REPEATS = 7


def timed(function, repeats: int = REPEATS) -> tuple[float, object]:
    function()  # warm-up: builds the CasADi functions once, as a long-running process would
    times, result = [], None
    for _ in range(repeats):
        start = time.perf_counter()
        result = function()
        times.append(time.perf_counter() - start)
    return statistics.median(times), result


def main() -> None:
    white = load_parameter_set("brain_white_matter", InfusionParameters).values
    schedule = FlowSchedule.constant(1e-10, infuse_s=1800.0, relax_s=1800.0)
    rows = []
    for label, mechanisms in [("infusion 30+30 min, full model (1 s output)", None),
                              ("infusion 30+30 min, linear rigid (1 s output)", frozenset())]:
        model = InfusionModel(white) if mechanisms is None else InfusionModel(white, mechanisms=mechanisms)
        seconds, result = timed(lambda: model.solve(schedule))
        rows.append((label, seconds, schedule.duration_s / seconds, f"{result.solver_steps} steps"))

    fit_rows, fit_ratios = fit_solves(white)

    linear = InfusionModel(white, mechanisms=frozenset())
    t = np.geomspace(1.0, 1800.0, 60)
    exact = analytic.rigid_cavity_pressure_Pa(t, 1e-10, white.fluid_viscosity_Pa_s, white.permeability_m2,
                                              white.aggregate_modulus_Pa, white.cavity_radius_m)
    error = np.max(np.abs(linear.solve(schedule, t).tip_pressure_Pa / exact - 1.0))

    brain = load_needle_parameters("needle_brain").values
    motion = NeedleMotion.standard(depth_m=25e-3, speed_m_s=2e-3, hold_s=4.0)  # about 30 s at 1 kHz
    needle = NeedleModel(brain)
    fast, fast_result = timed(lambda: needle.simulate(motion))
    plain, plain_result = timed(lambda: needle.simulate(motion, engine="python"), repeats=3)
    agreement = np.max(np.abs(fast_result.force_N - plain_result.force_N))
    duration = motion.t_s[-1]
    rows.append((f"needle {duration:.1f} s at 1 kHz, CasADi", fast, duration / fast, f"{motion.t_s.size} samples"))
    rows.append((f"needle {duration:.1f} s at 1 kHz, plain Python loop", plain, duration / plain, ""))

    print(f"{'case':<52} {'wall [s]':>9} {'x real time':>12}  note")
    for label, seconds, ratio, note in rows:
        print(f"{label:<52} {seconds:9.4f} {ratio:12.0f}  {note}")
    for row in fit_rows:
        print(row)
    print(f"infusion fit solves: InfusionModel.solve / compiled reading = {min(fit_ratios):.2f}-{max(fit_ratios):.2f}x")
    print(f"\ninfusion accuracy, linear rigid case vs closed form, 1 s to 30 min: max relative error {error:.2e}")
    print(f"needle: plain loop / CasADi = {plain / fast:.1f}x; largest force difference {agreement:.1e} N")


def fit_solves(white: InfusionParameters) -> tuple[list[str], list[float]]:
    """A fit's solves, each with another tissue: 10 minutes (pump off at 300 s) output every 0.5 s."""
    schedule = FlowSchedule.constant(1e-10, 300.0, 300.0)
    t = np.arange(0.0, 600.0, 0.5)
    rng = np.random.default_rng(0)
    tissues = [dataclasses.replace(white, permeability_m2=white.permeability_m2 * rng.uniform(0.5, 2.0),
                                   youngs_modulus_Pa=white.youngs_modulus_Pa * rng.uniform(0.5, 2.0),
                                   cavity_radius_m=white.cavity_radius_m * rng.uniform(0.7, 1.4),
                                   viscoelastic_fraction=0.5, viscoelastic_time_s=60.0) for _ in range(REPEATS + 1)]
    rows, ratios = [], []
    for extra in ((), ("tissue_viscoelasticity",)):
        mechanisms = DEFAULT_MECHANISMS | set(extra)
        started = time.perf_counter()
        compiled = CompiledReading(InfusionModel(white, mechanisms=mechanisms, n_cells=60), schedule, t,
                                   rtol=1e-5, atol_Pa=1e-2)
        built = time.perf_counter() - started
        each = iter(tissues * 2)
        plain, plain_reading = timed(lambda: InfusionModel(next(each), mechanisms=mechanisms, n_cells=60).solve(
            schedule, t, rtol=1e-5, atol_Pa=1e-2).measured_pressure_Pa)
        each = iter(tissues * 2)
        fast, fast_reading = timed(lambda: compiled(next(each)))
        difference = np.max(np.abs(plain_reading - fast_reading))
        label = "+".join(extra) or "nominal"
        rows.append(f"infusion fit solve ({label}): {plain * 1e3:.1f} ms by InfusionModel.solve, {fast * 1e3:.1f} ms "
                    f"compiled (built once in {built * 1e3:.0f} ms); largest difference {difference:.2f} Pa "
                    f"of {np.max(plain_reading):.0f}")
        ratios.append(plain / fast)
    return rows, ratios


if __name__ == "__main__":
    main()
