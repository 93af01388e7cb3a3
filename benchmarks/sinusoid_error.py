"""What Table III's sinusoid cell is made of on the twin: start-up, amplitude, lag, ripple.

    python benchmarks/sinusoid_error.py [--actuator mrf_knob_calibrated] [--hhc hhc_table2_zero_rate]
                                        [--seed 7]

The sinusoid (150 + 100 sin(2π·0.5 t) N mm, 10 s) is split by ``bio2haptic.sine_error``: the
first period (start-up from rest) and the four after it, whose error splits exactly into
offset, in-phase (amplitude), quadrature (lag) and residual parts; the residual's power is
shown by band (the shaft's 2 Hz ripple falls in 1.75-2.25 Hz). Then the HHC's cell on the
twin with one rig mechanism or one HHC layer changed at a time.
"""

from __future__ import annotations

import dataclasses
import time

from bio2haptic import table3
from bio2haptic.sine_error import BANDS_HZ, sine_error_parts

SINE = "sinusoid RMSE [N mm]"
FREQUENCY_HZ, SETTLE_S = 0.5, 2.0  # table3.references: 0.5 Hz; one period of start-up


def header() -> str:
    bands = "".join(f"{f'{lo:g}-{hi:g} Hz':>13}" for lo, hi in BANDS_HZ)
    return (f"{'run':<34}{'RMSE':>7}{'start-up':>9}{'steady':>8}{'offset':>8}{'ampl.':>7}{'lag':>7}"
            f"{'A':>7}{'lag ms':>8}{'resid.':>8}  |{bands}  (residual power by band)")


def row(label: str, run) -> str:
    p = sine_error_parts(run.t_s, run.T_ref_Nmm, run.T_Nmm, FREQUENCY_HZ, SETTLE_S)
    bands = "".join(f"{100 * p.residual_bands[band]:12.1f}%" for band in BANDS_HZ)
    return (f"{label:<34}{p.rmse_Nmm:7.2f}{p.start_up_rmse_Nmm:9.2f}{p.steady_rmse_Nmm:8.2f}{p.offset_Nmm:8.2f}"
            f"{p.in_phase_Nmm:7.2f}{p.quadrature_Nmm:7.2f}{p.amplitude_Nmm:7.2f}{1e3 * p.lag_s:8.1f}"
            f"{p.residual_Nmm:8.2f}  |{bands}")


def main() -> None:
    started = time.perf_counter()
    args, plant, hhc, options = table3.study_from_command_line(__doc__.splitlines()[0], "sinusoid_error")
    result = table3.evaluate(plant, hhc, **options)
    print(f"Sinusoid error parts on {args.actuator}, HHC {args.hhc}, seed {args.seed} (RMS parts in N mm; "
          f"steady² = offset² + ampl.² + lag² + resid.²; RMSE² = {SETTLE_S / 10:.1f}·start-up² + "
          f"{1 - SETTLE_S / 10:.1f}·steady²); paper PID / FF-PI / HHC: "
          + " / ".join(f"{table3.paper(SINE, n):.2f}" for n in table3.CONTROLLERS))
    print(header())
    for name in table3.CONTROLLERS:
        print(row(table3.LABELS[name], result.runs[name]["sinusoid"]))

    p = plant.parameters
    plants = {f"-{m}": dataclasses.replace(plant, mechanisms=plant.mechanisms - {m})
              for m in ("shaft_ripple", "drive_speed_ripple", "sensor_delay", "driveline_mode", "hysteresis")
              if m in plant.mechanisms}
    plants["no noise"] = dataclasses.replace(plant, mechanisms=plant.mechanisms - {"transducer_noise"},
                                             parameters=dataclasses.replace(p, sensor_noise_Nmm=0.0))
    print("\nHHC with one rig mechanism off (tables re-identified on that plant, baselines' gains as above)")
    for label, variant in plants.items():
        run = table3.evaluate(variant, hhc, gains=result.gains, controllers=("hhc",), **options).runs["hhc"]
        print(row(f"HHC, {label}", run["sinusoid"]))
    layers = {
        "feedforward + PI only": dataclasses.replace(hhc, hysteresis_scale=0.0, smc_gain=0.0, span_gain=0.0),
        "no hysteresis layer": dataclasses.replace(hhc, hysteresis_scale=0.0),
        "no sliding-mode term": dataclasses.replace(hhc, smc_gain=0.0),
        "eta_ff = 1": dataclasses.replace(hhc, feedforward_scale=1.0),
        "K_c x 3": dataclasses.replace(hhc, pi_gain_per_Nmm=3.0 * hhc.pi_gain_per_Nmm),
    }
    print("\nHHC with one layer changed (Algorithm 1, Table II otherwise)")
    for label, own in layers.items():
        run = table3.evaluate(plant, hhc, gains=result.gains, controllers=("hhc",), hhc_parameters=own,
                              **options).runs["hhc"]
        print(row(f"HHC, {label}", run["sinusoid"]))
    print(f"\nwall time {time.perf_counter() - started:.1f} s")


if __name__ == "__main__":
    main()
