"""Interactive rendering: play speed, the exported C step's time per call, angle-to-torque latency.

    python benchmarks/interactive.py [--calls 200000] [--runs 3]

1. ``play`` speed: a 2-minute needle session (insert 8 mm at 0.1 mm/s, hold 20 s, retract at
   0.3 mm/s) and the syringe case's default session, in simulated seconds per wall second
   (the whole world rolled in generated C); and the plain reference loop on the first 10 s,
   for the ratio. The first run of a case builds its C (cached afterwards): timed apart.
2. The C step (``export-c --interactive``) of the needle and the syringe case: ns per call,
   built with -O2 and timed with CLOCK_MONOTONIC over a knob turning at a constant speed
   (the tissue answering at every sample), median and maximum over ``--runs`` runs.
3. Angle-to-torque latency: two replays of one insertion through the interactive step, the
   second with the encoder 0.2 mm deeper from sample k0 on; the periods until the duty
   differs, and until the actuator model's shaft torque has made half of its change.
4. The C rig's tick with the interactive infusion step linked in (rig_c/bench/timing.c built
   with INTERACTIVE_DIR): ns per tick of a configured session, the knob turning (goal ≤ 25 µs).
5. rig-sim in interactive mode (``--rig-seconds``, 60 by default, 0 skips): the rig's loop in
   this process (its own thread, real-time priority where granted), a host process running
   ``stream needle_interactive --interactive`` against it, the virtual operator turning the
   knob; the loop period p50/p99 and the deadline misses (period > 1.5 ms), per engine.

    python benchmarks/interactive.py --only-rig --rig-seconds 20   # sections 4 and 5 only
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bio2haptic.cases import load_case  # noqa: E402
from bio2haptic.interactive import play  # noqa: E402
from bio2haptic.interactive.export_c import export_interactive_c  # noqa: E402
from bio2haptic.interactive.operator import PARAMETER_DIR, load_operator  # noqa: E402
from bio2haptic.knob import load_knob  # noqa: E402

TWO_MINUTES = "program = [[1.0, -0.001], [90.0, 0.008], [20.0, 0.008], [9.0, 0.0053]]"
TIMING_MAIN = r"""
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "interactive.h"

