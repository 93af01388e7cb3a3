"""The rig protocol's framing and keys, and the few checks that need real sockets and real time.

Every timing rule (watchdog, lead, replay, flood) is tested on a virtual clock in
``test_rig_logic.py``; the tests here check only what scheduling cannot break, and the
timing figures under load live in ``benchmarks/rig_timing.py``. The tests with a rig run on
both engines: the Python ``RigCore`` and the C library of rig_c/ (skipped if it cannot be
built here).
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

from bio2haptic.loop import make_controller
from bio2haptic.rig import protocol as p
from bio2haptic.rig.client import stream
from bio2haptic.rig.simulator import SimulatedRig, UdpRig
from kernel.validation import ParameterError

from rig_engines import ENGINES, require
from rig_engines import records as rig_records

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
    with pytest.raises(ParameterError, match=f"the rig key file {tmp_path} is not a regular file"):
        p.load_key(tmp_path)  # a directory: named, not 'Is a directory: 3'
    # one final line end is not part of the key (base64 > KEY writes one); other whitespace is
    assert p.load_key(key_file(tmp_path, KEY + b"\n")) == p.load_key(key_file(tmp_path, KEY + b"\r\n")) == KEY
    assert p.load_key(key_file(tmp_path, b"\t" + KEY + b" \n")) == b"\t" + KEY + b" "
    with pytest.raises(ParameterError, match="more than the 4096"):
        p.load_key(key_file(tmp_path, os.urandom(5000)))
    with pytest.raises(ParameterError, match="at least 16 bytes"):
        p.load_key(key_file(tmp_path, b"short"))
    with pytest.raises(ParameterError, match="cannot read"):
        p.load_key(tmp_path / "missing")
    with pytest.warns(p.LowEntropyKeyWarning, match="distinct bytes"):
        assert p.load_key(key_file(tmp_path, b"a" * 16)) == b"a" * 16


@pytest.fixture(params=ENGINES)
def rig(knob, request):
    plant, parameters, tables = knob
    hhc = make_controller("hhc", parameters, tables)
    simulator = UdpRig(KEY, hhc, plant, seed=3, log_duty=True, engine=require(request.param, hhc))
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
    assert len(sessions) == 1 and sessions[0].done
    assert sum(count for _, count in seen) == len(pd.read_csv(tmp_path / "run.csv"))  # every block, recorded too
    if not result.stopped_by_user:  # a machine too busy to send in time tripped the watchdog before the stop was seen
        assert result.rig_reason == p.REASON_WATCHDOG
        return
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
    torque = group["T_Nmm"]  # a LabVIEW waveform: start time, increment, unit
    assert torque.properties["wf_increment"] == pytest.approx(1e-3) and torque.properties["unit_string"] == "N·mm"
    assert abs(torque.properties["wf_start_time"] - np.datetime64("now")) < np.timedelta64(300, "s")
    assert len(torque.time_track()) == len(torque)
    assert TdmsFile.read(tmp_path / "run.tdms").properties["bio2haptic_version"]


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
        # (1 from the command, or -15 when the SIGTERM met the interpreter on its way out, handlers restored)
        assert client.returncode in (1, -signal.SIGTERM) and rig.core.reason == p.REASON_WATCHDOG
    if how == signal.SIGTERM and signalled:
        assert client.returncode in (143, 1, -signal.SIGTERM)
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
    # refused before it listens: it failed on the first ARM, naming no option
    assert "--seed must be a non-negative integer, got -1" in run("rig-sim", "--key-file", str(good_key), "--seed=-1")
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", 0))
        port = taken.getsockname()[1]
        assert "cannot listen" in run("rig-sim", "--listen", f"127.0.0.1:{port}", "--key-file", str(good_key),
                                      "--duration-s", "0.1")
    assert not (tmp_path / "r.csv").exists()


def test_a_stream_into_the_c_rig_over_loopback_is_what_the_python_rig_does_with_it(knob, tmp_path):
    """Python host ↔ C rig over loopback, then every period of that run played into the Python rig.

    The two rigs get the same key, rig secret and plant seed, and the Python rig the very
    datagrams the C rig read in each period, at the same times: so the comparison holds
    however the scheduler delayed the stream (a late block is late for both).
    """
    plant, parameters, tables = knob
    hhc = make_controller("hhc", parameters, tables)
    require("c", hhc)
    secret = bytes(range(7, 39))
    c_rig = UdpRig(KEY, hhc, plant, seed=3, log_duty=True, engine="c", secret=secret)
    periods, c_sent = [], []
    c_step = c_rig.rig.step

    def step(now_s, datagrams=()):
        periods.append((now_s, list(datagrams)))
        duty = c_step(now_s, periods[-1][1])
        c_sent.extend(datagram for datagram, _ in c_rig.core.outbox)
        return duty

    c_rig.rig.step = step
    stop = threading.Event()
    thread = threading.Thread(target=lambda: c_rig.run(should_stop=stop.is_set), daemon=True)
    thread.start()
    reference = 100.0 - 80.0 * np.cos(2 * np.pi * 0.5 * np.arange(0.0, 1.5, 1e-3))
    try:
        result = stream(reference, f"udp://127.0.0.1:{c_rig.address[1]}", KEY, tmp_path / "c.csv", progress=False)
    finally:
        stop.set()
        thread.join()
        c_rig.close()

    python_rig = SimulatedRig(KEY, hhc, plant, seed=3, log_duty=True, secret=secret)
    python_sent = []
    for now_s, datagrams in periods:
        python_rig.step(now_s, datagrams)
        python_sent += [datagram for datagram, _ in python_rig.core.outbox]
        python_rig.core.outbox = []
    c_duty, python_duty = np.array(c_rig.rig.duty_log), np.array(python_rig.duty_log)
    assert c_duty.shape == python_duty.shape and np.all(c_duty[:, 0] == python_duty[:, 0])
    assert np.abs(c_duty[:, 1] - python_duty[:, 1]).max() <= 1e-9
    assert np.ptp(c_duty[:, 1]) > 0.05  # the stream really drove the knob (a loaded machine may cut it short)

    def telemetry(sent):
        rows = [parsed for parsed in map(rig_records, sent) if parsed is not None]
        return np.array([record for _, _, records in rows for record in records])

    c_records, python_records = telemetry(c_sent), telemetry(python_sent)
    assert c_records.shape == python_records.shape and len(c_records) >= 30
    np.testing.assert_array_equal(c_records[:, 2], python_records[:, 2])  # the references in use
    np.testing.assert_array_equal(c_records[:, 4], python_records[:, 4])  # the flags
    np.testing.assert_allclose(c_records[:, 0], python_records[:, 0], atol=1e-3)  # measured, float32
    recording = pd.read_csv(tmp_path / "c.csv")  # and the host recorded what the C rig sent
    assert len(recording) == result.samples_received == len(c_records)
    np.testing.assert_allclose(recording["T_ref_Nmm"], c_records[:, 2], rtol=1e-6)


def test_rig_sim_says_in_one_line_why_the_c_engine_cannot_be_built(tmp_path, capsys, monkeypatch):
    from bio2haptic.cli import main
    from bio2haptic.rig import c_build

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]

    def run():
        c_build.library.cache_clear()  # so that the check runs again
        assert main(["rig-sim", "--engine", "c", "--listen", f"127.0.0.1:{port}", "--key-file", str(key_file(tmp_path)),
                     "--duration-s", "0.1"]) == 2
        stderr = capsys.readouterr().err
        assert stderr.count("\n") == 1 and stderr.startswith("bio2haptic rig-sim: error: the C rig engine cannot be")
        return stderr

    sources = c_build.RIG_C
    monkeypatch.setattr(c_build, "RIG_C", tmp_path / "elsewhere")
    assert "needs a source checkout" in run()
    monkeypatch.setattr(c_build, "RIG_C", sources)
    monkeypatch.setattr(c_build, "OPENSSL_PROBE", "#include <openssl/not_here.h>\nint main(void) { return 0; }\n")
    assert "apt-get install -y libssl-dev" in run()
    monkeypatch.setattr(c_build, "compiler", lambda: None)
    assert "no C compiler" in run()


def test_a_signal_during_a_flush_does_not_record_rows_twice(tmp_path, monkeypatch):
    from bio2haptic.rig.client import Recorder

    recorder = Recorder(tmp_path / "run.csv", 1e-3)
    recorder.write(0, [(100.0, 0.3, 100.0, float("nan"), 0)] * 10)

    def terminated():  # SIGTERM's handler raises wherever it lands: here, waiting for the writer
        raise SystemExit(143)

    monkeypatch.setattr(recorder.batches, "join", terminated)
    with pytest.raises(SystemExit):
        recorder.flush()
    monkeypatch.undo()
    recorder.close()  # the stream's finally: hands over again
    assert pd.read_csv(tmp_path / "run.csv")["sample"].tolist() == list(range(10))


def test_the_recorder_touches_the_disk_only_from_its_writer_thread(tmp_path, monkeypatch):
    """An fsync may outlast the rig's 40 ms watchdog: the stream's own thread must never wait for one."""
    import threading

    from bio2haptic.rig import client

    syncing_threads = []
    real_fsync = os.fsync
    monkeypatch.setattr(os, "fsync", lambda descriptor: (syncing_threads.append(threading.current_thread().name),
                                                         real_fsync(descriptor)))
    monkeypatch.setattr(client, "FLUSH_S", 0.0)  # every block is handed over at once
    recorder = client.Recorder(tmp_path / "run.csv", 1e-3)
    for block in range(5):
        recorder.write(10 * block, [(100.0, 0.3, 100.0, 23.0, 0)] * 10)
    recorder.close()
    assert syncing_threads and set(syncing_threads) == {"recorder"}
    assert pd.read_csv(tmp_path / "run.csv")["sample"].tolist() == list(range(50))


def test_a_recording_the_disk_refuses_is_reported_when_it_closes(tmp_path, monkeypatch):
    from bio2haptic.rig.client import Recorder

    def disk_full(descriptor):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "fsync", disk_full)
    recorder = Recorder(tmp_path / "run.csv", 1e-3)
    recorder.write(0, [(100.0, 0.3, 100.0, 23.0, 0)] * 10)
    with pytest.raises(OSError, match="No space left"):
        recorder.close()


def test_real_time_scheduling_is_given_back_after_the_block():
    from bio2haptic.rig.realtime import real_time_priority

    before = os.sched_getscheduler(0)
    with real_time_priority() as granted:
        assert (os.sched_getscheduler(0) == os.SCHED_FIFO) == granted
    assert os.sched_getscheduler(0) == before
