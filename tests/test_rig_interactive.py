"""Interactive mode on the rig (docs/rig-protocol.md, "Interactive mode"), on both engines.

A keyed CONFIGURE selects the rig's interactive step and carries its parameter vector; a
vector of the wrong length or with a value outside its range is refused with a reason code
and the rig stays at zero duty, its session closed. Once configured, the rig's own step turns
the knob's motion (here the virtual operator's, on the simulated knob) into the duty, the
same in C and in Python; the watchdog still brings the duty to zero.
"""

import math

import numpy as np
import pytest

from bio2haptic.cases import load_case
from bio2haptic.interactive import play
from bio2haptic.interactive.operator import load_operator
from bio2haptic.rig import protocol as p
from bio2haptic.rig.core import WATCHDOG_S
from bio2haptic.rig.memory import HOST_ADDRESS, VirtualLink
from bio2haptic.rig.simulator import SimulatedRig

from rig_engines import ENGINES, require
from test_rig_logic import KEY, handshake


@pytest.fixture(scope="module")
def needle():
    return play.interactive_for(load_case("needle_interactive"))


@pytest.fixture(scope="module", params=ENGINES)
def engine(request, hhc, needle):
    require(request.param, hhc)
    if request.param == "c":
        from bio2haptic.rig import c_build

        c_build.library(hhc, needle)
    return request.param


def rig_link(engine, knob, hhc, needle, operator="hand_default"):
    rig = SimulatedRig(KEY, hhc, knob.plant, seed=5, log_duty=True, engine=engine, interactive=needle,
                       operator=load_operator(operator))
    link = VirtualLink(rig)
    link.run(0.02)
    return link


def configure(needle, values=None, mode=p.MODE_NEEDLE, layout=None):
    return p.configure_payload(mode, p.layout_id(needle.parameters) if layout is None else layout,
                               needle.parameter_vector() if values is None else values)


def collect(link, host, telemetry):
    for datagram, _ in link.network.deliver(HOST_ADDRESS, link.clock()):
        packet = p.peek(datagram)
        if packet is not None and packet.type == p.INTERACTIVE_TELEMETRY and p.verify(host.session_key, datagram):
            first, _, records = p.parse_telemetry(packet.payload, packet.type)
            telemetry.update({first + i: record for i, record in enumerate(records)})
        elif packet is not None and packet.type == p.STATUS:
            host.status = p.Status.parse(packet.payload)


def run_session(link, host, samples, heartbeat_until=math.inf):
    """START for ``samples`` periods; STATUS_REQUEST every 10 ms as the host's heartbeat."""
    telemetry = {}
    link.send_to_rig([host._packet(p.START, p.START_PAYLOAD.pack(1, samples))])
    for k in range(samples + 20):
        if k % 10 == 0 and k * 1e-3 < heartbeat_until:
            link.send_to_rig([host._packet(p.STATUS_REQUEST)])
        link.tick()
        collect(link, host, telemetry)
    return telemetry


def _out_of_range(needle):
    values = needle.parameter_vector()
    values[needle.parameters.index("pia_arachnoid.rupture_force_N")] = 0.0  # a membrane must rupture above 0 N
    return values


def _torque_beyond_rig(needle):
    values = needle.parameter_vector()
    values[4] = 400.0  # T_hi: allowed by the scaling's range (1e4), beyond the rig's 300 N mm
    return values


