"""The rig protocol's framing and keys, and the few checks that need real sockets and real time.

Every timing rule (watchdog, lead, replay, flood) is tested on a virtual clock in
``test_rig_logic.py``; the tests here check only what scheduling cannot break, and the
timing figures under load live in ``benchmarks/rig_timing.py``.
"""

import os
import signal
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pandas as pd
import pytest

from bio2haptic import pipeline
from bio2haptic.loop import make_controller
from bio2haptic.rig import protocol as p
from bio2haptic.rig.client import stream
from bio2haptic.rig.simulator import UdpRig
from tissue_models.validation import ParameterError

KEY = b"test-key-0123456789abcdef"


def test_packets_round_trip_and_bad_ones_are_refused():
    payload = p.reference_payload(40, 1000, [10.0, 20.0, 30.5])
    datagram = p.encode(KEY, p.REFERENCE, 7, 3, payload)
    packet, reason = p.decode(KEY, datagram)
    assert reason == "" and packet.sequence == 3 and p.parse_reference(packet.payload) == (40, 1000, (10.0, 20.0, 30.5))
    assert p.decode(b"another-key-0123456789", datagram) == (None, "auth")
    flipped = bytearray(datagram)
    flipped[30] ^= 1
    assert p.decode(KEY, bytes(flipped))[1] == "auth"
    assert p.decode(KEY, datagram[:-5])[1] == "malformed"  # truncated
    assert p.decode(KEY, datagram + b"x" * 2000)[1] == "malformed"  # oversized
    assert p.decode(KEY, b"B2H1" + datagram[4:])[1] == "malformed"  # version 1's magic
    with pytest.raises(ParameterError, match="udp://HOST:PORT"):
        p.parse_url("tcp://localhost:1")
    with pytest.raises(ParameterError, match="port"):
        p.parse_url("udp://localhost:99999")


def key_file(tmp_path, content=KEY, mode=0o600):
    path = tmp_path / "key"
    path.write_bytes(content)
    path.chmod(mode)
    return path


def test_keys_are_handled_like_ssh_private_keys(tmp_path):
    assert p.load_key(key_file(tmp_path)) == KEY
    for mode in (0o644, 0o666, 0o640, 0o602):
        with pytest.raises(ParameterError, match="chmod 600"):
            p.load_key(key_file(tmp_path, mode=mode))
    with pytest.raises(ParameterError, match="not a regular file"):
        p.load_key("/dev/zero")
    with pytest.raises(ParameterError, match="more than the 4096"):
        p.load_key(key_file(tmp_path, os.urandom(5000)))
    with pytest.raises(ParameterError, match="at least 16 bytes"):
        p.load_key(key_file(tmp_path, b"short"))
    with pytest.raises(ParameterError, match="cannot read"):
        p.load_key(tmp_path / "missing")
    with pytest.warns(p.LowEntropyKeyWarning, match="distinct bytes"):
        assert p.load_key(key_file(tmp_path, b"a" * 16)) == b"a" * 16


@pytest.fixture(scope="module")
def knob():
    return pipeline.knob()


@pytest.fixture
def rig(knob):
    plant, parameters, tables = knob
    simulator = UdpRig(KEY, make_controller("hhc", parameters, tables), plant, seed=3, log_duty=True)
    stop = threading.Event()
    thread = threading.Thread(target=lambda: simulator.run(should_stop=stop.is_set), daemon=True)
    thread.start()
    yield simulator
    stop.set()
    thread.join()
    simulator.close()


def held(recording):
    return (recording["flags"].to_numpy() & p.FLAG_HELD) > 0


