"""The C rig (rig_c/) against the Python RigCore, side by side on a virtual clock.

Both get the same key and the same rig secret, so their challenges, session keys and every
datagram they send must be the same bytes; ``rig_engines.Twin`` checks duty, datagrams,
state and counters after every call. The C library is the one ``rig-sim --engine c`` loads
(``bio2haptic.rig.c_build``); its own test program runs under AddressSanitizer and UBSan.
"""

import ctypes
import hashlib
import hmac
import math
import re
import shutil
import struct

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bio2haptic.knob import load_knob
from bio2haptic.control.baselines import PIDGains
from bio2haptic.loop import make_controller
from bio2haptic.rig import protocol as p
from bio2haptic.rig.core import WATCHDOG_S, RigCore
from bio2haptic.rig.host import HostSession
from bio2haptic.rig.memory import MemoryNetwork, VirtualClock
from bio2haptic.rig.simulator import CompiledController

from bio2haptic.rig import c_build
from bio2haptic.rig.c_engine import CRigCore

from rig_engines import Proportional, Twin, make, require

KEY = b"test-key-0123456789abcdef"
SECRET = bytes(range(32))
RIG, HOST, OTHER = (0x0A000001, 9870), (0x0A000002, 50000), (0x0A000063, 4000)
SESSION, NONCE = 0x5EED1234, 0x0123456789ABCDEF
SINE = 100.0 - 80.0 * np.cos(2 * np.pi * 0.5 * np.arange(0.0, 1.0, 1e-3))  # starts at T_lo, within the slew limit


@pytest.fixture(scope="module")
def hhc():
    plant_model, parameters, tables = load_knob()
    return make_controller("hhc", parameters, tables)


@pytest.fixture(scope="module")
def build(tmp_path_factory, hhc):
    require("c", hhc)
    directory = tmp_path_factory.mktemp("rig_c")
    built = make(directory, "all")
    assert built.returncode == 0, built.stdout + built.stderr
    return directory


@pytest.fixture(scope="module")
def lib(hhc):
    require("c", hhc)
    return c_build.library(hhc)


def CRig(lib, key, secret, controller="proportional"):
    return CRigCore(key, lib, secret=secret, controller=controller)


def twin(lib, secret=SECRET):
    return Twin(RigCore(KEY, Proportional(), secret=SECRET), CRig(lib, KEY, secret))


def plant(measured_Nmm, duty):
    """A first-order knob: both rigs read the same torque, which their own duties produced."""
    return measured_Nmm + 0.3 * (20.0 + 260.0 * duty - measured_Nmm)


class Link:
    """A host and the twin joined by an in-memory network, one period per tick (as memory.VirtualLink)."""

    def __init__(self, rigs, network=None):
        self.rigs, self.network, self.clock = rigs, network or MemoryNetwork(), VirtualClock()
        self.measured_Nmm, self.host, self.duties = 20.0, None, []

    def send(self, datagrams, sender=HOST):
        for datagram in datagrams:
            self.network.send(datagram, sender, RIG, self.clock())

    def tick(self, attack=None):
        now = self.clock()
        if self.host is not None:
            for datagram, _ in self.network.deliver(HOST, now):
                self.send(self.host.receive(datagram, now))
            self.send(self.host.poll(now))
        if attack is not None:
            attack(self)
        out = []
        for datagram, sender in self.network.deliver(RIG, now):
            out += self.rigs.receive(datagram, sender, now)
        duty, sent = self.rigs.tick(now, self.measured_Nmm)
        out += sent
        self.duties.append((now, duty))
        self.measured_Nmm = plant(self.measured_Nmm, duty)
        for datagram, address in out:
            self.network.send(datagram, RIG, address, now)
        self.clock.advance(1e-3)

    def run(self, seconds, attack=None):
        for _ in range(round(seconds / 1e-3)):
            self.tick(attack)

    def stream(self, host, attack=None, limit_s=5.0):
        self.host, end = host, self.clock() + limit_s
        while not host.done and self.clock() < end:
            self.tick(attack)
        self.run(0.01)


def host_session(reference=SINE, session=SESSION, nonce=NONCE, **options):
    rows = {}
    host = HostSession(KEY, reference, session=session, host_nonce=nonce,
                       on_telemetry=lambda first, records: rows.update(
                           {first + i: record for i, record in enumerate(records)}), **options)
    host.rows = rows
    return host


