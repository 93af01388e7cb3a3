"""The rig side of the protocol as a state machine on an injected clock: no sockets, no sleeps.

``RigCore.receive(datagram, sender, now_s)`` takes one datagram; ``RigCore.tick(now_s,
measured_Nmm)`` runs one control period and returns the duty. What the rig sends waits in
``outbox`` as (datagram, address) pairs for the transport. The same object runs inside
``rig-sim`` against the wall clock and UDP, and in the tests against a virtual clock and an
in-memory network, so every safety rule is tested to the sample.

Safety rules (docs/rig-protocol.md): references play only in a session opened by a fresh
HELLO → CHALLENGE → ARM handshake and started once the rig holds the stated lead; they are
clamped to the torque range and a slew limit; without a reference block for the watchdog
time the duty goes to zero and the session ends; nothing from outside the session (another
session, another sender, an earlier session's datagrams) reaches it.
"""

from __future__ import annotations

import hashlib
import hmac
import math
import secrets
import struct
from collections import deque
from dataclasses import dataclass, field
from typing import Callable, Protocol

from . import protocol as p

REFERENCE_WINDOW = 2000  # samples ahead the rig buffers at most (2 s): bounded memory
TELEMETRY_EVERY = 10  # samples per telemetry block (10 ms)
WATCHDOG_S = 0.040  # trips here, 10 ms inside the documented 50 ms promise: margin for a late tick
SETUP_TIMEOUT_S = 2.0  # an armed session that is not started within this is closed
CHALLENGE_LIFETIME_S = 1.0  # a challenge is valid in its epoch and the next: 1-2 s
CHALLENGES_PER_TICK = 4  # bounded work for HELLOs: a HELLO flood cannot stall the loop


FLOAT32_MAX = 3.4028234663852886e38


def _float32(value: float) -> float:
    """A reading as telemetry's float32 can carry it: beyond its range, an infinity of the same sign."""
    return math.copysign(math.inf, value) if math.isfinite(value) and abs(value) > FLOAT32_MAX else value


class ControllerStep(Protocol):
    """The controller the rig runs: reset to rest, then one step per period."""

    def reset(self) -> None: ...

    def __call__(self, reference_Nmm: float, measured_Nmm: float) -> tuple[float, bool, bool]:
        """(duty, duty limited, invalid input)."""
        ...


@dataclass
class RigCounters:
    """What the rig counts: dropped datagrams by cause, deadline misses, ticks and recent periods.

    Attributes
    ----------
    dropped_auth, dropped_replay, dropped_malformed : int
        Datagrams dropped for a bad tag, a replayed sequence or bad framing.
    dropped_other : int
        Datagrams from another session or sender, or pre-session traffic while a session exists.
    deadline_misses : int
        Ticks that came more than 1.5 periods after the one before (counted by ``UdpRig``).
    ticks : int
        Control periods run.
    periods_s : deque of float
        The measured periods [s] of the last 600 000 ticks (10 minutes at 1 kHz).
    """
    dropped_auth: int = 0
    dropped_replay: int = 0
    dropped_malformed: int = 0
    dropped_other: int = 0  # another session or sender, or pre-session traffic while a session exists
    deadline_misses: int = 0
    ticks: int = 0
    periods_s: deque = field(default_factory=lambda: deque(maxlen=600_000))  # the last 10 minutes


@dataclass
class Session:
    """One open session on the rig: its key, peer, replay window, references and telemetry.

    Attributes
    ----------
    id : int
        The host's 32-bit session id.
    key : bytes
        The session key (``protocol.session_key``).
    peer : object
        The host's address: the only sender the session listens to.
    sample : int
        Index of the next sample to play.
    opened_s : float
        When the session was armed, on the rig's clock [s].
    references : dict of int to float
        Buffered reference torques [N mm] by sample index.
    last_reference_Nmm : float
        The last reference played [N mm] (held across a gap, then dropped by the watchdog).
    """
    id: int
    key: bytes
    peer: object  # the host's address: the only sender the session listens to
    window: p.ReplayWindow
    sample: int  # the index of the next sample to play
    opened_s: float
    port: int = 0
    running: bool = False
    ending: int | None = None  # a STATUS reason once STOP arrived: the session ends at the next tick
    end: int | None = None  # the sample index after the last one to play, if START gave a length
    ended_s: float | None = None  # when the rig closed it (its clock)
    references: dict[int, float] = field(default_factory=dict)
    last_reference_Nmm: float = 0.0
    last_useful_s: float = 0.0
    gap_samples: int = 0
    sequence: int = 0
    telemetry: list[list] = field(default_factory=list)  # records; the last waits for its measurement
    telemetry_first: int = 0
    interactive: bool = False  # CONFIGURE accepted: the rig's interactive step makes the reference
    angle_start_rad: float | None = None  # the encoder at the first running tick: θ = 0 there
    angle_previous_rad: float = 0.0