@pytest.mark.parametrize("payload, reason", [
    (lambda n: configure(n, _out_of_range(n)), p.REASON_PARAMETER_RANGE),
    (lambda n: configure(n, _torque_beyond_rig(n)), p.REASON_PARAMETER_RANGE),
    (lambda n: configure(n, [*n.parameter_vector(), 1.0]), p.REASON_PARAMETER_COUNT),
    (lambda n: configure(n, n.parameter_vector()[:-1]), p.REASON_PARAMETER_COUNT),
    (lambda n: configure(n, mode=p.MODE_SYRINGE), p.REASON_NO_STEP),
    (lambda n: configure(n, layout=12345), p.REASON_NO_STEP),
    (lambda n: configure(n, [math.nan] + n.parameter_vector()[1:]), p.REASON_PARAMETER_RANGE),
], ids=["range", "rig-torque", "long", "short", "mode", "layout", "nan"])
def test_a_keyed_configure_out_of_range_is_refused_and_the_rig_stays_safe(engine, knob, hhc, needle, payload, reason):
    link = rig_link(engine, knob, hhc, needle)
    host = handshake(link)
    link.send_to_rig([host._packet(p.CONFIGURE, payload(needle)),
                      host._packet(p.START, p.START_PAYLOAD.pack(1, 0))])  # a START right after cannot drive
    telemetry = {}
    for _ in range(300):
        link.tick()
        collect(link, host, telemetry)
    core = link.rig.core
    assert not core.armed and not core.running and core.reason == reason
    assert host.status is not None and not host.status.armed and host.status.reason == reason
    assert max(duty for _, duty in link.rig.duty_log) == 0.0 and not telemetry
    assert link.rig.world is None or abs(link.rig.world.theta_rad) == 0.0  # nothing turned the knob


def test_a_rig_without_an_interactive_step_refuses_configure(engine, knob, hhc, needle):
    rig = SimulatedRig(KEY, hhc, knob.plant, seed=5, log_duty=True, engine=engine)
    link = VirtualLink(rig)
    host = handshake(link)
    link.send_to_rig([host._packet(p.CONFIGURE, configure(needle))])
    link.run(0.01)
    assert not rig.core.armed and rig.core.reason == p.REASON_NO_STEP


def test_configured_rig_runs_the_tissue_step_and_the_watchdog_still_zeroes_the_duty(engine, knob, hhc, needle):
    link = rig_link(engine, knob, hhc, needle)
    host = handshake(link)
    link.send_to_rig([host._packet(p.CONFIGURE, configure(needle))])
    link.run(0.005)
    assert link.rig.core.armed and host.session_key is not None
    telemetry = run_session(link, host, 4000, heartbeat_until=3.0)  # the host goes quiet after 3 s
    rows = np.array([telemetry[k] for k in sorted(telemetry)], dtype=float)
    theta, omega, depth, force = rows[:, 5], rows[:, 6], rows[:, 7], rows[:, 8]
    assert link.rig.core.reason == p.REASON_WATCHDOG and not link.rig.core.armed
    assert rows[-1, 4].astype(int) & p.FLAG_WATCHDOG
    assert np.ptp(theta) > 1.0 and force.max() > 0.02  # the knob turned, the pia answered (it ruptures at 0.05 N)
    assert np.corrcoef(force, rows[:, 2])[0, 1] > 0.9  # T_ref follows the tissue force
    np.testing.assert_allclose(depth, -0.001 + 0.005 * theta / (2 * np.pi), atol=1e-6)  # z = z0 + lead*theta/2pi
    log = np.array(link.rig.duty_log)
    start = log[np.flatnonzero(log[:, 1] > 0)[0], 0]
    last_heartbeat = start + 2.99 + link.network.latency_s
    assert np.all(log[log[:, 0] > last_heartbeat + WATCHDOG_S + 1.001e-3, 1] == 0.0)
    assert np.any(log[(log[:, 0] > last_heartbeat) & (log[:, 0] < last_heartbeat + WATCHDOG_S - 1e-3), 1] > 0.0)


def test_c_and_python_engines_give_the_same_duty_on_the_same_datagrams_and_operator(knob, hhc, needle):
    require("c", hhc)
    logs = {}
    for engine in ENGINES:
        link = rig_link(engine, knob, hhc, needle)
        host = handshake(link)
        link.send_to_rig([host._packet(p.CONFIGURE, configure(needle))])
        run_session(link, host, 2500)
        logs[engine] = np.array(link.rig.duty_log)
    python, c = logs["python"], logs["c"]
    assert python.shape == c.shape and np.ptp(python[:, 1]) > 0.1
    np.testing.assert_allclose(c[:, 1], python[:, 1], rtol=0, atol=1e-9)


