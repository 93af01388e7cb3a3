"""The rig protocol, the simulated rig's safety and a loopback stream."""

import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pandas as pd
import pytest

from bio2haptic import pipeline
from bio2haptic.loop import ClosedLoop, make_controller
from bio2haptic.rig import protocol as p
from bio2haptic.rig.client import stream
from bio2haptic.rig.simulator import RigSimulator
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
    assert p.decode(KEY, b"B2H2" + datagram[4:])[1] == "malformed"  # another version's magic
    guard = p.ReplayGuard()
    assert not guard.accept(packet)  # no session opened yet
    guard.open(p.Packet(p.ARM, 7, 1, b""))
    assert guard.accept(packet)
    assert not guard.accept(packet)  # duplicated
    assert not guard.accept(p.Packet(p.REFERENCE, 7, 2, b""))  # reordered or replayed
    assert not guard.accept(p.Packet(p.REFERENCE, 8, 9, b""))  # another session
    with pytest.raises(ParameterError, match="udp://HOST:PORT"):
        p.parse_url("tcp://localhost:1")
    with pytest.raises(ParameterError, match="port"):
        p.parse_url("udp://localhost:99999")


@pytest.fixture(scope="module")
def knob():
    return pipeline.knob()


@pytest.fixture
def rig(knob):
    plant, parameters, tables = knob
    simulator = RigSimulator(KEY, make_controller("hhc", parameters, tables), plant, seed=3, log_duty=True)
    stop = threading.Event()
    thread = threading.Thread(target=lambda: simulator.run(should_stop=stop.is_set), daemon=True)
    thread.start()
    time.sleep(0.25)  # the plant settles at zero duty, as the offline loop does
    yield simulator
    stop.set()
    thread.join()
    simulator.close()


def test_loopback_stream_records_every_sample_and_matches_the_offline_loop(rig, knob, tmp_path):
    plant, parameters, tables = knob
    t = np.arange(0.0, 3.0, 1e-3)
    reference = 100.0 - 80.0 * np.cos(2 * np.pi * 0.5 * t)  # starts at T_lo, within the rig's slew limit
    result = stream(reference, f"udp://127.0.0.1:{rig.address[1]}", KEY, tmp_path / "run.csv", progress=False)
    recording = pd.read_csv(tmp_path / "run.csv")
    assert result.samples_received == t.size and len(recording) == t.size
    np.testing.assert_array_equal(recording["sample"], np.arange(t.size))
    np.testing.assert_allclose(recording["T_ref_Nmm"], reference, atol=1e-3)  # float32 on the wire
    offline = ClosedLoop(make_controller("hhc", parameters, tables), plant).simulate(reference, seed=3)
    difference = recording["T_Nmm"].to_numpy() - offline["T_Nmm"].to_numpy()
    assert np.sqrt(np.mean(difference[200:] ** 2)) < 2 * plant.parameters.sensor_noise_Nmm
    assert result.dropped_by_rig == (0, 0, 0)


def test_recording_as_tdms_for_labview(rig, tmp_path):
    from nptdms import TdmsFile

    reference = 100.0 - 80.0 * np.cos(2 * np.pi * np.arange(0.0, 0.6, 1e-3))
    stream(reference, f"udp://127.0.0.1:{rig.address[1]}", KEY, tmp_path / "run.tdms", progress=False)
    group = TdmsFile.read(tmp_path / "run.tdms")["telemetry"]
    np.testing.assert_array_equal(group["sample"][:], np.arange(reference.size))
    np.testing.assert_allclose(group["T_ref_Nmm"][:], reference, atol=1e-3)
    assert {"t_s", "T_Nmm", "alpha", "coil_C", "flags"} <= {channel.name for channel in group.channels()}


class Host:
    """A hand-driven host: arm, start, send blocks, stop; reads STATUS and telemetry."""

    def __init__(self, rig, session=11, key=KEY):
        self.rig, self.session, self.key, self.sequence = rig, session, key, 0
        self.link = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.link.settimeout(0.5)
        self.sent: list[bytes] = []

    def send(self, packet_type, payload=b""):
        self.sequence += 1
        datagram = p.encode(self.key, packet_type, self.session, self.sequence, payload)
        self.sent.append(datagram)
        self.link.sendto(datagram, self.rig.address)
        return time.perf_counter() - self.rig.started_at  # on the rig's clock

    def status(self):
        while True:
            packet, _ = p.decode(KEY, self.link.recvfrom(2048)[0])
            if packet is not None and packet.type == p.STATUS:
                return p.STATUS_PAYLOAD.unpack(packet.payload)

    def arm_and_start(self):
        self.send(p.ARM, p.ARM_PAYLOAD.pack(1000))
        nonce = self.status()[6]
        self.send(p.START, p.START_PAYLOAD.pack(0, nonce))
        return self.status()

    def close(self):
        self.link.close()