class RigCore:
    """The rig side of the protocol: handshake, reference buffer, safety rules, control tick and telemetry.

    Parameters
    ----------
    key : bytes
        The pre-shared key (``protocol.KEY_MIN_BYTES`` to ``KEY_MAX_BYTES`` bytes).
    controller : ControllerStep
        The torque controller run once per period.
    period_s : float
        Control period [s] (1 ms: the cRIO's 1 kHz loop).
    watchdog_s : float
        Time without a useful reference after which the duty goes to zero and the session ends [s].
    torque_range_Nmm : tuple of float
        References are clamped to this range [N mm] (20-300 N mm: the knob of Qiang et al.).
    slew_Nmm_s : float
        Largest change of the played reference [N mm/s].
    open_channel, close_channel : callable or None
        Transport hooks: open a session's port for a peer (returns the port), close it.
    secret : bytes or None
        Key of the challenges; None draws a fresh one.
    interactive : RigInteractive or None
        The tissue step CONFIGURE sets up; None refuses CONFIGURE.
    """
    def __init__(self, key: bytes, controller: ControllerStep, *, period_s: float = 1e-3,
                 watchdog_s: float = WATCHDOG_S, torque_range_Nmm=(20.0, 300.0), slew_Nmm_s: float = 6000.0,
                 open_channel: Callable[[object], int] | None = None, close_channel: Callable[[], None] | None = None,
                 secret: bytes | None = None, interactive=None):
        self.key = key
        self.controller = controller
        self.interactive = interactive  # a RigInteractive, or None: CONFIGURE is refused
        self.period_s, self.period_us = period_s, round(period_s * 1e6)
        self.watchdog_s = watchdog_s
        self.low, self.high = torque_range_Nmm
        self.slew_step = slew_Nmm_s * period_s
        self.open_channel, self.close_channel = open_channel, close_channel
        self.secret = secret or secrets.token_bytes(32)  # the challenges' key, fresh for each rig start
        self.counters = RigCounters()
        self.session: Session | None = None
        self.last_session: Session | None = None  # the one that ended last, for its record
        self.used_nonces: dict[int, float] = {}  # host nonces of accepted ARMs → when they may be forgotten
        self.outbox: list[tuple[bytes, object]] = []
        self.reason = p.REASON_OK  # of the last session's end
        self.sequence = 0  # of the rig's pre-session datagrams (CHALLENGE)
        self.challenges_left = CHALLENGES_PER_TICK
        self.duty = 0.0

    @property
    def armed(self) -> bool:
        return self.session is not None

    @property
    def running(self) -> bool:
        return self.session is not None and self.session.running

    # -- datagrams ----------------------------------------------------------------------------
    def receive(self, datagram: bytes, sender, now_s: float) -> None:
        """Take one datagram; anything invalid is counted and has no other effect."""
        packet = p.peek(datagram)
        if packet is None or packet.type in p.RIG_TYPES:
            self.counters.dropped_malformed += 1
        elif packet.type in (p.HELLO, p.ARM):
            self._pre_session(packet, datagram, sender, now_s)
        else:
            self._in_session(packet, datagram, sender, now_s)

    def _pre_session(self, packet: p.Packet, datagram: bytes, sender, now_s: float) -> None:
        if self.session is not None:  # set up or running: never displaced, checked before any HMAC
            self.counters.dropped_other += 1
            return
        if packet.type == p.HELLO and self.challenges_left <= 0:
            self.counters.dropped_other += 1
            return
        if not p.verify(self.key, datagram):
            self.counters.dropped_auth += 1
            return
        if packet.type == p.HELLO:
            fields = p.parse_fixed(packet.payload, p.HELLO_PAYLOAD)
            if fields is None or fields[1] != self.period_us:
                self.counters.dropped_malformed += 1
                return
            self.challenges_left -= 1
            challenge = self._challenge(packet.session, fields[0], self._epoch(now_s), sender)
            self.sequence += 1
            self.outbox.append((p.encode(self.key, p.CHALLENGE, packet.session, self.sequence,
                                         p.CHALLENGE_PAYLOAD.pack(fields[0], challenge)), sender))
            return
        fields = p.parse_fixed(packet.payload, p.ARM_PAYLOAD)
        if fields is None or fields[0] != self.period_us or fields[3] > p.MAX_SAMPLE_INDEX:
            self.counters.dropped_malformed += 1
            return
        _, host_nonce, challenge, first = fields
        epoch = self._epoch(now_s)
        fresh = challenge in (self._challenge(packet.session, host_nonce, epoch, sender),
                              self._challenge(packet.session, host_nonce, epoch - 1, sender))
        self.used_nonces = {n: until for n, until in self.used_nonces.items() if until > now_s}
        if not fresh or host_nonce in self.used_nonces:  # an ARM recorded from an earlier session
            self.counters.dropped_replay += 1
            return
        self.used_nonces[host_nonce] = now_s + 2 * CHALLENGE_LIFETIME_S
        session = Session(packet.session, p.session_key(self.key, packet.session, host_nonce, challenge), sender,
                          p.ReplayWindow(packet.sequence), first, now_s, last_reference_Nmm=self.low,
                          telemetry_first=first)
        if self.open_channel is not None:
            session.port = self.open_channel(sender)
        self.session, self.reason = session, p.REASON_OK
        self.controller.reset()
        self._status()

    def _in_session(self, packet: p.Packet, datagram: bytes, sender, now_s: float) -> None:
        session = self.session
        if session is None or packet.session != session.id or sender != session.peer:
            self.counters.dropped_other += 1  # cheap: no HMAC for traffic that is not the session's
            return
        if not p.verify(session.key, datagram):
            self.counters.dropped_auth += 1
            return
        content = self._parse(packet)
        if content is None:  # a malformed keyed packet does not advance the replay window
            self.counters.dropped_malformed += 1
            return
        if not session.window.accept(packet.sequence):
            self.counters.dropped_replay += 1
            return
        if session.interactive:  # no references in interactive mode: any datagram of the host feeds the watchdog
            session.last_useful_s = now_s
        if packet.type == p.CONFIGURE:
            self._configure(*content, now_s)
        elif packet.type == p.STOP:
            session.ending = p.REASON_STOPPED
        elif packet.type == p.STATUS_REQUEST:
            self._status()
        elif packet.type == p.START:
            self._start(*content, now_s)
        elif packet.type == p.REFERENCE:
            first, _, values = content
            ahead = range(session.sample, session.sample + REFERENCE_WINDOW)
            useful = {first + i: float(v) for i, v in enumerate(values) if first + i in ahead}
            if useful:  # only a block for the current or coming samples feeds the watchdog
                session.references.update(useful)
                session.last_useful_s = now_s

    def _parse(self, packet: p.Packet):
        """The payload's fields if valid for its type, else None."""
        if packet.type in (p.STOP, p.STATUS_REQUEST):
            return () if not packet.payload else None
        if packet.type == p.CONFIGURE:
            return p.parse_configure(packet.payload)
        if packet.type == p.START:
            fields = p.parse_fixed(packet.payload, p.START_PAYLOAD)
            valid = fields is not None and 1 <= fields[0] <= REFERENCE_WINDOW and fields[1] <= p.MAX_SAMPLE_INDEX
            return fields if valid else None
        reference = p.parse_reference(packet.payload)
        if reference is None or reference[1] != self.period_us or not all(map(math.isfinite, reference[2])):
            return None
        return reference

    def _start(self, lead: int, length: int, now_s: float) -> None:
        session = self.session
        if session.running:
            self._status()
            return
        if session.interactive or all(session.sample + i in session.references for i in range(lead)):
            session.running, session.last_useful_s, session.gap_samples = True, now_s, 0
            session.end = session.sample + length if length else None
            self._status()
        else:  # never run on references the rig has not received
            self._status(p.REASON_NO_LEAD)

    def _configure(self, mode: int, layout: int, values: tuple[float, ...], now_s: float) -> None:
        """Interactive mode with this parameter vector; or the session ends at the next tick with the refusal's
        reason, the rig at zero duty."""
        step, session = self.interactive, self.session
        if step is None or session.running or mode != step.mode or layout != step.layout:
            session.ending = p.REASON_NO_STEP  # closed at the next tick, as by STOP: zero duty from then on
            return
        verdict = step.check(values, (self.low, self.high))
        if verdict != 0:  # nothing of the vector is taken
            session.ending = p.REASON_PARAMETER_COUNT if verdict < 0 else p.REASON_PARAMETER_RANGE
            return
        step.configure(values)
        step.reset(0.0)
        session.interactive, session.last_useful_s = True, now_s
        self._status()

    def _epoch(self, now_s: float) -> int:
        return math.floor(now_s / CHALLENGE_LIFETIME_S)

    def _challenge(self, session: int, host_nonce: int, epoch: int, peer) -> int:
        """docs/rig-protocol.md, Sequence 1: bound to the HELLO's sender, so an ARM counts from there only
        (a copy of it delivered first from elsewhere took the session being set up)."""
        message = struct.pack("<IQq", session, host_nonce, epoch) + p.address_bytes(peer)
        digest = hmac.new(self.secret, message, hashlib.sha256).digest()
        return int.from_bytes(digest[:8], "little")

    # -- sending ----------------------------------------------------------------------------------
    def _send(self, packet_type: int, payload: bytes) -> None:
        session = self.session
        session.sequence += 1
        self.outbox.append((p.encode(session.key, packet_type, session.id, session.sequence, payload), session.peer))

    def _status(self, reason: int | None = None, *, closing: bool = False) -> None:
        """A STATUS of the session: armed and running as they are, or both 0 when it closes."""
        c, session = self.counters, self.session
        self._send(p.STATUS, p.Status(not closing, session.running and not closing,
                                      self.reason if reason is None else reason, c.dropped_auth, c.dropped_replay,
                                      c.dropped_malformed, c.dropped_other, session.sample, session.port).pack())

    def _flush_telemetry(self, records: list[list]) -> None:
        session = self.session
        block_flags = 0
        for record in records:
            block_flags |= record[p.FLAGS_FIELD]
        packet_type = p.INTERACTIVE_TELEMETRY if session.interactive else p.TELEMETRY
        body = b"".join(p.RECORDS[packet_type].pack(*record) for record in records)
        self._send(packet_type, p.TELEMETRY_HEAD.pack(session.telemetry_first, len(records), block_flags) + body)
        session.telemetry_first += len(records)

    def _end(self, reason: int, now_s: float) -> None:
        """Flush telemetry, say why in a last STATUS, forget the session: zero duty from now on."""
        session = self.session
        session.ended_s = now_s
        if session.telemetry:
            self._flush_telemetry(session.telemetry)
        session.running = False
        self.reason = reason
        self._status(reason, closing=True)
        self.session, self.last_session = None, session
        if self.close_channel is not None and session.port:
            self.close_channel()

    # -- one control period --------------------------------------------------------------------
    def tick(self, now_s: float, measured_Nmm: float, coil_C: float = math.nan, angle_rad: float = 0.0) -> float:
        """One period: the duty to apply now, from the reference of the current sample.

        ``measured_Nmm`` is the sensor's reading at the start of the period; it completes the
        telemetry record of the previous sample (the torque that sample's duty produced).
        ``angle_rad`` is the encoder's angle, read at the same time (interactive mode).
        """
        self.counters.ticks += 1
        self.challenges_left = CHALLENGES_PER_TICK
        session = self.session
        if session is not None and session.telemetry:  # flushed below, once the watchdog could flag it
            session.telemetry[-1][0], session.telemetry[-1][3] = _float32(measured_Nmm), _float32(coil_C)
        if session is not None and session.ending is not None:
            self._end(session.ending, now_s)
            session = None
        elif session is not None and not session.running and now_s - session.opened_s > SETUP_TIMEOUT_S:
            self._end(p.REASON_SETUP_TIMEOUT, now_s)
            session = None
        if session is None or not session.running:
            self.duty = 0.0
            return self.duty
        if session.interactive:
            return self._interactive_tick(session, now_s, measured_Nmm, angle_rad)
        flags = 0
        requested = session.references.pop(session.sample, None)
        session.gap_samples = 0 if requested is not None else session.gap_samples + 1
        if now_s - session.last_useful_s > self.watchdog_s or session.gap_samples * self.period_s > self.watchdog_s:
            if session.telemetry:
                session.telemetry[-1][p.FLAGS_FIELD] |= p.FLAG_WATCHDOG
            self._end(p.REASON_WATCHDOG, now_s)  # latched: the host must open a new session
            self.duty = 0.0
            return self.duty
        if len(session.telemetry) >= TELEMETRY_EVERY:
            self._flush_telemetry(session.telemetry)
            session.telemetry = []
        if requested is None:
            flags |= p.FLAG_HELD
            requested = session.last_reference_Nmm
        clamped = min(max(requested, self.low), self.high)
        clamped = min(max(clamped, session.last_reference_Nmm - self.slew_step),
                      session.last_reference_Nmm + self.slew_step)
        if clamped != requested:
            flags |= p.FLAG_CLIPPED
        duty, saturated, invalid = self.controller(clamped, measured_Nmm)
        flags |= (p.FLAG_SATURATED if saturated else 0) | (p.FLAG_INVALID_INPUT if invalid else 0)
        session.last_reference_Nmm = clamped
        session.telemetry.append([math.nan, _float32(duty), _float32(clamped), math.nan, flags])
        session.sample += 1
        if session.sample == session.end:
            session.ending = p.REASON_END  # the next tick completes the last record and ends the session
        self.duty = duty
        return duty

    def _interactive_tick(self, session: Session, now_s: float, measured_Nmm: float, angle_rad: float) -> float:
        """One period of interactive mode: the rig's own step turns the knob's motion into the duty.

        θ counts from the encoder's angle at the first running period; ω is the backward
        difference of the encoder over one period (0 in the first).
        """
        if now_s - session.last_useful_s > self.watchdog_s:  # the host went quiet: zero duty, session closed
            if session.telemetry:
                session.telemetry[-1][p.FLAGS_FIELD] |= p.FLAG_WATCHDOG
            self._end(p.REASON_WATCHDOG, now_s)
            self.duty = 0.0
            return self.duty
        if len(session.telemetry) >= TELEMETRY_EVERY:
            self._flush_telemetry(session.telemetry)
            session.telemetry = []
        if session.angle_start_rad is None:
            session.angle_start_rad = session.angle_previous_rad = angle_rad
        theta = angle_rad - session.angle_start_rad
        omega = (angle_rad - session.angle_previous_rad) / self.period_s
        session.angle_previous_rad = angle_rad
        step = self.interactive
        outputs = step(theta, omega, measured_Nmm)
        if outputs is None:  # an input that is not finite: the safe duty, the step's state kept
            duty, flags, reference, depth, signal, phase = 0.0, p.FLAG_INVALID_INPUT, math.nan, math.nan, math.nan, 0xFFFF
        else:
            duty, flags = float(outputs[step.index["alpha"]]), 0
            reference, depth, signal = (float(outputs[step.index[name]]) for name in ("T_ref_Nmm", step.depth,
                                                                                       step.signal))
            phase = int(round(outputs[step.index["phase"]]))
        session.telemetry.append([math.nan, _float32(duty), _float32(reference), math.nan, flags, _float32(theta),
                                  _float32(omega), _float32(depth), _float32(signal), phase])
        session.sample += 1
        if session.sample == session.end:
            session.ending = p.REASON_END
        self.duty = duty
        return duty
