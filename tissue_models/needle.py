"""Needle insertion through layered tissue: tip depth z(t) → axial force F(t) and phase.

Physics (equations and sources in ``docs/needle-model.md``):

- **contact** — before a membrane ruptures the tip dimples it by δ = z − z_top:
  f = a1·δ + a2·δ² (Okamura, Simone & O'Leary 2004, IEEE TBME 51:1707) plus a Maxwell
  branch whose stiffness grows with deflection, dF_v/dt = K'·δ·δ̇ − F_v/τ_c (Mahvash &
  Dupont 2010, IEEE TBME 57:934), so the force rises faster at higher speed
  (mechanism ``contact_viscoelasticity``).
- **puncture** — the membrane ruptures when the contact force reaches
  F_r(v) = F_r,ref·(v/v_ref)^(−n): rupture force and deflection fall as speed rises
  (Mahvash & Dupont 2010; mechanism ``rate_dependent_rupture``). The force drops and the
  tip force then rebuilds towards the cutting force over an engagement distance.
- **insertion** — constant cutting force of the layer at the tip, plus shaft friction
  growing with the inserted length in each layer: modified-Karnopp slip levels
  (C + b|v|)·L (Okamura 2004; the b term is mechanism ``velocity_dependent_friction``)
  reached through a Dahl presliding transition (Dahl 1968), so the force stays
  continuous when the motion stops or reverses.
- **hold** — the interface sticks and the shaft and tip forces relax with a normalised
  two-term Prony series g(t) = 1 − Σ g_i(1 − e^(−t/τ_i)) (mechanism ``tissue_relaxation``).
- **retraction** — friction only: the tip unloads over the engagement distance and the
  friction follows the motion's sign.

One step function, written once over a small math namespace, serves a plain Python loop
(the reference), the fast batch path (CasADi ``mapaccum``) and online stepping.

The module is long (about 690 lines) on purpose: the layered parameters, their checks and
mechanisms, the motion program and the step function are one model, and keeping them
together keeps each equation next to the parameters and phases it uses.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import casadi as ca
import numpy as np

from kernel.mechanisms import Catalogue, Mechanism, MechanismParameter
from kernel.ops import CasadiMath, NumpyMath, PythonMath, RolledStep
from kernel.simulation import SeriesResult
from kernel.parameters import ParameterSet, check_keys, parse_meta, parse_values, table
from kernel.validation import (Bounds, ParameterError, bounded, check_bounds, check_increasing, check_positive,
                               check_range, store_floats)

from . import needle_compiled
from .parameter_sets import read_toml

# The first two are the base every needle recording shows (a diagnosis refits them, never proposes
# them); the diagnosis library follows in the order it tries them.
CATALOGUE = Catalogue("needle", [
    Mechanism("contact_viscoelasticity", "the Maxwell branch of the contact force (deflection-scaled)",
              nominal=True, diagnosable=False, source="Mahvash & Dupont 2010"),
    Mechanism("rate_dependent_rupture", "the rupture force falls with the insertion speed, F_r ∝ v^(−n)",
              nominal=True, diagnosable=False, source="Mahvash & Dupont 2010"),
    Mechanism("tissue_relaxation", "Prony relaxation of the force during holds (off: the force is held)",
              (MechanismParameter("relaxation_g1", "-", 0.02, 0.6, log=False),
               MechanismParameter("relaxation_tau1_s", "s", 0.05, 5.0),
               MechanismParameter("relaxation_g2", "-", 0.02, 0.38, log=False),
               MechanismParameter("relaxation_tau2_s", "s", 5.0, 300.0)),
              nominal=True, source="Miller & Chinzei 1997 (docs/needle-model.md)"),
    Mechanism("velocity_dependent_friction", "the b·|v| term of the Karnopp slip level",
              (MechanismParameter("viscous_friction_N_s_m2", "N s/m^2", 1.0, 1e5),),
              nominal=True, source="Karnopp 1985; Okamura et al. 2004"),
    Mechanism("extra_membrane", "a membrane inside the tissue at extra_membrane_depth_m (a vessel or ventricle "
              "wall) with its own rupture force and stiffness",
              (MechanismParameter("extra_membrane_depth_m", "m", 1e-4, 0.3, log=False),
               # up to organ-deep ruptures: 1.57 N at 56 mm in bovine liver (de Jong & Dankelman 2017,
               # docs/diagnosis.md); a2 up to 5 N after 0.7 mm of dimpling
               MechanismParameter("extra_membrane_rupture_force_N", "N", 0.002, 5.0),
               MechanismParameter("extra_membrane_stiffness_a2_N_m2", "N/m^2", 100.0, 1e7))),
    # The infusion's drift family: a warm-up settling after τ_d, linear when τ_d is long. The rate
    # reaches 0.05 N/s: a load cell's warm-up of 5 % of a 1-2 N liver span within a few seconds.
    Mechanism("sensor_drift", "the force sensor reads F + sensor_offset_N + s·τ_d·(1 − exp(−t/τ_d)): a warm-up "
              "that settles after τ_d, a linear drift s·t when τ_d is long",
              (MechanismParameter("sensor_drift_N_s", "N/s", -0.05, 0.05, log=False),
               MechanismParameter("sensor_drift_time_s", "s", 2.0, 1e5)),
              source="first-order settling of a transducer after power-on (a form, not a measured value)"),
])
MECHANISMS = CATALOGUE.names
DEFAULT_MECHANISMS = CATALOGUE.nominal
MEMBRANE_THICKNESS_M = 0.1e-3  # of an extra membrane; the layer it sits in continues below it
PHASES = ("approach", "contact", "puncture", "insertion", "hold", "retraction")
APPROACH, CONTACT, PUNCTURE, INSERTION, HOLD, RETRACTION = range(len(PHASES))

# A puncture transient ends when the tip force has rebuilt to this share of the cutting force.
PUNCTURE_SETTLED_FRACTION = 0.9
MAX_SPEED_M_S = 0.5  # beyond any manual or robotic neurosurgical insertion
MAX_DEPTH_M = 0.3
MAX_SAMPLES = 2e7


@dataclass(frozen=True, kw_only=True)
class NeedleLayer:
    """One tissue layer, from its top (depth below the tissue surface) to the next layer's top.

    A layer with ``rupture_force_N > 0`` has a membrane at its top that the tip must
    puncture; with 0 the tip cuts straight in and the contact fields are unused.
    """

    name: str
    top_m: float = bounded("top depth", "m", 0.0, MAX_DEPTH_M, low_inclusive=True, high_inclusive=False)
    stiffness_a1_N_m: float = bounded("stiffness a1", "N/m", 0.0, 1e5, low_inclusive=True)
    stiffness_a2_N_m2: float = bounded("stiffness a2", "N/m^2", 0.0, 1e8, low_inclusive=True)
    maxwell_stiffness_N_m2: float = bounded("Maxwell stiffness K'", "N/m^2", 0.0, 1e9, low_inclusive=True)
    maxwell_time_s: float = bounded("Maxwell time constant", "s", 0.0, 1e4)
    rupture_force_N: float = bounded("rupture force", "N", 0.0, 100.0, low_inclusive=True)
    cutting_force_N: float = bounded("cutting force", "N", 0.0, 100.0, low_inclusive=True)
    friction_N_m: float = bounded("friction per length", "N/m", 0.0, 1e4, low_inclusive=True)
    viscous_friction_N_s_m2: float = bounded("viscous friction", "N s/m^2", 0.0, 1e6, low_inclusive=True)

    def __post_init__(self) -> None:
        where = f"layer {self.name!r}: "
        store_floats(self, [f.name for f in dataclasses.fields(self) if f.name != "name"])
        try:
            check_bounds(self)
        except ParameterError as error:
            raise ParameterError(where + str(error)) from None
        if self.has_membrane and self.stiffness_a1_N_m == 0.0 and self.stiffness_a2_N_m2 == 0.0:
            raise ParameterError(where + "a membrane (rupture force > 0) needs a1 or a2 > 0")

    @property
    def has_membrane(self) -> bool:
        return self.rupture_force_N > 0.0


@dataclass(frozen=True, kw_only=True)
class NeedleParameters:
    """Layers in depth order and the parameters shared by all of them."""

    layers: tuple[NeedleLayer, ...]
    rupture_reference_speed_m_s: float = bounded("rupture reference speed", "m/s", 0.0, MAX_SPEED_M_S)
    rupture_speed_exponent: float = bounded("rupture speed exponent", "-", 0.0, 1.0, low_inclusive=True)
    presliding_distance_m: float = bounded("presliding distance", "m", 0.0, 0.01)
    tip_engagement_distance_m: float = bounded("tip engagement distance", "m", 0.0, 0.01)
    stick_speed_m_s: float = bounded("stick speed", "m/s", 0.0, 1e-2)
    relaxation_g1: float = bounded("relaxation g1", "-", 0.0, 1.0, low_inclusive=True)
    relaxation_tau1_s: float = bounded("relaxation time tau1", "s", 0.0, 1e5)
    relaxation_g2: float = bounded("relaxation g2", "-", 0.0, 1.0, low_inclusive=True)
    relaxation_tau2_s: float = bounded("relaxation time tau2", "s", 0.0, 1e5)
    extra_membrane_depth_m: float = bounded("extra membrane depth", "m", 0.0, MAX_DEPTH_M)
    extra_membrane_rupture_force_N: float = bounded("extra membrane rupture force", "N", 0.0, 100.0)
    extra_membrane_stiffness_a2_N_m2: float = bounded("extra membrane stiffness a2", "N/m^2", 0.0, 1e8)
    sensor_offset_N: float = bounded("force sensor offset", "N", -100.0, 100.0, low_inclusive=True)
    sensor_drift_N_s: float = bounded("force sensor drift", "N/s", -10.0, 10.0, low_inclusive=True)
    sensor_drift_time_s: float = dataclasses.field(default=1e9, metadata={"bounds": Bounds(
        "force sensor drift settling time", "s", 1.0, 1e9, low_inclusive=True,
        hint="1e9 s is a linear drift over any recording")})

    def __post_init__(self) -> None:
        store_floats(self, [f.name for f in dataclasses.fields(self) if f.name != "layers"])
        if not self.layers:
            raise ParameterError("a needle parameter set needs at least one layer")
        tops = [layer.top_m for layer in self.layers]
        if tops[0] != 0.0:
            raise ParameterError(f"the first layer must start at the tissue surface (top_m = 0), got {tops[0]:g} m")
        if len(tops) > 1:
            check_increasing("layer top depths", tops, "m")
        check_bounds(self)
        if self.relaxation_g1 + self.relaxation_g2 >= 1.0:
            raise ParameterError(
                f"relaxation g1 + g2 = {self.relaxation_g1 + self.relaxation_g2:g} must be < 1 "
                "(the long-term modulus must stay positive)"
            )

    def without_layers(self, names) -> NeedleParameters:
        """The same tissue with the named layers removed (e.g. to drop a membrane)."""
        names = set(names)
        unknown = names - {layer.name for layer in self.layers}
        if unknown:
            raise ParameterError(f"unknown layer(s) {sorted(unknown)}; layers: {[l.name for l in self.layers]}")
        kept = [layer for layer in self.layers if layer.name not in names]
        if kept and kept[0].top_m != 0.0:
            kept[0] = dataclasses.replace(kept[0], top_m=0.0)
        return dataclasses.replace(self, layers=tuple(kept))

    def with_extra_membrane(self) -> NeedleParameters:
        """The same tissue with a membrane at ``extra_membrane_depth_m`` inside the layer there.

        The membrane has its own rupture force and contact stiffness (a2·δ², no viscous
        branch); cutting and friction are the host layer's, which continues below it.
        """
        depth = self.extra_membrane_depth_m
        host_index = max(i for i, layer in enumerate(self.layers) if layer.top_m <= depth)
        host = self.layers[host_index]
        membrane = dataclasses.replace(host, name="extra_membrane", top_m=depth, stiffness_a1_N_m=0.0,
                                       stiffness_a2_N_m2=self.extra_membrane_stiffness_a2_N_m2,
                                       maxwell_stiffness_N_m2=0.0, rupture_force_N=self.extra_membrane_rupture_force_N)
        below = [dataclasses.replace(host, name=f"{host.name}_below", top_m=depth + MEMBRANE_THICKNESS_M,
                                     stiffness_a1_N_m=0.0, stiffness_a2_N_m2=0.0, rupture_force_N=0.0)]
        following = self.layers[host_index + 1:]
        if following and following[0].top_m <= depth + MEMBRANE_THICKNESS_M:
            below = []
        if depth == host.top_m:
            raise ParameterError(f"the extra membrane depth {depth:g} m coincides with the top of layer {host.name!r}")
        layers = (*self.layers[:host_index + 1], membrane, *below, *following)
        return dataclasses.replace(self, layers=layers)

    def relaxation(self, t_s):
        """Normalised Prony relaxation g(t) [-], g(0) = 1."""
        t = np.asarray(t_s, dtype=float)
        return (1.0 - self.relaxation_g1 * -np.expm1(-t / self.relaxation_tau1_s)
                - self.relaxation_g2 * -np.expm1(-t / self.relaxation_tau2_s))


def load_needle_parameters(name_or_path: str | Path) -> ParameterSet[NeedleParameters]:
    """Load a layered needle parameter set (``[parameters]``, ``[sources]``, ``[layers.NAME]``)."""
    data, where = read_toml(name_or_path)
    check_keys(where, set(data), {"meta", "parameters", "sources", "layers"})
    shared = {f.name for f in dataclasses.fields(NeedleParameters)} - {"layers"}
    layer_fields = {f.name for f in dataclasses.fields(NeedleLayer)} - {"name"}
    values, sources = parse_values(table(data, "parameters", where), table(data, "sources", where), shared,
                                   f"{where} [parameters]")
    layers = []
    for name, layer in table(data, "layers", where).items():
        if not isinstance(layer, dict):
            raise ParameterError(f"{where}: [layers.{name}] must be a table")
        layer_values = {key: value for key, value in layer.items() if key != "sources"}
        layer_values, layer_sources = parse_values(layer_values, table(layer, "sources", f"{where} [layers.{name}]"),
                                                   layer_fields, f"{where} [layers.{name}]")
        sources.update({f"layers.{name}.{key}": text for key, text in layer_sources.items()})
        layers.append(NeedleLayer(name=name, **layer_values))
    return ParameterSet(values=NeedleParameters(layers=tuple(layers), **values), meta=parse_meta(data, where),
                        sources=sources)


# -- motion ---------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class NeedleMotion:
    """Tip depth z(t) [m] below the tissue surface (+ into tissue) on strictly increasing t [s]."""

    t_s: np.ndarray
    z_m: np.ndarray

    def __post_init__(self) -> None:
        t = check_increasing("needle motion time", self.t_s, "s")
        z = np.asarray(self.z_m, dtype=float)
        if z.shape != t.shape:
            raise ParameterError(f"needle motion has {t.size} times but {z.size} depths")
        if not np.all(np.isfinite(z)):
            raise ParameterError("needle depth z [m] must be finite")
        check_range("needle depth z", float(np.max(np.abs(z))), "m", 0.0, MAX_DEPTH_M, low_inclusive=True)
        speed = np.max(np.abs(np.diff(z) / np.diff(t)))
        check_range("needle speed", speed, "m/s", 0.0, MAX_SPEED_M_S, low_inclusive=True)
        object.__setattr__(self, "t_s", t)
        object.__setattr__(self, "z_m", z)

    @classmethod
    def standard(
        cls,
        *,
        depth_m: float = 20e-3,
        speed_m_s: float = 2e-3,
        hold_s: float = 10.0,
        retraction_speed_m_s: float | None = None,
        start_m: float = -1e-3,
        acceleration_m_s2: float = 0.05,
        rest_s: float = 0.5,
        dt_s: float = 1e-3,
    ) -> NeedleMotion:
        """Approach from ``start_m``, insert to ``depth_m``, hold, retract to ``start_m``.

        Each move is a trapezoidal velocity profile with the given acceleration, so the
        velocity is continuous; ``rest_s`` of stillness frames the procedure.
        """
        check_range("insertion depth", depth_m, "m", 0.0, MAX_DEPTH_M)
        check_positive("insertion speed", speed_m_s, "m/s", MAX_SPEED_M_S)
        retraction = speed_m_s if retraction_speed_m_s is None else retraction_speed_m_s
        check_positive("retraction speed", retraction, "m/s", MAX_SPEED_M_S)
        check_range("start depth", start_m, "m", -0.05, 0.0, low_inclusive=True)
        check_range("hold duration", hold_s, "s", 0.0, 3600.0, low_inclusive=True)
        check_range("rest duration", rest_s, "s", 0.0, 3600.0, low_inclusive=True)
        check_positive("acceleration", acceleration_m_s2, "m/s^2", 100.0)
        check_positive("sample interval dt", dt_s, "s", 0.1)
        segments = [
            _Hold(rest_s, start_m),
            _Move(start_m, depth_m, speed_m_s, acceleration_m_s2),
            _Hold(hold_s, depth_m),
            _Move(depth_m, start_m, retraction, acceleration_m_s2),
            _Hold(rest_s, start_m),
        ]
        total = sum(segment.duration_s for segment in segments)
        if total / dt_s > MAX_SAMPLES:
            raise ParameterError(
                f"needle motion would last {total:.6g} s = {total / dt_s:.3g} samples at dt = {dt_s:g} s; "
                f"at most {MAX_SAMPLES:.0e} samples (check the speeds and the acceleration [m/s^2])"
            )
        t = np.arange(0.0, total + 0.5 * dt_s, dt_s)
        z = np.full_like(t, start_m)
        begin = 0.0
        for segment in segments:
            inside = (t >= begin) & (t <= begin + segment.duration_s)
            z[inside] = segment.position(t[inside] - begin)
            begin += segment.duration_s
        return cls(t, z)


@dataclass(frozen=True)
class _Hold:
    duration_s: float
    z_m: float

    def position(self, tau):
        return np.full_like(tau, self.z_m)


@dataclass(frozen=True)
class _Move:
    """Trapezoidal (or triangular) velocity profile from z0 to z1."""

    z0_m: float
    z1_m: float
    speed_m_s: float
    acceleration_m_s2: float

    @property
    def _shape(self):
        distance = abs(self.z1_m - self.z0_m)
        peak = min(self.speed_m_s, math.sqrt(self.acceleration_m_s2 * distance))
        ramp = peak / self.acceleration_m_s2
        cruise = (distance - peak * ramp) / peak if peak > 0 else 0.0
        return distance, peak, ramp, cruise

    @property
    def duration_s(self) -> float:
        _, _, ramp, cruise = self._shape
        return 2.0 * ramp + cruise

    def position(self, tau):
        distance, peak, ramp, cruise = self._shape
        a = self.acceleration_m_s2
        total = 2.0 * ramp + cruise
        travelled = np.where(
            tau < ramp,
            0.5 * a * tau**2,
            np.where(tau < ramp + cruise, 0.5 * peak * ramp + peak * (tau - ramp),
                     distance - 0.5 * a * np.maximum(total - tau, 0.0) ** 2),
        )
        return self.z0_m + math.copysign(1.0, self.z1_m - self.z0_m) * travelled


# -- the step function ------------------------------------------------------------------
# What each sample feeds the recursion: everything that depends on the motion alone,
# computed up front (vectorised over a whole motion in the batch path).
KINEMATICS = ("z_m", "moving_in", "moving_out", "cutting_N", "slip_target_N", "shortened", "presliding",
              "engagement", "rupture_factor", "relaxation")
# Recursion state: scalars, then one ruptured flag per layer.
STATE = ("maxwell_N", "tip_N", "friction_N", "friction_at_stick_N", "tip_at_stick_N", "puncture_transient",
         "retracting")
OUTPUTS = ("force_N", "phase", "contact_N", "tip_N", "friction_N", "ruptured_layer", "contact_layer")


def _shaft_length(z_m, p: NeedleParameters, ops):
    """Inserted length in each layer [m] for a tip at depth ``z_m``."""
    lengths = []
    for index, layer in enumerate(p.layers):
        bottom = p.layers[index + 1].top_m if index + 1 < len(p.layers) else MAX_DEPTH_M
        lengths.append(ops.fmin(ops.fmax(z_m - layer.top_m, 0.0), bottom - layer.top_m))
    return lengths


def _slip_level(z_m, velocity, p: NeedleParameters, mechanisms, ops):
    """Modified-Karnopp slip level Σ (C_j + b_j|v|)·L_j [N] (Okamura et al. 2004)."""
    slip = 0.0 * z_m
    for layer, length in zip(p.layers, _shaft_length(z_m, p, ops)):
        per_length = layer.friction_N_m
        if "velocity_dependent_friction" in mechanisms:
            per_length = per_length + layer.viscous_friction_N_s_m2 * ops.fabs(velocity)
        slip = slip + per_length * length
    return slip


def needle_kinematics(z_m, z_prev_m, dt_s, stick_time_s, p: NeedleParameters, mechanisms, ops,
                      velocity_m_s=None) -> list:
    """The motion-only quantities of :data:`KINEMATICS`, then (decay, gain, slip) per membrane.

    ``stick_time_s`` is the time the needle has been still at this sample (0 while moving).
    ``velocity_m_s`` is the needle speed where it is measured apart from the depth (a knob's
    speed estimate); by default the backward difference (z − z_prev)/dt. Displacements
    (Maxwell loading, Dahl presliding, tip engagement) always use the depth step.
    """
    step = z_m - z_prev_m
    velocity = step / dt_s if velocity_m_s is None else velocity_m_s
    distance = ops.fabs(step)
    cutting = 0.0 * z_m
    for layer in p.layers:
        cutting = ops.where(z_m >= layer.top_m, layer.cutting_force_N, cutting)
    slip = _slip_level(z_m, velocity, p, mechanisms, ops)
    # Shaft leaving the tissue takes its share of the friction with it.
    now, before = sum(_shaft_length(z_m, p, ops)), sum(_shaft_length(z_prev_m, p, ops))
    shortened = ops.where(now < before, now / ops.fmax(before, 1e-12), 1.0)
    if "rate_dependent_rupture" in mechanisms:
        speed_ratio = ops.fmax(velocity, p.stick_speed_m_s) / p.rupture_reference_speed_m_s
        rupture_factor = speed_ratio ** (-p.rupture_speed_exponent)
    else:
        rupture_factor = 1.0 + 0.0 * z_m
    relaxation = 1.0 + 0.0 * z_m
    if "tissue_relaxation" in mechanisms:
        relaxation = (1.0 - p.relaxation_g1 * (1.0 - ops.exp(-stick_time_s / p.relaxation_tau1_s))
                      - p.relaxation_g2 * (1.0 - ops.exp(-stick_time_s / p.relaxation_tau2_s)))
    kinematics = [
        z_m, 1.0 * (velocity > p.stick_speed_m_s), 1.0 * (velocity < -p.stick_speed_m_s), cutting,
        ops.sign(velocity) * slip, shortened, ops.exp(-distance / p.presliding_distance_m),
        ops.exp(-distance / p.tip_engagement_distance_m), rupture_factor, relaxation,
    ]
    # Per membrane: its Maxwell branch, exact for a loading rate held over the sample,
    # F_v ← F_v·decay + gain·δ with decay = e^(−dt/τ), gain = K'·Δz·(τ/dt)(1 − decay); and
    # the slip level of the shaft above it, which is all the friction while it is dimpled.
    for layer in p.layers:
        if layer.has_membrane:
            if "contact_viscoelasticity" in mechanisms:
                decay = ops.exp(-dt_s / layer.maxwell_time_s)
                gain = layer.maxwell_stiffness_N_m2 * step * layer.maxwell_time_s / dt_s * (1.0 - decay)
            else:
                decay, gain = 0.0 * z_m, 0.0 * z_m
            kinematics += [decay, gain, ops.sign(velocity) * _slip_level(layer.top_m + 0.0 * z_m, velocity, p,
                                                                          mechanisms, ops)]
    return kinematics


def needle_step(state, kinematics, p: NeedleParameters, ops):
    """One sample of the needle–tissue interaction: ``(state, outputs)``.

    ``state`` follows :data:`STATE` plus one ruptured flag per layer; ``kinematics`` is
    what :func:`needle_kinematics` gives for this sample; outputs follow :data:`OUTPUTS`
    (``ruptured_layer`` is the 1-based index of the layer whose membrane ruptured at this
    sample, else 0). ``ops`` is a namespace of :mod:`kernel.ops`.
    """
    maxwell, tip, friction, friction_at_stick, tip_at_stick, transient, retracting = state[: len(STATE)]
    ruptured = list(state[len(STATE):])
    (z_m, moving_in, moving_out, cutting, slip_target, shortened, presliding, engagement, rupture_factor,
     relaxation) = kinematics[: len(KINEMATICS)]
    maxwell_terms = iter(kinematics[len(KINEMATICS):])
    layers = p.layers
    moving_in, moving_out = moving_in > 0.5, moving_out > 0.5
    stuck = ops.negate(ops.any_of(moving_in, moving_out))

    # The membrane the tip presses on: the shallowest intact one it has reached.
    blocked, membranes = None, []  # (layer index, is active, Maxwell decay, Maxwell gain, slip above)
    deflection = 0.0
    for index, layer in enumerate(layers):
        if not layer.has_membrane:
            continue
        intact = ruptured[index] < 0.5
        reached = ops.all_of(intact, z_m > layer.top_m)
        is_active = reached if blocked is None else ops.all_of(reached, ops.negate(blocked))
        membranes.append((index, is_active, next(maxwell_terms), next(maxwell_terms), next(maxwell_terms)))
        deflection = ops.where(is_active, z_m - layer.top_m, deflection)
        blocked = intact if blocked is None else ops.any_of(blocked, intact)
    in_contact = ops.any_of(*[membrane[1] for membrane in membranes]) if membranes else False

    def of_active(values, default=0.0):
        result = default
        for index, flag, *_ in membranes:
            result = ops.where(flag, values[index], result)
        return result

    # Contact: polynomial spring plus the deflection-scaled Maxwell branch.
    decay = of_active({index: term for index, _, term, _, _ in membranes})
    gain = of_active({index: term for index, _, _, term, _ in membranes})
    maxwell_new = ops.where(in_contact, maxwell * decay + gain * deflection, 0.0)
    a1 = of_active([layer.stiffness_a1_N_m for layer in layers])
    a2 = of_active([layer.stiffness_a2_N_m2 for layer in layers])
    contact = ops.where(in_contact, ops.fmax(a1 * deflection + a2 * deflection**2 + maxwell_new, 0.0), 0.0)

    rupture_force = of_active([layer.rupture_force_N for layer in layers]) * rupture_factor
    rupture = ops.all_of(in_contact, moving_in, contact >= rupture_force)
    new_ruptured = list(ruptured)
    for index, flag, *_ in membranes:
        new_ruptured[index] = ops.where(ops.all_of(flag, rupture), 1.0, ruptured[index])
    contact = ops.where(rupture, 0.0, contact)
    maxwell_new = ops.where(rupture, 0.0, maxwell_new)
    still_in_contact = ops.all_of(in_contact, ops.negate(rupture))

    # Inside the tissue once the first layer is open (or has no membrane).
    entered = (new_ruptured[0] > 0.5) if layers[0].has_membrane else True
    inside = ops.all_of(z_m > 0.0, entered)

    # Tip: rebuilds towards the cutting force of the layer at the tip while advancing,
    # unloads while retracting; reset by a rupture; frozen while pressing a membrane.
    # A rupture's sample starts the rebuild over its own step (as if the membrane gave way
    # at the step's start): an engagement far shorter than a step is Okamura's cutting force
    # at once, not a sample without any tip force.
    tip_moved = ops.where(moving_in, cutting + (tip - cutting) * engagement, tip * engagement)
    tip_new = ops.where(ops.any_of(stuck, still_in_contact), tip, tip_moved)
    tip_new = ops.where(rupture, cutting * (1.0 - engagement), ops.where(inside, tip_new, 0.0))

    # Shaft friction: Dahl transition towards the slip level; held (and relaxing) when still.
    target = ops.where(inside, slip_target, 0.0)
    target = ops.where(still_in_contact, of_active({index: slip for index, _, _, _, slip in membranes}), target)
    friction, friction_at_stick = friction * shortened, friction_at_stick * shortened
    friction_new = ops.where(stuck, friction_at_stick * relaxation, target + (friction - target) * presliding)
    tip_new = ops.where(ops.all_of(stuck, inside), tip_at_stick * relaxation, tip_new)
    friction_at_stick_new = ops.where(stuck, friction_at_stick, friction_new)
    tip_at_stick_new = ops.where(stuck, tip_at_stick, tip_new)

    transient_new = ops.where(rupture, 1.0, transient)
    settled = ops.any_of(tip_new >= PUNCTURE_SETTLED_FRACTION * cutting, stuck, moving_out, still_in_contact)
    transient_new = ops.where(ops.all_of(settled, ops.negate(rupture)), 0.0, transient_new)
    retracting_new = ops.where(moving_out, 1.0, ops.where(moving_in, 0.0, retracting))

    touching = ops.any_of(inside, still_in_contact)
    phase = ops.where(
        ops.all_of(retracting_new > 0.5, ops.negate(stuck)), RETRACTION,
        ops.where(ops.all_of(stuck, touching), HOLD,
                  ops.where(retracting_new > 0.5, RETRACTION,
                            ops.where(still_in_contact, CONTACT,
                                      ops.where(transient_new > 0.5, PUNCTURE,
                                                ops.where(inside, INSERTION, APPROACH))))))
    layer_numbers = [index + 1.0 for index in range(len(layers))]
    ruptured_layer = ops.where(rupture, of_active(layer_numbers), 0.0)
    contact_layer = ops.where(still_in_contact, of_active(layer_numbers), 0.0)
    new_state = [maxwell_new, tip_new, friction_new, friction_at_stick_new, tip_at_stick_new, transient_new,
                 retracting_new, *new_ruptured]
    outputs = [contact + tip_new + friction_new, phase, contact, tip_new, friction_new, ruptured_layer, contact_layer]
    return new_state, outputs


def stick_times(moving: np.ndarray, dt_s: np.ndarray) -> np.ndarray:
    """Time [s] since the needle last moved, at every sample (0 while moving)."""
    elapsed = np.cumsum(np.where(moving, 0.0, dt_s))
    at_last_motion = np.maximum.accumulate(np.where(moving, elapsed, 0.0))
    return elapsed - at_last_motion


# -- the model ----------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class NeedleEvent:
    """One event of a needle insertion, as the model found it.

    Attributes
    ----------
    kind : str
        ``contact``, ``puncture``, ``hold_start``, ``hold_end``, ``retraction_start`` or ``exit``.
    t_s : float
        When it happened [s].
    z_m : float
        The needle tip's depth then [m].
    force_N : float
        The axial force then [N].
    layer : str
        The tissue layer it belongs to (empty for events of the motion).
    """

    kind: str  # contact | puncture | hold_start | hold_end | retraction_start | exit
    t_s: float
    z_m: float
    force_N: float
    layer: str = ""


@dataclass(frozen=True, eq=False)
class NeedleResult(SeriesResult):
    """Force and phase sampled at ``t_s`` (``to_pandas()``: one column each); events as a tuple."""

    SERIES = ("z_m", "velocity_m_s", "force_N", "measured_force_N", "phase", "contact_N", "tip_N", "friction_N")

    t_s: np.ndarray
    z_m: np.ndarray
    velocity_m_s: np.ndarray
    force_N: np.ndarray
    phase: np.ndarray  # phase name of every sample
    contact_N: np.ndarray
    tip_N: np.ndarray
    friction_N: np.ndarray
    events: tuple[NeedleEvent, ...]
    measured_force_N: np.ndarray  # what the sensor reads (offset and drift with sensor_drift)

    def events_of(self, kind: str) -> list[NeedleEvent]:
        return [event for event in self.events if event.kind == kind]


@dataclass(frozen=True, eq=False)
class NeedleState:
    """State for :meth:`NeedleModel.step`: the last depth, time still, and the recursion state."""

    z_prev_m: float
    stick_time_s: float
    values: tuple[float, ...]


@dataclass(frozen=True, eq=False)
class NeedleModel:
    """Axial needle force for a motion through layered tissue, with switchable mechanisms."""

    parameters: NeedleParameters
    mechanisms: frozenset = DEFAULT_MECHANISMS

    def __post_init__(self) -> None:
        object.__setattr__(self, "mechanisms", CATALOGUE.check(self.mechanisms))

    @cached_property
    def tissue(self) -> NeedleParameters:
        """The layers the needle meets: the parameters' own, plus the extra membrane if switched on."""
        if "extra_membrane" in self.mechanisms:
            return self.parameters.with_extra_membrane()
        return self.parameters

    def sensor_force(self, t_s, force_N):
        """What the force sensor reads: the force, plus offset and drift with ``sensor_drift``."""
        if "sensor_drift" not in self.mechanisms:
            return force_N
        settle = self.parameters.sensor_drift_time_s  # s·τ·(1 − e^(−t/τ)) → s·t for τ ≫ t
        drift = -self.parameters.sensor_drift_N_s * settle * np.expm1(-np.asarray(t_s) / settle)
        return force_N + self.parameters.sensor_offset_N + drift

    @property
    def _sizes(self) -> tuple[int, int]:
        membranes = sum(layer.has_membrane for layer in self.tissue.layers)
        return len(STATE) + len(self.tissue.layers), len(KINEMATICS) + 3 * membranes

    def initial_state(self, z_m: float) -> NeedleState:
        """At rest at depth ``z_m``, nothing ruptured."""
        return NeedleState(float(z_m), 0.0, (0.0,) * self._sizes[0])

    @cached_property
    def _step_function(self) -> ca.Function:
        state_size, inputs_size = self._sizes
        state, inputs = ca.SX.sym("state", state_size), ca.SX.sym("kinematics", inputs_size)
        new_state, outputs = needle_step(ca.vertsplit(state), ca.vertsplit(inputs), self.tissue, CasadiMath)
        return ca.Function("needle_step", [state, inputs], [ca.vertcat(*new_state), ca.vertcat(*outputs)])

    @cached_property
    def _rolled(self) -> RolledStep:
        return RolledStep(self._step_function)

    def step(self, state: NeedleState, z_m: float, dt_s: float) -> tuple[NeedleState, dict[str, float]]:
        """Advance one sample online (e.g. the knob's encoder driving the needle depth)."""
        z = check_range("needle depth z", z_m, "m", -MAX_DEPTH_M, MAX_DEPTH_M)
        dt = check_positive("time step dt", dt_s, "s", 1.0)
        check_range("needle speed", abs(z - state.z_prev_m) / dt, "m/s", 0.0, MAX_SPEED_M_S, low_inclusive=True)
        moving = abs(z - state.z_prev_m) / dt > self.tissue.stick_speed_m_s
        stick_time = 0.0 if moving else state.stick_time_s + dt
        kinematics = needle_kinematics(z, state.z_prev_m, dt, stick_time, self.tissue, self.mechanisms, PythonMath)
        values, outputs = needle_step(list(state.values), kinematics, self.tissue, PythonMath)
        report = dict(zip(OUTPUTS, outputs))
        report["phase"] = PHASES[int(report["phase"])]
        report["velocity_m_s"] = (z - state.z_prev_m) / dt
        return NeedleState(z, stick_time, tuple(float(value) for value in values)), report

    def simulate(self, motion: NeedleMotion, *, engine: str = "casadi", events: bool = True) -> NeedleResult:
        """Force and phase for a whole motion, starting at rest at its first depth.

        ``engine="casadi"`` rolls this model's own CasADi step over chunks of samples;
        ``"compiled"`` rolls one compiled C step shared by every parameter set with the same
        layers (:mod:`tissue_models.needle_compiled`; what a fit uses); ``"python"`` runs the
        same step in a plain loop (the reference the benchmark compares with). With
        ``events=False`` the result has no events (a fit needs the force only; a recording
        whose depth jitters at rest has thousands of hold and retraction starts).
        """
        z = motion.z_m
        dt = np.diff(motion.t_s, prepend=motion.t_s[0] - (motion.t_s[1] - motion.t_s[0]))
        z_prev = np.concatenate([[z[0]], z[:-1]])
        velocity = (z - z_prev) / dt
        stick = stick_times(np.abs(velocity) > self.tissue.stick_speed_m_s, dt)
        kinematics = np.array([np.broadcast_to(column, z.shape) for column in
                               needle_kinematics(z, z_prev, dt, stick, self.tissue, self.mechanisms, NumpyMath)])
        state = np.array(self.initial_state(z[0]).values)
        if engine == "casadi":
            table, _ = self._rolled.run(state, kinematics)
        elif engine == "compiled":
            table = needle_compiled.run(self.tissue, state, kinematics)
        elif engine == "python":
            table = np.empty((len(OUTPUTS), z.size))
            values = state.tolist()
            for index, column in enumerate(kinematics.T.tolist()):
                values, table[:, index] = needle_step(values, column, self.tissue, PythonMath)
        else:
            raise ParameterError(f"engine must be 'casadi', 'compiled' or 'python', got {engine!r}")
        return self._result(motion, velocity, table, events)

    def _result(self, motion: NeedleMotion, velocity: np.ndarray, table: np.ndarray, events: bool) -> NeedleResult:
        force, phase_code, contact, tip, friction, ruptured_layer, contact_layer = table
        codes = np.rint(phase_code).astype(int)
        return NeedleResult(
            t_s=motion.t_s, z_m=motion.z_m, velocity_m_s=velocity, force_N=force,
            phase=np.array(PHASES, dtype=object)[codes], contact_N=contact, tip_N=tip, friction_N=friction,
            events=self._events(motion, codes, np.rint(ruptured_layer).astype(int),
                                np.rint(contact_layer).astype(int), force) if events else (),
            measured_force_N=self.sensor_force(motion.t_s, force),
        )

    def _events(self, motion, codes, ruptured_layer, contact_layer, force) -> tuple[NeedleEvent, ...]:
        names = [layer.name for layer in self.tissue.layers]
        events = []

        def add(kind, index, layer="", at=None):
            events.append(NeedleEvent(kind, float(motion.t_s[index]), float(motion.z_m[index]),
                                      float(force[index if at is None else at]), layer))

        previous = np.concatenate([[APPROACH], codes[:-1]])
        for index in np.flatnonzero(codes != previous):
            if previous[index] == HOLD:
                add("hold_end", index)
            if codes[index] == HOLD:
                add("hold_start", index)
            elif codes[index] == RETRACTION and previous[index] != RETRACTION:
                add("retraction_start", index)
        earlier = np.concatenate([[0], contact_layer[:-1]])
        for index in np.flatnonzero((contact_layer > 0) & (contact_layer != earlier)):
            add("contact", index, names[contact_layer[index] - 1])
        for index in np.flatnonzero(ruptured_layer):
            add("puncture", index, names[ruptured_layer[index] - 1], at=max(index - 1, 0))  # peak before the drop
        inside = motion.z_m > 0
        for index in np.flatnonzero(inside[:-1] & ~inside[1:] & (codes[1:] == RETRACTION)):
            add("exit", index + 1)
        return tuple(sorted(events, key=lambda event: event.t_s))  # stable: hold_end before what follows it
