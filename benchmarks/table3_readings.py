"""How Table III's event-window and hold cells move with the biomechanics profile's open readings.

    python benchmarks/table3_readings.py [--actuator mrf_knob_calibrated] [--hhc hhc_table2_zero_rate]
                                         [--seed 7]

The seed paper leaves the event window's start and length, the hold window and the puncture
drop's duration open (bio2haptic/table3_profile.py). The window and hold readings are
recomputed from one Table III run (same samples, only the window moves); each drop duration
is a new run of the whole table (the reference changes). Every row prints the three cells
(PID / FF-PI / HHC) beside the paper's and how many of the 27 cells are within +-30 %.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from bio2haptic import table3, table3_profile

EVENT, HOLD = "biomechanics event-window RMSE [N mm]", "biomechanics hold RMSE [N mm]"
WINDOWS_S = [(before, length) for before in (0.0, 0.025, 0.05, 0.1) for length in (0.05, 0.1, 0.15, 0.2, 0.3)
             if length > before]  # (start before the drop, total length)
HOLD_SKIPS_S = (0.0, 0.2, 0.5, 1.0, 2.0)
DROPS_S = (0.0, 0.005, 0.01, 0.02, 0.05, 0.1)


def rescored(result: table3.Table3, reading: table3_profile.BiomechanicsReading, phases, puncture_s) -> dict:
    """The cells with the event-window and hold cells recomputed from the same runs under ``reading``."""
    cells = dict(result.cells)
    for name in table3.CONTROLLERS:
        run = result.runs[name]["biomechanics"]
        cells[(EVENT, name)], cells[(HOLD, name)] = table3_profile.cells(
            run.t_s, run.T_ref_Nmm, run.T_Nmm, phases, puncture_s, reading)
    return cells


def line(label: str, cells: dict) -> str:
    s = table3.score(cells)
    row = lambda metric: " / ".join(  # noqa: E731
        f"{cells[(metric, n)]:6.2f}{'*' if table3.within(cells[(metric, n)], metric, n) else ' '}"
        for n in table3.CONTROLLERS)
    return f"{label:<38}{row(EVENT):>27}{row(HOLD):>27}   {s.matched:>2}/27 {s.held_out_matched:>2}/17 {s.sign_matches}/9"


def main() -> None:
    started = time.perf_counter()
    args, plant, hhc, options = table3.study_from_command_line(__doc__.splitlines()[0], "table3_readings")
    default = table3_profile.DEFAULT
    result = table3.evaluate(plant, hhc, **options)
    refs = table3.references(plant.dt_s)
    phases, puncture_s = refs["_phases"], refs["_puncture_s"]
    paper = lambda metric: " / ".join(f"{table3.paper(metric, n):6.2f} " for n in table3.CONTROLLERS)  # noqa: E731
    print(f"Biomechanics readings on {args.actuator}, HHC {args.hhc}, seed {args.seed}; puncture at {puncture_s:.3f} s; "
          f"default {default}; * = within +-30 %")
    print(f"{'reading':<38}{'event window PID/FF-PI/HHC':>27}{'hold PID/FF-PI/HHC':>27}   within held sign")
    print(f"{'paper':<38}{paper(EVENT):>27}{paper(HOLD):>27}")
    print(line("default", result.cells))
    print("\nevent window: start before the drop, total length")
    for before, length in WINDOWS_S:
        reading = dataclasses.replace(default, window_before_s=before, window_after_s=length - before)
        start = f"{1e3 * before:.0f} ms before" if before else "at the drop"
        print(line(f"  {start}, {1e3 * length:.0f} ms", rescored(result, reading, phases, puncture_s)))
    transient_s = float(np.sum(phases == "puncture")) * plant.dt_s  # the needle model's puncture transient
    for before, margin, label in ((0.0, 0.0, "the puncture phase"), (0.05, 0.05, "the puncture phase +-50 ms")):
        reading = dataclasses.replace(default, window_before_s=before, window_after_s=transient_s + margin)
        print(line(f"  {label} ({1e3 * (transient_s + before + margin):.0f} ms)",
                   rescored(result, reading, phases, puncture_s)))
    print("\nhold window: skip after the hold's start")
    for skip in HOLD_SKIPS_S:
        reading = dataclasses.replace(default, hold_skip_s=skip)
        print(line(f"  skip {skip:g} s", rescored(result, reading, phases, puncture_s)))
    print("\npuncture drop spread over (a new run each; default windows)")
    for drop in DROPS_S:
        reading = dataclasses.replace(default, drop_s=drop)
        print(line(f"  drop {1e3 * drop:.0f} ms", table3.evaluate(plant, hhc, reading=reading, **options).cells))
    print("\npuncture drop ending at the insertion level (drop_to = insertion; a new run each)")
    for drop in (0.0, 0.05):
        reading = dataclasses.replace(default, drop_to="insertion", drop_s=drop)
        print(line(f"  to insertion, drop {1e3 * drop:.0f} ms",
                   table3.evaluate(plant, hhc, reading=reading, **options).cells))
    print(f"\nwall time {time.perf_counter() - started:.1f} s")


if __name__ == "__main__":
    main()
