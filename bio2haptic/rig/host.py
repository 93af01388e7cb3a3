"""The host side of one stream as a state machine on an injected clock: no sockets, no sleeps.

``HostSession.poll(now_s)`` returns the datagrams to send now; ``receive(datagram, now_s)``
takes the rig's answers. The sequence (docs/rig-protocol.md): HELLO → CHALLENGE → ARM →
STATUS armed → the first ``lead`` samples of reference → START → STATUS running → the rest
of the reference a lead ahead of the rig's clock, telemetry coming back → STOP.
``client.stream`` drives it over UDP and the wall clock; the tests drive it on a virtual
clock against the simulated rig.

Interactive mode (``configure``: a CONFIGURE payload): after ARM the host sends CONFIGURE,
then START with a lead of 1 (the rig's own step makes the reference), then STATUS_REQUEST
every 10 ms as the watchdog's heartbeat; ``reference_Nmm`` only sets the session's length.
"""

from __future__ import annotations

import math
import secrets
import threading
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from kernel.validation import ParameterError

from . import protocol as p

BLOCK = 10  # samples per reference block: one every 10 ms
RETRY_S = 0.2  # a HELLO, ARM or START without an answer is sent again after this
START_TRIES = 3


@dataclass
class StreamResult:
    """What one stream did, as the host saw it.

    Attributes
    ----------
    samples_sent, samples_received : int
        Reference samples sent and telemetry records received.
    rmse_Nmm : float
        RMS of measured minus reference torque over the received records [N mm]; in
    interactive mode, of the measured magnitude minus the rig's own reference.
    dropped_by_rig : tuple of int
        The rig's drop counters: auth, replay, malformed, other (session, sender or busy).
    stopped_by_user : bool
        Whether the stream ended by STOP from the host (Ctrl-C, the page's STOP, a stop event).
    flags_seen : int
        OR of every telemetry record's flags (``protocol`` FLAG_* bits).
    rig_reason : int
        Reason of the rig's last STATUS (``protocol.REASONS``).
    """
    samples_sent: int
    samples_received: int
    rmse_Nmm: float
    dropped_by_rig: tuple[int, int, int, int]  # auth, replay, malformed, other (session, sender or busy)
    stopped_by_user: bool
    flags_seen: int
    rig_reason: int = 0  # of the rig's last STATUS (protocol.REASONS)