int main(int argc, char **argv) {
    static b2h_interactive session;
    b2h_output output;
    long calls = atol(argv[1]), k;
    double turns = atof(argv[2]), sink = 0.0, omega = 2.0 * 3.14159265358979 * turns / 20.0;
    struct timespec start, end;
    b2h_interactive_init(&session);
    clock_gettime(CLOCK_MONOTONIC, &start);
    for (k = 0; k < calls; ++k) {
        if (k % 20000 == 0) b2h_interactive_init(&session); /* a fresh 20 s session */
        b2h_interactive_step(&session, omega * 1e-3 * (k % 20000), omega, 80.0, &output);
        sink += output.alpha;
    }
    clock_gettime(CLOCK_MONOTONIC, &end);
    printf("%.1f %g\n", ((end.tv_sec - start.tv_sec) * 1e9 + (end.tv_nsec - start.tv_nsec)) / calls, sink);
    return 0;
}
"""


def play_speed(folder: Path) -> None:
    text = (PARAMETER_DIR / "hand_default.toml").read_text()
    line = next(line for line in text.splitlines() if line.startswith("program ="))
    sessions = {"needle_interactive": text.replace(line, TWO_MINUTES), "infusion_interactive": None}
    for name, operator_text in sessions.items():
        case = load_case(name)
        if operator_text is None:
            operator = load_operator("hand_syringe")
        else:
            (folder / "two_minutes.toml").write_text(operator_text)
            operator = load_operator(folder / "two_minutes.toml")
        first = time.perf_counter()
        played = play.simulate(case, operator)
        first = time.perf_counter() - first
        again = time.perf_counter()
        played = play.simulate(case, operator)
        again = time.perf_counter() - again
        simulated = played.report["simulated_s"]
        print(f"play {name}: {simulated:.1f} s simulated; loop {played.report['real_time_factor']:.0f}x real time, "
              f"with the report {simulated / again:.0f}x ({again:.2f} s); first run incl. building the C "
              f"{first:.2f} s")
        short = load_operator(folder / "two_minutes.toml") if operator_text else operator
        if operator_text is not None:
            ten = text.replace(line, "program = [[1.0, -0.001], [9.0, 0.004]]")
            (folder / "ten.toml").write_text(ten)
            short = load_operator(folder / "ten.toml")
            reference = play.simulate(case, short, engine="python").report
            rolled = play.simulate(case, short).report
            print(f"  reference loop (plain Python around the compiled step) on 10 s: "
                  f"{reference['real_time_factor']:.1f}x real time; rolled world {rolled['real_time_factor']:.0f}x: "
                  f"{rolled['real_time_factor'] / reference['real_time_factor']:.0f} times faster")


def c_step_time(folder: Path, calls: int, runs: int) -> None:
    compiler = shutil.which(os.environ.get("CC", "cc")) or shutil.which("gcc")
    if compiler is None:
        print("C step: no C compiler on this machine")
        return
    for name, turns in (("needle_interactive", 1.6), ("infusion_interactive", 4.0)):
        out = folder / name
        interactive = play.interactive_for(load_case(name))
        export_interactive_c(name, interactive, out)
        (out / "timing_main.c").write_text(TIMING_MAIN)
        binary = out / "timing"
        sources = [str(out / name) for name in ("timing_main.c", "interactive.c", "interactive_core.c")]
        built = subprocess.run([compiler, "-std=c99", "-O2", *sources, "-lm", "-o", str(binary)],
                               capture_output=True, text=True)
        if built.returncode != 0:
            sys.exit(f"building the timing program failed:\n{built.stderr}")
        times = [float(subprocess.run([str(binary), str(calls), str(turns)], check=True, capture_output=True,
                                      text=True).stdout.split()[0]) for _ in range(runs)]
        print(f"C step {name} ({interactive.mode}, state {len(interactive.initial_state())}): median "
              f"{np.median(times) / 1e3:.2f} us per call, max of runs {max(times) / 1e3:.2f} us "
              f"({calls} calls x {runs} runs, -O2)")


def latency() -> None:
    """Two replays of the same insertion, one with the encoder 0.2 mm deeper from sample k0 on."""
    interactive = play.interactive_for(load_case("needle_interactive"))
    plant, driver, dt = load_knob().plant, interactive.driver, interactive.dt_s
    z = np.arange(-0.001, 0.005, 0.002 * dt)  # 2 mm/s
    k0 = int(np.searchsorted(z, 0.003))  # past the pia, in white matter
    theta = driver.angle_rad(z)
    omega = np.full(z.size, 0.002 / driver.m_per_rad)
    measured = interactive.replay(theta, omega, np.zeros(z.size))["T_cmd_Nmm"]  # as if tracked exactly
    shifted = theta + (np.arange(z.size) >= k0) * driver.angle_rad(driver.z0_m + 0.0002)
    runs = [interactive.replay(angle, omega, measured) for angle in (theta, shifted)]
    answered = np.flatnonzero(np.abs(runs[1]["alpha"][k0:] - runs[0]["alpha"][k0:]) > 1e-9)
    torques = [plant.simulate(run["alpha"], omega, seed=None).T_true_Nmm for run in runs]
    change = torques[1][k0:] - torques[0][k0:]
    half = np.flatnonzero(np.abs(change) >= 0.5 * np.abs(change[min(200, change.size - 1)]))
    print(f"latency: encoder 0.2 mm deeper from sample {k0} (F {runs[0]['F_N'][k0]:.3f} -> {runs[1]['F_N'][k0]:.3f} N, "
          f"T_ref {runs[0]['T_ref_Nmm'][k0]:.1f} -> {runs[1]['T_ref_Nmm'][k0]:.1f} N mm): the duty answers in period "
          f"+{answered[0] if answered.size else 'never'} (the step runs in the period that reads the encoder, so the "
          f"duty is out within that 1 ms period); the shaft torque of the actuator model makes half its change "
          f"after {half[0] if half.size else 'never'} ms (coil L/R, eddy and fluid lags)")


def c_rig_interactive_tick(folder: Path) -> None:
    from bio2haptic.rig import c_build

    reason = c_build.unavailable()
    if reason is not None:
        print(f"4. C rig with the interactive step: not built ({reason})")
        return
    step = folder / "infusion_step"
    export_interactive_c("infusion_interactive", play.interactive_for(load_case("infusion_interactive")), step)
    made = subprocess.run(["make", "-C", str(c_build.RIG_C), f"O={folder / 'rig'}", f"PYTHON={sys.executable}",
                           f"INTERACTIVE_DIR={step}", "bench"], capture_output=True, text=True)
    if made.returncode != 0:
        sys.exit(f"building rig_c with the interactive step failed:\n{made.stdout}{made.stderr}")
    timing = subprocess.run([str(folder / "rig" / "rig_timing")], capture_output=True, text=True, check=True)
    print("4. C rig per call (-O2; goal: tick <= 25 us with the interactive infusion step):")
    for line in timing.stdout.splitlines():
        if line.startswith("tick"):
            print(f"   {line}")


def rig_sim_interactive(folder: Path, seconds: float) -> None:
    import threading

    from bio2haptic.rig.simulator import UdpRig, timing_summary

    knob = load_knob()
    needle = play.interactive_for(load_case("needle_interactive"))
    key = os.urandom(32).hex().encode()
    environment = {**os.environ, "BIO2HAPTIC_RIG_KEY": key.decode(),
                   "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    print(f"5. rig-sim --interactive needle_interactive, a {seconds:g} s session streamed by a host process:")
    for engine in ("python", "c"):
        rig = UdpRig(key, knob.controller("hhc"), knob.plant, engine=engine, interactive=needle,
                     operator=load_operator("hand_default"))
        stop = threading.Event()
        thread = threading.Thread(target=lambda: rig.run(should_stop=stop.is_set, realtime=True), daemon=True)
        thread.start()
        since = len(rig.counters.periods_s)
        host = subprocess.run([sys.executable, "-m", "bio2haptic", "stream", "needle_interactive", "--interactive",
                               "--rig", f"udp://127.0.0.1:{rig.address[1]}", "--seconds", str(seconds), "--force",
                               "--record", str(folder / f"{engine}.csv"), "--out", str(folder / engine)],
                              env=environment, capture_output=True, text=True)
        periods = list(rig.counters.periods_s)[since:]  # from the host's start to its end
        stop.set()
        thread.join()
        rig.close()
        session = [line for line in host.stdout.splitlines() if line.startswith("session")]
        summary = timing_summary(periods)
        late = int(np.sum(np.asarray(periods) > 1.5e-3))
        print(f"   {engine:<6} period p50 {summary['period_p50_ms']:.3f} ms, p99 "
              f"{np.percentile(periods, 99) * 1e3:.3f} ms, max {max(periods) * 1e3:.2f} ms; deadline misses "
              f"{late} of {len(periods)} periods ({100 * late / len(periods):.2f} %); real-time "
              f"{'granted' if rig.realtime else 'not granted'}; host: {(session or [host.stderr.strip()[-200:]])[0]}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=200_000, help="C step calls per run (default 200000)")
    parser.add_argument("--runs", type=int, default=3, help="runs of the C timing (default 3)")
    parser.add_argument("--rig-seconds", type=float, default=60.0,
                        help="length of the rig-sim interactive session (default 60; 0 skips it)")
    parser.add_argument("--only-rig", action="store_true", help="sections 4 and 5 only")
    args = parser.parse_args()
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    with tempfile.TemporaryDirectory() as scratch:
        folder = Path(scratch)
        if not args.only_rig:
            play_speed(folder)
            c_step_time(folder, args.calls, args.runs)
            latency()
        c_rig_interactive_tick(folder)
        if args.rig_seconds > 0:
            rig_sim_interactive(folder, args.rig_seconds)


if __name__ == "__main__":
    main()
