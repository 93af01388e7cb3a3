"""The interactive syringe driver: knob rotation → plunger flow → infusion tip pressure → brake torque.

Mapping (a plunger screw): the plunger advances ``lead`` per knob turn, so the infused volume
is V = A·lead·θ/(2π) and the flow Q = A·lead·ω/(2π), A = π·bore²/4 the syringe's bore.

The infusion model (:class:`tissue_models.infusion.InfusionModel`, the same finite volumes
and mechanisms as its batch solve) is stepped online by implicit Euler. Its Jacobian is
tridiagonal (each node exchanges fluid with its neighbours only), so each step takes a
fixed number of Newton iterations, each one tridiagonal solve (Thomas algorithm): a
straight-line CasADi expression with no branches or loops, the form C export takes.
The line and creep mechanisms add couplings outside the three diagonals and are refused.

Passivity as for the needle (:func:`.step.brake_render`): the pressure resists pushing
(p·ω ≥ 0); at rest the knob holds what the hand pushes and cannot push the plunger back.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from functools import cached_property

import casadi as ca
import numpy as np

from tissue_models.infusion import InfusionModel
from kernel.ops import CasadiMath, RolledStep
from kernel.validation import ParameterError, check_range

from ..control import hhc
from ..control.hhc import HHCParameters
from ..control.tables import HHCTables
from ..reference import Scaling
from . import session_parameters
from .step import INPUTS, SCALING_PARAMETERS, brake_render, session_scaling

# Nominal inner diameters [mm] (Hamilton 1700/1000 gastight series; BD plastic Luer-lock) as the
# syringe tables of syringe-pump manuals list them (e.g. Harvard Apparatus, New Era Pump Systems);
# not checked here against a maker's drawing, and the tables differ by a few per cent: measure the
# bore of the syringe in use, or give syringe_bore_mm.
SYRINGE_BORES_MM = {"hamilton_10ul": 0.485, "hamilton_25ul": 0.729, "hamilton_50ul": 1.03, "hamilton_100ul": 1.457,
                    "hamilton_250ul": 2.304, "hamilton_500ul": 3.256, "hamilton_1ml": 4.608, "bd_1ml": 4.699,
                    "bd_3ml": 8.585, "bd_5ml": 11.99, "bd_10ml": 14.43}
BORE_RANGE_MM = (0.1, 30.0)
OUTPUTS = ("V_m3", "Q_m3_s", "p_Pa", "phase", "T_ref_Nmm", "T_cmd_Nmm", "unrenderable_Nmm", "unrenderable",
           "feedback_gated", "alpha", "backflow_m3_s", "backflow_m3")
PHASES = ("relaxation", "infusion", "withdrawal", "backflow")
PARAMETERS = ("lead_m_per_turn", "plunger_area_m2", *SCALING_PARAMETERS)  # taken at run time by the C export
# Karnopp stick band of the knob: below one count of an 8000 count/rev encoder in 80 ms the knob is
# held (the simulated brake's stick gives ω = 0 exactly; docs/interactive.md).
STICK_SPEED_RAD_S = 0.01
NEWTON_ITERATIONS = 1  # from the previous pressures: the exact implicit-Euler step to < 1e-6 relative (test)
SUPPORTED_MECHANISMS = frozenset({"strain_dependent_permeability", "cavity_compliance", "backflow"})


def syringe_bore_m(interactive: dict) -> float:
    """The bore [m] of the case's syringe: a named one of :data:`SYRINGE_BORES_MM` or ``syringe_bore_mm``."""
    if "syringe" in interactive:
        name = interactive["syringe"]
        if name not in SYRINGE_BORES_MM:
            raise ParameterError(f"syringe {name!r} is unknown; known bores: {sorted(SYRINGE_BORES_MM)} "
                                 "(or give syringe_bore_mm)")
        return SYRINGE_BORES_MM[name] * 1e-3
    bore = interactive["syringe_bore_mm"]
    if bore <= 0.0:
        raise ParameterError(f"syringe_bore_mm must be positive (the syringe's inner diameter, "
                             f"{BORE_RANGE_MM[0]:g}-{BORE_RANGE_MM[1]:g} mm), got {bore:g}")
    check_range("syringe bore", bore, "mm", *BORE_RANGE_MM)
    return bore * 1e-3


