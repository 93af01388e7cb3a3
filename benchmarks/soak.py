"""The 1.5-h soak: HHC on a periodic reference with the thermal model on.

    python benchmarks/soak.py [--minutes 90]

Prints the coil and housing temperature rise, the span factor g_ff over time, the
tracking RMSE in the first and the last 10 minutes, and the speed of the compiled closed
loop (simulated time / wall time), measured beside a plain Python loop of the same model
on the first 20 s (the two must agree to 1e-9 in duty). The same speed check is then run on
the calibrated twin (mrf_knob_calibrated) with every rig mechanism of the plant switched on.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from bio2haptic.actuator.parameters import load_actuator_parameters
from bio2haptic.actuator.plant import ActuatorModel, load_actuator_model
from bio2haptic.control.hhc import load_hhc_parameters
from bio2haptic.identify import identify_tables, model_sweeps
from bio2haptic.loop import ClosedLoop, make_controller

DT = 1e-3
BLOCK_S = 60.0
RIG_MECHANISMS = ("shaft_ripple", "drive_speed_ripple", "sensor_delay", "driver_dead_time", "duty_quantisation",
                  "flux_inductance", "transducer_noise", "driveline_mode")


def reference(t_s: np.ndarray) -> np.ndarray:
    """Periodic reference: 150 ± 100 N·mm at 0.5 Hz."""
    return 150.0 + 100.0 * np.sin(2 * np.pi * 0.5 * t_s)


def speed(loop: ClosedLoop, omega_rad_s: float, check_s: float = 20.0, run_s: float = 600.0):
    """(compiled x real time, plain Python x real time, max duty difference over check_s)."""
    check_t = np.arange(0.0, check_s, DT)
    started = time.perf_counter()
    plain = loop.simulate(reference(check_t), omega_rad_s, seed=11, engine="python")
    plain_rate = check_t.size * DT / (time.perf_counter() - started)
    fast = loop.simulate(reference(check_t), omega_rad_s, seed=11, engine="compiled")
    agreement = float(np.max(np.abs(fast.alpha - plain.alpha)))
    t = np.arange(0.0, run_s, DT)  # the compiled step alone, as in the soak (no table built)
    inputs = np.vstack([reference(t), np.full(t.size, omega_rad_s), np.random.default_rng(11).standard_normal(t.size)])
    state = loop.initial_state(omega_rad_s)
    started = time.perf_counter()
    loop.compiled.run(state, inputs)
    return run_s / (time.perf_counter() - started), plain_rate, agreement


def rig_speed() -> None:
    """The speed check on the calibrated twin with every rig mechanism on."""
    twin = load_actuator_model("mrf_knob_calibrated")
    plant = ActuatorModel(twin.parameters, mechanisms=twin.mechanisms | set(RIG_MECHANISMS))
    parameters = load_hhc_parameters().values
    omega = plant.parameters.drive_speed_rad_s
    tables = identify_tables(model_sweeps(plant, omega_rad_s=omega), torque_min_Nmm=parameters.torque_min_Nmm)
    loop = ClosedLoop(make_controller("hhc", parameters, tables), plant)
    compiled, plain, agreement = speed(loop, omega)
    print(f"\nrig twin (mrf_knob_calibrated, on: {', '.join(sorted(plant.mechanisms))}):")
    print(f"closed-loop step: {loop.step_function.n_instructions()} instructions")
    print(f"speed: compiled loop {compiled:8.0f}x real time (600 s); plain Python loop {plain:6.1f}x real time; "
          f"ratio {compiled / plain:.0f}x; duty agreement over 20 s {agreement:.1e}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=90.0)
    minutes = parser.parse_args().minutes
    plant = ActuatorModel(load_actuator_parameters().values)
    parameters = load_hhc_parameters().values
    tables = identify_tables(model_sweeps(plant), torque_min_Nmm=parameters.torque_min_Nmm)
    loop = ClosedLoop(make_controller("hhc", parameters, tables), plant)
    columns = list(loop.columns)
    pick = {name: columns.index(name) for name in ("T_ref_Nmm", "T_Nmm", "alpha", "coil_C", "housing_C", "span")}

    check_t = np.arange(0.0, 20.0, DT)
    started = time.perf_counter()
    plain = loop.simulate(reference(check_t), seed=11, engine="python")
    plain_rate = check_t.size / (time.perf_counter() - started)
    fast = loop.simulate(reference(check_t), seed=11, engine="compiled")
    agreement = float(np.max(np.abs(fast.alpha - plain.alpha)))

    rng = np.random.default_rng(11)
    state = loop.initial_state(1.0)
    blocks = int(round(minutes * 60.0 / BLOCK_S))
    per_block = int(round(BLOCK_S / DT))
    minute_rmse, span, coil, housing = [], [], [], []
    started = time.perf_counter()
    for block in range(blocks):
        t = (block * per_block + np.arange(per_block)) * DT
        inputs = np.vstack([reference(t), np.ones(per_block), rng.standard_normal(per_block)])
        outputs, state = loop.compiled.run(state, inputs)
        error = outputs[pick["T_Nmm"]] - outputs[pick["T_ref_Nmm"]]
        minute_rmse.append(float(np.sqrt(np.mean(error**2))))
        span.append(float(outputs[pick["span"], -1]))
        coil.append(float(outputs[pick["coil_C"], -1]))
        housing.append(float(outputs[pick["housing_C"], -1]))
    wall = time.perf_counter() - started
    simulated = blocks * BLOCK_S
    print(f"closed-loop step (nominal knob): {loop.step_function.n_instructions()} instructions")
    ambient = plant.parameters.ambient_temperature_C

    print(f"soak: HHC, 150 +- 100 N mm at 0.5 Hz, {simulated / 60:.0f} min simulated, thermal model on")
    print(f"housing (coil side) rise   {housing[-1] - ambient:6.2f} C   (seed paper: about 2.5 C in 1.5 h)")
    print(f"coil rise                  {coil[-1] - ambient:6.2f} C")
    for label, index in [("after 1 min", 0), ("after 30 min", min(29, blocks - 1)), ("at the end", blocks - 1)]:
        print(f"span factor g_ff {label:<13} {span[index]:.4f}")
    first, last = np.sqrt(np.mean(np.square(minute_rmse[:10]))), np.sqrt(np.mean(np.square(minute_rmse[-10:])))
    print(f"tracking RMSE first 10 min {first:6.2f} N mm, last 10 min {last:6.2f} N mm")
    print(f"\nspeed: compiled loop {simulated / wall:8.0f}x real time ({wall:.2f} s for {simulated:.0f} s; "
          f"C compiled: {loop.compiled.compiled})")
    print(f"       plain Python loop {plain_rate * DT:6.1f}x real time; ratio {simulated / wall / (plain_rate * DT):.0f}x; "
          f"duty agreement over 20 s {agreement:.1e}")
    rig_speed()


if __name__ == "__main__":
    main()
