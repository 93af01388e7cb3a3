"""Timing of the simulated rig's 1 kHz loop, its watchdog and its flood resistance; the C rig per call.

    python benchmarks/rig_timing.py [--engine c python] [--seconds 20] [--kills 100] [--flood-s 10] [--hogs 0]

1. Loop jitter: rig-sim's loop against the wall clock while a host process streams a
   sinusoid into it over loopback (period p50/p99/max, deadline misses over 1.5 ms).
2. Watchdog latency: a host process is killed (SIGKILL) at a random moment of its stream,
   ``--kills`` times; the latency is from the last reference block the rig received to
   the period in which it closed the session and set zero duty (the documented promise: 50 ms; the rig trips at 40 ms).
3. Flood: one local process sends garbage to the rig's public port at its top rate for
   ``--flood-s`` while a host process streams; completion, watchdog trips and the loop's
   period p99 with the flood, beside the run without it.
4. The C rig library (rig_c/, ``make bench``) on its own: time per ``b2h_rig_tick`` (with
   the HHC) and per ``b2h_rig_on_datagram`` (a keyed REFERENCE block, a stranger's
   datagram, garbage), each call timed with CLOCK_MONOTONIC; and the exported HHC step alone.
5. Each engine's receive and tick as rig-sim calls them (the C one through ctypes), on a
   virtual clock: what the engine costs the simulated rig, beside what it costs on a target.
6. With ``--console CASE`` (only this; needs Chromium and Selenium, as the console's tests
   do): the case streamed by ``bio2haptic stream`` and then by ``bio2haptic console`` with a
   headless Chromium page on its live view, each against a fresh ``rig-sim`` in its own process
   (as a demo runs it); for each, the rig loop's deadline misses, the samples played held
   because their reference came late, and how the stream ended.

1-3 run for each ``--engine``: the rig's protocol logic in Python (``RigCore``) or in the C
library through ctypes (``rig-sim --engine c``); the plant and the sockets are Python in both.
``--hogs N`` runs N busy processes (one per core for a loaded machine) during 1-3. The rig's
loop asks for real-time scheduling (SCHED_FIFO, granted to root), as a cRIO's timed loop
runs; ``--no-realtime`` measures it at normal priority.
The rig runs in this process; hosts, flooders and hogs in their own.
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import pandas as pd

from bio2haptic.control.export_c import export_c
from bio2haptic.knob import load_knob
from bio2haptic.loop import make_controller
from bio2haptic.rig import c_build
from bio2haptic.rig import protocol as p
from bio2haptic.rig.host import HostSession
from bio2haptic.rig.memory import VirtualLink
from bio2haptic.rig.simulator import ENGINES, SimulatedRig, UdpRig, timing_summary

KEY = b"benchmark-key-0123456789"
TIMING_MAIN = r"""
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <time.h>
#include "hhc.h"
int main(void) {
    hhc_state state; hhc_output output; struct timespec a, b; long i, n = 2000000; double sink = 0.0;
    hhc_init(&state);
    clock_gettime(CLOCK_MONOTONIC, &a);
    for (i = 0; i < n; ++i) { hhc_step(&state, 150.0 + 100.0 * ((i / 500) % 2), 148.0, &output); sink += output.alpha; }
    clock_gettime(CLOCK_MONOTONIC, &b);
    printf("%.4f %g\n", ((b.tv_sec - a.tv_sec) * 1e9 + (b.tv_nsec - a.tv_nsec)) / n, sink);
    return 0;
}
"""


HOST = """
import socket, sys, time
import numpy as np
from bio2haptic.rig.host import HostSession
port, seconds, key = int(sys.argv[1]), float(sys.argv[2]), bytes.fromhex(sys.argv[3])
t = np.arange(0.0, seconds, 1e-3)
session = HostSession(key, 100.0 - 80.0 * np.cos(2 * np.pi * 0.5 * t), answer_timeout_s=5.0)
link = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
link.settimeout(0.002)
started = time.perf_counter()
while not session.done:
    for datagram in session.poll(time.perf_counter() - started):
        link.sendto(datagram, ("127.0.0.1", session.session_port or port))
    try:
        datagram, _ = link.recvfrom(2048)
    except (socket.timeout, ConnectionRefusedError):
        continue
    for answer in session.receive(datagram, time.perf_counter() - started):
        link.sendto(answer, ("127.0.0.1", session.session_port or port))
    if session.phase == "stream" and session.running_since_s and not getattr(session, "said", False):
        print("streaming", flush=True)
        session.said = True
