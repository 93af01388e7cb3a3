"""The host ↔ rig UDP protocol, version 2 (byte layout in ``docs/rig-protocol.md``).

Every datagram: a 22-byte little-endian header, a payload, and a 32-byte HMAC-SHA256 tag
over header and payload. HELLO, CHALLENGE and ARM are keyed with the pre-shared key; every
other datagram with a session key derived from the pre-shared key, the host's nonce and
the rig's challenge, so no datagram of an earlier session verifies in a later one.
"""

from __future__ import annotations

import hashlib
import hmac
import os
import socket
import stat
import struct
import warnings
from dataclasses import dataclass
from pathlib import Path

from kernel.validation import ParameterError

MAGIC = b"B2H2"
VERSION = 2
HEADER = struct.Struct("<4sBBHIQH")  # magic, version, type, flags, session, sequence, payload length
TAG_BYTES = 32
MAX_DATAGRAM = 1400  # below a typical Ethernet MTU
KEY_ENV = "BIO2HAPTIC_RIG_KEY"
KEY_MIN_BYTES, KEY_MAX_BYTES = 16, 4096
MAX_SEQUENCE = 2**63 - 1
MAX_SAMPLE_INDEX = 2**48  # ~8900 years at 1 kHz: far below uint64 overflow of index + count

# host -> rig
HELLO, ARM, START, STOP, REFERENCE, STATUS_REQUEST, CONFIGURE = 1, 2, 3, 4, 5, 6, 7
# rig -> host
CHALLENGE, STATUS, TELEMETRY, INTERACTIVE_TELEMETRY = 16, 17, 18, 19
TYPES = {HELLO: "hello", ARM: "arm", START: "start", STOP: "stop", REFERENCE: "reference",
         STATUS_REQUEST: "status_request", CONFIGURE: "configure", CHALLENGE: "challenge", STATUS: "status",
         TELEMETRY: "telemetry", INTERACTIVE_TELEMETRY: "interactive_telemetry"}
RIG_TYPES = frozenset({CHALLENGE, STATUS, TELEMETRY, INTERACTIVE_TELEMETRY})  # never accepted by the rig
PRE_SESSION = frozenset({HELLO, ARM, CHALLENGE})  # keyed with the pre-shared key

HELLO_PAYLOAD = struct.Struct("<QI")  # host nonce, sample period [us]
CHALLENGE_PAYLOAD = struct.Struct("<QQ")  # the host nonce echoed, the rig's challenge
ARM_PAYLOAD = struct.Struct("<IQQQ")  # sample period [us], host nonce, challenge, first sample index
START_PAYLOAD = struct.Struct("<IQ")  # lead: samples the rig must hold before it starts; samples to play (0: until STOP)
REFERENCE_HEAD = struct.Struct("<QIH")  # first sample index, sample period [us], count; then count x float32
STATUS_PAYLOAD = struct.Struct("<BBHIIIIQH")  # armed, running, reason, dropped auth/replay/malformed/other, sample, port
TELEMETRY_HEAD = struct.Struct("<QHH")  # first sample index, count, block flags; then count records
TELEMETRY_RECORD = struct.Struct("<ffffH")  # T_meas, alpha, T_ref in use, coil temperature, flags
# interactive mode: the same five, then knob angle [rad], its speed [rad/s], depth [m] or infused volume [m^3],
# tissue force [N] or tip pressure [Pa], phase code
INTERACTIVE_RECORD = struct.Struct("<ffffHffffH")
RECORDS = {TELEMETRY: TELEMETRY_RECORD, INTERACTIVE_TELEMETRY: INTERACTIVE_RECORD}
RECORD_FIELDS = ("T_meas_Nmm", "alpha", "T_ref_Nmm", "coil_C", "flags")  # names of a record's fields, in order
INTERACTIVE_FIELDS = (*RECORD_FIELDS, "theta_rad", "omega_rad_s", "depth_m_or_volume_m3", "force_N_or_pressure_Pa",
                      "phase")
