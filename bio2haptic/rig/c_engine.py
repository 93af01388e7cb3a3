"""The C rig library (rig_c/) behind the interface of ``core.RigCore``, through ctypes.

``CRigCore`` offers what ``SimulatedRig`` and ``UdpRig`` use of a ``RigCore``:
``receive(datagram, sender, now_s)``, ``tick(now_s, measured_Nmm, coil_C) -> duty``, the
``outbox`` of (datagram, address) pairs, ``armed``, ``running``, ``reason``, ``counters``,
``session`` and ``last_session``; so ``rig-sim --engine c`` runs the protocol in C and the
plant, the sockets and the clock in Python. The library is loaded with ``ctypes.PyDLL``:
every call holds the GIL, so a thread that reads the rig's state never races its loop.

The C rig knows addresses as ``b2h_address`` (IPv4, port). A UDP address ("127.0.0.1",
port) or (IPv4 as a number, port) maps onto it directly; any other (the in-memory network's ("host", 50000)) gets a
stand-in from 240.0.0.0/4, a range that never occurs on a network, and maps back.
"""

from __future__ import annotations

import ctypes
import math
import secrets
import socket
from pathlib import Path

from kernel.validation import ParameterError

from . import protocol as p
from .core import RigCounters

STAND_IN = 0xF0000000  # 240.0.0.0: reserved (RFC 1112), never a real peer
ERRORS = {-1: "B2H_BAD_ARGUMENT (a configuration value out of range)",
          -2: f"B2H_BAD_KEY (the key must be {p.KEY_MIN_BYTES} to {p.KEY_MAX_BYTES} bytes)",
          -3: "B2H_CRYPTO_ERROR (libcrypto failed)"}


class Address(ctypes.Structure):
    """``b2h_address`` of rig_c/include/b2h_rig.h: an IPv4 address and a UDP port."""
    _fields_ = [("ipv4", ctypes.c_uint32), ("port", ctypes.c_uint16)]


class ControllerSlot(ctypes.Structure):
    """``b2h_controller`` of rig_c/include/b2h_rig.h: the controller's step and reset functions and their state."""
    _fields_ = [("step", ctypes.c_void_p), ("reset", ctypes.c_void_p), ("state", ctypes.c_void_p)]


OPEN_CHANNEL = ctypes.CFUNCTYPE(ctypes.c_uint16, ctypes.c_void_p, ctypes.POINTER(Address))
CLOSE_CHANNEL = ctypes.CFUNCTYPE(None, ctypes.c_void_p)


class Config(ctypes.Structure):
    """``b2h_rig_config`` of rig_c/include/b2h_rig.h.

    Fields: control period and watchdog time [s], torque range [N mm], slew limit [N mm/s],
    the controller, and the callbacks that open and close a session's channel.
    """
    _fields_ = [("period_s", ctypes.c_double), ("watchdog_s", ctypes.c_double), ("torque_min_Nmm", ctypes.c_double),
                ("torque_max_Nmm", ctypes.c_double), ("slew_Nmm_s", ctypes.c_double), ("controller", ControllerSlot),
                ("open_channel", OPEN_CHANNEL), ("close_channel", CLOSE_CHANNEL),
                ("channel_context", ctypes.c_void_p)]


class Counters(ctypes.Structure):
    """``b2h_rig_counters`` of rig_c/include/b2h_rig.h: drops by cause, ticks, outgoing drops, tags checked."""
    _fields_ = [(name, ctypes.c_uint64) for name in ("dropped_auth", "dropped_replay", "dropped_malformed",
                                                     "dropped_other", "ticks", "outgoing_dropped", "tags_checked")]


class State(ctypes.Structure):
    """``b2h_rig_state`` of rig_c/include/b2h_rig.h: the session's state as ``RigCore`` keeps it.

    Fields: armed, running, end reason, session id, next sample, replay window's highest
    sequence, last reference [N mm], last useful reference time [s], samples of gap, references
    held, a pending end, the counters and whether the session is interactive.
    """
    _fields_ = [("armed", ctypes.c_int), ("running", ctypes.c_int), ("reason", ctypes.c_int),
                ("session", ctypes.c_uint32), ("sample", ctypes.c_uint64), ("window_highest", ctypes.c_uint64),
                ("last_reference_Nmm", ctypes.c_double), ("last_useful_s", ctypes.c_double),
                ("gap_samples", ctypes.c_uint64), ("references_held", ctypes.c_uint32), ("ending", ctypes.c_int),
                ("counters", Counters), ("interactive", ctypes.c_int)]