print(session.received, session.total, session.status.reason if session.status else -1, flush=True)
"""
FLOOD = """
import socket, sys, time
address, until = ("127.0.0.1", int(sys.argv[1])), time.perf_counter() + float(sys.argv[2])
garbage, sent = [bytes(n % 256 for n in range(size)) for size in (0, 1, 21, 60, 200)], 0
with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as link:
    while time.perf_counter() < until:
        for datagram in garbage:
            try:
                link.sendto(datagram, address)
            except OSError:
                pass
        sent += len(garbage)
print(sent, flush=True)
"""
HOG = "while True: pass"


def host_process(port: int, seconds: float) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", HOST, str(port), str(seconds), KEY.hex()], stdout=subprocess.PIPE,
                            text=True)


def wait_streaming(host: subprocess.Popen) -> None:
    line = host.stdout.readline()
    if line.strip() != "streaming":
        raise RuntimeError(f"the host process did not start streaming: {line!r}")


def period_summary(rig: UdpRig, since: int) -> dict:
    return timing_summary(list(rig.counters.periods_s)[since:])


def jitter(rig: UdpRig, seconds: float) -> None:
    since, misses = len(rig.counters.periods_s), rig.counters.deadline_misses
    host = host_process(rig.address[1], seconds)
    received, total, reason = host.communicate()[0].split()[-3:]
    summary = period_summary(rig, since)
    misses = rig.counters.deadline_misses - misses
    print(f"1. loop over {seconds:g} s with a host streaming ({received} of {total} samples recorded, rig reason "
          f"{reason}):")
    print(f"   period p50 {summary['period_p50_ms']:.4f} ms; jitter p50 {summary['jitter_p50_ms']:.4f} ms, "
          f"p99 {summary['jitter_p99_ms']:.4f} ms, max {summary['jitter_max_ms']:.3f} ms; deadline misses "
          f"{misses} of {summary['ticks']} ({100.0 * misses / summary['ticks']:.3f} %)")


def watchdog(rig: UdpRig, kills: int, rng: np.random.Generator) -> None:
    latencies = []
    for _ in range(kills):
        host = host_process(rig.address[1], 30.0)
        wait_streaming(host)
        time.sleep(rng.uniform(0.05, 0.5))
        host.send_signal(signal.SIGKILL)
        host.wait()
        deadline = time.perf_counter() + 5.0
        while rig.core.armed and time.perf_counter() < deadline:
            time.sleep(0.01)
        ended = rig.core.last_session
        if rig.core.armed or ended is None:
            raise RuntimeError("the rig did not end the session after the kill")
        latencies.append(1e3 * (ended.ended_s - ended.last_useful_s))  # the duty is zero from that tick on
    latencies = np.array(latencies)
    over = int(np.sum(latencies > 50.0))
    print(f"2. watchdog over {kills} kills: latency from the last reference received to zero duty "
          f"p50 {np.median(latencies):.1f} ms, p99 {np.percentile(latencies, 99):.1f} ms, max {latencies.max():.1f} ms; "
          f"over 50 ms: {over} of {kills}   goal: 0")


def flood(rig: UdpRig, seconds: float) -> None:
    since, misses = len(rig.counters.periods_s), rig.counters.deadline_misses
    dropped = rig.counters.dropped_malformed
    host = host_process(rig.address[1], seconds)
    wait_streaming(host)
    flooder = subprocess.Popen([sys.executable, "-c", FLOOD, str(rig.address[1]), str(seconds)],
                               stdout=subprocess.PIPE, text=True)
    received, total, reason = host.communicate()[0].split()[-3:]
    sent = int(flooder.communicate()[0])
    summary = period_summary(rig, since)
    print(f"3. flood of {sent / seconds:,.0f} garbage datagrams/s for {seconds:g} s at the public port: "
          f"{received} of {total} samples recorded ({100.0 * int(received) / int(total):.2f} %), rig reason {reason} "
          f"(5 = end, 1 = watchdog); the rig read and dropped {rig.counters.dropped_malformed - dropped:,}")
    print(f"   period p99 jitter {summary['jitter_p99_ms']:.4f} ms, max {summary['jitter_max_ms']:.3f} ms; deadline "
          f"misses {rig.counters.deadline_misses - misses} of {summary['ticks']}   goal: >= 99 % recorded, no trip")


def c_rig_per_call() -> None:
    """rig_c's own timing program (rig_c/bench/timing.c), built with its Makefile at -O2."""
    reason = c_build.unavailable()
    if reason is not None:
        print(f"4. C rig library: not built ({reason})")
        return
    with tempfile.TemporaryDirectory() as build:
        made = subprocess.run(["make", "-C", str(c_build.RIG_C), f"O={build}", f"PYTHON={sys.executable}", "bench"],
                              capture_output=True, text=True)
        if made.returncode != 0:
            sys.exit(f"building rig_c failed:\n{made.stdout}{made.stderr}")
        timing = subprocess.run([str(Path(build) / "rig_timing")], capture_output=True, text=True, check=True)
    print("4. C rig library per call (-O2, a running session with the HHC; goal: tick <= 5 us):")
    for line in timing.stdout.splitlines():
        print(f"   {line}")