@dataclass(frozen=True)
class SyringeDriver:
    """The knob as a plunger screw: ``lead_m_per_turn`` of plunger travel per turn in a syringe of ``bore_m``."""

    lead_m_per_turn: float
    bore_m: float
    z0_m: float = 0.0  # plunger travel at θ = 0 (the operator's programs count travel from there)

    def __post_init__(self) -> None:
        check_range("syringe-driver lead", self.lead_m_per_turn * 1e3, "mm per turn", 0.1, 5.0, low_inclusive=True)
        check_range("syringe bore", self.bore_m * 1e3, "mm", *BORE_RANGE_MM)

    @classmethod
    def from_case(cls, interactive: dict) -> SyringeDriver:
        return cls(interactive["lead_mm_per_turn"] * 1e-3, syringe_bore_m(interactive))

    @property
    def plunger_area_m2(self) -> float:
        return math.pi * self.bore_m**2 / 4.0

    @property
    def m_per_rad(self) -> float:
        """Plunger travel per radian [m/rad]."""
        return self.lead_m_per_turn / (2.0 * math.pi)

    @property
    def m3_per_rad(self) -> float:
        """Volume per radian, A·lead/(2π) [m³/rad]: Q = this·ω."""
        return self.plunger_area_m2 * self.m_per_rad


def tridiagonal_solve(sub, diagonal, sup, rhs):
    """Solve a tridiagonal system (Thomas algorithm); lists of expressions, ``sub[0]`` and ``sup[-1]`` unused.

    Stable without pivoting for a diagonally dominant matrix, as implicit Euler's is here
    (capacitance/dt plus the conductances on the diagonal).
    """
    n = len(diagonal)
    upper, value = [sup[0] / diagonal[0]], [rhs[0] / diagonal[0]]
    for i in range(1, n):
        pivot = diagonal[i] - sub[i] * upper[-1]
        upper.append(sup[i] / pivot if i < n - 1 else 0.0)
        value.append((rhs[i] - sub[i] * value[-1]) / pivot)
    solution = [value[-1]]
    for i in range(n - 2, -1, -1):
        solution.append(value[i] - upper[i] * solution[-1])
    return solution[::-1]


def implicit_euler_function(model: InfusionModel, dt_s: float, iterations: int = NEWTON_ITERATIONS,
                            tissue_names: tuple[str, ...] = ()) -> ca.Function:
    """``(p_old [Pa], Q [m³/s]) -> (p_new [Pa], [drained, backflow] [m³/s])``: one implicit-Euler step
    C·(p − p_old)/dt = net(p, Q) of the model's own balance, by ``iterations`` Newton steps.

    With ``tissue_names`` (of :data:`.session_parameters.INFUSION_RUN_TIME`) those values are a
    third input, in that order, instead of the model's own."""
    unsupported = sorted(set(model.mechanisms) - SUPPORTED_MECHANISMS)
    if unsupported:
        raise ParameterError(f"the online syringe step supports the mechanisms {sorted(SUPPORTED_MECHANISMS)}; "
                             f"this case also switches on {unsupported}")
    n = model.unknowns
    pressure, old, flow = ca.SX.sym("p_Pa", n), ca.SX.sym("p_old_Pa", n), ca.SX.sym("Q_m3_s")
    tissue = ca.SX.sym("tissue", len(tissue_names))
    balance = model if not tissue_names else session_parameters.infusion_view(
        model, dict(zip(tissue_names, ca.vertsplit(tissue))))
    # net_inflow reads only the balance's values (parameters, law, grid, conductances): the view has them
    net, drained, backflow = InfusionModel.net_inflow(balance, pressure, flow)
    capacitance = balance.capacitance_m3_Pa
    residual = capacitance * (pressure - old) / dt_s - net
    jacobian = ca.jacobian(residual, pressure)
    bands = (ca.vertcat(0.0, *[jacobian[i, i - 1] for i in range(1, n)]), ca.diag(jacobian),
             ca.vertcat(*[jacobian[i, i + 1] for i in range(n - 1)], 0.0))
    linearised = ca.Function("residual_bands", [pressure, old, flow, tissue], [residual, *bands])
    iterate = old
    for _ in range(iterations):
        r, sub, diagonal, sup = linearised(iterate, old, flow, tissue)
        correction = tridiagonal_solve(ca.vertsplit(sub), ca.vertsplit(diagonal), ca.vertsplit(sup), ca.vertsplit(r))
        iterate = iterate - ca.vertcat(*correction)
    outflows = ca.Function("outflows", [pressure, flow, tissue], [ca.vertcat(drained, backflow)])(iterate, flow, tissue)
    inputs = [old, flow, tissue] if tissue_names else [old, flow]
    return ca.Function("infusion_implicit_euler", inputs, [iterate, outflows])


