"""Speed of the two tissue models, measured in one run.

    python benchmarks/tissue_models_speed.py

Prints, for each case, the median wall time of several runs on this machine, the ratio of
simulated to wall time, and for the needle model the ratio of the plain Python loop to
the compiled CasADi path (the two give the same forces to 1e-12 N). The infusion
accuracy is measured in the same run against the closed form (linear model, rigid wall).
"""

from __future__ import annotations

import statistics
import time

import numpy as np

from tissue_models import analytic
from tissue_models.infusion import InfusionModel, InfusionParameters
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
    print(f"\ninfusion accuracy, linear rigid case vs closed form, 1 s to 30 min: max relative error {error:.2e}")
    print(f"needle: plain loop / CasADi = {plain / fast:.1f}x; largest force difference {agreement:.1e} N")


if __name__ == "__main__":
    main()
