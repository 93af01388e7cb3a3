"""The rig's protocol logic on a virtual clock: every rule tested to the sample, no sockets, no sleeps.

Every test that runs a rig runs twice: on the Python ``RigCore`` and on the C library of
rig_c/ (``engine="c"``; skipped if it cannot be built here), with the same expectations.
"""

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bio2haptic.loop import ClosedLoop
from bio2haptic.rig import protocol as p
from bio2haptic.rig.core import WATCHDOG_S
from bio2haptic.rig.host import HostSession
from bio2haptic.rig.memory import HOST_ADDRESS, RIG_ADDRESS, MemoryNetwork, VirtualLink
from bio2haptic.rig.simulator import SimulatedRig

from rig_engines import ENGINES, require

KEY = b"test-key-0123456789abcdef"
SINE = 100.0 - 80.0 * np.cos(2 * np.pi * 0.5 * np.arange(0.0, 1.0, 1e-3))  # starts at T_lo, within the slew limit


@pytest.fixture(scope="module", params=ENGINES)
def engine(request, hhc):
    return require(request.param, hhc)


def settled_link(engine, knob, hhc, network=None, seed=3):
    link = VirtualLink(SimulatedRig(KEY, hhc, knob.plant, seed=seed, log_duty=True, engine=engine), network)
    link.run(0.25)  # the plant settles at zero duty, as the offline loop's does
    return link


def recorded_host(reference, **options):
    rows = {}

    def keep(first, records):
        rows.update({first + i: record for i, record in enumerate(records)})

    host = HostSession(KEY, reference, on_telemetry=keep, **options)
    host.rows = rows
    return host


def table(host):
    """Telemetry records by sample: measured, duty, reference in use, coil, flags."""
    return np.array([host.rows[i] for i in sorted(host.rows)])


def handshake(link):
    """A session opened by hand: returns (host session, key) once the rig is armed."""
    host = recorded_host(SINE)
    link.send_to_rig(host.poll(link.clock()))
    for _ in range(5):
        link.tick()
        for datagram, _ in link.network.deliver(HOST_ADDRESS, link.clock()):
            answer = host.receive(datagram, link.clock())
            if host.phase == "arm":  # the ARM goes out; once armed, the test sends what it wants
                link.send_to_rig(answer)
    assert host.session_key is not None and link.rig.core.armed
    return host


def test_a_stream_records_every_sample_and_matches_the_offline_loop(engine, knob, hhc):
    plant = knob.plant
    link = settled_link(engine, knob, hhc)
    host = recorded_host(SINE)
    link.stream(host)
    records = table(host)
    assert host.phase == "done" and host.status.reason == p.REASON_END
    assert sorted(host.rows) == list(range(SINE.size))
    np.testing.assert_allclose(records[:, 2], SINE, atol=1e-4)  # float32 on the wire
    assert not np.any(records[:, 4].astype(int) & p.FLAG_HELD)
    offline = ClosedLoop(hhc, plant).simulate(SINE, seed=3)
    # the same noise, the same plant: the rig is the offline loop, up to the plant's idle history
    np.testing.assert_allclose(records[:, 0], offline["T_Nmm"], atol=0.05)
    assert host.result().dropped_by_rig == (0, 0, 0, 0)


def test_start_waits_for_the_lead_and_never_plays_a_reference_it_has_not_received(engine, knob, hhc):
    link = settled_link(engine, knob, hhc)
    host = handshake(link)
    link.send_to_rig([host._packet(p.START, p.START_PAYLOAD.pack(30, 0))])  # START before any reference
    link.run(0.005)
    assert not link.rig.core.running and max(d for _, d in link.rig.duty_log) == 0.0
    blocks = [host._packet(p.REFERENCE, p.reference_payload(k, 1000, [150.0 + k] * 10)) for k in (0, 10)]
    link.send_to_rig(blocks + [host._packet(p.START, p.START_PAYLOAD.pack(30, 0))])  # 20 of the 30 samples
    link.run(0.005)
    assert not link.rig.core.running
    link.send_to_rig([host._packet(p.REFERENCE, p.reference_payload(20, 1000, [170.0] * 10)),
                      host._packet(p.START, p.START_PAYLOAD.pack(30, 0))])
    link.run(0.002)
    assert link.rig.core.running
    first_played = link.rig.core.session.last_reference_Nmm
    assert first_played == pytest.approx(min(150.0, 20.0 + 6.0))  # the block's torque under the 6 N mm/ms slew limit