def test_an_interactive_stream_over_loopback_records_a_sensible_needle_session(knob, hhc, needle, tmp_path):
    """stream CASE --interactive against rig-sim --interactive: CONFIGURE, the rig's own step, the recording,
    the report and figure."""
    import subprocess
    import sys
    import threading

    import pandas as pd

    from bio2haptic.rig.simulator import UdpRig

    rig = UdpRig(KEY, hhc, knob.plant, seed=3, interactive=needle, operator=load_operator("hand_default"))
    stop = threading.Event()
    thread = threading.Thread(target=lambda: rig.run(should_stop=stop.is_set), daemon=True)
    thread.start()
    key = tmp_path / "key"
    key.write_bytes(KEY)
    key.chmod(0o600)
    try:
        for attempt in range(3):  # a loaded machine can starve the host: the watchdog ends it; tried again
            record, out = tmp_path / f"run{attempt}.csv", tmp_path / f"report{attempt}"
            code = subprocess.run([sys.executable, "-m", "bio2haptic", "stream", "needle_interactive", "--interactive",
                                   "--rig", f"udp://127.0.0.1:{rig.address[1]}", "--key-file", str(key), "--record",
                                   str(record), "--seconds", "3.5", "--out", str(out)], capture_output=True,
                                  timeout=300).returncode  # a process of its own: the rig's loop keeps this one's GIL
            if code == 0:
                break
    finally:
        stop.set()
        thread.join()
        rig.close()
    recording = pd.read_csv(record)
    assert {"theta_rad", "omega_rad_s", "z_m", "F_N", "phase", "T_ref_Nmm", "T_Nmm", "alpha"} <= set(recording)
    if code != 0:  # a loaded machine can starve the host's heartbeat: the rig then stops, and says why
        assert (recording["flags"].iloc[-1] & p.FLAG_WATCHDOG) and len(recording) < 3500
    assert len(recording) > 1000
    theta, omega, torque = (recording[name].to_numpy() for name in ("theta_rad", "omega_rad_s", "T_Nmm"))
    np.testing.assert_allclose(recording["z_m"], -0.001 + 0.005 * theta / (2 * np.pi), atol=1e-6)  # z0 + lead*θ/2π
    assert np.ptp(theta) > 1.0 and recording["F_N"].max() > 0.01
    # The brake resists: its torque on the knob (minus the sensor's, which reads the hand's push towards +θ)
    # opposes the motion, T_brake·ω <= 0, but for the sensor's noise (a few N mm).
    moving = np.abs(omega) > 0.1
    assert moving.sum() > 500
    assert np.mean(-torque[moving] * omega[moving] > 3.0 * np.abs(omega[moving])) < 0.01
    if code == 0:
        report = (out / "report.json").read_text()
        assert "puncture felt" in report and (out / "figure.png").stat().st_size > 10_000


def test_stream_interactive_refuses_a_case_without_an_interactive_table_in_one_line(tmp_path, capsys):
    from bio2haptic.cli import main

    key = tmp_path / "key"
    key.write_bytes(KEY)
    key.chmod(0o600)
    assert main(["stream", "needle_fast", "--interactive", "--rig", "udp://127.0.0.1:9", "--key-file", str(key),
                 "--record", str(tmp_path / "r.csv")]) == 2
    error = capsys.readouterr().err
    assert "no [interactive] table" in error and error.count("\n") == 1
    assert not (tmp_path / "r.csv").exists()
    assert main(["stream", "needle_interactive", "--interactive", "--rig", "udp://127.0.0.1:9", "--key-file",
                 str(key), "--record", str(tmp_path / "r.csv"), "--seconds", "-1"]) == 2
    assert "--seconds" in capsys.readouterr().err and not (tmp_path / "r.csv").exists()