def test_loopback_stream_records_every_sample_as_sent_or_flagged(rig, tmp_path):
    t = np.arange(0.0, 2.0, 1e-3)
    reference = 100.0 - 80.0 * np.cos(2 * np.pi * 0.5 * t)  # starts at T_lo, within the rig's slew limit
    result = stream(reference, f"udp://127.0.0.1:{rig.address[1]}", KEY, tmp_path / "run.csv", progress=False)
    recording = pd.read_csv(tmp_path / "run.csv")
    np.testing.assert_array_equal(recording["sample"], np.arange(result.samples_received))
    # a machine too busy to send in time trips the watchdog, and the result says so
    complete = result.samples_received == t.size and result.rig_reason == p.REASON_END
    assert complete or (result.rig_reason == p.REASON_WATCHDOG and recording["flags"].iloc[-1] & p.FLAG_WATCHDOG)
    # whatever the scheduler did, a sample plays the host's value or is flagged as held
    fresh = ~held(recording)
    np.testing.assert_allclose(recording["T_ref_Nmm"][fresh], reference[:len(recording)][fresh], atol=1e-3)  # float32 on the wire
    assert fresh[:30].all()  # START waited for the 30 ms lead
    assert recording["T_Nmm"].between(0.0, 320.0).all()


def test_a_watched_stream_reports_its_telemetry_and_stops_on_its_event(rig, tmp_path):
    t = np.arange(0.0, 30.0, 1e-3)
    reference = 100.0 - 80.0 * np.cos(2 * np.pi * 0.5 * t)
    stop, seen, sessions = threading.Event(), [], []

    def on_telemetry(first, records):
        seen.append((first, len(records)))
        if first + len(records) >= 300:
            stop.set()  # as the console's STOP button does, from another thread

    result = stream(reference, f"udp://127.0.0.1:{rig.address[1]}", KEY, tmp_path / "run.csv", progress=False,
                    on_telemetry=on_telemetry, on_session=sessions.append, stop_event=stop)
    assert result.stopped_by_user and len(sessions) == 1 and sessions[0].done
    assert sum(count for _, count in seen) == len(pd.read_csv(tmp_path / "run.csv"))  # every block, recorded too
    assert result.samples_received < t.size // 2  # stopped long before the end
    deadline = time.perf_counter() + 10.0
    while rig.core.armed and time.perf_counter() < deadline:
        time.sleep(0.02)
    assert not rig.core.armed and rig.core.reason in (p.REASON_STOPPED, p.REASON_WATCHDOG)
    if rig.core.reason == p.REASON_STOPPED:  # the rig's answer to STOP was waited for, so the caller can show it
        assert not sessions[0].status.armed and result.rig_reason == p.REASON_STOPPED


def test_recording_as_tdms_for_labview(rig, tmp_path):
    from nptdms import TdmsFile

    reference = 100.0 - 80.0 * np.cos(2 * np.pi * np.arange(0.0, 0.6, 1e-3))
    stream(reference, f"udp://127.0.0.1:{rig.address[1]}", KEY, tmp_path / "run.tdms", progress=False)
    group = TdmsFile.read(tmp_path / "run.tdms")["telemetry"]
    np.testing.assert_array_equal(group["sample"][:], np.arange(len(group["sample"])))
    assert len(group["sample"]) >= 30  # at least the lead
    assert {"t_s", "T_ref_Nmm", "T_Nmm", "alpha", "coil_C", "flags"} <= {channel.name for channel in group.channels()}


def test_a_rig_that_never_answers_leaves_no_recording(tmp_path):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as silent:
        silent.bind(("127.0.0.1", 0))
        with pytest.raises(ParameterError, match="no answer from the rig"):
            stream([100.0] * 10, f"udp://127.0.0.1:{silent.getsockname()[1]}", KEY, tmp_path / "run.csv",
                   progress=False, answer_timeout_s=0.3)
    assert not (tmp_path / "run.csv").exists()