def load(path: Path) -> ctypes.PyDLL:
    """The library at ``path`` with its functions' signatures declared."""
    lib = ctypes.PyDLL(str(path))
    rig, data = ctypes.c_void_p, ctypes.c_char_p
    lib.b2h_rig_init.restype = ctypes.c_int
    lib.b2h_rig_init.argtypes = [rig, data, ctypes.c_size_t, data, ctypes.POINTER(Config)]
    lib.b2h_rig_release.argtypes = [rig]
    lib.b2h_rig_default_config.argtypes = [ctypes.POINTER(Config)]
    lib.b2h_rig_config_size.restype = lib.b2h_rig_size.restype = ctypes.c_size_t
    lib.b2h_rig_on_datagram.argtypes = [rig, data, ctypes.c_size_t, ctypes.POINTER(Address), ctypes.c_double]
    lib.b2h_rig_tick.restype = ctypes.c_double
    lib.b2h_rig_tick.argtypes = [rig, ctypes.c_double, ctypes.c_double, ctypes.c_double, ctypes.c_double]
    lib.b2h_rig_next_outgoing.restype = ctypes.c_size_t
    lib.b2h_rig_next_outgoing.argtypes = [rig, ctypes.c_char_p, ctypes.c_size_t, ctypes.POINTER(Address)]
    lib.b2h_rig_get_state.argtypes = [rig, ctypes.POINTER(State)]
    if lib.b2h_rig_config_size() != ctypes.sizeof(Config):
        raise RuntimeError("b2h_rig_config in rig_c/include/b2h_rig.h and Config in c_engine.py differ")
    return lib


class _Window:
    def __init__(self, view: "SessionView"):
        self._view = view

    @property
    def highest(self) -> int:
        return self._view._field("window_highest")


class SessionView:
    """``RigCore.session`` for the C rig: live while the session is open, frozen once it ended."""

    def __init__(self, engine: "CRigCore", peer, opened_s: float, port: int):
        self._engine, self._frozen = engine, None
        self.peer, self.opened_s, self.port, self.ended_s = peer, opened_s, port, None
        self.window = _Window(self)

    def _field(self, name: str):
        return self._frozen[name] if self._frozen is not None else getattr(self._engine.state(), name)

    def _freeze(self, state: State, now_s: float) -> None:
        self._frozen = {name: getattr(state, name) for name, _ in State._fields_ if name != "counters"}
        self.ended_s = now_s

    id = property(lambda self: self._field("session"))
    sample = property(lambda self: self._field("sample"))
    running = property(lambda self: bool(self._field("running")))
    last_reference_Nmm = property(lambda self: self._field("last_reference_Nmm"))
    last_useful_s = property(lambda self: self._field("last_useful_s"))
    gap_samples = property(lambda self: self._field("gap_samples"))
    held_references = property(lambda self: self._field("references_held"))
    ending = property(lambda self: None if self._field("ending") < 0 else self._field("ending"))
    interactive = property(lambda self: bool(self._field("interactive")))