def handshake(link):
    """HELLO, CHALLENGE, ARM by hand: returns the host once both rigs are armed; nothing else sent."""
    host = host_session()
    link.send(host.poll(link.clock()))
    for _ in range(5):
        link.tick()
        for datagram, _ in link.network.deliver(HOST, link.clock()):
            answer = host.receive(datagram, link.clock())
            if host.phase == "arm":
                link.send(answer)
    assert host.session_key is not None and link.rigs.python.armed
    return host


def test_the_c_test_program_passes_under_address_and_undefined_behaviour_sanitizers(build):
    checked = make(build, "check")
    assert checked.returncode == 0, checked.stdout + checked.stderr
    assert "all passed" in checked.stdout


FUZZ_SECONDS = 10


def test_the_datagram_fuzz_target_runs_with_no_crash_and_no_sanitizer_report(build):
    """rig_c/fuzz: libFuzzer if clang is here, else the same target behind its own random driver."""
    fuzzed = make(build, "fuzz", f"FUZZ_SECONDS={FUZZ_SECONDS}")
    output = fuzzed.stdout + fuzzed.stderr
    assert fuzzed.returncode == 0, output[-3000:]
    assert "Sanitizer" not in output and "runtime error" not in output
    if shutil.which("clang") is None:
        summary = re.search(r"fuzz: (\d+) inputs .*\((\d+) ticks in a running session\), no crash", output)
        assert summary is not None, output[-3000:]
        assert int(summary[1]) > 1000 and int(summary[2]) > 100  # it ran, and it reached running sessions
    else:
        assert "Done" in output  # libFuzzer's end of a run within -max_total_time


def test_a_stream_is_byte_identical_from_challenge_to_the_last_status(lib):
    link = Link(twin(lib))
    host = host_session()
    link.stream(host)
    assert host.phase == "done" and host.status.reason == p.REASON_END
    assert sorted(host.rows) == list(range(SINE.size))
    assert link.rigs.compared >= SINE.size // 10 + 3  # challenge, STATUS armed and running, every block, the end
    challenge = [d for d, _, to in link.network.sent if to == HOST and p.peek(d).type == p.CHALLENGE]
    expected = hmac.new(SECRET, struct.pack("<IQqIH", SESSION, NONCE, 0, *HOST), hashlib.sha256).digest()[:8]
    assert p.peek(challenge[0]).payload[8:] == expected  # the documented formula, not only the two agreeing


def test_the_twin_notices_a_rig_that_differs(lib):
    link = Link(twin(lib, secret=bytes(32)))  # another secret: another challenge
    with pytest.raises(AssertionError, match="C sent"):
        link.stream(host_session())


def test_lost_duplicated_and_reordered_datagrams_change_nothing_between_the_two(lib):
    # seed 0: on this network some realisations end early (the watchdog, a lost handshake) on both rigs alike;
    # the twin's agreement is the point here
    link = Link(twin(lib), MemoryNetwork(latency_s=1e-3, jitter_s=0.01, loss=0.1, duplicate=0.3, seed=0))
    host = host_session()
    link.stream(host)
    assert host.status.reason == p.REASON_END
    counters = link.rigs.python.counters
    assert counters.dropped_replay > 10  # the duplicates, refused alike
    flags = np.array([record[4] for record in host.rows.values()], dtype=int)
    assert np.any(flags & p.FLAG_HELD)  # lost blocks, held alike


def test_an_earlier_sessions_datagrams_replayed_into_a_later_one_are_refused_alike(lib):
    link = Link(twin(lib))
    link.stream(host_session(SINE[:200]))
    recorded = [datagram for datagram, sender, _ in link.network.sent if sender == HOST]
    host = host_session(session=SESSION + 1, nonce=NONCE + 1)

    def replay(link):
        link.send([recorded[link.rigs.python.counters.ticks % len(recorded)]])
        link.send(recorded[:3], sender=OTHER)

    link.stream(host, attack=replay)
    assert host.phase == "done" and host.status.reason == p.REASON_END
    assert sorted(host.rows) == list(range(SINE.size))
    counters = link.rigs.python.counters
    assert counters.dropped_other + counters.dropped_replay + counters.dropped_auth > 900

    arms = [d for d in recorded if p.peek(d).type == p.ARM]
    before = counters.dropped_replay
    link.send(arms)  # on an idle rig: the challenge is stale or the nonce used
    link.run(0.01)
    link.clock.advance(5.0)
    link.send(arms)
    link.run(0.01)
    assert not link.rigs.python.armed and counters.dropped_replay == before + 2 * len(arms)


