"""The interactive step as the rig runs it: one 1 ms period of tissue, mapping, scaling and HHC.

``RigInteractive`` wraps the very function ``export-c --interactive`` turns into C
(:func:`bio2haptic.interactive.export_c.core_function`: state, [θ, ω, T_meas], parameter
vector), run on CasADi's virtual machine, with the same checks as the generated
``b2h_interactive_check_parameters``: the vector must have the step's length and each value
lie in its declared range (:mod:`bio2haptic.interactive.session_parameters`). The rig adds
one rule of its own: the scaling's torque range must lie inside the rig's.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from . import protocol as p

SIGNALS = {"needle": ("z_m", "F_N"), "syringe": ("V_m3", "p_Pa")}  # (depth or volume, force or pressure)
TORQUE_LOW, TORQUE_HIGH = 3, 4  # where the scaling's range sits in every interactive vector


def buffered(function: ca.Function):
    """Zero-copy callable ``(inputs...) -> outputs`` over a CasADi function."""
    buffer, run = function.buffer()
    arguments = [np.zeros(function.size1_in(i)) for i in range(function.n_in())]
    results = [np.zeros(function.size1_out(i)) for i in range(function.n_out())]
    for index, array in enumerate(arguments):
        buffer.set_arg(index, memoryview(array))
    for index, array in enumerate(results):
        buffer.set_res(index, memoryview(array))

    def call(*values):
        for array, value in zip(arguments, values):
            array[:] = value
        run()
        return results

    call.keep = (function, buffer)  # the buffers must outlive the calls
    return call


def check_vector(bounds, values, count: int, torque_range_Nmm) -> int:
    """0 if the vector is valid, -1 for a wrong count, 1 + i for the first value i out of range.

    The same rule, in the same order, as the C rig (rig_c/src/interactive.c).
    """
    if len(values) != count:
        return -1
    for index, (bound, value) in enumerate(zip(bounds, values)):
        above = value >= bound.low if bound.low_inclusive else value > bound.low
        below = value <= bound.high if bound.high_inclusive else value < bound.high
        if not (math.isfinite(value) and above and below):
            return 1 + index
    low, high = torque_range_Nmm
    if not low <= values[TORQUE_LOW] < values[TORQUE_HIGH]:
        return 1 + TORQUE_LOW
    if not values[TORQUE_HIGH] <= high:
        return 1 + TORQUE_HIGH
    return 0


class RigInteractive:
    """The interactive step of one case, its parameter vector and its state, for the Python rig."""

    def __init__(self, interactive):
        from ..interactive.export_c import core_function  # the interactive package only where used

        self.mode_name = interactive.mode
        self.mode = p.MODES[interactive.mode]
        self.names, self.bounds = tuple(interactive.parameters), tuple(interactive.parameter_bounds)
        self.layout = p.layout_id(self.names)
        self.outputs = tuple(interactive.outputs)
        self._step = buffered(core_function(interactive))
        self._initial = np.array(interactive.initial_state(), dtype=float)
        self.case_parameters = np.array(interactive.parameter_vector(), dtype=float)
        self.parameters = self.case_parameters.copy()
        self.state = self._initial.copy()
        depth, signal = SIGNALS[interactive.mode]
        self.index = {name: self.outputs.index(name) for name in ("alpha", "T_ref_Nmm", "phase", depth, signal)}
        self.depth, self.signal = depth, signal

    def check(self, values, torque_range_Nmm) -> int:
        return check_vector(self.bounds, values, len(self.names), torque_range_Nmm)

    def configure(self, values) -> None:
        self.parameters = np.array(values, dtype=float)

    def reset(self, theta_rad: float = 0.0) -> None:
        """Tissue and HHC at rest with the knob at ``theta_rad``; the needle's depth from lead and z0."""
        self.state = self._initial.copy()
        if self.mode_name == "needle":
            self.state[0] = self.parameters[1] + self.parameters[0] * theta_rad / 6.283185307179586

    def __call__(self, theta_rad: float, omega_rad_s: float, measured_Nmm: float) -> np.ndarray | None:
        """The step's outputs for this period, or None (state unchanged) for an input that is not finite."""
        if not (math.isfinite(theta_rad) and math.isfinite(omega_rad_s) and math.isfinite(measured_Nmm)):
            return None
        state, outputs = self._step(self.state, [theta_rad, omega_rad_s, measured_Nmm], self.parameters)
        self.state = state.copy()
        return outputs
