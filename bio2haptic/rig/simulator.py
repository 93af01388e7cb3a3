"""A simulated rig: the protocol's state machine around the knob's actuator model.

The state machine is ``core.RigCore`` (``engine="python"``) or the C rig library of rig_c/
(``engine="c"``, :mod:`.c_engine`, built on demand with the same controller inside); both
take the same datagrams and clock and return the same duty.

``SimulatedRig.step(now_s, datagrams)`` is one 1 ms period on any clock: the tests drive it
on a virtual clock through ``memory.MemoryNetwork``; ``UdpRig`` drives the very same object
against the wall clock over UDP for ``bio2haptic rig-sim``.

The real-time loop is single-threaded on purpose: each tick first drains a bounded batch
of datagrams (the session's own socket first), then steps controller and plant, so a flood
cannot stall the loop. A session gets its own UDP socket connected to the host's address,
so the kernel itself drops a flood sent to the rig's public port or from any other address.
"""

from __future__ import annotations

import contextlib
import socket
import time

import casadi as ca
import numpy as np

from kernel.ops import CasadiMath
from kernel.validation import ParameterError

from ..actuator.plant import ActuatorModel
from ..loop import Controller
from . import protocol as p
from .core import RigCore, RigCounters
from .interactive import RigInteractive
from .interactive import buffered as _buffered
from .realtime import real_time_priority

ENGINES = ("python", "c")

SESSION_BATCH = 64  # datagrams read per tick from the session's socket at most
PUBLIC_BATCH = 64  # ... and from the public port while idle
PUBLIC_BATCH_IN_SESSION = 4  # while a session exists the public port can only bring refusals: read few
PUBLIC_BUDGET_S = 2e-4  # time per tick spent on the public port at most
RECEIVE_BUFFER_BYTES = 4 << 20

__all__ = ["CompiledController", "SimulatedRig", "UdpRig", "RigCounters", "timing_summary"]


class CompiledController:
    """A controller's step as one CasADi function, with its state kept here."""

    def __init__(self, controller: Controller):
        n = len(controller.initial_state)
        state, inputs = ca.SX.sym("c", n), ca.SX.sym("u", 2)
        new_state, outputs = controller.step(ca.vertsplit(state), ca.vertsplit(inputs), CasadiMath)
        self._step = _buffered(ca.Function("rig_controller", [state, inputs],
                                           [ca.vertcat(*new_state), ca.vertcat(*outputs)]))
        self._initial = np.array(controller.initial_state, dtype=float)
        self._saturated = controller.outputs.index("flag_saturated")
        self._invalid = controller.outputs.index("flag_invalid_input")
        self.state = self._initial.copy()

    def reset(self) -> None:
        self.state = self._initial.copy()

    def __call__(self, reference_Nmm: float, measured_Nmm: float) -> tuple[float, bool, bool]:
        state, outputs = self._step(self.state, [reference_Nmm, measured_Nmm])
        self.state = state.copy()
        return float(outputs[0]), bool(outputs[self._saturated] > 0.5), bool(outputs[self._invalid] > 0.5)


def check_engine(engine: str) -> str:
    """The rig engine's name, checked.

    Parameters
    ----------
    engine : str
        ``python`` (``RigCore``) or ``c`` (the rig_c library).

    Returns
    -------
    str
        ``engine``.

    Raises
    ------
    ParameterError
        For any other name.
    """
    if engine not in ENGINES:
        raise ParameterError(f"the rig engine must be one of {', '.join(ENGINES)}, got {engine!r}")
    return engine


def make_core(engine: str, key: bytes, controller: Controller, interactive=None, **core_options):
    """The rig's state machine: ``RigCore`` in Python, or the C library with ``controller`` built in.

    ``interactive``: a case's interactive step (``play.interactive_for``) the rig accepts CONFIGURE for.
    """
    if check_engine(engine) == "python":
        step = None if interactive is None else RigInteractive(interactive)
        return RigCore(key, CompiledController(controller), interactive=step, **core_options)
    from . import c_build, c_engine

    return c_engine.CRigCore(key, c_build.library(controller, interactive), **core_options)