def test_lost_and_late_blocks_are_held_and_flagged_never_silent(engine, knob, hhc):
    link = settled_link(engine, knob, hhc, MemoryNetwork(latency_s=1e-3, jitter_s=0.02, loss=0.1, seed=5))
    host = recorded_host(SINE, lead_s=0.03)
    link.stream(host)
    records = table(host)
    held = (records[:, 4].astype(int) & p.FLAG_HELD) > 0
    assert held.any() and not held.all()
    samples = np.array(sorted(host.rows))
    sent = np.clip(SINE[samples], 20.0, 300.0)
    # a sample not flagged held plays the host's own value (within the slew limit);
    # a held one repeats the reference of the sample before it
    np.testing.assert_allclose(records[~held, 2], sent[~held], atol=1e-4)
    follows = held & np.isin(samples - 1, samples)  # telemetry is lost too: compare where both arrived
    before = np.searchsorted(samples, samples[follows] - 1)
    np.testing.assert_allclose(records[follows, 2], records[before, 2], atol=0)


def test_reordered_and_duplicated_datagrams_inside_the_lead_change_nothing(engine, knob, hhc):
    clean = settled_link(engine, knob, hhc)
    reference_host = recorded_host(SINE)
    clean.stream(reference_host)
    shaken = settled_link(engine, knob, hhc, MemoryNetwork(latency_s=1e-3, jitter_s=0.008, duplicate=0.3, seed=2))
    host = recorded_host(SINE)
    shaken.stream(host)
    assert shaken.rig.counters.dropped_replay > 10  # the duplicates
    assert sorted(host.rows) == list(range(SINE.size))
    np.testing.assert_allclose(table(host)[:, 2], table(reference_host)[:, 2], atol=0)
    assert not np.any(table(host)[:, 4].astype(int) & p.FLAG_HELD)


def test_the_watchdog_trips_at_its_time_after_the_last_reference(engine, knob, hhc):
    link = settled_link(engine, knob, hhc)
    host = handshake(link)
    link.send_to_rig([host._packet(p.REFERENCE, p.reference_payload(k, 1000, [200.0] * 10)) for k in (0, 10, 20)]
                     + [host._packet(p.START, p.START_PAYLOAD.pack(30, 0))])
    link.run(0.002)
    last_block_s = link.clock()
    link.send_to_rig([host._packet(p.REFERENCE, p.reference_payload(30, 1000, [200.0] * 10))])  # then silence
    arrived_s = last_block_s + link.network.latency_s
    link.run(0.2)
    log = np.array(link.rig.duty_log)
    after = log[:, 0] - arrived_s
    assert np.all(log[(after > 0) & (after < WATCHDOG_S - 1e-3), 1] > 0.0)  # driving until the watchdog
    assert np.all(log[after > WATCHDOG_S + 1.001e-3, 1] == 0.0)  # zero within one period of it
    assert not link.rig.core.armed and link.rig.core.reason == p.REASON_WATCHDOG
    for datagram, _ in link.network.deliver(HOST_ADDRESS, link.clock()):
        host.receive(datagram, link.clock())
    flags = table(host)[:, 4].astype(int)
    assert flags[-1] & p.FLAG_WATCHDOG and not np.any(flags[:-1] & p.FLAG_WATCHDOG)
    assert np.any(flags & p.FLAG_HELD)  # the samples after the last block ran on a held reference