def engine_per_call(plant, controller, seconds: float = 3.0) -> None:
    """Time per receive and per tick of each engine as rig-sim calls it (C: through ctypes), on a virtual clock."""
    print(f"5. per call as rig-sim makes it, a {seconds:g} s stream on a virtual clock (median / p99):")
    reference = 100.0 - 80.0 * np.cos(2 * np.pi * 0.5 * np.arange(0.0, seconds, 1e-3))
    for engine in ENGINES:
        if engine == "c" and c_build.unavailable() is not None:
            continue
        rig = SimulatedRig(KEY, controller, plant, engine=engine)
        core, spent = rig.core, {"receive": [], "tick": []}

        def timed(name, call):
            def run(*arguments):
                start = time.perf_counter()
                result = call(*arguments)
                spent[name].append(time.perf_counter() - start)
                return result
            return run

        core.receive, core.tick = timed("receive", core.receive), timed("tick", core.tick)
        VirtualLink(rig).stream(HostSession(KEY, reference))
        cost = {name: 1e6 * np.percentile(values, [50, 99]) for name, values in spent.items()}
        print(f"   {engine:6} receive {cost['receive'][0]:6.1f} / {cost['receive'][1]:6.1f} us, "
              f"tick {cost['tick'][0]:6.1f} / {cost['tick'][1]:6.1f} us ({len(spent['tick'])} ticks)")


def c_step(parameters, tables) -> None:
    compiler = shutil.which("cc") or shutil.which("gcc")
    if compiler is None:
        print("   HHC step alone: no C compiler on this machine")
        return
    with tempfile.TemporaryDirectory() as folder:
        folder = Path(folder)
        export_c(parameters, tables, folder)
        (folder / "timing_main.c").write_text(TIMING_MAIN)
        subprocess.run([compiler, "-std=c99", "-O2", str(folder / "timing_main.c"), str(folder / "hhc.c"),
                        str(folder / "hhc_core.c"), "-lm", "-o", str(folder / "timing")], check=True)
        nanoseconds = float(subprocess.run([str(folder / "timing")], capture_output=True, text=True,
                                           check=True).stdout.split()[0])
    print(f"   HHC step alone (exported, -O2): {nanoseconds:.1f} ns per call "
          f"({nanoseconds / 1e4:.4f} % of the 1 ms period)")


def loop_benchmarks(engine: str, options, plant, controller) -> None:
    rig = UdpRig(KEY, controller, plant, log_duty=True, engine=engine)
    done = threading.Event()
    worker = threading.Thread(target=lambda: rig.run(should_stop=done.is_set, realtime=options.realtime), daemon=True)
    worker.start()
    hogs = [subprocess.Popen([sys.executable, "-c", HOG]) for _ in range(options.hogs)]
    time.sleep(0.2)
    print(f"== rig-sim --engine {engine} in this process, hosts in their own; {options.hogs} busy processes on "
          f"{os.cpu_count()} cores; load average {os.getloadavg()[0]:.1f}; rig loop at real-time priority: "
          f"{'yes' if rig.realtime else 'no'}")
    try:
        jitter(rig, options.seconds)
        if options.kills:
            watchdog(rig, options.kills, np.random.default_rng(0))
        if options.flood_s:
            flood(rig, options.flood_s)
    finally:
        for hog in hogs:
            hog.kill()
        done.set()
        worker.join()
        rig.close()