FLAGS_FIELD = 4  # of a record
MAX_REFERENCE_SAMPLES = (MAX_DATAGRAM - HEADER.size - REFERENCE_HEAD.size - TAG_BYTES) // 4  # 333
CONFIGURE_HEAD = struct.Struct("<BBHI")  # interactive mode, 0, parameter count, parameter layout; then float64s
MAX_CONFIGURE_VALUES = (MAX_DATAGRAM - HEADER.size - CONFIGURE_HEAD.size - TAG_BYTES) // 8  # 167
MODE_NEEDLE, MODE_SYRINGE = 1, 2
MODES = {"needle": MODE_NEEDLE, "syringe": MODE_SYRINGE}

# STATUS reasons
REASON_OK, REASON_WATCHDOG, REASON_STOPPED, REASON_NO_LEAD, REASON_SETUP_TIMEOUT, REASON_END = 0, 1, 2, 3, 4, 5
REASON_NO_STEP, REASON_PARAMETER_COUNT, REASON_PARAMETER_RANGE = 6, 7, 8  # CONFIGURE refused
REASONS = {REASON_OK: "ok", REASON_WATCHDOG: "watchdog", REASON_STOPPED: "stopped",
           REASON_NO_LEAD: "start refused: lead not received", REASON_SETUP_TIMEOUT: "not started in time",
           REASON_END: "end of the reference",
           REASON_NO_STEP: "configure refused: the rig has no interactive step of this mode and layout, or it runs",
           REASON_PARAMETER_COUNT: "configure refused: wrong number of parameters",
           REASON_PARAMETER_RANGE: "configure refused: a parameter outside its range"}

# per-sample flags in telemetry
FLAG_WATCHDOG = 1 << 0  # no valid reference for the watchdog time: safe state
FLAG_SATURATED = 1 << 1  # duty limited: at a bound or by the slew limit
FLAG_CLIPPED = 1 << 2  # reference clamped to the torque range or slew limit
FLAG_NOT_ARMED = 1 << 3  # not armed or stopped: safe state
FLAG_INVALID_INPUT = 1 << 4
FLAG_HELD = 1 << 5  # this sample's reference never arrived: the last one was held
FLAG_NAMES = {FLAG_WATCHDOG: "watchdog", FLAG_SATURATED: "saturated", FLAG_CLIPPED: "clipped_reference",
              FLAG_NOT_ARMED: "not_armed", FLAG_INVALID_INPUT: "invalid_input", FLAG_HELD: "held_reference"}


class LowEntropyKeyWarning(UserWarning):
    """The rig key has few distinct bytes: guessable."""


def load_key(key_file: str | Path | None = None) -> bytes:
    """The pre-shared key: from a private file, or the environment variable BIO2HAPTIC_RIG_KEY.

    As ssh does with private keys, a file that is not a regular file, is readable or
    writable by group or others, or is larger than 4096 bytes is refused.
    """
    if key_file is not None:
        key = _read_key_file(Path(key_file))
    else:
        key = os.environ.get(KEY_ENV, "").encode()
        if not key:
            raise ParameterError(f"no rig key: give --key-file or set {KEY_ENV}")
    if len(key) < KEY_MIN_BYTES:
        raise ParameterError(f"the rig key must be at least {KEY_MIN_BYTES} bytes, got {len(key)}")
    if len(set(key)) < 8:
        warnings.warn(f"the rig key has only {len(set(key))} distinct bytes: make one with "
                      "'head -c 32 /dev/urandom | base64'", LowEntropyKeyWarning, stacklevel=2)
    return key


def _read_key_file(path: Path) -> bytes:
    try:
        descriptor = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
    except OSError as error:
        raise ParameterError(f"cannot read the rig key file {path}: {error.strerror}") from None
    info = os.fstat(descriptor)  # of the file opened, not of a path that may change under us
    if not stat.S_ISREG(info.st_mode):  # before fdopen, which refuses a directory naming only the descriptor
        os.close(descriptor)
        raise ParameterError(f"the rig key file {path} is not a regular file")
    with os.fdopen(descriptor, "rb") as file:
        if info.st_mode & 0o077:
            raise ParameterError(f"the rig key file {path} is accessible by group or others "
                                 f"(mode {stat.S_IMODE(info.st_mode):04o}); run 'chmod 600 {path}'")
        if info.st_size > KEY_MAX_BYTES:
            raise ParameterError(f"the rig key file {path} holds {info.st_size} bytes, more than the "
                                 f"{KEY_MAX_BYTES} a key may have")
        # the key is the file's bytes up to a final line end (base64 > KEY writes one); other whitespace is key
        return file.read(KEY_MAX_BYTES + 1).removesuffix(b"\n").removesuffix(b"\r")