def test_the_watchdog_trips_at_the_same_sample_40_ms_after_the_last_reference(lib):
    link = Link(twin(lib))
    host = handshake(link)
    blocks = [host._packet(p.REFERENCE, p.reference_payload(k, 1000, [200.0] * 10)) for k in (0, 10, 20)]
    link.send(blocks + [host._packet(p.START, p.START_PAYLOAD.pack(30, 0))])
    link.run(0.002)
    link.send([host._packet(p.REFERENCE, p.reference_payload(30, 1000, [200.0] * 10))])  # then silence
    taken_s = link.clock() + 1e-3  # it arrives within the period: the rig takes it at its next tick
    link.run(0.2)
    times = np.array([t for t, _ in link.duties])
    duties = np.array([d for _, d in link.duties])
    assert np.all(duties[(times >= taken_s) & (times <= taken_s + WATCHDOG_S + 1e-9)] > 0.0)
    first_zero = times[(times > taken_s) & (duties == 0.0)][0]
    assert first_zero - taken_s == pytest.approx(WATCHDOG_S + 1e-3)  # the first period past 40 ms
    assert link.rigs.python.reason == p.REASON_WATCHDOG and not link.rigs.c.state().armed


def test_start_without_the_lead_is_refused_alike_and_accepted_once_it_arrived(lib):
    link = Link(twin(lib))
    host = handshake(link)
    link.send([host._packet(p.START, p.START_PAYLOAD.pack(30, 0))])
    link.run(0.003)
    statuses = [p.Status.parse(p.peek(d).payload) for d, _, to in link.network.sent
                if to == HOST and p.peek(d).type == p.STATUS]
    assert statuses[-1].reason == p.REASON_NO_LEAD and not link.rigs.c.state().running
    link.send([host._packet(p.REFERENCE, p.reference_payload(k, 1000, [150.0] * 10)) for k in (0, 10)]
              + [host._packet(p.START, p.START_PAYLOAD.pack(30, 0))])  # 20 of the 30 samples
    link.run(0.003)
    assert not link.rigs.c.state().running
    link.send([host._packet(p.REFERENCE, p.reference_payload(20, 1000, [150.0] * 10)),
               host._packet(p.START, p.START_PAYLOAD.pack(30, 0))])
    link.run(0.003)
    assert link.rigs.c.state().running and link.rigs.python.running


def test_malformed_keyed_packets_do_not_advance_the_replay_window(lib):
    link = Link(twin(lib))
    host = handshake(link)
    highest = link.rigs.c.state().window_highest
    for bad in (p.START_PAYLOAD.pack(0, 0), b"\x01", p.reference_payload(0, 999, [100.0]),
                p.reference_payload(0, 1000, [math.nan])):
        datagram = p.encode(host.session_key, p.START if len(bad) == 12 else p.REFERENCE, host.session, 10**6, bad)
        link.rigs.receive(datagram, HOST, link.clock())
    state = link.rigs.c.state()
    assert state.window_highest == highest and state.counters.dropped_malformed == 4


def test_at_most_four_hellos_are_answered_per_period_by_both(lib):
    rigs = twin(lib)
    hellos = [p.encode(KEY, p.HELLO, SESSION + i, 1, p.HELLO_PAYLOAD.pack(NONCE + i, 1000)) for i in range(6)]
    answered = [len(rigs.receive(hello, HOST, 0.5)) for hello in hellos]
    assert answered == [1, 1, 1, 1, 0, 0] and rigs.python.counters.dropped_other == 2
    rigs.tick(0.5, 20.0)
    assert len(rigs.receive(hellos[5], HOST, 0.501)) == 1  # a new period, a new allowance