def driving_after(rig, t_s):
    log = np.array(rig.duty_log)
    return log[(log[:, 0] > t_s) & (log[:, 1] > 0.0)]


def test_a_silent_client_brings_the_rig_to_zero_duty_within_50_ms(rig):
    host = Host(rig)
    host.arm_and_start()
    for block in range(10):  # 100 ms of 200 N mm, then silence
        last = host.send(p.REFERENCE, p.reference_payload(block * 10, 1000, [200.0] * 10))
        time.sleep(0.01)
    time.sleep(0.2)
    assert driving_after(rig, 0.0).size, "the rig was driving the knob"
    assert not driving_after(rig, last + 0.052).size  # zero duty within the 50 ms watchdog
    assert not rig.running and not rig.armed
    host.close()


def test_stale_blocks_do_not_feed_the_watchdog(rig):
    host = Host(rig)
    host.arm_and_start()
    last = host.send(p.REFERENCE, p.reference_payload(0, 1000, [150.0] * 20))
    for _ in range(30):  # a block for sample 0, long past: no use to the rig
        time.sleep(0.01)
        host.send(p.REFERENCE, p.reference_payload(0, 1000, [150.0]))
    assert not driving_after(rig, last + 0.052).size
    assert not rig.running
    host.close()


def test_stop_is_honoured_at_once_even_from_another_session(rig):
    host = Host(rig)
    host.arm_and_start()
    for block in range(20):
        host.send(p.REFERENCE, p.reference_payload(block * 10, 1000, [200.0] * 10))
    time.sleep(0.05)
    other = Host(rig, session=99)
    stopped = other.send(p.STOP)
    time.sleep(0.05)
    assert driving_after(rig, 0.0).size and not driving_after(rig, stopped + 0.002).size
    assert not rig.running
    host.close()
    other.close()


def test_references_are_clamped_to_the_torque_range_and_flagged(rig, tmp_path):
    reference = np.concatenate([np.linspace(20.0, 290.0, 300), np.full(300, 1000.0)])
    result = stream(reference, f"udp://127.0.0.1:{rig.address[1]}", KEY, tmp_path / "run.csv", progress=False)
    recording = pd.read_csv(tmp_path / "run.csv")
    assert recording["T_ref_Nmm"].max() <= 300.0 + 1e-3
    assert result.flags_seen & p.FLAG_CLIPPED
    assert (recording["flags"].to_numpy()[300:] & p.FLAG_CLIPPED).all()


def test_a_replayed_old_session_cannot_start_the_rig(rig):
    host = Host(rig)
    host.arm_and_start()
    for block in range(5):
        host.send(p.REFERENCE, p.reference_payload(block * 10, 1000, [250.0] * 10))
    host.send(p.STOP)
    time.sleep(0.05)
    recorded = list(host.sent)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as attacker:
        replay_start = time.perf_counter() - rig.started_at
        for datagram in recorded:  # the whole old session, byte for byte
            attacker.sendto(datagram, rig.address)
            time.sleep(0.005)
        time.sleep(0.1)
    assert not rig.running
    assert not driving_after(rig, replay_start).size
    assert rig.counters.dropped_replay >= 1
    host.close()


FLOOD = """
import socket, sys
from bio2haptic.rig import protocol as p
address, duplicate = (sys.argv[1], int(sys.argv[2])), bytes.fromhex(sys.argv[3])
with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as link:
    for index in range(3000):
        link.sendto(b"\\x00" * (index % 60), address)  # malformed, truncated
        if index % 100 == 0:
            link.sendto(p.encode(b"wrong-key-0123456789abcd", p.ARM, 5, index + 1, p.ARM_PAYLOAD.pack(1000)), address)
            link.sendto(duplicate, address)  # the same ARM again: a replay
"""