@pytest.mark.parametrize("how", [signal.SIGKILL, signal.SIGTERM])
def test_a_client_that_dies_leaves_its_recording_and_the_rig_goes_safe(rig, tmp_path, how):
    record = tmp_path / "run.csv"
    client = subprocess.Popen([sys.executable, "-m", "bio2haptic", "stream", "needle_fast", "--rig",
                               f"udp://127.0.0.1:{rig.address[1]}", "--key-file", str(key_file(tmp_path)),
                               "--record", str(record)], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.perf_counter() + 60.0
        while time.perf_counter() < deadline and client.poll() is None and \
                (not record.exists() or record.stat().st_size < 40_000):
            time.sleep(0.05)
        assert record.exists() and record.stat().st_size > 100, "the client never started streaming"
        signalled = client.poll() is None  # a machine too busy to stream may have tripped the watchdog already
        client.send_signal(how)
        _, stderr = client.communicate(timeout=30)
    finally:
        client.kill()
        client.wait()
    deadline = time.perf_counter() + 10.0
    while rig.core.armed and time.perf_counter() < deadline:
        time.sleep(0.05)
    assert not rig.core.armed and rig.rig.duty_log[-1][1] == 0.0
    assert b"Traceback" not in stderr
    if client.returncode == 143:  # SIGTERM: STOP sent on the way out (unless the watchdog had just tripped)
        assert b"terminated (SIGTERM)" in stderr and rig.core.reason in (p.REASON_STOPPED, p.REASON_WATCHDOG)
    elif client.returncode == -signal.SIGKILL:
        assert rig.core.reason == p.REASON_WATCHDOG
    else:  # the stream ended before the signal: only the watchdog does that to a stream this long
        assert client.returncode == 1 and rig.core.reason == p.REASON_WATCHDOG
    if how == signal.SIGTERM and signalled:
        assert client.returncode in (143, 1)
    rows = record.read_text().splitlines()
    complete = [row for row in rows[1:] if row.count(",") == 6]
    assert len(complete) >= (500 if signalled else 1)  # what was received before the end is on disk
    assert [int(row.split(",")[1]) for row in complete] == list(range(len(complete)))


def test_stream_refuses_bad_input_in_one_line(tmp_path, capsys):
    from bio2haptic.cases import load_case
    from bio2haptic.cli import main

    good_key = key_file(tmp_path)
    faint = tmp_path / "faint.toml"
    faint.write_text(load_case("infusion_low").path.read_text().replace("gain = 56.0", "gain = 0.5"))

    def run(*arguments):
        assert main(list(arguments)) == 2
        stderr = capsys.readouterr().err
        assert stderr.count("\n") == 1 and stderr.startswith(f"bio2haptic {arguments[0]}: error:")
        return stderr

    assert "fails its perceptual check" in run("stream", str(faint), "--rig", "udp://127.0.0.1:9", "--key-file",
                                               str(good_key), "--record", str(tmp_path / "r.csv"))
    assert "udp://HOST:PORT" in run("stream", "needle_fast", "--rig", "127.0.0.1:9", "--key-file", str(good_key),
                                    "--record", str(tmp_path / "r.csv"))
    assert "key" in run("stream", "needle_fast", "--rig", "udp://127.0.0.1:9", "--key-file",
                        str(tmp_path / "missing"), "--record", str(tmp_path / "r.csv"))
    assert ".csv or .tdms" in run("stream", "needle_fast", "--rig", "udp://127.0.0.1:9", "--key-file", str(good_key),
                                  "--record", str(tmp_path / "r.xyz"))
    good_key.chmod(0o644)
    assert "chmod 600" in run("rig-sim", "--key-file", str(good_key), "--duration-s", "0.1")
    good_key.chmod(0o600)
    for duration in ("-1", "0", "nan", "inf"):
        assert "--duration-s" in run("rig-sim", "--key-file", str(good_key), "--duration-s", duration)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", 0))
        port = taken.getsockname()[1]
        assert "cannot listen" in run("rig-sim", "--listen", f"127.0.0.1:{port}", "--key-file", str(good_key),
                                      "--duration-s", "0.1")
    assert not (tmp_path / "r.csv").exists()