@pytest.mark.parametrize("name", ["hhc", "ffpi"])
def test_the_controller_generated_into_the_c_rig_gives_the_python_controllers_duty(hhc, name):
    require("c", hhc)
    if name == "hhc":
        controller = hhc
    else:  # gains of the size the tuning gives, fixed here: tuning takes seconds
        _, parameters, tables = load_knob()
        controller = make_controller(name, parameters, tables, PIDGains(2e-3, 0.02))
    c_rig = CRig(c_build.library(controller), KEY, SECRET, controller="built-in")
    rigs = Twin(RigCore(KEY, CompiledController(controller), secret=SECRET), c_rig, exact=False, atol=1e-9)
    link = Link(rigs)
    reference = np.concatenate([SINE, np.full(300, 240.0), SINE[::-1]])
    host = host_session(reference)
    link.stream(host)
    assert host.phase == "done" and sorted(host.rows) == list(range(reference.size))
    duties = np.array([d for _, d in link.duties])
    assert np.ptp(duties) > 0.3  # the reference really drives the command


# -- bad input: refused with a status or a counter, never a crash ----------------------------------

def test_malformed_datagrams_of_every_length_from_0_to_2048_bytes_are_counted_and_change_nothing(lib):
    rigs = twin(lib)
    link = Link(rigs)
    host = handshake(link)
    rng = np.random.default_rng(19)
    valid = host._packet(p.REFERENCE, p.reference_payload(0, 1000, [100.0] * 333))  # 1386 bytes
    framed = valid[:22]  # a valid header: magic, version, type, flags, session, sequence, length
    before, sent = rigs.c.state(), 0
    for n in range(2049):
        rigs.receive(rng.bytes(n), HOST, link.clock())  # garbage
        rigs.receive((framed + rng.bytes(2048))[:n], HOST, link.clock())  # a valid header, another size
        sent += 2
        if n != len(valid):
            rigs.receive((valid + rng.bytes(2048))[:n], HOST, link.clock())  # a valid datagram cut or padded
            sent += 1
    after = rigs.c.state()
    dropped = [getattr(state.counters, name) for state in (before, after)
               for name in ("dropped_auth", "dropped_replay", "dropped_malformed", "dropped_other")]
    assert sum(dropped[4:]) - sum(dropped[:4]) == sent  # each one refused and counted
    # all fail framing but the valid header followed by random bytes to the right size: that one fails its tag
    assert after.counters.dropped_malformed - before.counters.dropped_malformed == sent - 1
    assert after.counters.dropped_auth - before.counters.dropped_auth == 1
    assert (after.armed, after.running, after.sample, after.references_held) == (1, 0, 0, 0)
    assert after.window_highest == before.window_highest and after.counters.outgoing_dropped == 0
    assert rigs.c.outbox == []  # no answer to any of them


@pytest.mark.parametrize("length", [0, 1, 15, 4097, 10_000])
def test_a_key_of_the_wrong_size_is_refused_at_init_with_its_status(lib, length):
    with pytest.raises(p.ParameterError, match=r"-2 B2H_BAD_KEY \(the key must be 16 to 4096 bytes\)"):
        CRigCore(bytes(range(256)) * 40 if length == 10_000 else b"k" * length, lib)


def test_init_returns_its_status_code_for_a_bad_key_or_configuration(lib):
    from bio2haptic.rig.c_engine import Config, load

    c = load(lib)
    storage = ctypes.create_string_buffer(c.b2h_rig_size())
    config = Config()
    c.b2h_rig_default_config(ctypes.byref(config))
    assert c.b2h_rig_init(storage, b"k" * 15, 15, None, ctypes.byref(config)) == -2  # B2H_BAD_KEY
    assert c.b2h_rig_init(storage, b"k" * 4097, 4097, None, ctypes.byref(config)) == -2
    config.torque_min_Nmm = 400.0  # above the maximum
    assert c.b2h_rig_init(storage, KEY, len(KEY), None, ctypes.byref(config)) == -1  # B2H_BAD_ARGUMENT
    config.torque_min_Nmm, config.period_s = 20.0, math.nan
    assert c.b2h_rig_init(storage, KEY, len(KEY), None, ctypes.byref(config)) == -1
    for size in (16, 4096):
        c.b2h_rig_default_config(ctypes.byref(config))
        assert c.b2h_rig_init(storage, b"k" * size, size, None, ctypes.byref(config)) == 0  # B2H_OK
        c.b2h_rig_release(storage)
    with pytest.raises(p.ParameterError, match="-1 B2H_BAD_ARGUMENT"):
        CRigCore(KEY, lib, torque_range_Nmm=(300.0, 20.0))


