"""The rig engines for the tests: which can run here, and a twin that runs both side by side.

``require(engine, controller)`` skips a test's C variant cleanly when the C library cannot
be built on this machine (no compiler, make or libssl-dev) and builds it otherwise, so a
build that fails is a failure, not a skip. ``Twin`` hands every datagram and every tick to
the Python ``RigCore`` and the C ``CRigCore`` and asserts after each call that they agree:
the same duty, the same outgoing datagrams byte for byte (to the same addresses), the same
state and counters.
"""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import pytest

from bio2haptic.rig import c_build
from bio2haptic.rig import protocol as p
from bio2haptic.rig.c_engine import CRigCore
from bio2haptic.rig.core import RigCore

ENGINES = ("python", "c")


def require(engine: str, controller) -> str:
    """``engine``, once it can run ``controller`` here; skips the test if C cannot be built."""
    if engine == "c":
        reason = c_build.unavailable()
        if reason is not None:
            pytest.skip(f"C rig library not built: {reason}")
        c_build.library(controller)
    return engine


def make(build_dir: Path, *targets: str) -> subprocess.CompletedProcess:
    """rig_c's Makefile, building into ``build_dir``."""
    return subprocess.run(["make", "-C", str(c_build.RIG_C), f"O={build_dir}", f"PYTHON={sys.executable}", *targets],
                          capture_output=True, text=True)


class Proportional:
    """b2h_proportional_step of rig_c/src/controllers.c: the same operations in the same order."""

    def __init__(self):
        self.steps = 0

    def reset(self) -> None:
        self.steps = 0

    def __call__(self, reference_Nmm: float, measured_Nmm: float) -> tuple[float, bool, bool]:
        invalid = not math.isfinite(measured_Nmm)
        if invalid:
            measured_Nmm = reference_Nmm
        duty = reference_Nmm / 300.0 + (reference_Nmm - measured_Nmm) / 3000.0 + 1e-4 * (self.steps % 8)
        self.steps += 1
        return min(max(duty, 0.0), 1.0), duty < 0.0 or duty > 1.0, invalid


def records(datagram: bytes):
    """A TELEMETRY datagram's (first, block flags, records), else None."""
    packet = p.peek(datagram)
    return p.parse_telemetry(packet.payload) if packet is not None and packet.type == p.TELEMETRY else None


class Twin:
    """RigCore and the C rig side by side; every call checks that they agree.

    ``exact``: duties equal and datagrams byte for byte (a controller both compute to the
    bit); otherwise duties within ``atol`` and telemetry records compared as numbers.
    """

    def __init__(self, python: RigCore, c: CRigCore, exact: bool = True, atol: float = 1e-9):
        self.python, self.c, self.exact, self.atol = python, c, exact, atol
        self.compared = 0  # datagrams found identical

    def receive(self, datagram: bytes, sender, now_s: float):
        """The datagrams sent in answer (CHALLENGE, STATUS), once the C rig agreed."""
        self.python.receive(datagram, sender, now_s)
        self.c.receive(datagram, sender, now_s)
        out = self._check_outbox()
        self._check_state()
        return out

    def tick(self, now_s: float, measured_Nmm: float, coil_C: float = math.nan):
        """(duty, datagrams sent) of the Python rig, once the C rig agreed."""
        duty = self.python.tick(now_s, measured_Nmm, coil_C)
        duty_c = self.c.tick(now_s, measured_Nmm, coil_C)
        if self.exact:
            assert duty_c == duty, f"duty at t = {now_s}: C {duty_c!r}, Python {duty!r}"
        else:
            assert abs(duty_c - duty) <= self.atol, f"duty at t = {now_s}: C {duty_c!r}, Python {duty!r}"
        out = self._check_outbox()
        self._check_state()
        return duty, out

    def _check_outbox(self):
        python, self.python.outbox = self.python.outbox, []
        c, self.c.outbox = self.c.outbox, []
        assert [address for _, address in c] == [address for _, address in python]
        for (ours, _), (theirs, _) in zip(c, python):
            if self.exact or records(theirs) is None:
                assert ours == theirs, f"C sent {ours.hex()}\nPython sent {theirs.hex()}"
            else:
                _compare_telemetry(records(ours), records(theirs), self.atol)
        self.compared += len(c)
        return python

    def _check_state(self) -> None:
        state, core = self.c.state(), self.python
        assert (bool(state.armed), bool(state.running), state.reason) == (core.armed, core.running, core.reason)
        c, counters = state.counters, core.counters
        assert (c.dropped_auth, c.dropped_replay, c.dropped_malformed, c.dropped_other, c.ticks) == (
            counters.dropped_auth, counters.dropped_replay, counters.dropped_malformed, counters.dropped_other,
            counters.ticks)
        assert c.outgoing_dropped == 0
        if core.session is not None:
            session = core.session
            assert (state.session, state.sample, state.window_highest) == (session.id, session.sample,
                                                                          session.window.highest)
            assert (state.last_reference_Nmm, state.last_useful_s, state.gap_samples) == (
                session.last_reference_Nmm, session.last_useful_s, session.gap_samples)
            assert state.references_held == len(session.references)
            assert state.ending == (-1 if session.ending is None else session.ending), (state.ending, session.ending)


def _compare_telemetry(ours, theirs, atol: float) -> None:
    assert ours is not None and theirs is not None
    assert ours[:2] == theirs[:2] and len(ours[2]) == len(theirs[2])
    for a, b in zip(ours[2], theirs[2]):
        assert a[4] == b[4]  # the flags
        assert a[0] == b[0] or (math.isnan(a[0]) and math.isnan(b[0]))  # the measurement, NaN when none came
        assert a[2] == b[2]  # the reference in use: clamped the same way on both sides
        assert a[3] == b[3] or (math.isnan(a[3]) and math.isnan(b[3]))  # the coil temperature
        assert abs(a[1] - b[1]) <= max(atol, 1e-6)  # the duty as float32
