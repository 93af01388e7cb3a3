"""Reduced poroelastic model of intracerebral infusion: pump flow Q(t) → tip pressure p(a, t).

Spherically symmetric biphasic tissue (incompressible constituents, small strain) around
a spherical cavity of radius a, the cannula tip, drained (p = 0) at an outer radius b.
In the infinite-domain approximation the dilatation is e = p/H and the pore pressure obeys

    (1/H) ∂p/∂t = (1/r²) ∂/∂r ( r² (κ(e)/μ) ∂p/∂r ),                       (1)

with H = E(1−ν)/((1+ν)(1−2ν)) (Basser 1992, Microvasc Res 44:143, eqs. 9–14; Smith &
García 2009, J Biomech 42:2017). The cavity takes the pump flow:

    Q(t) = 4πa²·w(a, t) + (πa³/G)·dp(a, t)/dt,   w = −(κ/μ) ∂p/∂r,           (2)

the second term being the elastic enlargement of the cavity, u(a) = p·a/(4G),
G = E/(2(1+ν)) (Lamé solution for a pressurised spherical hole; switch
``cavity_compliance``). Permeability laws are in :mod:`tissue_models.permeability`
(switch ``strain_dependent_permeability``). Derivation and sources:
``docs/infusion-model.md``.

Numerics: vertex-centred finite volumes on a radially stretched grid. The flux between
nodes i and i+1 is the exact steady spherical flux between two radii,
F_i = 4π(κ0/μ)·(Φ(p_i) − Φ(p_{i+1}))/(1/r_i − 1/r_{i+1}), with Φ the Kirchhoff
integral of κ/κ0, so the scheme conserves volume exactly and has the exact steady state.
The stiff system is integrated by CVODES (variable-order BDF, Newton with the exact
sparse Jacobian, through CasADi), one call per stretch of the pump program where Q(t)
is continuous. :meth:`InfusionModel.step`
advances one implicit-Euler step for online (1 kHz) use.

The mechanisms and the one right-hand side shared by the batch solver and the online step
are one model; the parameters are in :mod:`tissue_models.infusion_parameters`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property

import casadi as ca
import numpy as np

from kernel.mechanisms import Catalogue, Mechanism, MechanismParameter
from kernel.simulation import SeriesResult
from kernel.validation import ParameterError, check_positive, check_range

from .infusion_parameters import InfusionParameters
from .permeability import LAWS, PermeabilityLaw
from .schedules import FlowSchedule, check_flow

BACKFLOW_SMOOTHING_PA = 50.0  # width of the softplus that opens the cannula track
BACKFLOW_REFERENCE_PA = 500.0  # excess pressure at which the conductance G is quoted (the sets' estimate)
BACKFLOW_EXPONENT_SOURCE = (
    "n = 1: a track of fixed width, Poiseuille flow ∝ Δp (Morrison et al. 1999, Am J Physiol 277:R1218); "
    "n > 1: a track the pressure pries open, the gap widening with the excess (Raghavan et al. 2006, "
    "Neurosurg Focus 20:E12; the cubic law of a slit, Q ∝ h³Δp, bounds n ≤ 4); n < 1: an orifice-like "
    "restriction, Q ∝ Δp^0.5")
BACKFLOW_PARAMETERS = (MechanismParameter("backflow_conductance_m3_Pa_s", "m^3/(Pa s)", 1e-16, 1e-11),
                       MechanismParameter("backflow_opening_Pa", "Pa", 10.0, 3e4),
                       MechanismParameter("backflow_exponent", "-", 0.5, 3.0, log=False,
                                          source=BACKFLOW_EXPONENT_SOURCE))
CATALOGUE = Catalogue("infusion", [
    Mechanism("strain_dependent_permeability", "permeability follows the volumetric strain, κ(e) = κ0·f(e) (the "
              "case's law, exponential by default)", (MechanismParameter("strain_coefficient_M", "-", 0.1, 40.0),),
              nominal=True, source="Lai & Mow 1980; Holmes & Mow 1990 (docs/infusion-model.md)"),
    Mechanism("cavity_compliance", "the cavity wall at the tip is elastic: its volume grows with the pressure",
              nominal=True, source="Lamé thick-walled sphere (docs/infusion-model.md)"),
    Mechanism("backflow", "the cavity leaks along the cannula track above an opening pressure, "
              "Q_back = G·p_r·(softplus(p_a − p_open)/p_r)^n, p_r = 500 Pa (n = 1: a linear leak)",
              BACKFLOW_PARAMETERS, source="Morrison et al. 1999; Raghavan et al. 2006"),
    Mechanism("pumped_backflow", "the pumped flow opens the track and part of it refluxes, "
              "Q_back = min(Q_cannula, G·p_r·(softplus(p_a − p_open)/p_r)^n): the track closes when the pump stops",
              BACKFLOW_PARAMETERS, family="backflow",
              source="Morrison et al. 1999 (the reflux is driven by the infusion: its length grows as Q^(3/5)); "
                     "Raghavan et al. 2006"),
    Mechanism("line_compliance", "syringe and tubing compliance feed the tip through the line resistance; "
              "the sensor reads the line pressure",
              (MechanismParameter("line_compliance_m3_Pa", "m^3/Pa", 1e-15, 1e-10),
               MechanismParameter("line_resistance_Pa_s_m3", "Pa s/m^3", 1e8, 1e14)), source="Poiseuille R = 8μL/(πr⁴)"),
    Mechanism("tissue_viscoelasticity", "the tissue around the cavity creeps (a Kelvin–Voigt element): "
              "minute-scale relaxation",
              (MechanismParameter("viscoelastic_fraction", "-", 0.05, 20.0),
               MechanismParameter("viscoelastic_time_s", "s", 2.0, 3000.0)),
              source="Cheng & Bilston 2007; Budday et al. 2017"),
    Mechanism("bulk_viscoelasticity", "the whole solid creeps, bulk and cavity wall (a standard linear solid at "
              "every node); the permeability follows the total strain",
              (MechanismParameter("viscoelastic_fraction", "-", 0.05, 20.0),
               MechanismParameter("viscoelastic_time_s", "s", 2.0, 3000.0)),
              family="tissue_viscoelasticity", source="Zener 1948; Cheng & Bilston 2007; Budday et al. 2017"),
    Mechanism("sensor_drift", "the pressure sensor reads p + offset + s·τ_d·(1 − exp(−t/τ_d)): a warm-up that "
              "settles after τ_d, a linear drift s·t when τ_d is long",
              (MechanismParameter("sensor_drift_Pa_s", "Pa/s", -5.0, 5.0, log=False),
               MechanismParameter("sensor_drift_time_s", "s", 20.0, 1e5)),
              source="first-order settling of a transducer after power-on (a form, not a measured value)"),
])
MECHANISMS = CATALOGUE.names
MAX_DEFAULT_SAMPLES = 100_001
# The nominal model; the others are options a case or a diagnosis switches on.
DEFAULT_MECHANISMS = CATALOGUE.nominal
LEAKS = CATALOGUE.forms("backflow")  # the forms of reflux along the track
CREEP_FORMS = CATALOGUE.forms("tissue_viscoelasticity")  # the wall's creep, the whole solid's


@dataclass(frozen=True, eq=False)
class RadialGrid:
    """Nodes r_0 = a … r_N = b clustered at the cavity: r = a + (b−a)·expm1(βξ)/expm1(β)."""

    nodes_m: np.ndarray
    volumes_m3: np.ndarray  # control volume of nodes 0..N-1 (node N is the drained boundary)
    geometric_conductance_m: np.ndarray  # 4π/(1/r_i − 1/r_{i+1}), i = 0..N-1

    @classmethod
    def stretched(cls, inner_m: float, outer_m: float, n_cells: int, stretching: float) -> RadialGrid:
        if n_cells < 4:
            raise ParameterError(f"radial grid needs at least 4 cells, got {n_cells}")
        xi = np.linspace(0.0, 1.0, n_cells + 1)
        ramp = xi if stretching == 0.0 else np.expm1(stretching * xi) / math.expm1(stretching)
        nodes = inner_m + (outer_m - inner_m) * ramp
        faces = np.concatenate([[inner_m], 0.5 * (nodes[:-1] + nodes[1:])])
        volumes = (4.0 * math.pi / 3.0) * np.diff(faces**3)
        conductance = 4.0 * math.pi / (1.0 / nodes[:-1] - 1.0 / nodes[1:])
        return cls(nodes, volumes, conductance)


@dataclass(frozen=True, eq=False)
class InfusionResult(SeriesResult):
    """Solution sampled at ``t_s``; volumes are cumulative from t = 0 (``to_pandas()``: one column each)."""

    SERIES = ("flow_m3_s", "tip_pressure_Pa", "measured_pressure_Pa", "tip_dilatation", "infused_volume_m3",
              "tissue_volume_m3", "cavity_volume_m3", "outflow_volume_m3", "line_volume_m3", "backflow_volume_m3")

    t_s: np.ndarray
    flow_m3_s: np.ndarray
    tip_pressure_Pa: np.ndarray
    tip_dilatation: np.ndarray  # e(a, t) = p(a, t)/H [-]
    infused_volume_m3: np.ndarray
    tissue_volume_m3: np.ndarray  # fluid stored by dilatation of the tissue, ∫ e dV
    cavity_volume_m3: np.ndarray  # enlargement of the cavity, πa³p/G, plus its creep (tissue_viscoelasticity)
    outflow_volume_m3: np.ndarray  # drained through r = b
    radius_m: np.ndarray
    measured_pressure_Pa: np.ndarray  # at the sensor: in the line if line_compliance, else the tip; drift added
    line_volume_m3: np.ndarray  # stored in the syringe and tubing (line_compliance)
    backflow_volume_m3: np.ndarray  # refluxed along the cannula track (backflow)
    pressure_field_Pa: np.ndarray | None = None  # p(r, t), shape (len(t_s), len(radius_m))
    dilatation_field: np.ndarray | None = None  # e(r, t) = p/H [-], same shape
    solver_steps: int = 0


@dataclass(frozen=True, eq=False)
class InfusionState:
    """State for :meth:`InfusionModel.step`: pressures of the nodes (and of the line, last) and volumes."""

    t_s: float
    node_pressure_Pa: np.ndarray
    outflow_volume_m3: float
    backflow_volume_m3: float = 0.0


@dataclass(frozen=True, eq=False)
class InfusionModel:
    """The reduced poroelastic infusion model with its switchable mechanisms.

    Parameters
    ----------
    parameters : InfusionParameters
    mechanisms : collection of str
        Any of :data:`MECHANISMS`.
    permeability_law : {"exponential", "holmes_mow"}
        Law used when ``strain_dependent_permeability`` is on.
    n_cells, stretching : int, float
        Radial grid: number of cells and clustering exponent β.
    """

    parameters: InfusionParameters
    mechanisms: frozenset = DEFAULT_MECHANISMS
    permeability_law: str = "exponential"
    n_cells: int = 160
    stretching: float = 8.0
    grid: RadialGrid = field(init=False, repr=False)
    law: PermeabilityLaw = field(init=False, repr=False)
    _capacitance_m3_Pa: np.ndarray = field(init=False, repr=False)
    _conductance_m3_s_Pa: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        mechanisms = CATALOGUE.check(self.mechanisms)
        if isinstance(self.n_cells, bool) or not isinstance(self.n_cells, int) or not 4 <= self.n_cells <= 20000:
            raise ParameterError(f"radial grid cells must be an integer in [4, 20000], got {self.n_cells!r}")
        check_range("grid stretching beta", self.stretching, "-", 0.0, 30.0, low_inclusive=True)
        if self.permeability_law not in LAWS[1:]:
            raise ParameterError(
                f"permeability law {self.permeability_law!r} is unknown; choose one of {list(LAWS[1:])}"
            )
        p = self.parameters
        law_name = self.permeability_law if "strain_dependent_permeability" in mechanisms else "constant"
        law = PermeabilityLaw(
            law_name,
            p.aggregate_modulus_Pa,
            strain_coefficient_M=p.strain_coefficient_M,
            holmes_mow_alpha=p.holmes_mow_alpha,
            solid_fraction_0=p.solid_fraction_0,
        )
        grid = RadialGrid.stretched(p.cavity_radius_m, p.outer_radius_m, self.n_cells, float(self.stretching))
        object.__setattr__(self, "mechanisms", mechanisms)
        if "line_compliance" in mechanisms and p.line_compliance_m3_Pa <= 0.0:
            raise ParameterError("the line_compliance mechanism needs line compliance [m^3/Pa] > 0")
        if len(LEAKS & mechanisms) > 1:
            raise ParameterError("backflow and pumped_backflow are two forms of one reflux; switch on one of them")
        creeping = CREEP_FORMS & mechanisms
        if len(creeping) > 1:
            raise ParameterError("tissue_viscoelasticity and bulk_viscoelasticity are two forms of one creep; "
                                 "switch on one of them")
        if creeping and not (p.viscoelastic_fraction > 0.0 and p.viscoelastic_time_s > 0.0):
            raise ParameterError(f"{min(creeping)} needs viscoelastic creep fraction [-] > 0 and retardation time "
                                 f"[s] > 0, got {p.viscoelastic_fraction:g} and {p.viscoelastic_time_s:g}")
        capacitance = np.array(unknown_capacitances(p, grid.volumes_m3, mechanisms, p.aggregate_modulus_Pa,
                                                    p.shear_modulus_Pa), dtype=float)
        object.__setattr__(self, "law", law)
        object.__setattr__(self, "grid", grid)
        object.__setattr__(self, "_capacitance_m3_Pa", capacitance)
        object.__setattr__(
            self, "_conductance_m3_s_Pa", grid.geometric_conductance_m * p.permeability_m2 / p.fluid_viscosity_Pa_s
        )

    @property
    def cavity_compliance_m3_Pa(self) -> float:
        """dV_cavity/dp = πa³/G [m³/Pa] (zero when the mechanism is off)."""
        if "cavity_compliance" not in self.mechanisms:
            return 0.0
        a = self.parameters.cavity_radius_m
        return math.pi * a**3 / self.parameters.shear_modulus_Pa

    @property
    def capacitance_m3_Pa(self) -> np.ndarray:
        """C of each unknown [m³/Pa]: the balance is C·dp/dt = net inflow (:meth:`net_inflow`)."""
        return self._capacitance_m3_Pa.copy()

    @property
    def creep_compliance_m3_Pa(self) -> float:
        """Delayed cavity compliance of ``tissue_viscoelasticity`` (and ``bulk_viscoelasticity``): fraction × πa³/G [m³/Pa].

        A Kelvin–Voigt element on the cavity wall (spring of this compliance, dashpot of
        retardation time τ): at constant pressure the cavity keeps enlarging as
        1 − exp(−t/τ), the creep of a standard linear solid.
        """
        a = self.parameters.cavity_radius_m
        return self.parameters.viscoelastic_fraction * math.pi * a**3 / self.parameters.shear_modulus_Pa

    # -- discrete balance (one symbolic definition for every solver) --------------------
    @property
    def unknowns(self) -> int:
        """Pressures solved for: the tissue nodes, the line (``line_compliance``), the wall's creep element,
        the tissue nodes' creep elements (``bulk_viscoelasticity``)."""
        return self._capacitance_m3_Pa.size

    @property
    def _creeping(self) -> bool:
        return bool(CREEP_FORMS & self.mechanisms)

    @property
    def _wall_store(self) -> int:
        """Index of the wall's creep element among the unknowns."""
        return self.grid.volumes_m3.size + ("line_compliance" in self.mechanisms)

    def net_inflow(self, pressure_Pa, flow_m3_s):
        """Net volume inflow of each unknown [m³/s], the flow drained at r = b and the backflow [m³/s].

        Built on CasADi symbols; the batch integrator and the online step both use it.
        With ``line_compliance`` the pump fills the line, which feeds the tip through the
        line resistance; with ``backflow`` the cavity leaks along the track above the
        opening pressure (a softplus of width 50 Pa keeps the onset smooth), as a power n of
        the excess (n = 1 the linear leak). With
        ``bulk_viscoelasticity`` every node i has a creep element too (compliance f·V_i/H,
        time τ; its "pressure" w_i is H/f times the creep strain), and the face permeability
        follows the total strain: the law's factor at the faces' mean creep strain times the
        Kirchhoff flux of the elastic strain (exact for the exponential law, whose factors
        multiply; the Holmes–Mow law's is a first approximation).
        """
        p = self.parameters
        n = self.grid.volumes_m3.size
        tissue = pressure_Pa[:n]
        kirchhoff = self.law.kirchhoff(tissue)
        flux = self._conductance_m3_s_Pa * (kirchhoff - ca.vertcat(kirchhoff[1:], 0.0))  # F_i, node i → i+1
        bulk = 0.0 * tissue
        if "bulk_viscoelasticity" in self.mechanisms:
            stores = pressure_Pa[self._wall_store + 1:self._wall_store + 1 + n]
            bulk = (tissue - stores) * self._capacitance_m3_Pa[self._wall_store + 1:] / p.viscoelastic_time_s
            creep_strain_Pa = p.viscoelastic_fraction * 0.5 * (stores + ca.vertcat(stores[1:], 0.0))  # H × strain
            flux = flux * self.law.relative(creep_strain_Pa)
        if "line_compliance" in self.mechanisms:
            line = pressure_Pa[n]
            into_tip = (line - tissue[0]) / p.line_resistance_Pa_s_m3
        else:
            into_tip = flow_m3_s
        creep = 0.0 * tissue[0]
        if self._creeping:
            # the dashpot carries (p_tip − p_spring)/R with R = τ/C, so the store relaxes with τ
            creep = (tissue[0] - pressure_Pa[self._wall_store]) * self.creep_compliance_m3_Pa / p.viscoelastic_time_s
        backflow = backflow_m3_s(p, tissue[0]) if self.mechanisms & LEAKS else 0.0 * tissue[0]
        if "pumped_backflow" in self.mechanisms:  # the track takes part of what the cannula delivers, no more
            backflow = ca.fmin(backflow, ca.fmax(into_tip, 0.0))
        net = ca.vertcat(into_tip - backflow - creep, flux[:-1]) - flux - bulk
        if "line_compliance" in self.mechanisms:
            net = ca.vertcat(net, flow_m3_s - into_tip)
        if self._creeping:
            net = ca.vertcat(net, creep)
        if "bulk_viscoelasticity" in self.mechanisms:
            net = ca.vertcat(net, bulk)
        return net, flux[-1], backflow

    @cached_property
    def _symbols(self):
        pressure, flow = ca.SX.sym("p_Pa", self.unknowns), ca.SX.sym("Q_m3_s")
        net, drained, backflow = self.net_inflow(pressure, flow)
        return pressure, flow, net, ca.vertcat(drained, backflow)

    @cached_property
    def _volume_scale_m3_Pa(self) -> float:
        """Total capacitance; drained and backflow volumes are integrated as V / this [Pa]."""
        return float(self._capacitance_m3_Pa.sum())

    def sensor_pressure(self, t_s, tip_Pa, line_Pa):
        """What the pressure sensor reads: the line (or the tip), plus offset and drift."""
        reading = line_Pa if "line_compliance" in self.mechanisms else tip_Pa
        if "sensor_drift" in self.mechanisms:
            settle = self.parameters.sensor_drift_time_s  # s·τ·(1 − e^(−t/τ)) → s·t for τ ≫ t
            drift = -self.parameters.sensor_drift_Pa_s * settle * np.expm1(-np.asarray(t_s) / settle)
            reading = reading + self.parameters.sensor_offset_Pa + drift
        return reading

    # -- batch solve ----------------------------------------------------------------
    def solve(
        self,
        schedule: FlowSchedule,
        t_eval_s=None,
        *,
        rtol: float = 1e-6,
        atol_Pa: float = 1e-3,
        radial_fields: bool = False,
    ) -> InfusionResult:
        """Integrate the model over the whole pump program (CVODES, BDF with Newton).

        Parameters
        ----------
        schedule : FlowSchedule
        t_eval_s : array_like, optional
            Output times [s] within the program; default 1 s spacing (201 to 100001 samples).
        rtol, atol_Pa : float
            Relative and absolute [Pa] tolerances of the integrator.
        radial_fields : bool
            Also return p(r, t) and e(r, t) on the grid nodes.
        """
        if not isinstance(schedule, FlowSchedule):
            raise ParameterError("schedule must be a FlowSchedule")
        check_positive("solver rtol", rtol, "-", 0.1)
        check_positive("solver atol", atol_Pa, "Pa")
        duration = schedule.duration_s
        if t_eval_s is None:
            t_eval_s = np.linspace(0.0, duration, int(np.clip(duration + 1, 201, MAX_DEFAULT_SAMPLES)))
        t_eval = np.asarray(t_eval_s, dtype=float)
        if t_eval.ndim != 1 or t_eval.size == 0 or not np.all(np.isfinite(t_eval)) or np.any(np.diff(t_eval) < 0):
            raise ParameterError("output times t_eval [s] must be a non-empty, finite, non-decreasing 1-D array")
        if t_eval[0] < 0.0 or t_eval[-1] > duration:
            raise ParameterError(f"output times t_eval [s] must lie in [0, {duration:.6g}]")

        pressure, _, net, outflows = self._symbols
        time = ca.SX.sym("t_s")
        rate = ca.vertcat(net / self._capacitance_m3_Pa, outflows / self._volume_scale_m3_Pa)
        n, unknowns = self.grid.volumes_m3.size, self.unknowns
        # Only linear functionals of the state leave CasADi unless the fields are asked
        # for: converting every node at every output time costs more than the solve.
        functionals = np.zeros((6, unknowns + 2))
        functionals[0, 0] = 1.0  # tip pressure [Pa]
        functionals[1, :n] = self.grid.volumes_m3 / self.parameters.aggregate_modulus_Pa  # tissue volume [m³]
        functionals[2, unknowns] = self._volume_scale_m3_Pa  # drained volume [m³]
        functionals[3, unknowns + 1] = self._volume_scale_m3_Pa  # backflow volume [m³]
        functionals[4, n if "line_compliance" in self.mechanisms else 0] = 1.0  # line pressure (else the tip) [Pa]
        if self._creeping:
            functionals[5, self._wall_store] = self.creep_compliance_m3_Pa  # delayed cavity enlargement [m³]
        if "bulk_viscoelasticity" in self.mechanisms:  # the tissue's creep stores fluid too
            functionals[1, self._wall_store + 1:unknowns] = self._capacitance_m3_Pa[self._wall_store + 1:]
        functionals = ca.DM(functionals)
        state = ca.DM.zeros(unknowns + 2)
        summary = np.zeros((t_eval.size, 6))
        field_Pa = np.zeros((t_eval.size, n + 1)) if radial_fields else None
        steps = 0
        for times, flows in schedule.continuous_pieces():
            if float(ca.norm_inf(state)) == 0.0 and flows[0] == 0.0:
                # At rest with the pump off nothing moves, and the integrator, seeing no change,
                # would step over the whole piece: start where the flow first rises.
                pumping = np.flatnonzero(flows > 0.0)
                if not pumping.size:
                    continue
                times, flows = times[pumping[0] - 1:], flows[pumping[0] - 1:]
            start, end = float(times[0]), float(times[-1])
            # Points exactly at a step get the later piece's value, equal to the earlier
            # one's because the state is continuous.
            inside = np.flatnonzero((t_eval >= start) & (t_eval <= end))
            at_start = inside[t_eval[inside] == start]
            later = inside[t_eval[inside] > start]
            grid = t_eval[later]
            if not grid.size or grid[-1] != end:
                grid = np.append(grid, end)
            ode = ca.substitute(rate, self._symbols[1], _piecewise_linear(time, times, flows))
            states = ca.vertcat(pressure, ca.SX.sym("v_out_Pa"), ca.SX.sym("v_back_Pa"))
            integrator = ca.integrator(
                "infusion", "cvodes", {"x": states, "t": time, "ode": ode},
                start, grid.tolist(), {"reltol": rtol, "abstol": atol_Pa, "max_num_steps": 100000,
                                       # a trial the fit makes may leave the physical range: its failure is
                                       # raised below, not also printed by the solver (NaN warnings on stderr)
                                       "show_eval_warnings": False, "disable_internal_warnings": True},
            )
            try:
                ends = integrator(x0=state)["xf"]
            except RuntimeError as error:
                raise RuntimeError(f"infusion solver failed between t = {start:g} s and {end:g} s: {error}") from None
            # The piece's start and its output times apart: joining them into one matrix first
            # cost more than the product (13 ms of a 6000-sample solve's 43 ms)
            summary[at_start] = ca.mtimes(functionals, state).full().T
            summary[later] = ca.mtimes(functionals, ends).full().T[: later.size]
            if field_Pa is not None:
                field_Pa[at_start, :n] = state[:n].full().T
                field_Pa[later, :n] = ends[:n, :].full().T[: later.size]
            state = ends[:, -1]
            steps += int(integrator.stats().get("nsteps", 0))
        tip, tissue, drained_volume, backflow_volume, line, creep_volume = summary.T
        H = self.parameters.aggregate_modulus_Pa
        line_compliance = self.parameters.line_compliance_m3_Pa if "line_compliance" in self.mechanisms else 0.0
        return InfusionResult(
            t_s=t_eval,
            flow_m3_s=schedule.flow_at(t_eval),
            tip_pressure_Pa=tip,
            tip_dilatation=tip / H,
            infused_volume_m3=schedule.infused_volume_m3(t_eval),
            tissue_volume_m3=tissue,
            cavity_volume_m3=tip * self.cavity_compliance_m3_Pa + creep_volume,
            outflow_volume_m3=drained_volume,
            radius_m=self.grid.nodes_m,
            measured_pressure_Pa=self.sensor_pressure(t_eval, tip, line),
            line_volume_m3=line * line_compliance,
            backflow_volume_m3=backflow_volume,
            pressure_field_Pa=field_Pa,
            dilatation_field=None if field_Pa is None else field_Pa / H,
            solver_steps=steps,
        )

    # -- online stepping ------------------------------------------------------------
    @cached_property
    def _implicit_euler(self) -> ca.Function:
        """Newton solver for c·(p − p_old)/dt = net(p, Q), one implicit-Euler step."""
        pressure, flow, net, _ = self._symbols
        old, dt = ca.SX.sym("p_old_Pa", pressure.numel()), ca.SX.sym("dt_s")
        residual = self._capacitance_m3_Pa * (pressure - old) / dt - net
        equations = ca.Function("residual", [pressure, ca.vertcat(old, flow, dt)], [residual])
        return ca.rootfinder("implicit_euler", "newton", equations, {"abstol": 1e-16, "max_iter": 50})

    @cached_property
    def _outflows(self) -> ca.Function:
        pressure, _, _, outflows = self._symbols
        return ca.Function("outflows", [pressure], [outflows])

    def initial_state(self) -> InfusionState:
        """Tissue (and line) at rest: zero pressure, nothing drained."""
        return InfusionState(0.0, np.zeros(self.unknowns), 0.0, 0.0)

    def step(self, state: InfusionState, flow_m3_s: float, dt_s: float) -> tuple[InfusionState, float]:
        """Advance one implicit-Euler step of ``dt_s`` at pump flow ``flow_m3_s``.

        Returns the new state and the tip pressure p(a) [Pa]. Unconditionally stable and
        volume-conserving; first order in ``dt_s``.
        """
        flow = check_flow("flow rate Q", flow_m3_s)
        dt = check_positive("time step dt", dt_s, "s", 1e5)
        old = np.asarray(state.node_pressure_Pa, dtype=float)
        if old.shape != (self.unknowns,):
            raise ParameterError(
                f"infusion state has {old.size} pressures, this model has {self.unknowns}; "
                "start from model.initial_state()"
            )
        pressure = self._implicit_euler(old, np.concatenate([old, [flow, dt]])).full().ravel()
        drained, backflow = self._outflows(pressure).full().ravel()
        new_state = InfusionState(state.t_s + dt, pressure, state.outflow_volume_m3 + dt * drained,
                                  state.backflow_volume_m3 + dt * backflow)
        return new_state, float(pressure[0])


