"""Flow schedules Q(t) of a syringe pump: constant, ramp, hold, stop, or any series.

A schedule is piecewise linear through breakpoints (t_k, Q_k). A time listed twice is a
step (the pump switching rate instantly, e.g. stopping); Q is right-continuous there.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from kernel.validation import ParameterError, check_increasing, check_range

# Convection-enhanced delivery runs at 0.1–10 µL/min (1.7e-12–1.7e-10 m³/s; Morrison et al.
# 1999, Am J Physiol 277:R1218). Anything above 1e-8 m³/s (600 µL/min) is a unit mistake.
MAX_FLOW_M3_S = 1e-8
UL_PER_MIN_IN_M3_S = 1e-9 / 60.0


def _check_flow(name: str, value, *, zero_allowed: bool) -> float:
    try:
        return check_range(name, value, "m^3/s", 0.0, MAX_FLOW_M3_S, low_inclusive=zero_allowed)
    except ParameterError as error:
        raise ParameterError(f"{error} (1 uL/min = {UL_PER_MIN_IN_M3_S:.4g} m^3/s)") from None


def check_flow(name: str, value) -> float:
    """A pump flow rate [m³/s], zero allowed (pump stopped)."""
    return _check_flow(name, value, zero_allowed=True)


def check_infusion_flow(name: str, value) -> float:
    """The flow rate [m³/s] of an infusion: positive, so a value out of range is reported
    against (0, MAX_FLOW_M3_S], and zero gets a message of its own."""
    try:
        stopped = check_flow(name, value) == 0.0
    except ParameterError:
        stopped = False
    if stopped:
        raise ParameterError(f"{name} [m^3/s] must be positive for an infusion, got 0")
    return _check_flow(name, value, zero_allowed=False)


@dataclass(frozen=True, eq=False)
class FlowSchedule:
    """Piecewise-linear pump program.

    Parameters
    ----------
    times_s : array_like
        Breakpoint times [s], starting at 0, non-decreasing; a time repeated once is a step.
    flow_m3_s : array_like
        Flow rate at each breakpoint [m³/s], each in [0, 1e-8].
    """

    times_s: np.ndarray
    flow_m3_s: np.ndarray
    _cumulative_m3: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        times = check_increasing("flow schedule time", self.times_s, "s", strict=False)
        flows = np.array([check_flow("flow rate Q", q) for q in np.ravel(self.flow_m3_s)])
        if flows.shape != times.shape:
            raise ParameterError(
                f"flow schedule has {times.size} times but {flows.size} flow rates"
            )
        if times[0] != 0.0:
            raise ParameterError(f"flow schedule time [s] must start at 0, got {times[0]:.6g}")
        if np.any((times[2:] == times[1:-1]) & (times[1:-1] == times[:-2])):
            raise ParameterError("flow schedule time [s] lists one instant more than twice")
        if times[-1] <= 0.0:
            raise ParameterError("flow schedule must last longer than 0 s")
        segment_volumes = 0.5 * np.diff(times) * (flows[1:] + flows[:-1])
        object.__setattr__(self, "times_s", times)
        object.__setattr__(self, "flow_m3_s", flows)
        object.__setattr__(self, "_cumulative_m3", np.concatenate([[0.0], np.cumsum(segment_volumes)]))

    # -- builders -----------------------------------------------------------------
    @classmethod
    def constant(cls, flow_m3_s: float, infuse_s: float, relax_s: float = 0.0) -> FlowSchedule:
        """Infuse at a constant rate for ``infuse_s``, then stop for ``relax_s``."""
        flow = check_infusion_flow("flow rate Q", flow_m3_s)
        program = [(infuse_s, flow, flow)]
        if relax_s:
            program.append((relax_s, 0.0, 0.0))
        return cls.from_program(program)

    @classmethod
    def from_program(cls, steps) -> FlowSchedule:
        """Chain segments ``(duration_s, Q_start_m3_s, Q_end_m3_s)``: ramps, holds, stops.

        Where one segment's end rate differs from the next one's start rate, the pump
        steps instantly.
        """
        times, flows, now = [], [], 0.0
        for number, (duration, q_start, q_end) in enumerate(steps, start=1):
            # up to 1e11 s: long enough to reach the steady state of any drained domain here
            duration = check_range(f"duration of pump segment {number}", duration, "s", 0.0, 1e11)
            if not flows or flows[-1] != q_start:
                times.append(now)
                flows.append(q_start)
            now += duration
            times.append(now)
            flows.append(q_end)
        if not times:
            raise ParameterError("pump program has no segments")
        return cls(np.array(times), np.array(flows))

    @classmethod
    def from_series(cls, times_s, flow_m3_s) -> FlowSchedule:
        """Any sampled flow record (strictly increasing time, linear in between)."""
        times = check_increasing("flow schedule time", times_s, "s", strict=True)
        return cls(times, np.asarray(flow_m3_s, dtype=float))

    # -- evaluation ---------------------------------------------------------------
    @property
    def duration_s(self) -> float:
        return float(self.times_s[-1])

    @property
    def peak_flow_m3_s(self) -> float:
        return float(self.flow_m3_s.max())

    def _segment(self, t):
        """Index of the segment holding each t (the later one at a step)."""
        return np.clip(np.searchsorted(self.times_s, t, side="right") - 1, 0, self.times_s.size - 2)

    def flow_at(self, t_s):
        """Q(t) [m³/s]; right-continuous at steps, 0 after the end of the program."""
        t = np.asarray(t_s, dtype=float)
        index = self._segment(t)
        t0, t1 = self.times_s[index], self.times_s[index + 1]
        q0, q1 = self.flow_m3_s[index], self.flow_m3_s[index + 1]
        span = np.where(t1 > t0, t1 - t0, 1.0)
        flow = np.where(t1 > t0, q0 + (q1 - q0) * (t - t0) / span, q1)
        return np.where(t > self.duration_s, 0.0, flow)

    def infused_volume_m3(self, t_s):
        """∫_0^t Q dt' [m³], exact for the piecewise-linear program."""
        t = np.minimum(np.asarray(t_s, dtype=float), self.duration_s)
        index = self._segment(t)
        t0 = self.times_s[index]
        return self._cumulative_m3[index] + 0.5 * (t - t0) * (self.flow_m3_s[index] + self.flow_at(t))

    def continuous_pieces(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """Breakpoints ``(times_s, flow_m3_s)`` of each stretch where Q(t) is continuous.

        Steps split the program; each piece is linear between its own breakpoints.
        """
        steps = np.flatnonzero(np.diff(self.times_s) == 0.0)
        starts = np.concatenate([[0], steps + 1])
        ends = np.concatenate([steps, [self.times_s.size - 1]])
        return [
            (self.times_s[i : j + 1], self.flow_m3_s[i : j + 1])
            for i, j in zip(starts, ends)
            if j > i
        ]