# -- fuzz: keyed messages with arbitrary fields, both rigs must agree on everything ----------------
# Fields are drawn either anywhere in their range or near the boundaries the rig decides on
# (relative to the replay window's highest number and to the next sample to play), so that
# a difference at an edge (63 or 64 behind, 2000 samples ahead, a lead of 2000 or 2001) shows.

WRONG_KEY = b"not-the-key-0123456789ab"
FIELD = st.integers(0, 2**64 - 1)
BEHIND = st.one_of(st.integers(-3, 70), st.sampled_from([0, 62, 63, 64, 65, -64, -100]))  # from the highest accepted
SEQUENCE = st.one_of(st.tuples(st.just("at"), st.integers(0, 2**63 - 1)), st.tuples(st.just("behind"), BEHIND))
FIRST = st.one_of(st.tuples(st.just("at"), FIELD),
                  st.tuples(st.just("ahead"), st.one_of(st.integers(-12, 45), st.integers(1985, 2002),
                                                     st.sampled_from([1999, 2000]))))
LEAD = st.one_of(st.integers(0, 45), st.sampled_from([1999, 2000, 2001, 2**32 - 1]))
LENGTH = st.one_of(st.integers(0, 200), st.sampled_from([2**48, 2**48 + 1, 2**64 - 1]))
TORQUES = st.lists(st.floats(-50, 400, width=32), min_size=1, max_size=40)
ODD_TORQUES = st.lists(st.floats(width=32), min_size=0, max_size=40)  # NaN, infinities, none at all
WELL_FORMED = st.one_of(
    st.tuples(st.just(p.REFERENCE), st.tuples(FIRST, st.just(1000), TORQUES)),
    st.tuples(st.just(p.START), st.builds(p.START_PAYLOAD.pack, LEAD, LENGTH)),
    st.tuples(st.sampled_from([p.STOP, p.STATUS_REQUEST]), st.just(b"")),
)
ILL_FORMED = st.one_of(
    st.tuples(st.just(p.REFERENCE), st.tuples(FIRST, st.sampled_from([1000, 999, 0]), ODD_TORQUES)),
    st.tuples(st.sampled_from([p.START, p.STOP, p.STATUS_REQUEST]), st.binary(max_size=16)),
    st.tuples(st.sampled_from([p.ARM, p.STATUS, p.TELEMETRY, p.CHALLENGE]), st.binary(max_size=40)),
)
PAYLOADS = st.one_of(WELL_FORMED, WELL_FORMED, WELL_FORMED, ILL_FORMED)
MESSAGE = st.tuples(st.just("message"), PAYLOADS, SEQUENCE, st.sampled_from(["right"] * 6 + ["wrong"]),
                    st.sampled_from([HOST] * 6 + [OTHER]), st.sampled_from([0] * 6 + [1]))
LEAD_AND_START = st.tuples(st.just("lead"), st.integers(-2, 3), st.integers(1, 45), st.floats(0, 400),
                           st.one_of(st.just("fit"), LEAD), LENGTH)  # fit: the lead is just what was sent
HELLOS = st.tuples(st.just("hello"), st.integers(1, 6), st.sampled_from([1, 2, 3]),
                   st.sampled_from([1000] * 3 + [999]), st.binary(max_size=3))
ARM = st.tuples(st.just("arm"), st.sampled_from([1, 2, 3]), st.sampled_from([SESSION, SESSION + 1]),
                st.sampled_from([0, 0, -1, -2, 1]), st.integers(0, 50), st.sampled_from([HOST] * 3 + [OTHER]))
RAW = st.tuples(st.just("raw"), st.binary(max_size=80))
TICKS = st.one_of(st.integers(0, 60), st.sampled_from([41, 45, 100]))  # 41: one past the watchdog
WAIT = st.tuples(st.just("wait"), TICKS, st.sampled_from([0.0] * 6 + [0.7, 1.0, 1.999, 2.5]),
                 st.one_of(st.floats(-1e4, 1e4), st.just(math.nan)), st.one_of(st.just(math.nan), st.floats(0, 90)))