def session_key(key: bytes, session: int, host_nonce: int, challenge: int) -> bytes:
    """The key of one session: HMAC-SHA256 of the session's identity under the pre-shared key."""
    return hmac.new(key, b"B2H2 session" + struct.pack("<IQQ", session, host_nonce, challenge), hashlib.sha256).digest()


@dataclass(frozen=True)
class Packet:
    """A datagram's header fields and payload (the tag already checked or not, as the caller says).

    Attributes
    ----------
    type : int
        The packet type (a key of ``TYPES``).
    session : int
        The 32-bit session id.
    sequence : int
        The sender's sequence number (0 to 2^63 - 1).
    payload : bytes
        The bytes between header and tag.
    """
    type: int
    session: int
    sequence: int
    payload: bytes


def encode(key: bytes, packet_type: int, session: int, sequence: int, payload: bytes = b"") -> bytes:
    """One datagram: header, payload and HMAC-SHA256 tag under ``key``.

    Parameters
    ----------
    key : bytes
        The pre-shared or session key.
    packet_type : int
        A key of ``TYPES``.
    session : int
        The session id, 0 to 2^32 - 1.
    sequence : int
        The sender's sequence number, 0 to 2^63 - 1.
    payload : bytes
        The packet's payload.

    Returns
    -------
    bytes
        The datagram, at most ``MAX_DATAGRAM`` bytes.

    Raises
    ------
    ParameterError
        For an unknown type, a session or sequence out of range, or a payload too long for one datagram.
    """
    if packet_type not in TYPES:
        raise ParameterError(f"unknown packet type {packet_type}")
    if not 0 <= session < 2**32 or not 0 <= sequence <= MAX_SEQUENCE:
        raise ParameterError(f"session must be in 0..2^32-1 and sequence in 0..2^63-1, got {session}, {sequence}")
    if HEADER.size + len(payload) + TAG_BYTES > MAX_DATAGRAM:
        raise ParameterError(f"a payload of {len(payload)} bytes does not fit in one {MAX_DATAGRAM}-byte datagram")
    body = HEADER.pack(MAGIC, VERSION, packet_type, 0, session, sequence, len(payload)) + payload
    return body + hmac.new(key, body, hashlib.sha256).digest()


def peek(datagram: bytes) -> Packet | None:
    """The packet's header fields if its framing is valid, else None; the tag is not checked.

    Cheap enough to run on every datagram of a flood before any HMAC is computed.
    """
    if not HEADER.size + TAG_BYTES <= len(datagram) <= MAX_DATAGRAM:
        return None
    magic, version, packet_type, flags, session, sequence, length = HEADER.unpack_from(datagram)
    if magic != MAGIC or version != VERSION or packet_type not in TYPES or flags != 0 \
            or sequence > MAX_SEQUENCE or len(datagram) != HEADER.size + length + TAG_BYTES:
        return None
    return Packet(packet_type, session, sequence, datagram[HEADER.size:-TAG_BYTES])


def verify(key: bytes, datagram: bytes) -> bool:
    """Whether the datagram's tag is its HMAC-SHA256 under ``key`` (constant-time comparison).

    Parameters
    ----------
    key : bytes
        The key the sender used.
    datagram : bytes
        A whole datagram, tag last.

    Returns
    -------
    bool
    """
    body, tag = datagram[:-TAG_BYTES], datagram[-TAG_BYTES:]
    return hmac.compare_digest(tag, hmac.new(key, body, hashlib.sha256).digest())


def decode(key: bytes, datagram: bytes) -> tuple[Packet | None, str]:
    """The packet and "" if valid, else None and why it was dropped ("malformed" or "auth")."""
    packet = peek(datagram)
    if packet is None:
        return None, "malformed"
    if not verify(key, datagram):
        return None, "auth"
    return packet, ""