def test_garbage_and_wrong_keys_are_counted_and_do_not_stall_the_loop(rig):
    host = Host(rig)
    host.send(p.ARM, p.ARM_PAYLOAD.pack(1000))
    host.status()
    duplicate = host.sent[-1]
    before_ticks, before_misses = rig.counters.ticks, rig.counters.deadline_misses
    start = time.perf_counter()
    # the flood comes from another process, as an attacker's would: a sender thread in this
    # process would take the rig thread's interpreter lock, which no real rig shares
    subprocess.run([sys.executable, "-c", FLOOD, rig.address[0], str(rig.address[1]), duplicate.hex()], check=True)
    time.sleep(0.3)
    elapsed = time.perf_counter() - start
    ticks = rig.counters.ticks - before_ticks
    assert ticks > 0.9 * elapsed * 1000  # the 1 kHz loop kept its pace
    # and never stalled for as long as its watchdog: late periods themselves are the shared
    # machine's scheduler, and the loop's jitter is measured in benchmarks/rig_timing.py
    longest_s = max(list(rig.counters.periods_s)[-ticks:])
    print(f"flood: {ticks} ticks, {rig.counters.deadline_misses - before_misses} late, longest {1e3 * longest_s:.1f} ms")
    assert longest_s < rig.watchdog_s
    counters = rig.counters
    assert counters.dropped_malformed > 100 and counters.dropped_auth > 0 and counters.dropped_replay > 0
    assert rig.guard.session == 11  # nobody else took the session over
    host.close()


def test_killed_client_leaves_its_recording_and_the_rig_stops_within_50_ms(rig, tmp_path):
    import signal
    import subprocess
    import sys

    key_file = tmp_path / "key"
    key_file.write_bytes(KEY)
    record = tmp_path / "run.csv"
    client = subprocess.Popen([sys.executable, "-m", "bio2haptic", "stream", "needle_fast", "--rig",
                               f"udp://127.0.0.1:{rig.address[1]}", "--key-file", str(key_file), "--record",
                               str(record)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.perf_counter() + 60.0
    while time.perf_counter() < deadline and (not record.exists() or record.stat().st_size < 40_000):
        time.sleep(0.05)
    assert record.exists(), "the client never started streaming"
    client.send_signal(signal.SIGKILL)
    killed_at = time.perf_counter() - rig.started_at
    client.wait()
    time.sleep(0.2)
    assert driving_after(rig, killed_at - 0.5).size  # it was driving just before
    # datagrams the client sent before it died may still wait in the rig's socket on a busy
    # machine; the watchdog counts from the last reference the rig actually received
    assert rig.last_useful_s < killed_at + 0.1
    assert not driving_after(rig, rig.last_useful_s + 0.052).size  # zero duty within the 50 ms watchdog
    rows = record.read_text().splitlines()
    complete = [row for row in rows[1:] if row.count(",") == 6]
    assert len(complete) >= 500  # what was received before the kill is on disk
    samples = [int(row.split(",")[1]) for row in complete]
    assert samples == list(range(len(samples)))


def test_stream_refuses_bad_input_in_one_line(tmp_path):
    import subprocess
    import sys

    from bio2haptic.cases import load_case

    key_file = tmp_path / "key"
    key_file.write_bytes(KEY)
    faint = tmp_path / "faint.toml"
    faint.write_text(load_case("infusion_low").path.read_text().replace("gain = 56.0", "gain = 0.5"))

    def run(*arguments):
        completed = subprocess.run([sys.executable, "-m", "bio2haptic", *arguments], capture_output=True, text=True)
        assert completed.returncode == 2 and "Traceback" not in completed.stderr
        return completed.stderr

    assert "fails its perceptual check" in run("stream", str(faint), "--rig", "udp://127.0.0.1:9", "--key-file",
                                               str(key_file), "--record", str(tmp_path / "r.csv"))
    assert "udp://HOST:PORT" in run("stream", "needle_fast", "--rig", "127.0.0.1:9", "--key-file", str(key_file),
                                    "--record", str(tmp_path / "r.csv"))
    assert "key" in run("stream", "needle_fast", "--rig", "udp://127.0.0.1:9", "--key-file",
                        str(tmp_path / "missing"), "--record", str(tmp_path / "r.csv"))
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", 0))
        port = taken.getsockname()[1]
        assert "cannot listen" in run("rig-sim", "--listen", f"127.0.0.1:{port}", "--key-file", str(key_file),
                                      "--duration-s", "0.1")
    assert not (tmp_path / "r.csv").exists()