ACTIONS = st.lists(st.one_of(MESSAGE, MESSAGE, MESSAGE, LEAD_AND_START, HELLOS, ARM, RAW, WAIT, WAIT),
                   min_size=3, max_size=40)


def challenge(session, nonce, epoch, peer=HOST):
    """docs/rig-protocol.md, Sequence 1, computed here rather than by either rig."""
    message = struct.pack("<IQqIH", session, nonce, epoch, *peer)
    return int.from_bytes(hmac.new(SECRET, message, hashlib.sha256).digest()[:8], "little")


class Fuzzer:
    """Turns drawn actions into datagrams for the session open now (or the last one)."""

    def __init__(self, link, host):
        self.link, self.rigs = link, link.rigs
        self.key, self.session, self.highest, self.sample = host.session_key, host.session, 0, 0

    def follow(self):
        session = self.rigs.python.session
        if session is not None:
            self.key, self.session, self.highest, self.sample = session.key, session.id, session.window.highest, \
                session.sample

    def sequence(self, choice):
        kind, value = choice
        return value if kind == "at" else min(max(self.highest - value, 0), p.MAX_SEQUENCE)

    def first(self, choice):
        kind, value = choice
        return value if kind == "at" else max(self.sample + value, 0)

    def send(self, key, packet_type, payload, sequence, sender=HOST, session=None):
        datagram = p.encode(key, packet_type, self.session if session is None else session, sequence, payload)
        self.rigs.receive(datagram, sender, self.link.clock())
        self.follow()

    def act(self, action):
        now = self.link.clock()
        if action[0] == "message":
            _, (packet_type, payload), sequence, key_choice, sender, session_delta = action
            if packet_type == p.REFERENCE:
                first, period, torques = payload
                payload = p.REFERENCE_HEAD.pack(first := self.first(first), period, len(torques)) \
                    + np.asarray(torques, dtype="<f4").tobytes()
            key = KEY if packet_type in p.PRE_SESSION else self.key
            self.send(WRONG_KEY if key_choice == "wrong" else key, packet_type, payload, self.sequence(sequence),
                      sender, (self.session + session_delta) % 2**32)
        elif action[0] == "lead":
            _, offset, count, torque, lead, length = action
            first = max(self.sample + offset, 0)
            lead = max(first + count - self.sample, 0) if lead == "fit" else lead
            next_sequence = min(self.highest + 1, p.MAX_SEQUENCE)  # the window may already be at the top
            block = p.REFERENCE_HEAD.pack(first, 1000, count) + np.full(count, torque, dtype="<f4").tobytes()
            self.send(self.key, p.REFERENCE, block, next_sequence)  # packed as is: the rig judges the index
            self.send(self.key, p.START, p.START_PAYLOAD.pack(lead, length), min(self.highest + 1, p.MAX_SEQUENCE))
        elif action[0] == "hello":
            _, count, nonce, period, tail = action
            for sequence in range(count):
                self.send(KEY, p.HELLO, p.HELLO_PAYLOAD.pack(nonce, period) + tail, sequence, session=(SESSION + nonce) % 2**32)
        elif action[0] == "arm":
            _, nonce, session, epoch_offset, first, sender = action
            c = challenge(session, nonce, math.floor(now) + epoch_offset)
            self.send(KEY, p.ARM, p.ARM_PAYLOAD.pack(1000, nonce, c, first), 1, sender, session)
        elif action[0] == "raw":
            self.rigs.receive(action[1], HOST, now)
        else:
            _, ticks, jump_s, measured, coil = action
            self.link.clock.advance(jump_s)
            for _ in range(ticks):
                self.rigs.tick(self.link.clock(), measured, coil)
                self.link.clock.advance(1e-3)
            self.follow()


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(started=st.booleans(), actions=ACTIONS)
def test_keyed_fuzz_both_rigs_give_the_same_duty_datagrams_and_counters(lib, started, actions):
    link = Link(twin(lib))
    fuzzer = Fuzzer(link, handshake(link))
    fuzzer.follow()
    if started:  # a stream under way, so that the fuzz also meets a running session
        fuzzer.act(("lead", 0, 30, 150.0, 30, 0))
    for action in actions:
        fuzzer.act(action)
    link.rigs.tick(link.clock(), 100.0)