def ipv4_port(address) -> tuple[int, int] | None:
    """(IPv4 as uint32, port) of a UDP address, ("127.0.0.1", 9870) or (0x7F000001, 9870) alike, as the C
    rig's ``b2h_address`` holds it; None for any other address (the in-memory network's names)."""
    if not (isinstance(address, tuple) and len(address) >= 2):
        return None
    host, port = address[:2]
    if not (isinstance(port, int) and 0 <= port < 65536):
        return None
    if isinstance(host, int) and 0 <= host < 2**32:
        return host, port
    try:
        return int.from_bytes(socket.inet_aton(host), "big"), port
    except (OSError, TypeError):
        return None


def address_bytes(address) -> bytes:
    """A sender as the challenge binds it: IPv4 (uint32) and port (uint16), little-endian (:func:`ipv4_port`);
    any other address by a digest of its text."""
    pair = ipv4_port(address)
    if pair is None:
        pair = int.from_bytes(hashlib.sha256(repr(address).encode()).digest()[:4], "little"), 0
    return struct.pack("<IH", *pair)


class ReplayWindow:
    """Accepts each sequence number once, within 64 of the highest accepted (RFC 4303, 3.4.3).

    Duplicates and datagrams older than the window are refused; a reordered datagram
    inside the window is still accepted once.
    """

    SIZE = 64

    def __init__(self, highest: int = -1) -> None:
        self.highest, self.seen = highest, 1  # bit i: highest - i was accepted

    def check(self, sequence: int) -> bool:
        """Whether ``sequence`` would be accepted; changes nothing."""
        if sequence > self.highest:
            return True
        offset = self.highest - sequence
        return offset < self.SIZE and not (self.seen >> offset) & 1

    def accept(self, sequence: int) -> bool:
        if not self.check(sequence):
            return False
        if sequence > self.highest:
            shift = sequence - self.highest
            self.seen = ((self.seen << shift) | 1) & ((1 << self.SIZE) - 1) if shift < self.SIZE else 1
            self.highest = sequence
        else:
            self.seen |= 1 << (self.highest - sequence)
        return True


def reference_payload(first_sample: int, period_us: int, torques_Nmm) -> bytes:
    """The payload of a REFERENCE block.

    Parameters
    ----------
    first_sample : int
        Index of the block's first sample, 0 to 2^48.
    period_us : int
        Sample period [µs].
    torques_Nmm : iterable of float
        1 to ``MAX_REFERENCE_SAMPLES`` reference torques [N mm] (sent as float32).

    Returns
    -------
    bytes

    Raises
    ------
    ParameterError
        For an empty or too long block, or a first index out of range.
    """
    values = list(torques_Nmm)
    if not 0 < len(values) <= MAX_REFERENCE_SAMPLES:
        raise ParameterError(f"a reference block carries 1 to {MAX_REFERENCE_SAMPLES} samples, got {len(values)}")
    if not 0 <= first_sample <= MAX_SAMPLE_INDEX:
        raise ParameterError(f"first sample index must be in 0..2^48, got {first_sample}")
    return REFERENCE_HEAD.pack(first_sample, period_us, len(values)) + struct.pack(f"<{len(values)}f", *values)


def parse_reference(payload: bytes) -> tuple[int, int, tuple[float, ...]] | None:
    """A REFERENCE payload's fields, or None if its framing is wrong.

    Parameters
    ----------
    payload : bytes
        The packet's payload.

    Returns
    -------
    tuple or None
        (first sample index, period [µs], torques [N mm]).
    """
    if len(payload) < REFERENCE_HEAD.size:
        return None
    first, period, count = REFERENCE_HEAD.unpack_from(payload)
    if count == 0 or len(payload) != REFERENCE_HEAD.size + 4 * count or first > MAX_SAMPLE_INDEX:
        return None
    return first, period, struct.unpack_from(f"<{count}f", payload, REFERENCE_HEAD.size)


def parse_fixed(payload: bytes, layout: struct.Struct) -> tuple | None:
    """A fixed-size payload's fields, or None if its length is wrong."""
    return layout.unpack(payload) if len(payload) == layout.size else None