def rig_process(command: list[str], key: Path) -> tuple[subprocess.Popen, str]:
    """``bio2haptic rig-sim`` in its own process, as a demo runs it: the rig's loop shares no interpreter."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    rig = subprocess.Popen([*command, "rig-sim", "--listen", f"127.0.0.1:{port}", "--key-file", str(key)],
                           stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    rig.stdout.readline()  # "rig-sim listening on ...": the socket is bound
    return rig, f"udp://127.0.0.1:{port}"


def stream_outcome(command: list[str], key: Path, run, recording) -> str:
    """One stream (``run(url)`` returns when it ended) against a fresh rig-sim; its misses and the held samples."""
    rig, url = rig_process(command, key)
    try:
        run(url)
    finally:
        rig.send_signal(signal.SIGINT)  # rig-sim prints its tick counts and jitter on Ctrl-C
        printed = rig.communicate(timeout=30)[0]
    counts = next(line for line in printed.splitlines() if line.startswith("ticks "))
    ticks, misses = counts.split(",")[:2]
    jitter_p99 = counts.rsplit("p99", 1)[1].strip()
    flags = pd.read_csv(recording())["flags"].to_numpy()
    return (f"{flags.size} samples recorded, {int(((flags & p.FLAG_HELD) > 0).sum())} played held (reference "
            f"late), watchdog {'tripped' if (flags & p.FLAG_WATCHDOG).any() else 'not tripped'}; rig loop "
            f"{misses.strip()} of {ticks.split()[1]} ticks, jitter p99 {jitter_p99}")


def console_comparison(case: str) -> None:
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from console_browser import CHROMEDRIVER, CHROMIUM, Page, chromium

    if CHROMIUM is None or CHROMEDRIVER is None:
        print("6. console: skipped, headless Chromium is not installed")
        return
    command = [sys.executable, "-m", "bio2haptic"]
    with tempfile.TemporaryDirectory() as folder:
        folder = Path(folder)
        key = folder / "key"
        key.write_bytes(KEY)
        key.chmod(0o600)
        record = folder / "cli.csv"
        plain = stream_outcome(command, key, lambda url: subprocess.run(
            [*command, "stream", case, "--rig", url, "--key-file", str(key), "--record", str(record)],
            capture_output=True, check=False), lambda: record)

        def through_the_page(url: str) -> None:
            with socket.socket() as probe:
                probe.bind(("127.0.0.1", 0))
                port = probe.getsockname()[1]
            server = subprocess.Popen([*command, "console", "--rig", url, "--key-file", str(key), "--listen",
                                       f"127.0.0.1:{port}", "--out", str(folder / "runs")], stdout=subprocess.PIPE,
                                      stderr=subprocess.DEVNULL, text=True)
            server.stdout.readline()
            driver = chromium()
            try:
                page = Page(driver, timeout_s=120.0)
                driver.get(f"http://127.0.0.1:{port}/")
                page.click(".slick-cell", case)
                page.click("button", "Open case")
                page.wait_text("Perceptual report")
                page.click("button", "Stream to the rig")
                page.wait_text("stream ended", timeout_s=600.0, model="live-status")
            finally:
                driver.quit()
                server.terminate()
                server.wait(timeout=30)

        console = stream_outcome(command, key, through_the_page,
                                 lambda: next((folder / "runs").glob(f"{case}_*.csv")))
    print(f"6. {case} streamed over loopback to rig-sim in its own process (load average {os.getloadavg()[0]:.1f}):")
    print(f"   bio2haptic stream:                           {plain}")
    print(f"   bio2haptic console, live page open in Chromium: {console}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--engine", nargs="+", choices=ENGINES, default=list(ENGINES),
                        help="the rig engines to time in 1-3 (default both)")
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--kills", type=int, default=100, help="0 skips the watchdog benchmark")
    parser.add_argument("--flood-s", type=float, default=10.0, help="0 skips the flood benchmark")
    parser.add_argument("--hogs", type=int, default=0)
    parser.add_argument("--console", metavar="CASE", help="only section 6: CASE streamed with and without the console")
    parser.add_argument("--no-realtime", dest="realtime", action="store_false",
                        help="leave the rig's loop at normal priority (default: SCHED_FIFO when permitted)")
    options = parser.parse_args()
    plant, parameters, tables = load_knob()
    controller = make_controller("hhc", parameters, tables)
    if options.console:
        console_comparison(options.console)
        return
    for engine in options.engine:
        loop_benchmarks(engine, options, plant, controller)
    c_rig_per_call()
    c_step(parameters, tables)
    engine_per_call(plant, controller)


if __name__ == "__main__":
    main()