class SimulatedRig:
    """The rig's logic on the knob's actuator model, one period per :meth:`step`.

    Sensor noise is seeded: a fresh generator from ``seed`` for each session, another one
    while idle, so a session's recording does not depend on how long the rig idled.
    """

    def __init__(self, key: bytes, controller: Controller, plant: ActuatorModel, *, seed: int = 0,
                 log_duty: bool = False, engine: str = "python", interactive=None, operator=None,
                 **core_options):
        self.plant = plant
        self.core = make_core(engine, key, controller, interactive, period_s=plant.dt_s, **core_options)
        # interactive mode: the knob turned by the virtual operator while the rig runs (knob_world)
        self.interactive, self.operator = interactive, operator
        self.world = None
        self._plant_step = _buffered(plant.step_function)
        self.plant_state = np.array(plant.initial_state(), dtype=float)
        self.measured_Nmm, self.coil_C = 0.0, float("nan")
        self.seed = seed
        self.idle_noise = np.random.default_rng(seed + 1)
        self.session_noise = self.idle_noise
        self._noise_session = None
        self.duty_log: list[tuple[float, float]] | None = [] if log_duty else None

    @property
    def counters(self) -> RigCounters:
        return self.core.counters

    def step(self, now_s: float, datagrams=()) -> float:
        """Take the datagrams that arrived, run one period, return the duty applied."""
        for datagram, sender in datagrams:
            self.core.receive(datagram, sender, now_s)
        angle = self.world.theta_rad if self.world is not None else 0.0
        duty = self.core.tick(now_s, self.measured_Nmm, self.coil_C, angle)
        session = self.core.session
        if session is not None and session is not self._noise_session:
            self._noise_session, self.session_noise = session, np.random.default_rng(self.seed)
            self.world = self._new_world()
        noise = float((self.session_noise if self.core.running else self.idle_noise).standard_normal())
        if self.world is not None and self.core.running:  # the operator turns the knob against the brake
            self.plant_state, motion = self.world.step(self.plant_state, duty, noise)
            self.measured_Nmm = self.world.measured_Nmm
            return self._logged(now_s, duty)
        new_state, outputs = self._plant_step(self.plant_state, [duty, 1.0, noise])
        self.plant_state = new_state.copy()
        self.measured_Nmm, self.coil_C = float(outputs[0]), float(outputs[4])
        return self._logged(now_s, duty)

    def _new_world(self):
        """A knob at rest for the session's operator (interactive mode), else None."""
        if self.interactive is None or self.operator is None:
            return None
        from .knob_world import KnobWorld

        return KnobWorld(self.interactive, self.plant, self.operator)

    def _logged(self, now_s: float, duty: float) -> float:
        if self.duty_log is not None:
            self.duty_log.append((now_s, duty))
        return duty