def parse_telemetry(payload: bytes, packet_type: int = TELEMETRY):
    """(first sample, block flags, records) of a TELEMETRY or INTERACTIVE_TELEMETRY payload, else None."""
    record = RECORDS[packet_type]
    if len(payload) < TELEMETRY_HEAD.size:
        return None
    first, count, block_flags = TELEMETRY_HEAD.unpack_from(payload)
    if len(payload) != TELEMETRY_HEAD.size + count * record.size:
        return None
    records = [record.unpack_from(payload, TELEMETRY_HEAD.size + i * record.size) for i in range(count)]
    return first, block_flags, records


def layout_id(names) -> int:
    """The parameter vector's layout: the first 4 bytes (little-endian) of SHA-256 of its names joined by ","."""
    return int.from_bytes(hashlib.sha256(",".join(names).encode()).digest()[:4], "little")


def configure_payload(mode: int, layout: int, values) -> bytes:
    """The payload of a CONFIGURE packet: the interactive mode and its parameter vector.

    Parameters
    ----------
    mode : int
        A value of ``MODES`` (needle or syringe).
    layout : int
        The vector's layout id (``layout_id`` of its parameter names).
    values : iterable of float
        1 to ``MAX_CONFIGURE_VALUES`` parameter values in SI units, in the layout's order (sent as float64).

    Returns
    -------
    bytes

    Raises
    ------
    ParameterError
        For an empty or too long vector.
    """
    values = [float(value) for value in values]
    if not 0 < len(values) <= MAX_CONFIGURE_VALUES:
        raise ParameterError(f"a CONFIGURE carries 1 to {MAX_CONFIGURE_VALUES} parameters, got {len(values)}")
    return CONFIGURE_HEAD.pack(mode, 0, len(values), layout) + struct.pack(f"<{len(values)}d", *values)


def parse_configure(payload: bytes) -> tuple[int, int, tuple[float, ...]] | None:
    """(mode, layout, values) if the payload is framed right (values are checked by the rig), else None."""
    if len(payload) < CONFIGURE_HEAD.size:
        return None
    mode, reserved, count, layout = CONFIGURE_HEAD.unpack_from(payload)
    if reserved != 0 or count == 0 or len(payload) != CONFIGURE_HEAD.size + 8 * count:
        return None
    return mode, layout, struct.unpack_from(f"<{count}d", payload, CONFIGURE_HEAD.size)


@dataclass(frozen=True)
class Status:
    """A STATUS payload: the rig's state and its drop counters."""

    armed: bool
    running: bool
    reason: int
    dropped_auth: int
    dropped_replay: int
    dropped_malformed: int
    dropped_other: int  # of another session, another sender, or pre-session traffic while busy
    sample: int
    session_port: int  # 0: the session stays on the rig's port

    @classmethod
    def parse(cls, payload: bytes) -> Status | None:
        fields = parse_fixed(payload, STATUS_PAYLOAD)
        if fields is None:
            return None
        armed, running, *rest = fields
        return cls(bool(armed), bool(running), *rest)

    def pack(self) -> bytes:
        wrap = 2**32 - 1
        return STATUS_PAYLOAD.pack(self.armed, self.running, self.reason, self.dropped_auth & wrap,
                                   self.dropped_replay & wrap, self.dropped_malformed & wrap,
                                   self.dropped_other & wrap, self.sample, self.session_port)

    @property
    def dropped(self) -> tuple[int, int, int, int]:
        return self.dropped_auth, self.dropped_replay, self.dropped_malformed, self.dropped_other


def parse_url(url: str) -> tuple[str, int]:
    """``udp://HOST:PORT`` → (host, port)."""
    if not url.startswith("udp://") or ":" not in url[6:]:
        raise ParameterError(f"rig address must look like udp://HOST:PORT, got {url!r}")
    host, _, port = url[6:].rpartition(":")
    try:
        number = int(port)
    except ValueError:
        raise ParameterError(f"rig port must be a number, got {port!r} in {url!r}") from None
    if not 0 < number < 65536 or not host:
        raise ParameterError(f"rig address {url!r}: host must be given and port in 1-65535")
    return host.strip("[]"), number