def backflow_m3_s(p, tip_Pa, ops=ca):
    """Reflux along the track [m³/s], G·p_r·(softplus(p − p_open)/p_r)^n; ``ops``: ``ca`` for symbols, ``np`` for numbers."""
    width, excess = BACKFLOW_SMOOTHING_PA, tip_Pa - p.backflow_opening_Pa
    opened = ops.fmax(excess, 0.0) + width * ops.log1p(ops.exp(-ops.fabs(excess) / width))  # softplus > 0
    if p.backflow_exponent == 1.0:
        return p.backflow_conductance_m3_Pa_s * opened
    reference = BACKFLOW_REFERENCE_PA
    return p.backflow_conductance_m3_Pa_s * reference * (opened / reference) ** p.backflow_exponent


def unknown_capacitances(p, volumes_m3, mechanisms, aggregate_Pa, shear_Pa) -> list:
    """C [m³/Pa] of each unknown, in the model's order: the tissue nodes (V_i/H, the cavity's
    πa³/G added to the first with ``cavity_compliance``), the line, the wall's creep element
    (f·πa³/G), the tissue nodes' creep elements (f·V_i/H, ``bulk_viscoelasticity``).

    Plain arithmetic on ``p``'s values, so numbers or CasADi symbols both work (the
    interactive step rebuilds it from its run-time vector).
    """
    capacitance = [volume / aggregate_Pa for volume in volumes_m3]
    cavity_m3_Pa = math.pi * p.cavity_radius_m**3 / shear_Pa
    if "cavity_compliance" in mechanisms:
        capacitance[0] = capacitance[0] + cavity_m3_Pa
    if "line_compliance" in mechanisms:
        capacitance.append(p.line_compliance_m3_Pa)
    if CREEP_FORMS & mechanisms:
        capacitance.append(p.viscoelastic_fraction * cavity_m3_Pa)
    if "bulk_viscoelasticity" in mechanisms:
        capacitance += [p.viscoelastic_fraction * volume / aggregate_Pa for volume in volumes_m3]
    return capacitance


def _piecewise_linear(time, times_s: np.ndarray, values: np.ndarray):
    """Continuous piecewise-linear function of a CasADi symbol: a sum of ramps."""
    slopes = np.diff(values) / np.diff(times_s)
    expression = float(values[0]) + float(slopes[0]) * (time - float(times_s[0]))
    for knot, change in zip(times_s[1:-1], np.diff(slopes)):
        if change != 0.0:
            expression += float(change) * ca.fmax(time - float(knot), 0.0)
    return expression