class UdpRig:
    """A :class:`SimulatedRig` behind UDP, ticking against the wall clock."""

    def __init__(self, key: bytes, controller: Controller, plant: ActuatorModel, *, host: str = "127.0.0.1",
                 port: int = 0, seed: int = 0, log_duty: bool = False, engine: str = "python", **core_options):
        check_engine(engine)
        self.public = self._socket(host, port)
        self.host = host
        self.address = self.public.getsockname()
        self.session_socket: socket.socket | None = None
        try:
            self.rig = SimulatedRig(key, controller, plant, seed=seed, log_duty=log_duty, engine=engine,
                                    open_channel=self._open, close_channel=self._close, **core_options)
        except BaseException:
            self.public.close()
            raise
        self.started_at = time.perf_counter()
        self.realtime = False

    @staticmethod
    def _socket(host: str, port: int) -> socket.socket:
        link = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            link.bind((host, port))
        except OSError as error:
            link.close()
            raise ParameterError(f"cannot listen on udp://{host}:{port}: {error.strerror}") from None
        link.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER_BYTES)
        link.setblocking(False)
        return link

    def _open(self, peer) -> int:
        """A socket for the session that only the host's address can reach."""
        self._close()
        self.session_socket = self._socket(self.host, 0)
        self.session_socket.connect(peer)
        return self.session_socket.getsockname()[1]

    def _close(self) -> None:
        if self.session_socket is not None:
            self.session_socket.close()
            self.session_socket = None

    @property
    def core(self) -> RigCore:
        return self.rig.core

    @property
    def counters(self) -> RigCounters:
        return self.rig.counters

    def _drain(self, link: socket.socket, limit: int, budget_s: float | None, out: list) -> None:
        deadline = None if budget_s is None else time.perf_counter() + budget_s
        for _ in range(limit):
            try:
                out.append(link.recvfrom(p.MAX_DATAGRAM + 1))
            except OSError:  # nothing waiting (BlockingIOError), or an ICMP error from a closed host port
                return
            if deadline is not None and time.perf_counter() > deadline:
                return

    def _send(self) -> None:
        outbox, self.core.outbox = self.core.outbox, []
        session = self.session_socket
        for datagram, address in outbox:
            try:
                if session is not None and self.core.session is not None and address == self.core.session.peer:
                    session.send(datagram)
                else:
                    self.public.sendto(datagram, address)
            except OSError:
                pass  # the host went away: the watchdog takes over

    def tick(self, now_s: float) -> None:
        datagrams: list = []
        if self.session_socket is not None:
            self._drain(self.session_socket, SESSION_BATCH, None, datagrams)
        batch = PUBLIC_BATCH if self.core.session is None else PUBLIC_BATCH_IN_SESSION
        self._drain(self.public, batch, PUBLIC_BUDGET_S, datagrams)
        self.rig.step(now_s, datagrams)
        self._send()

    def run(self, duration_s: float | None = None, should_stop=lambda: False, realtime: bool = False) -> RigCounters:
        """Tick at the control rate against the wall clock until ``duration_s`` or ``should_stop()``.

        ``realtime``: ask the OS for real-time scheduling of this thread (SCHED_FIFO), as a
        cRIO's timed loop has; granted only with the privilege for it (root or CAP_SYS_NICE),
        and :attr:`realtime` says whether it was.
        """
        with real_time_priority() if realtime else contextlib.nullcontext(False) as granted:
            self.realtime = granted
            return self._beat(duration_s, should_stop)

    def _beat(self, duration_s: float | None, should_stop) -> RigCounters:
        period = self.rig.plant.dt_s
        start = self.started_at = time.perf_counter()
        deadline, previous = start, None
        counters = self.counters
        while not should_stop() and (duration_s is None or deadline - start < duration_s):
            now = time.perf_counter()
            if previous is not None:
                counters.periods_s.append(now - previous)
                if now - previous > 1.5 * period:
                    counters.deadline_misses += 1
            previous = now
            self.tick(now - start)
            deadline += period
            remaining = deadline - time.perf_counter()
            if remaining > 3e-4:
                time.sleep(remaining - 2.5e-4)
            while time.perf_counter() < deadline:
                pass
        return counters

    def close(self) -> None:
        self._close()
        self.public.close()


def timing_summary(periods_s) -> dict:
    """The control loop's timing from its measured periods.

    Parameters
    ----------
    periods_s : array_like of float
        Measured periods between ticks [s].

    Returns
    -------
    dict
        ``ticks``, ``period_p50_ms`` and the jitter (absolute deviation from the median period)
        ``jitter_p50_ms``, ``jitter_p99_ms``, ``jitter_max_ms`` [ms].
    """
    periods = np.asarray(periods_s, dtype=float)
    jitter = np.abs(periods - np.median(periods)) * 1e3
    return {"ticks": int(periods.size), "period_p50_ms": float(np.median(periods) * 1e3),
            "jitter_p50_ms": float(np.percentile(jitter, 50)), "jitter_p99_ms": float(np.percentile(jitter, 99)),
            "jitter_max_ms": float(jitter.max())}
