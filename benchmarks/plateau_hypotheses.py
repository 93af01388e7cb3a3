"""Which plant physics makes the feedback baselines lose the plateau while the HHC keeps it (Table III)?

    python benchmarks/plateau_hypotheses.py [--actuator mrf_knob_calibrated] [--seed 7]

The rig's plateaus rank PID 6.39 > FF-PI 4.68 > HHC 2.02 N·mm (steady-state RMSE). A disturbance
of the plant's output (noise, angle-locked ripple) would cost the weak-feedback HHC the most,
so every hypothesis is screened on a *quiet* twin: the set with the reading's noise at the
DYN-200 class (1 N·mm is 0.1 % of a 1 N·m range: 0.8 white + 0.5 ahead of the filter) and
the shaft ripple small (1 N·mm, 0.5 % run-out). Each row switches one candidate on (a plant
mechanism or parameter, or a baseline tuning) and prints the plateau cells of the three
controllers beside the paper, the overshoots and the Table III score.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys

from bio2haptic import table3
from bio2haptic.actuator.parameters import load_baseline_setup
from bio2haptic.actuator.plant import load_actuator_model
from bio2haptic.control.hhc import load_hhc_parameters
from kernel.validation import ParameterError

QUIET = {"sensor_noise_Nmm": 0.8, "transducer_noise_Nmm": 0.5, "seal_ripple_Nmm": 1.0, "runout_torque_share": 0.005}
# label -> (mechanisms switched on, parameter values, evaluate() options); sources in docs/actuator-model.md
HYPOTHESES = {
    "quiet twin": ((), {}, {}),
    "NI 9239 at 1.6 kS/s: 23.8 ms delay": ((), {"sensor_delay_s": 0.0238}, {}),
    "duty in whole percent": (("duty_quantisation",), {"duty_resolution": 0.01}, {}),
    "driver dead time 2 us": (("driver_dead_time",), {"driver_dead_time_s": 2e-6}, {}),
    "sensor filter 15 Hz": ((), {"sensor_bandwidth_Hz": 15.0}, {}),
    "rate-dependent hysteresis": (("rate_dependent_hysteresis",), {}, {}),
    "run-out 5 % (ripple ~ field)": ((), {"runout_torque_share": 0.05}, {}),
    "baselines: SIMC tau_c = 0.2 theta": ((), {}, {"closed_loop_factors": {"pid": 0.2, "ffpi": 0.2}}),
    "baselines: Ziegler-Nichols": ((), {}, {"tuning": "ziegler-nichols", "closed_loop_factors": None}),
    "baselines: no slew anti-windup": ((), {}, {"slew_anti_windup": False}),
    "driveline mode (the set's values)": (("driveline_mode",), {}, {}),
    "driveline mode 30 Hz, zeta 0.05": (("driveline_mode",), {"driveline_mode_Hz": 30.0,
                                                                "driveline_damping_ratio": 0.05}, {}),
    "driveline mode 20 Hz, zeta 0.1": (("driveline_mode",), {"driveline_mode_Hz": 20.0,
                                                               "driveline_damping_ratio": 0.1}, {}),
}
SS, OVER = "square steady-state RMSE [N mm]", "square overshoot [N mm]"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--actuator", default="mrf_knob_calibrated")
    parser.add_argument("--seed", type=int, default=7)
    args = parser.parse_args()
    try:
        base = load_actuator_model(args.actuator)
        setup = load_baseline_setup(args.actuator)
    except (ParameterError, OSError) as error:
        print(f"plateau_hypotheses: error: {error}", file=sys.stderr)
        raise SystemExit(2)
    quiet = dataclasses.replace(base, mechanisms=base.mechanisms - {"driveline_mode"},
                                parameters=dataclasses.replace(base.parameters, **QUIET))
    hhc = load_hhc_parameters().values
    defaults = {"tuning": "simc", "closed_loop_factors": setup.get("closed_loop_factors"),
                "slew_anti_windup": setup.get("slew_anti_windup", False)}
    print(f"Plateau hypotheses on the quiet twin of {args.actuator} ({QUIET}), seed {args.seed}")
    print(f"{'hypothesis':<36}{'SS RMSE PID / FF-PI / HHC':>28}{'overshoot PID / FF-PI / HHC':>30}"
          f"{'within':>8}{'held':>6}{'sign':>6}")
    paper = lambda metric: " / ".join(f"{table3.paper(metric, n):.2f}" for n in table3.CONTROLLERS)  # noqa: E731
    print(f"{'paper':<36}{paper(SS):>28}{paper(OVER):>30}")
    for label, (mechanisms, values, options) in HYPOTHESES.items():
        plant = dataclasses.replace(quiet, mechanisms=quiet.mechanisms | set(mechanisms),
                                    parameters=dataclasses.replace(quiet.parameters, **values))
        result = table3.evaluate(plant, hhc, seed=args.seed, **{**defaults, **options})
        s = table3.score(result.cells)
        row = lambda metric: " / ".join(f"{v:.2f}" for v in result.row(metric))  # noqa: E731
        print(f"{label:<36}{row(SS):>28}{row(OVER):>30}{s.matched:>5}/27{s.held_out_matched:>3}/17"
              f"{s.sign_matches:>4}/9")


if __name__ == "__main__":
    main()