@dataclass(frozen=True, eq=False)
class InteractiveSyringe:
    """The interactive syringe step of one case on one knob, built once as a CasADi function."""

    mode = "syringe"
    outputs = OUTPUTS
    model: InfusionModel
    driver: SyringeDriver
    scaling: Scaling
    controller: HHCParameters
    tables: HHCTables
    dt_s: float = 1e-3

    def __post_init__(self) -> None:
        if self.scaling.mode != "physical" or self.scaling.signal != "pressure":
            raise ParameterError("the syringe driver needs the physical pressure scaling (T = T_lo + gain*p): "
                                 f"a per-case range ({self.scaling.mode!r}) is not known while the hand moves")
        check_range("control period dt", self.dt_s, "s", 1e-5, 0.1)
        unsupported = sorted(set(self.model.mechanisms) - SUPPORTED_MECHANISMS)
        if unsupported:
            raise ParameterError(f"the online syringe step supports the mechanisms {sorted(SUPPORTED_MECHANISMS)}; "
                                 f"this case also switches on {unsupported}")

    @cached_property
    def infusion_step(self) -> ca.Function:
        return implicit_euler_function(self.model, self.dt_s)

    def initial_state(self, theta_rad: float = 0.0) -> list[float]:
        """Tissue at rest (zero pressure), nothing refluxed; HHC at rest."""
        return [*np.zeros(self.model.unknowns), 0.0, *hhc.initial_state(self.controller)]

    @cached_property
    def tissue_entries(self) -> list[session_parameters.Entry]:
        """The infusion values the step depends on, with their declared ranges (the rest of the vector)."""
        candidates = session_parameters.infusion_candidates(self.model)

        def build(symbols):
            view = session_parameters.infusion_view(self.model, symbols)
            pressure = ca.SX.sym("p", self.model.unknowns)
            net, drained, backflow = InfusionModel.net_inflow(view, pressure, ca.SX.sym("Q"))
            return ca.vertcat(net, view.capacitance_m3_Pa, backflow)

        return session_parameters.used(candidates, build)

    @cached_property
    def parametrised_infusion_step(self) -> ca.Function:
        """:attr:`infusion_step` with the tissue values of :attr:`tissue_entries` as a third input."""
        return implicit_euler_function(self.model, self.dt_s,
                                       tissue_names=tuple(entry.name for entry in self.tissue_entries))

    @property
    def parameters(self) -> tuple[str, ...]:
        """Names of the run-time parameter vector: :data:`PARAMETERS`, then the tissue's."""
        return (*PARAMETERS, *(entry.name for entry in self.tissue_entries))

    @property
    def parameter_bounds(self) -> tuple:
        return (*session_parameters.SYRINGE_MAPPING, *session_parameters.SCALING,
                *(entry.bounds for entry in self.tissue_entries))

    def parameter_vector(self) -> list[float]:
        """The case's values of :attr:`parameters`."""
        return [self.driver.lead_m_per_turn, self.driver.plunger_area_m2,
                *[getattr(self.scaling, name) for name in SCALING_PARAMETERS],
                *[entry.value for entry in self.tissue_entries]]

    def check_parameters(self, vector) -> list[float]:
        """``vector`` if each value is in its range and the tissue it describes is valid; else ParameterError."""
        values = session_parameters.check_vector(self.parameters, self.parameter_bounds, vector)
        Scaling(mode="physical", signal="pressure", **dict(zip(SCALING_PARAMETERS, values[2:5])))
        dataclasses.replace(self.model.parameters, **dict(zip(self.parameters[len(PARAMETERS):],
                                                               values[len(PARAMETERS):])))
        return values

    def step(self, state, inputs, ops=CasadiMath, parameters=None):
        """One sample on CasADi symbols: ``(state, outputs)`` as :data:`OUTPUTS`; ``parameters``
        (:attr:`parameters`) replace the case's mapping, scaling and tissue."""
        n = self.model.unknowns
        pressure, backflow_volume, controller_state = state[:n], state[n], list(state[n + 1:])
        theta, omega, measured = inputs
        m3_per_rad, scaling = self.driver.m3_per_rad, self.scaling
        flow = m3_per_rad * omega
        if parameters is None:
            new_pressure, outflows = self.infusion_step(ca.vertcat(*pressure), flow)
        else:
            m3_per_rad = parameters[0] * parameters[1] / (2.0 * math.pi)
            scaling = session_scaling(self.scaling, parameters[2:len(PARAMETERS)])
            flow = m3_per_rad * omega
            new_pressure, outflows = self.parametrised_infusion_step(ca.vertcat(*pressure), flow,
                                                                     ca.vertcat(*parameters[len(PARAMETERS):]))
        tip, backflow = new_pressure[0], outflows[1]
        moving = ops.fabs(omega) > STICK_SPEED_RAD_S
        controller_new, reference, command, unrenderable, alpha = brake_render(
            tip, omega, moving, measured, 0.0, controller_state, scaling, self.controller, self.tables, ops)
        # the track is open above its opening pressure (the backflow mechanism's softplus is centred there)
        opening = self.model.parameters.backflow_opening_Pa if parameters is None else dict(
            zip(self.parameters, parameters)).get("backflow_opening_Pa", self.model.parameters.backflow_opening_Pa)
        track_open = "backflow" in self.model.mechanisms and tip > opening
        phase = ops.where(ops.all_of(track_open, flow >= 0.0), 3.0,
                          ops.where(moving, ops.where(flow > 0.0, 1.0, 2.0), 0.0))
        backflow_volume = backflow_volume + self.dt_s * backflow
        new_state = [*ca.vertsplit(new_pressure), backflow_volume, *controller_new]
        outputs = [m3_per_rad * theta, flow, tip, phase, reference, command, unrenderable,
                   ops.where(unrenderable > 1e-9, 1.0, 0.0), ops.where(moving, 0.0, 1.0), alpha, backflow,
                   backflow_volume]
        return new_state, outputs

    @cached_property
    def step_function(self) -> ca.Function:
        """``(state, [θ, ω, T_meas]) -> (state, outputs)``; built once, the form C export takes."""
        state, inputs = ca.SX.sym("state", len(self.initial_state())), ca.SX.sym("inputs", len(INPUTS))
        new_state, outputs = self.step(ca.vertsplit(state), ca.vertsplit(inputs))
        return ca.Function("interactive_syringe_step", [state, inputs],
                           [ca.vertcat(*new_state), ca.vertcat(*outputs)])

    @cached_property
    def rolled(self) -> RolledStep:
        """Rolled in generated C (a few thousand operations per sample); CasADi's VM without a compiler."""
        return RolledStep(self.step_function, compiled=True)

    def replay(self, theta_rad, omega_rad_s, measured_Nmm) -> dict[str, np.ndarray]:
        """Run the step over sampled inputs; one array per output."""
        inputs = np.vstack([np.asarray(theta_rad, float), np.asarray(omega_rad_s, float),
                            np.asarray(measured_Nmm, float)])
        table, _ = self.rolled.run(self.initial_state(), inputs)
        return dict(zip(OUTPUTS, table))

    @staticmethod
    def phase_names(codes) -> np.ndarray:
        return np.array(PHASES, dtype=object)[np.rint(np.asarray(codes)).astype(int)]