def test_an_armed_session_that_never_starts_is_closed(engine, knob, hhc):
    link = settled_link(engine, knob, hhc)
    handshake(link)
    link.run(2.5)
    assert not link.rig.core.armed and link.rig.core.reason == p.REASON_SETUP_TIMEOUT


def run_with_attacker(engine, knob, hhc, attack):
    """A stream with ``attack(link, old_datagrams)`` called every period; returns the host and the link."""
    link = settled_link(engine, knob, hhc)
    old = recorded_host(SINE[:200])
    link.stream(old)
    recorded = [datagram for datagram, sender, _ in link.network.sent if sender == HOST_ADDRESS]
    host = recorded_host(SINE)
    link.host = host
    while not host.done:
        attack(link, recorded)
        link.tick()
    return host, link


def test_an_earlier_sessions_datagrams_cannot_touch_a_later_one(engine, knob, hhc):
    clean_link = settled_link(engine, knob, hhc)
    clean_link.stream(recorded_host(SINE[:200]))
    clean = recorded_host(SINE)
    clean_link.stream(clean)

    def replay_everything(link, old):  # the old session byte for byte, ARM and STOP included, over and over
        link.send_to_rig([old[link.rig.counters.ticks % len(old)]], sender=HOST_ADDRESS)

    host, link = run_with_attacker(engine, knob, hhc, replay_everything)
    assert host.phase == "done" and host.status.reason == p.REASON_END
    np.testing.assert_allclose(table(host)[:, :3], table(clean)[:, :3], atol=0)  # not one sample changed
    counters = link.rig.counters
    assert counters.dropped_other + counters.dropped_replay + counters.dropped_auth > 900


def test_an_old_arm_between_arm_and_start_cannot_take_the_session(engine, knob, hhc):
    def old_arm_often(link, old):
        arms = [d for d in old if p.peek(d).type in (p.HELLO, p.ARM)]
        link.send_to_rig(arms, sender=("attacker", 1))

    host, link = run_with_attacker(engine, knob, hhc, old_arm_often)
    assert host.phase == "done" and sorted(host.rows) == list(range(SINE.size))
    assert link.rig.counters.dropped_other > 0


def test_an_old_arm_on_an_idle_rig_is_refused(engine, knob, hhc):
    link = settled_link(engine, knob, hhc)
    link.stream(recorded_host(SINE[:100]))
    arms = [d for d, sender, _ in link.network.sent if sender == HOST_ADDRESS and p.peek(d).type == p.ARM]
    before = link.rig.counters.dropped_replay
    link.send_to_rig(arms)
    link.run(0.01)
    assert not link.rig.core.armed and link.rig.counters.dropped_replay == before + len(arms)
    link.clock.advance(5.0)  # long after: the challenge has expired as well
    link.send_to_rig(arms)
    link.run(0.01)
    assert not link.rig.core.armed and link.rig.counters.dropped_replay == before + 2 * len(arms)


