"""How much of the sensor's noise each controller feeds back into its plateau error, on the knob's twin.

    python benchmarks/noise_sensitivity.py [--actuator mrf_knob_calibrated] [--transducer-noise 1.0]
                                           [--gain-factors 1,3,5]

A constant 150 N·mm reference for 12 s on the twin with every disturbance off (no shaft
ripple, no drive-speed ripple), so the only excitation is the torque reading's noise (white
readout noise, and with ``--transducer-noise`` the bridge's noise ahead of the DYN-200
filter). Printed per controller: the measured error's RMS (what Table III's steady-state
and hold cells measure), the shaft torque's RMS, and the measured error's spectrum relative
to the HHC's (Welch): |S_controller/S_HHC|, the ratio of the loops' sensitivities to a
disturbance on the reading. The rig's plateaus (Table III) have PID 6.39 and HHC 2.02 N·mm
steady-state RMSE, a ratio of 3.2; a measurement-side cause can give that ratio only where
this one reaches it. ``--gain-factors`` repeats the PID with its SIMC gain multiplied.
"""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np
from scipy.signal import welch

from bio2haptic import table3
from bio2haptic.actuator.plant import load_actuator_model
from bio2haptic.control.hhc import load_hhc_parameters
from bio2haptic.identify import identify_tables, model_sweeps
from bio2haptic.loop import ClosedLoop, make_controller

SECONDS, SKIP_S, LEVEL_NMM = 12.0, 2.0, 150.0
BANDS_HZ = (1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0, 128.0)


def plateau(plant, hhc, tables, name, gains, seed):
    reference = np.full(int(SECONDS / plant.dt_s), LEVEL_NMM)
    run = ClosedLoop(make_controller(name, hhc, tables, gains), plant).simulate(
        reference, plant.parameters.drive_speed_rad_s, seed=seed)
    skip = int(SKIP_S / plant.dt_s)
    error = (run.T_Nmm - run.T_ref_Nmm).to_numpy()[skip:]
    shaft = run.T_true_Nmm.to_numpy()[skip:]
    frequency, power = welch(error - error.mean(), fs=1.0 / plant.dt_s, nperseg=1024)
    return np.sqrt(np.mean(error ** 2)), float(np.std(shaft)), frequency, power


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--actuator", default="mrf_knob_calibrated")
    parser.add_argument("--transducer-noise", type=float, default=0.0, help="bridge noise RMS after the filter [N mm]")
    parser.add_argument("--gain-factors", default="1,3,5", help="PID gain multiples of its SIMC gain")
    parser.add_argument("--seed", type=int, default=3)
    args = parser.parse_args()
    base = load_actuator_model(args.actuator)
    mechanisms = base.mechanisms - {"shaft_ripple", "drive_speed_ripple"}
    if args.transducer_noise > 0:
        mechanisms = mechanisms | {"transducer_noise"}
    plant = dataclasses.replace(base, mechanisms=mechanisms, parameters=dataclasses.replace(
        base.parameters, transducer_noise_Nmm=args.transducer_noise))
    hhc = load_hhc_parameters().values
    tables = identify_tables(model_sweeps(plant, omega_rad_s=plant.parameters.drive_speed_rad_s),
                             torque_min_Nmm=hhc.torque_min_Nmm, source="model sweeps")
    gains = table3.baseline_gains(plant, hhc, tables, "simc")
    print(f"{args.actuator}, plateau {LEVEL_NMM:g} N mm, readout noise {plant.parameters.sensor_noise_Nmm:g} N mm, "
          f"bridge noise {args.transducer_noise:g} N mm, no ripple; SIMC gains")
    _, _, frequency, hhc_power = plateau(plant, hhc, tables, "hhc", None, args.seed)
    rows = [("hhc", None, "HHC (Table II)"), ("ffpi", gains["ffpi"], "FF-PI (SIMC)")]
    for factor in (float(text) for text in args.gain_factors.split(",")):
        scaled = dataclasses.replace(gains["pid"], proportional_per_Nmm=gains["pid"].proportional_per_Nmm * factor)
        rows.append(("pid", scaled, f"PID (SIMC Kc x{factor:g})"))
    print(f"{'controller':<22}{'error RMS':>10}{'shaft sd':>10}  |S/S_HHC| at " +
          " ".join(f"{band:>5g}" for band in BANDS_HZ) + " Hz   peak")
    for name, own, label in rows:
        rms, shaft, _, power = plateau(plant, hhc, tables, name, own, args.seed)
        ratio = np.sqrt(power / hhc_power)
        at = [ratio[np.argmin(np.abs(frequency - band))] for band in BANDS_HZ]
        peak = int(np.argmax(ratio[1:])) + 1
        print(f"{label:<22}{rms:10.3f}{shaft:10.3f}  {'':13}" + " ".join(f"{value:5.2f}" for value in at)
              + f"   {ratio[peak]:.2f} at {frequency[peak]:.1f} Hz")


if __name__ == "__main__":
    main()