@dataclass
class HostSession:
    """The host side of one stream, driven by ``poll(now_s)`` and ``receive(datagram, now_s)``.

    Parameters
    ----------
    key : bytes
        The pre-shared key.
    reference_Nmm : numpy.ndarray
        The torque reference, one finite sample per period [N mm].
    period_s : float
        Sample period [s].
    lead_s : float
        How far ahead of the rig's clock references are sent [s].
    answer_timeout_s : float
        A handshake step without an answer for this long ends the stream with an error [s].
    on_telemetry : callable
        Called with (first sample index, records) for each telemetry block.
    configure : bytes or None
        Interactive mode: the CONFIGURE payload (``protocol.configure_payload``).
    session, host_nonce : int
        The session id (32 bits) and the ARM's nonce (64 bits); random by default.

    Raises
    ------
    ParameterError
        If the reference is empty, not one-dimensional or not finite.
    """
    key: bytes
    reference_Nmm: np.ndarray
    period_s: float = 1e-3
    lead_s: float = 0.03
    answer_timeout_s: float = 1.0
    on_telemetry: Callable[[int, list], None] = lambda first, records: None
    configure: bytes | None = None  # interactive mode: the CONFIGURE payload (protocol.configure_payload)
    session: int = field(default_factory=lambda: secrets.randbits(32))
    host_nonce: int = field(default_factory=lambda: secrets.randbits(64))

    def __post_init__(self) -> None:
        reference = np.asarray(self.reference_Nmm, dtype=float)
        if reference.ndim != 1 or reference.size == 0 or not np.all(np.isfinite(reference)):
            raise ParameterError("the reference must be a non-empty sequence of finite torques [N mm]")
        self.reference_Nmm = reference
        self.total = reference.size
        self.lead = min(self.total, max(1, math.ceil(self.lead_s / self.period_s - 1e-9)))
        if self.configure is not None:
            self.lead = 1  # no references to hold: START needs none
        self.heartbeats = 0
        self.numbering = threading.Lock()
        self.period_us = round(self.period_s * 1e6)
        self.phase = "hello"
        self.sequence = 0
        self.session_key: bytes | None = None
        self.rig_window = p.ReplayWindow()  # the rig's session datagrams, each taken once
        self.replays_dropped = 0  # keyed datagrams of the rig seen before: a copy or a replay
        self.session_port = 0
        self.status: p.Status | None = None
        self.sent = self.received = 0
        self.squared = 0.0
        self.flags_seen = 0
        self.error = ""
        self.last_try_s = -math.inf
        self.first_try_s: float | None = None
        self.start_tries = 0
        self.running_since_s = self.stop_sent_s = 0.0

    @property
    def done(self) -> bool:
        return self.phase in ("done", "failed")

    # -- sending ----------------------------------------------------------------------------
    def _packet(self, packet_type: int, payload: bytes = b"") -> bytes:
        with self.numbering:  # client.stream's heartbeat thread numbers packets too
            self.sequence += 1
            sequence = self.sequence
        key = self.key if packet_type in p.PRE_SESSION else self.session_key
        return p.encode(key, packet_type, self.session, sequence, payload)

    def heartbeat(self) -> list[bytes]:
        """A STATUS_REQUEST while an interactive session streams (for a thread apart from poll's)."""
        return [self._packet(p.STATUS_REQUEST)] if self.configure is not None and self.phase == "stream" else []

    def _blocks(self, up_to: int) -> list[bytes]:
        """Whole blocks until ``up_to`` samples are sent (a block may run past it)."""
        datagrams = []
        while self.sent < up_to:
            count = min(BLOCK, self.total - self.sent)
            datagrams.append(self._packet(p.REFERENCE, p.reference_payload(
                self.sent, self.period_us, self.reference_Nmm[self.sent:self.sent + count])))
            self.sent += count
        return datagrams

    def _retry_due(self, now_s: float) -> bool:
        if self.first_try_s is None:
            self.first_try_s = now_s
        if now_s - self.first_try_s > self.answer_timeout_s:
            self.phase, self.error = "failed", (f"no answer from the rig within {self.answer_timeout_s:g} s while "
                                                f"waiting to {self.phase} (is it running, and does it use the same key?)")
            return False
        if now_s - self.last_try_s >= RETRY_S:
            self.last_try_s = now_s
            return True
        return False

    def _answered(self) -> None:
        self.first_try_s, self.last_try_s = None, -math.inf

    def poll(self, now_s: float) -> list[bytes]:
        """The datagrams to send at ``now_s``."""
        if self.phase == "hello" and self._retry_due(now_s):
            return [self._packet(p.HELLO, p.HELLO_PAYLOAD.pack(self.host_nonce, self.period_us))]
        if self.phase == "arm" and self._retry_due(now_s):
            return [self._packet(p.ARM, p.ARM_PAYLOAD.pack(self.period_us, self.host_nonce, self.challenge, 0))]
        if self.phase == "configure" and self._retry_due(now_s):
            return [self._packet(p.CONFIGURE, self.configure)]
        if self.phase == "start" and self._retry_due(now_s):
            if self.configure is not None:
                return [self._packet(p.START, p.START_PAYLOAD.pack(1, self.total))]
            self.sent = 0  # the lead again: the rig keeps what it has, and START needs all of it
            return [*self._blocks(self.lead), self._packet(p.START, p.START_PAYLOAD.pack(self.lead, self.total))]
        if self.phase == "finishing":  # everything arrived: stop, and wait a little for the rig's last STATUS
            self.phase, self.stop_sent_s = "stopping", now_s
            return [self._packet(p.STOP)]
        if self.phase == "stopping" and now_s - self.stop_sent_s > RETRY_S:
            self.phase = "done"
        if self.phase == "stream":
            elapsed = now_s - self.running_since_s
            if elapsed > self.total * self.period_s + 1.0:
                self.phase = "done"  # the rig went quiet: stop with what arrived
                return [self._packet(p.STOP)]
            if self.configure is not None:  # the watchdog's heartbeat, one per block time
                due = int(elapsed / (BLOCK * self.period_s)) + 1
                if due > self.heartbeats:
                    self.heartbeats = due
                    return [self._packet(p.STATUS_REQUEST)]
                return []
            return self._blocks(min(self.total, self.lead + int(elapsed / self.period_s)))
        return []

    def stop(self) -> list[bytes]:
        """STOP now (the end, Ctrl-C or a signal): the datagram to send, if a session exists."""
        was_in_session = self.session_key is not None and not self.done
        self.phase = "done" if self.phase != "failed" else "failed"
        return [self._packet(p.STOP)] if was_in_session else []

    # -- receiving --------------------------------------------------------------------------
    def receive(self, datagram: bytes, now_s: float) -> list[bytes]:
        """Take one datagram from the rig; returns what to send in answer at once."""
        packet = p.peek(datagram)
        if packet is None or packet.session != self.session:
            return []
        if packet.type == p.CHALLENGE and self.phase == "hello" and p.verify(self.key, datagram):
            fields = p.parse_fixed(packet.payload, p.CHALLENGE_PAYLOAD)
            if fields is None or fields[0] != self.host_nonce:
                return []
            self.challenge = fields[1]
            self.session_key = p.session_key(self.key, self.session, self.host_nonce, self.challenge)
            self.phase = "arm"
            self._answered()
            return self.poll(now_s)
        if self.session_key is None or not p.verify(self.session_key, datagram):
            return []
        if not self.rig_window.accept(packet.sequence):  # a copy sent again by anyone: its rows would count twice
            self.replays_dropped += 1
            return []
        if packet.type == p.STATUS:
            return self._on_status(p.Status.parse(packet.payload), now_s)
        if packet.type in (p.TELEMETRY, p.INTERACTIVE_TELEMETRY):
            self._on_telemetry(p.parse_telemetry(packet.payload, packet.type), packet.type == p.TELEMETRY)
        return []

    def _on_status(self, status: p.Status | None, now_s: float) -> list[bytes]:
        if status is None:
            return []
        self.status = status
        if not status.armed:  # the rig ended the session: watchdog, STOP, timeout or a refused CONFIGURE
            if self.phase in ("arm", "configure", "start"):
                self.phase, self.error = "failed", f"the rig closed the session ({p.REASONS.get(status.reason, status.reason)})"
            elif not self.done:
                self.phase = "done"  # after our STOP, or the rig stopped on its own (watchdog)
            return []
        if self.phase == "arm":
            self.session_port = status.session_port
            self.phase = "start" if self.configure is None else "configure"
            self._answered()
            return self.poll(now_s)
        if self.phase == "configure" and status.reason == p.REASON_OK and not status.running:
            self.phase = "start"
            self._answered()
            return self.poll(now_s)
        if self.phase == "start" and status.running:
            self.phase, self.running_since_s = "stream", now_s
            if self.configure is not None:
                self.sent = self.total  # the session's length: the rig makes every sample itself
            return self.poll(now_s)
        if self.phase == "start" and status.reason == p.REASON_NO_LEAD:
            self.start_tries += 1
            if self.start_tries >= START_TRIES:
                self.phase, self.error = "failed", f"the rig refused START {START_TRIES} times: the lead did not arrive"
                return [self._packet(p.STOP)]
            self.last_try_s = -math.inf
        return []

    def _on_telemetry(self, parsed, prescribed: bool = True) -> None:
        if parsed is None:
            return
        first, block_flags, records = parsed
        self.on_telemetry(first, records)
        self.flags_seen |= block_flags
        for offset, record in enumerate(records):
            if first + offset < self.total:
                if prescribed:  # against the reference sent
                    self.squared += (record[0] - self.reference_Nmm[first + offset]) ** 2
                else:  # against the rig's own reference; the sensor's sign follows the motion
                    self.squared += (abs(record[0]) - record[2]) ** 2
        self.received = max(self.received, first + len(records))
        if self.received >= self.total and self.phase == "stream":
            self.phase = "finishing"

    def result(self, stopped_by_user: bool = False) -> StreamResult:
        status = self.status
        dropped = status.dropped if status is not None else (0, 0, 0, 0)
        return StreamResult(self.sent, self.received, math.sqrt(self.squared / max(self.received, 1)), dropped,
                            stopped_by_user, self.flags_seen, status.reason if status is not None else 0)