def test_a_keyless_flood_is_dropped_before_any_hmac_and_the_stream_completes(engine, knob, hhc, monkeypatch):
    verified = []
    real_verify = p.verify
    monkeypatch.setattr(p, "verify", lambda key, datagram: verified.append(1) or real_verify(key, datagram))
    rng = np.random.default_rng(0)

    def flood(link, old):
        garbage = [bytes(rng.integers(0, 256, rng.integers(0, 80), dtype=np.uint8)) for _ in range(50)]
        link.send_to_rig(garbage + old[-5:], sender=("attacker", 2))

    host, link = run_with_attacker(engine, knob, hhc, flood)
    assert sorted(host.rows) == list(range(SINE.size))
    counters = link.rig.counters
    assert counters.dropped_malformed > 40_000 and counters.dropped_other > 4_000
    checked = len(verified) if engine == "python" else link.rig.core.tags_checked  # C counts its own
    assert 0 < checked < 2 * (SINE.size // 10 + 50)  # about one HMAC per datagram of the real host


def test_malformed_keyed_packets_do_not_advance_the_replay_window(engine, knob, hhc):
    link = settled_link(engine, knob, hhc)
    host = handshake(link)
    window = link.rig.core.session.window
    highest = window.highest
    for bad in (p.START_PAYLOAD.pack(0, 0), b"\x01", p.reference_payload(0, 999, [100.0]),
                p.reference_payload(0, 1000, [math.nan])):
        datagram = p.encode(host.session_key, p.START if len(bad) == 12 else p.REFERENCE, host.session, 10**6, bad)
        link.rig.core.receive(datagram, HOST_ADDRESS, link.clock())
    assert window.highest == highest and link.rig.counters.dropped_malformed == 4


def test_the_replay_window_accepts_each_number_once():
    window = p.ReplayWindow(10)
    assert [window.accept(s) for s in (12, 11, 11, 10, 13, 9)] == [True, True, False, False, True, True]
    assert window.accept(200) and not window.accept(136) and window.accept(137) and not window.accept(137)


FIELD = st.integers(min_value=0, max_value=2**64 - 1)
MESSAGES = st.one_of(
    st.tuples(st.just(p.START), st.binary(max_size=16)),
    st.tuples(st.just(p.START), st.builds(lambda a, b: p.START_PAYLOAD.pack(a, b),
                                          st.integers(0, 2**32 - 1), FIELD)),
    st.tuples(st.just(p.REFERENCE), st.builds(
        lambda first, period, values: p.REFERENCE_HEAD.pack(first, period, len(values))
        + np.asarray(values, dtype="<f4").tobytes(),
        FIELD, st.sampled_from([1000, 999, 0, 2**32 - 1]),
        st.lists(st.floats(width=32, allow_nan=True, allow_infinity=True), min_size=0, max_size=40))),
    st.tuples(st.sampled_from([p.STOP, p.STATUS_REQUEST, p.HELLO, p.ARM, p.STATUS, p.TELEMETRY, p.CHALLENGE]),
              st.binary(max_size=40)),
)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(steps=st.lists(st.tuples(MESSAGES, st.integers(0, 2**63 - 1), st.integers(0, 60)), max_size=25))
def test_keyed_fuzz_never_raises_and_keeps_duty_and_watchdog(engine, knob, hhc, steps):
    link = settled_link(engine, knob, hhc)
    host = handshake(link)
    core = link.rig.core
    for (packet_type, payload), sequence, ticks in steps:
        key = KEY if packet_type in p.PRE_SESSION else host.session_key
        core.receive(p.encode(key, packet_type, host.session, sequence, payload), HOST_ADDRESS, link.clock())
        for _ in range(ticks):
            duty = link.tick()
            assert 0.0 <= duty <= 1.0
            session = core.session
            if duty > 0.0:
                assert session is not None and session.running
                assert link.clock() - session.last_useful_s <= WATCHDOG_S + 1.001e-3
    assert core.counters.ticks > 0
    for datagram, _ in core.outbox:
        assert p.peek(datagram) is not None  # everything the rig sent is well framed


def test_bad_sample_indices_are_refused_not_crashing(engine, knob, hhc):
    link = settled_link(engine, knob, hhc)
    host = handshake(link)
    core = link.rig.core
    for first in (2**64 - 1, 2**48 + 1):
        with pytest.raises(p.ParameterError):
            p.reference_payload(first, 1000, [100.0])
        payload = p.REFERENCE_HEAD.pack(first, 1000, 1) + np.float32(100.0).tobytes()
        core.receive(p.encode(host.session_key, p.REFERENCE, host.session, 50 + first % 7, payload),
                     HOST_ADDRESS, link.clock())
    assert core.counters.dropped_malformed == 2
    with pytest.raises(p.ParameterError, match="sequence"):
        p.encode(KEY, p.STOP, 1, -1)
    with pytest.raises(p.ParameterError, match="sequence"):
        p.encode(KEY, p.STOP, 1, 2**64)


@pytest.mark.parametrize("phase_ms", range(10))
def test_the_watchdog_flags_the_last_sample_at_every_phase_of_the_telemetry_blocks(engine, knob, hhc, phase_ms):
    link = settled_link(engine, knob, hhc)
    host = handshake(link)
    link.send_to_rig([host._packet(p.REFERENCE, p.reference_payload(k, 1000, [100.0] * 10)) for k in (0, 10, 20)]
                     + [host._packet(p.START, p.START_PAYLOAD.pack(30, 0))])
    link.run(0.002 + 1e-3 * phase_ms)
    link.send_to_rig([host._packet(p.REFERENCE, p.reference_payload(30, 1000, [100.0] * 10))])
    link.run(0.1)
    for datagram, _ in link.network.deliver(HOST_ADDRESS, link.clock()):
        host.receive(datagram, link.clock())
    flags = table(host)[:, 4].astype(int)
    assert link.rig.core.reason == p.REASON_WATCHDOG and flags[-1] & p.FLAG_WATCHDOG


def test_a_reading_beyond_float32_is_sent_as_infinity(engine, knob, hhc):
    link = settled_link(engine, knob, hhc)
    host = recorded_host(SINE[:50])
    link.host = host
    while not link.rig.core.running:
        link.tick()
    core = link.rig.core
    core.tick(link.clock(), 1e39)
    core.tick(link.clock() + 1e-3, -1e300)
    link.stream(host)
    measured = table(host)[:, 0]
    assert np.isposinf(measured).sum() == 1 and np.isneginf(measured).sum() == 1


def test_the_rigs_datagrams_sent_again_are_taken_once_by_the_host(engine, knob, hhc):
    """A copy of the rig's telemetry, replayed from anywhere, is valid under the session key: the host
    takes each of the rig's sequence numbers once (it wrote every sample twice, and a flood's 355 401
    rows for 2001 samples while printing 'received 2001')."""
    link = settled_link(engine, knob, hhc)
    host = recorded_host(SINE)
    written = []
    keep = host.on_telemetry
    host.on_telemetry = lambda first, records: (written.extend(range(first, first + len(records))),
                                                keep(first, records))
    original = host.receive

    def receive_twice(datagram, now_s):
        answer = original(datagram, now_s)
        original(datagram, now_s)  # the attacker's copy, right behind it
        return answer

    host.receive = receive_twice
    link.stream(host)
    assert host.status.reason == p.REASON_END
    assert sorted(written) == list(range(SINE.size))  # each sample written once
    assert host.replays_dropped >= SINE.size // 10  # every telemetry block's copy


def test_a_copy_of_the_hosts_arm_from_another_address_cannot_take_the_session_being_set_up(engine, knob, hhc):
    """The challenge is bound to the HELLO's sender: an on-path copy of the ARM delivered first from
    elsewhere took the session, and the host's own ARM and its retries were dropped ('no answer')."""
    link = settled_link(engine, knob, hhc)
    host = recorded_host(SINE)
    link.send_to_rig(host.poll(link.clock()))
    arm = []
    for _ in range(5):
        link.tick()
        for datagram, _ in link.network.deliver(HOST_ADDRESS, link.clock()):
            arm = host.receive(datagram, link.clock())
        if arm:
            break
    assert host.phase == "arm" and [p.peek(d).type for d in arm] == [p.ARM]
    before = link.rig.counters.dropped_replay
    link.send_to_rig(arm, sender=("attacker", 1))  # the copy, first
    link.run(0.01)
    assert not link.rig.core.armed and link.rig.counters.dropped_replay == before + 1
    link.stream(host)  # the host's own ARM (its retry) still opens the session
    assert host.phase == "done" and host.status.reason == p.REASON_END
    assert sorted(host.rows) == list(range(SINE.size))