class CRigCore:
    """The C rig with the interface of ``RigCore`` (its options: the same names and defaults).

    ``controller="built-in"`` runs the controller the library was built with (see
    :func:`c_build.library`); ``"proportional"`` the library's open-loop bring-up map.
    """

    def __init__(self, key: bytes, library: Path, *, controller: str = "built-in", period_s: float = 1e-3,
                 watchdog_s: float = 0.040, torque_range_Nmm=(20.0, 300.0), slew_Nmm_s: float = 6000.0,
                 open_channel=None, close_channel=None, secret: bytes | None = None):
        self.lib = load(library)
        config = Config()
        self.lib.b2h_rig_default_config(ctypes.byref(config))
        config.period_s, config.watchdog_s, config.slew_Nmm_s = period_s, watchdog_s, slew_Nmm_s
        config.torque_min_Nmm, config.torque_max_Nmm = torque_range_Nmm
        self._steps = ctypes.c_uint64(0)  # the proportional controller's state: must outlive the rig
        if controller == "proportional":
            config.controller.step = ctypes.cast(self.lib.b2h_proportional_step, ctypes.c_void_p).value
            config.controller.reset = ctypes.cast(self.lib.b2h_proportional_reset, ctypes.c_void_p).value
            config.controller.state = ctypes.addressof(self._steps)
        elif controller != "built-in":
            raise ParameterError(f"the C rig's controller must be 'built-in' or 'proportional', got {controller!r}")
        self._open, self._close = open_channel, close_channel
        # the callbacks must live as long as the rig: kept here
        self._callbacks = (OPEN_CHANNEL(self._on_open), CLOSE_CHANNEL(self._on_close))
        if open_channel is not None:
            config.open_channel = self._callbacks[0]
        if close_channel is not None:
            config.close_channel = self._callbacks[1]
        secret = secrets.token_bytes(32) if secret is None else secret
        if len(secret) != 32:
            raise ParameterError(f"the rig secret must be 32 bytes, got {len(secret)}")
        self._rig = ctypes.create_string_buffer(self.lib.b2h_rig_size())  # never moves: ctypes owns it
        status = self.lib.b2h_rig_init(self._rig, key, len(key), secret, ctypes.byref(config))
        if status != 0:
            self._rig = None
            raise ParameterError(f"the C rig refused its configuration: {status} {ERRORS.get(status, '')}".rstrip())
        self._address, self._buffer = Address(), ctypes.create_string_buffer(p.MAX_DATAGRAM)
        self._stand_ins: dict = {}  # address -> Address tuple, and back
        self._originals: dict = {}
        self._port = 0  # what open_channel gave the session being opened
        self._callback_error: BaseException | None = None
        self.counters = RigCounters()
        self.outbox: list[tuple[bytes, object]] = []
        self.session: SessionView | None = None
        self.last_session: SessionView | None = None
        self.duty = 0.0

    def __del__(self):
        if getattr(self, "_rig", None) is not None:
            self.lib.b2h_rig_release(self._rig)

    # -- addresses --------------------------------------------------------------------------------
    def _to_c(self, address) -> tuple[int, int]:
        pair = p.ipv4_port(address)
        if pair is not None:
            if isinstance(address[0], int):  # already an IPv4 number (the twin tests'): maps back as given
                self._originals[pair] = address
            return pair
        port = address[1] if isinstance(address, tuple) and len(address) >= 2 else 0
        if address not in self._stand_ins:
            stand_in = (STAND_IN + len(self._stand_ins), port if isinstance(port, int) and 0 <= port < 65536 else 0)
            self._stand_ins[address], self._originals[stand_in] = stand_in, address
        return self._stand_ins[address]

    def _from_c(self, address: Address):
        pair = (address.ipv4, address.port)
        return self._originals.get(pair) or (socket.inet_ntoa(address.ipv4.to_bytes(4, "big")), address.port)

    def _on_open(self, _context, peer) -> int:
        try:
            self._port = self._open(self._from_c(peer.contents))
        except BaseException as error:  # ctypes would print it and go on: raised after the call instead
            self._callback_error = error
        return self._port

    def _on_close(self, _context) -> None:
        self._close()

    # -- state ------------------------------------------------------------------------------------
    def state(self) -> State:
        """A snapshot of the C rig's state (b2h_rig_get_state)."""
        state = State()
        self.lib.b2h_rig_get_state(self._rig, ctypes.byref(state))
        return state

    def _refresh(self) -> State:
        state = self.state()
        c, counters = state.counters, self.counters
        counters.dropped_auth, counters.dropped_replay = c.dropped_auth, c.dropped_replay
        counters.dropped_malformed, counters.dropped_other, counters.ticks = (c.dropped_malformed, c.dropped_other,
                                                                             c.ticks)
        return state

    @property
    def armed(self) -> bool:
        return bool(self.state().armed)

    @property
    def running(self) -> bool:
        return bool(self.state().running)

    @property
    def reason(self) -> int:
        return self.state().reason

    @property
    def tags_checked(self) -> int:
        """HMACs computed on incoming datagrams so far (a keyless flood must cost none)."""
        return self.state().counters.tags_checked

    # -- the calls of RigCore -----------------------------------------------------------------
    def receive(self, datagram: bytes, sender, now_s: float) -> None:
        ipv4, port = self._to_c(sender)
        self._address.ipv4, self._address.port = ipv4, port
        was_open, self._port = self.session is not None, 0
        self.lib.b2h_rig_on_datagram(self._rig, datagram, len(datagram), ctypes.byref(self._address), now_s)
        self._drain()
        state = self._refresh()
        if self._callback_error is not None:  # as RigCore, where open_channel's error reaches the caller
            error, self._callback_error = self._callback_error, None
            raise error
        if state.armed and not was_open:  # a session opens only on an ARM, so in this call
            self.session = SessionView(self, sender, now_s, self._port)

    def tick(self, now_s: float, measured_Nmm: float, coil_C: float = math.nan, angle_rad: float = 0.0) -> float:
        self.duty = self.lib.b2h_rig_tick(self._rig, now_s, angle_rad, measured_Nmm, coil_C)
        self._drain()
        state = self._refresh()
        if self.session is not None and not state.armed:  # a session ends only in a tick
            self.session._freeze(state, now_s)
            self.session, self.last_session = None, self.session
        return self.duty

    def _drain(self) -> None:
        while length := self.lib.b2h_rig_next_outgoing(self._rig, self._buffer, len(self._buffer),
                                                       ctypes.byref(self._address)):
            self.outbox.append((self._buffer.raw[:length], self._from_c(self._address)))


__all__ = ["CRigCore", "SessionView", "load"]
