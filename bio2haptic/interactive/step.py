"""The interactive needle driver: knob angle → needle depth → tissue force → brake torque → HHC.

One sample, :func:`interactive_step`, is written once over a math namespace
(``kernel.ops``) and built once as a CasADi function
(:attr:`InteractiveNeedle.step_function`), the same way as the HHC, so it can later be
generated as C for the real-time target. Equations and sources: ``docs/interactive.md``.

Mapping (a lead screw): z = z0 + lead·θ/(2π), v = lead·ω/(2π).

Passivity: an MR brake only resists motion. While the knob turns, the tissue force is
rendered when it opposes the motion (F·v ≥ 0); where it would aid the motion (the tip
still pushing out as the needle starts back), only the scaling's floor T_lo is commanded
and the tissue part counts as unrenderable. At rest the brake holds up to its yield torque
but cannot push the hand back: the part of the tissue torque the hand does not itself
push against (elastic recoil, relaxation during a hold) is unrenderable.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from functools import cached_property
from types import SimpleNamespace

import casadi as ca
import numpy as np

from tissue_models.needle import OUTPUTS as NEEDLE_OUTPUTS
from tissue_models.needle import PHASES, NeedleModel, needle_kinematics, needle_step
from kernel.ops import CasadiMath, PythonMath, RolledStep
from kernel.validation import ParameterError, check_range

from ..control import hhc
from ..control.hhc import HHCParameters
from ..control.tables import HHCTables
from ..reference import MOMENT_ARM_MM, Scaling
from . import session_parameters

INPUTS = ("theta_rad", "omega_rad_s", "T_meas_Nmm")
# The session's parameters the exported step takes at run time: the mapping, then the scaling, then
# the tissue values the step depends on (session_parameters; docs/interactive.md, "C export").
PARAMETERS = ("lead_m_per_turn", "z0_m", "gain", "torque_low_Nmm", "torque_high_Nmm")
SCALING_PARAMETERS = ("gain", "torque_low_Nmm", "torque_high_Nmm")
OUTPUTS = ("z_m", "v_m_s", "F_N", "phase", "T_ref_Nmm", "T_cmd_Nmm", "unrenderable_Nmm", "unrenderable",
           "feedback_gated", "alpha", "ruptured_layer")


@dataclass(frozen=True)
class NeedleDriver:
    """The knob as a lead screw: ``lead_m_per_turn`` of needle travel per turn, depth ``z0_m`` at θ = 0."""

    lead_m_per_turn: float
    z0_m: float

    def __post_init__(self) -> None:
        check_range("needle-driver lead", self.lead_m_per_turn * 1e3, "mm per turn", 2.0, 10.0,
                    low_inclusive=True)
        check_range("needle depth at zero knob angle z0", self.z0_m, "m", -0.05, 0.0, low_inclusive=True)

    @classmethod
    def from_case(cls, interactive: dict) -> NeedleDriver:
        return cls(interactive["lead_mm_per_turn"] * 1e-3, interactive["z0_m"])

    @property
    def m_per_rad(self) -> float:
        return self.lead_m_per_turn / (2.0 * math.pi)

    def depth_m(self, theta_rad):
        """z = z0 + lead·θ/(2π) [m]."""
        return self.z0_m + self.m_per_rad * theta_rad

    def angle_rad(self, z_m):
        """The inverse mapping θ = 2π(z − z0)/lead [rad]."""
        return (np.asarray(z_m, dtype=float) - self.z0_m) / self.m_per_rad


def session_scaling(scaling: Scaling, values) -> SimpleNamespace:
    """The scaling with its gain and range taken from ``values`` (numbers or symbols), its signal kept."""
    return SimpleNamespace(signal=scaling.signal, **dict(zip(SCALING_PARAMETERS, values)))


def physical_torque(signal, scaling: Scaling, ops):
    """Reference torque [N·mm] of a tissue signal, clipped to [T_lo, T_hi]: T = T_lo + |F|·50 mm·k for a
    force [N], T = T_lo + gain·|p|/1000 for a pressure [Pa] (gain in N·mm per kPa).

    The physical mapping of :func:`bio2haptic.reference.scale` (seed paper, Suppl. S1: a
    50 mm moment arm), written for one sample so it runs online.
    """
    per_unit = scaling.gain / 1000.0 if scaling.signal == "pressure" else MOMENT_ARM_MM * scaling.gain
    torque = scaling.torque_low_Nmm + per_unit * ops.fabs(signal)
    return ops.fmin(ops.fmax(torque, scaling.torque_low_Nmm), scaling.torque_high_Nmm)


def brake_render(signal, speed, moving, measured, release, controller_state, scaling: Scaling,
                 controller: HHCParameters, tables: HHCTables, ops):
    """What a brake can render of a tissue signal, and the HHC that tracks it.

    ``signal`` (force or pressure) resists the motion when ``signal·speed ≥ 0``; ``moving``
    is the stick band's verdict, ``measured`` the torque sensor (positive towards +θ),
    ``release`` lets the HHC's slew limiter go (a rupture). Returns (HHC state, T_ref,
    T_cmd, unrenderable [N·mm], α).
    """
    reference = physical_torque(signal, scaling, ops)
    tissue_part = reference - scaling.torque_low_Nmm
    resisting = signal * speed >= 0.0
    command = ops.where(ops.all_of(moving, ops.negate(resisting)), scaling.torque_low_Nmm, reference)
    # At rest the hand's own push against the tissue is held by the brake; the rest would recoil.
    hand_push = measured * ops.sign(signal)
    at_rest_short = ops.fmax(tissue_part - ops.fmax(hand_push, 0.0), 0.0)
    unrenderable = ops.where(moving, ops.where(resisting, 0.0, tissue_part), at_rest_short)
    # At rest the sensor reads the hand's push, not the brake's capacity: the HHC runs on its
    # feedforward (measurement replaced by the command, so feedback terms rest).
    controller_measured = ops.where(moving, ops.fabs(measured), command)
    # A release takes the HHC's previous duty as the minimum, so the command falls at once
    # instead of at 20 /s; it rises again at the slew rate.
    controller_state = list(controller_state)
    controller_state[hhc.ALPHA_PREV] = ops.where(release, controller.alpha_min, controller_state[hhc.ALPHA_PREV])
    controller_new, controller_out = hhc.hhc_step(controller_state, (command, controller_measured), controller,
                                                  tables, ops)
    return controller_new, reference, command, unrenderable, controller_out[0]


def interactive_step(state, inputs, model: NeedleModel, driver: NeedleDriver, scaling: Scaling,
                     controller: HHCParameters, tables: HHCTables, dt_s: float, ops, tissue=None):
    """One control period of the interactive needle driver: ``(state, outputs)``.

    Parameters
    ----------
    state : sequence
        ``[z_prev_m, stick_time_s, *needle recursion state, *HHC state]``
        (see :meth:`InteractiveNeedle.initial_state`).
    inputs : sequence
        :data:`INPUTS`: knob angle θ [rad], its speed ω [rad/s] and the torque sensor
        reading [N·mm] (positive when the hand turns the knob towards +θ, into the tissue).
    model, driver, scaling, controller, tables, dt_s
        The tissue, the angle→depth mapping, the case's (physical) scaling, Table II,
        the HHC tables and the control period [s].
    tissue
        The tissue's values in place of ``model.tissue`` (a :func:`.session_parameters.needle_view`).

    Returns
    -------
    state, outputs
        Outputs follow :data:`OUTPUTS`.
    """
    tissue, mechanisms = model.tissue if tissue is None else tissue, model.mechanisms
    needle_size = len(model.initial_state(0.0).values)
    z_prev, stick_time = state[0], state[1]
    needle_state, controller_state = list(state[2:2 + needle_size]), list(state[2 + needle_size:])
    theta, omega, measured = inputs
    # Knob -> needle: the lead screw; speed from the knob's own speed estimate.
    z = driver.z0_m + driver.m_per_rad * theta
    velocity = driver.m_per_rad * omega
    # The needle model's stick band (Karnopp) decides motion versus hold, as in its batch path.
    moving = ops.fabs(velocity) > tissue.stick_speed_m_s
    stick_time_new = ops.where(moving, 0.0, stick_time + dt_s)
    kinematics = needle_kinematics(z, z_prev, dt_s, stick_time_new, tissue, mechanisms, ops, velocity_m_s=velocity)
    needle_new, needle_out = needle_step(needle_state, kinematics, tissue, ops)
    force = needle_out[0]
    # Force -> torque (the case's physical scaling), what a brake can do with it, the HHC.
    ruptured = needle_out[NEEDLE_OUTPUTS.index("ruptured_layer")] > 0.5
    controller_new, reference, command, unrenderable, alpha = brake_render(
        force, velocity, moving, measured, ruptured, controller_state, scaling, controller, tables, ops)
    new_state = [z, stick_time_new, *needle_new, *controller_new]
    outputs = [z, velocity, force, needle_out[1], reference, command, unrenderable,
               ops.where(unrenderable > 1e-9, 1.0, 0.0), ops.where(moving, 0.0, 1.0), alpha,
               needle_out[NEEDLE_OUTPUTS.index("ruptured_layer")]]
    return new_state, outputs


@dataclass(frozen=True, eq=False)
class InteractiveNeedle:
    """The interactive step of one case on one knob, built once as a CasADi function."""

    mode = "needle"
    outputs = OUTPUTS
    model: NeedleModel
    driver: NeedleDriver
    scaling: Scaling
    controller: HHCParameters
    tables: HHCTables
    dt_s: float = 1e-3

    def __post_init__(self) -> None:
        if self.scaling.mode != "physical" or self.scaling.signal != "force":
            raise ParameterError("interactive rendering needs the physical force scaling (T = T_lo + |F|*50 mm*k): "
                                 f"a per-case range ({self.scaling.mode!r}) is not known while the hand moves")
        check_range("control period dt", self.dt_s, "s", 1e-5, 0.1)

    def initial_state(self, theta_rad: float = 0.0) -> list[float]:
        """Needle at rest at the knob's depth, nothing ruptured; HHC at rest."""
        z = float(self.driver.depth_m(theta_rad))
        return [z, 0.0, *self.model.initial_state(z).values, *hhc.initial_state(self.controller)]

    @cached_property
    def tissue_entries(self) -> list[session_parameters.Entry]:
        """The tissue values the step depends on, with their declared ranges (the rest of the vector)."""
        state = ca.SX.sym("state", len(self.initial_state()))
        inputs = ca.SX.sym("inputs", len(INPUTS))

        def build(symbols):
            tissue = session_parameters.needle_view(self.model.tissue, symbols)
            new_state, outputs = interactive_step(ca.vertsplit(state), ca.vertsplit(inputs), self.model, self.driver,
                                                  self.scaling, self.controller, self.tables, self.dt_s, CasadiMath,
                                                  tissue=tissue)
            return ca.vertcat(*new_state, *outputs)

        return session_parameters.used(session_parameters.needle_candidates(self.model.tissue), build)

    @property
    def parameters(self) -> tuple[str, ...]:
        """Names of the run-time parameter vector: :data:`PARAMETERS`, then the tissue's."""
        return (*PARAMETERS, *(entry.name for entry in self.tissue_entries))

    @property
    def parameter_bounds(self) -> tuple:
        return (*session_parameters.NEEDLE_MAPPING, *session_parameters.SCALING,
                *(entry.bounds for entry in self.tissue_entries))

    def parameter_vector(self) -> list[float]:
        """The case's values of :attr:`parameters`."""
        return [self.driver.lead_m_per_turn, self.driver.z0_m,
                *[getattr(self.scaling, name) for name in SCALING_PARAMETERS],
                *[entry.value for entry in self.tissue_entries]]

    def check_parameters(self, vector) -> list[float]:
        """``vector`` if each value is in its range and the tissue it describes is valid; else ParameterError."""
        values = session_parameters.check_vector(self.parameters, self.parameter_bounds, vector)
        NeedleDriver(values[0], values[1])
        Scaling(mode="physical", signal="force", **dict(zip(SCALING_PARAMETERS, values[2:5])))
        tissue = self.model.tissue
        named = dict(zip(self.parameters[len(PARAMETERS):], values[len(PARAMETERS):]))
        layers = tuple(dataclasses.replace(layer, **{key.split(".", 1)[1]: value for key, value in named.items()
                                                     if key.split(".", 1)[0] == layer.name})
                       for layer in tissue.layers)
        dataclasses.replace(tissue, layers=layers, **{key: value for key, value in named.items() if "." not in key})
        return values

    def step(self, state, inputs, ops=PythonMath, parameters=None):
        """One sample in plain Python (``ops=PythonMath``) or over another math namespace; ``parameters``
        (:attr:`parameters`, numbers or symbols) replace the case's mapping, scaling and tissue."""
        if ops is PythonMath:
            state, inputs = [float(value) for value in state], [float(value) for value in inputs]
        driver, scaling, tissue = self.driver, self.scaling, None
        if parameters is not None:
            lead, z0 = parameters[0], parameters[1]
            driver = SimpleNamespace(z0_m=z0, m_per_rad=lead / (2.0 * math.pi))
            scaling = session_scaling(self.scaling, parameters[2:len(PARAMETERS)])
            tissue = session_parameters.needle_view(self.model.tissue, dict(zip(
                self.parameters[len(PARAMETERS):], parameters[len(PARAMETERS):])))
        return interactive_step(state, inputs, self.model, driver, scaling, self.controller, self.tables,
                                self.dt_s, ops, tissue=tissue)

    @cached_property
    def step_function(self) -> ca.Function:
        """``(state, [θ, ω, T_meas]) -> (state, outputs)``; built once, the form C export takes."""
        size = len(self.initial_state())
        state, inputs = ca.SX.sym("state", size), ca.SX.sym("inputs", len(INPUTS))
        new_state, outputs = self.step(ca.vertsplit(state), ca.vertsplit(inputs), CasadiMath)
        return ca.Function("interactive_needle_step", [state, inputs], [ca.vertcat(*new_state), ca.vertcat(*outputs)])

    @cached_property
    def rolled(self) -> RolledStep:
        """The step rolled over a recorded motion (replay of θ, ω, T_meas)."""
        return RolledStep(self.step_function)

    def replay(self, theta_rad, omega_rad_s, measured_Nmm) -> dict[str, np.ndarray]:
        """Run the step over sampled inputs (e.g. a recorded motion); one array per output."""
        inputs = np.vstack([np.asarray(theta_rad, float), np.asarray(omega_rad_s, float),
                            np.asarray(measured_Nmm, float)])
        table, _ = self.rolled.run(self.initial_state(float(inputs[0, 0])), inputs)
        return dict(zip(OUTPUTS, table))


    @staticmethod
    def phase_names(codes) -> np.ndarray:
        return phase_names(codes)


def phase_names(codes) -> np.ndarray:
    """Needle phase names of phase codes (as the step outputs them).

    Parameters
    ----------
    codes : array_like of float
        Phase codes 0, 1, ... (rounded).

    Returns
    -------
    numpy.ndarray of str
    """
    return np.array(PHASES, dtype=object)[np.rint(np.asarray(codes)).astype(int)]
