"""What a diagnosis needs to know about each kind of model.

A subject turns a recording's inputs into the model's prediction of its measured signal
for a set of switched-on mechanisms and a dict of parameter values. It names the
parameters a fit may move (the nominal model's own, and each library mechanism's) with
their ranges, and labels every sample with its phase and regimes, so a mismatch can be
reported as "falling branch at high rate" or "after the pump stops".

Ranges are physical ranges of the parameter checks, narrowed to what a recording of the
kind can tell apart; ``log`` parameters are fitted on their logarithm. The mechanisms a
diagnosis may propose, the base formulation and the ranges of the parameters each mechanism
adds are read from the model's declared catalogue (:mod:`kernel.mechanisms`); a subject adds
the nominal model's free parameters, scans and labels. ``scans`` names the parameters that
move events in time, which are scanned over a grid first.

The module is long (about 600 lines) because it holds the four kinds' subjects side by side
with their shared base: each is short, and a new kind's subject is written by reading the others.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy.integrate import cumulative_trapezoid
from scipy.interpolate import PchipInterpolator

from bio2haptic.actuator import damper
from bio2haptic.actuator.parameters import ActuatorParameters, load_actuator_parameters
from bio2haptic.actuator.plant import ParameterisedPlant, check_duty
from bio2haptic.kinds import KINDS, kind_named
from tissue_models.analytic import linear_plateau_Pa, nonlinear_plateau_Pa
from tissue_models.infusion import InfusionModel, InfusionParameters, backflow_m3_s
from tissue_models.needle import CATALOGUE as NEEDLE_CATALOGUE
from tissue_models.needle import NeedleModel, NeedleMotion, NeedleParameters, load_needle_parameters
from tissue_models.parameter_sets import load_parameter_set
from tissue_models.schedules import FlowSchedule
from kernel.simulation import SimulationResult
from kernel.validation import ParameterError, check_increasing

from .fit import EXPLORE_UNITS
from .needle_events import MEMBRANE, deflection_at, event_options, event_samples, late_grids, simulation_samples
from .recording import Recording


@dataclass(frozen=True)
class Free:
    """A parameter a fit may move: its name, range and whether it is fitted on a log scale.

    ``vanish``: the bottom of the range means 0 (the term switched off), so a base
    formulation nests the forms without it. ``gated``: a refit that leaves the parameter
    at an end of its range (other than a vanishing low end) means the nominal model does
    not suit the recording. ``in_candidates``: refitted with a library mechanism too
    (False: held at the nominal refit's value, for shape and event parameters).
    """

    name: str
    low: float
    high: float
    log: bool = True
    vanish: bool = False
    gated: bool = True
    in_candidates: bool = True
    source: str = ""


class Subject:
    """What every subject reads off its kind's declared mechanisms (:mod:`bio2haptic.kinds`)."""

    kind = ""
    # Whether a candidate may win on decisive evidence alone (engine._judged). Measured on every
    # null of both benchmarks for the needle, the knob and the damper; not for the infusion, where
    # an independent null's line compliance won it (docs/diagnosis.md, "Decisive evidence").
    decisive_wins = True

    @property
    def catalogue(self):
        return KINDS[self.kind].catalogue()

    @property
    def library(self) -> tuple[str, ...]:
        """The mechanisms a diagnosis tries, in order."""
        return self.catalogue.library

    @property
    def base(self) -> frozenset:
        """The formulation a diagnosis starts from: every library mechanism off."""
        return self.catalogue.base

    def simulate(self, inputs: pd.DataFrame, values: dict | None = None, mechanisms=None) -> SimulationResult:
        """The prediction of the kind's measured column for a table of inputs (a :class:`kernel.simulation.Simulator`).

        ``inputs`` has the recording's columns (the measured one may be left out);
        ``mechanisms`` defaults to the nominal model's, ``values`` to the parameter set's.
        """
        kind = KINDS[self.kind]
        missing = [name for name in kind.required if name not in (kind.measured, *inputs.columns)]
        missing += [" or ".join(group) for group in kind.alternatives if not set(group) & set(inputs.columns)]
        if missing:
            raise ParameterError(f"{self.kind} inputs need column(s) {missing}; have {list(inputs.columns)}")
        check_increasing("inputs' time t_s", inputs["t_s"].to_numpy(), "s")
        table = inputs.reset_index(drop=True).assign(**{kind.measured: 0.0})  # what a recording would measure
        recording = Recording(self.kind, table, None, np.ones(len(table), dtype=bool))
        mechanisms = self.catalogue.check(self.catalogue.nominal if mechanisms is None else mechanisms)
        prediction = self.predict(dict(values or {}), mechanisms, self.prepare(recording))
        return SimulationResult({"t_s": recording.table["t_s"].to_numpy(), kind.measured: prediction})

    def late_scans(self, prepared, values: dict) -> dict:
        """Grids tried from the refined fit ``values``, the rest held: ``{names: (options, refine)}`` (none here)."""
        return {}

    def parameters_with(self, values: dict):
        """The subject's parameter set with fitted ``values`` (checked like any parameter set)."""
        return dataclasses.replace(self.parameters, **values)

    @property
    def free_mechanism(self) -> dict:
        """The parameters each library mechanism adds, with their fit ranges."""
        return {m.name: tuple(Free(p.name, p.low, p.high, p.log, source=p.source) for p in m.parameters)
                for m in self.catalogue if m.diagnosable}


def _labels(values, names):
    """Index array ``values`` (0, 1, ...) into its names."""
    return np.asarray(names, dtype=object)[np.asarray(values, dtype=int)]


def _tertiles(signal, names=("low", "mid", "high")):
    edges = np.nanpercentile(signal, [33.3, 66.7])
    return _labels(np.digitize(signal, edges), names)


# -- infusion ---------------------------------------------------------------------------
# A leak's grid (InfusionSubject.grid_points): the share of the pumped flow it takes at the plateau,
# from one at the edge of what a recording shows to most of the flow, and its opening as a fraction
# of the plateau (an opening above the plateau does nothing there).
LEAK_SHARES = (0.05, 0.1, 0.2, 0.35, 0.6)
LEAK_OPENINGS = (0.1, 0.3, 0.5, 0.7, 0.9)


class InfusionSubject(Subject):
    """The infusion model as a diagnosis subject: cannula-tip pressure p(t) [Pa] from the pump's flow.

    The base formulation is linear Darcy flow into a rigid cavity; permeability [m²] and
    Young's modulus [Pa] are refitted, the library mechanisms come from the infusion model's
    catalogue.

    Parameters
    ----------
    parameters : InfusionParameters, optional
        The tissue values the fit starts from (default: ``brain_white_matter``).
    """

    kind = "infusion"  # base formulation: linear Darcy, rigid cavity
    decisive_wins = False  # independent null 9003: line compliance 178 nats, ahead of every other physics
    # The geometry is fitted too: the cavity radius sets the wall's compliance and the flow
    # resistance, ν the wall's compliance against the tissue's storage (G against H).
    free_nominal = (Free("permeability_m2", 1e-20, 1e-15), Free("youngs_modulus_Pa", 100.0, 1e5),
                    Free("cavity_radius_m", 5e-5, 2e-3,
                         source="cannula and catheter tips of 0.1-1 mm radius (32 G to 1 mm catheters, Morrison "
                                "et al. 1999; convection-enhanced delivery cannulas); ×2 margin each way"),
                    Free("poisson_ratio", 0.2, 0.49, log=False,
                         source="drained brain 0.35-0.45 (Basser 1992; Smith & García 2009), near-incompressible gel "
                                "phantoms up to 0.49; 0.2 a margin below"))
    cells = 60  # a coarse grid: about 1 % error in the fast transient, below a recording's noise
    joint_explore = True  # a candidate's new parameters scanned on a joint grid (fit.Problem._fit)
    candidate_evaluations = 120  # the grid's three starts share them (engine.CANDIDATE_EVALUATIONS: 60)
    polish_winners = True  # winners fitted further before they are compared (contenders.py; measured here only)

    def __init__(self, parameters: InfusionParameters | None = None):
        self.parameters = parameters or load_parameter_set("brain_white_matter", InfusionParameters).values

    def initial(self, name):
        return getattr(self.parameters, name)

    def scans(self, prepared) -> dict:
        return {}

    def prepare(self, recording: Recording) -> dict:
        t = recording.table["t_s"].to_numpy()
        flow = np.clip(recording.table["Q_m3_s"].to_numpy(), 0.0, None)
        pumping = float(np.mean(flow[flow > 0.0])) if np.any(flow > 0.0) else 0.0
        try:
            schedule = FlowSchedule.from_series(t - t[0], flow)
        except ParameterError as error:  # say which file and column the value came from
            raise ParameterError(f"{recording.path or 'recording'}: column Q_m3_s: {error}") from None
        return {"t": t - t[0], "schedule": schedule, "pumping_m3_s": pumping, "solved": output_samples(t - t[0], flow)}

    def grid_points(self, values: dict, items, mechanisms, prepared: dict):
        """A leak's joint grid placed on the recording: its share of the flow and its opening at the plateau.

        At one constant flow a leak and the permeability set the same plateau (Q = tissue flow
        + leak, the tissue's flow ∝ κ0), so a refit without the leak has raised κ0 to carry all
        of it. Each point takes a share of the flow (LEAK_SHARES) at an opening below the
        refit's plateau (LEAK_OPENINGS; one above it does nothing on the recording), with κ0
        lowered by that share: the grid compares leaks along the valley of equal plateaus.
        Returns (trials, levels: the shares' places) or None for any other mechanism's grid.
        """
        names = [item.name for item in items]
        flow = prepared.get("pumping_m3_s", 0.0)
        if names != ["backflow_conductance_m3_Pa_s", "backflow_opening_Pa"] or flow <= 0.0 \
                or "permeability_m2" not in values:
            return None
        p = self.parameters_with(values)
        plateau = linear_plateau_Pa(flow, p.fluid_viscosity_Pa_s, p.permeability_m2, p.cavity_radius_m,
                                    p.outer_radius_m)
        if "strain_dependent_permeability" in mechanisms:
            plateau = nonlinear_plateau_Pa(flow, p.fluid_viscosity_Pa_s, p.permeability_m2, p.aggregate_modulus_Pa,
                                           p.strain_coefficient_M, p.cavity_radius_m, p.outer_radius_m)
        (conductance, opening), trials, levels = items, [], []
        for level, share in zip(EXPLORE_UNITS, LEAK_SHARES):  # the shares' places, small to large
            for fraction in LEAK_OPENINGS:
                open_Pa = float(np.clip(fraction * plateau, opening.low, opening.high))
                per_conductance = backflow_m3_s(dataclasses.replace(p, backflow_opening_Pa=open_Pa,
                                                                    backflow_conductance_m3_Pa_s=1e-12), plateau, np)
                G = share * flow * 1e-12 / per_conductance
                trials.append({conductance.name: float(np.clip(G, conductance.low, conductance.high)),
                               opening.name: open_Pa, "permeability_m2": p.permeability_m2 * (1.0 - share)})
                levels.append(level)
        return trials, levels

    def predict(self, values: dict, mechanisms, prepared: dict) -> np.ndarray:
        parameters = self.parameters_with(values)
        model = InfusionModel(parameters, mechanisms=frozenset(mechanisms), n_cells=self.cells)
        t, solved = prepared["t"], prepared["solved"]
        pressure = model.solve(prepared["schedule"], t[solved], rtol=1e-5, atol_Pa=1e-2).measured_pressure_Pa
        if solved.size == t.size:
            return pressure
        return PchipInterpolator(t[solved], pressure)(t)

    def labels(self, recording: Recording, predicted: np.ndarray, values: dict | None = None):
        flow = recording.table["Q_m3_s"].to_numpy()
        started = np.maximum.accumulate(flow > 0)
        phase = np.where(flow > 0, "infusing", np.where(started, "after the pump stops", "before infusion"))
        slope = np.gradient(predicted, recording.table["t_s"].to_numpy())
        scale = np.nanmax(np.abs(slope)) or 1.0
        trend = np.where(slope > 0.02 * scale, "rising pressure",
                         np.where(slope < -0.02 * scale, "falling pressure", "steady pressure"))
        return phase.astype(object), {"trend": trend.astype(object),
                                      "level": _tertiles(predicted, ("low pressure", "mid pressure", "high pressure"))}


OUTPUT_STEP_S = 0.5  # an infusion recording sampled faster is solved at this spacing and interpolated ...
SETTLE_S = 5.0  # ... except within this long after its start and after each change of the flow


def output_samples(t_s: np.ndarray, flow_m3_s: np.ndarray) -> np.ndarray:
    """Indices of the samples an infusion prediction is solved at; the rest are interpolated (PCHIP).

    The pressure is smooth between changes of the flow, so a recording sampled faster than
    :data:`OUTPUT_STEP_S` is solved at that spacing, and at every sample for :data:`SETTLE_S`
    after its start and after each change. On the 10-minute 10-Hz recording of
    ``benchmarks/diagnose_speed.py`` that is within 0.33 Pa of the solve at every sample for
    the base, creep, a leak and line compliance (``tests/test_diagnose_simulation.py``).
    """
    spacing_s = float(np.median(np.diff(t_s))) if t_s.size > 1 else OUTPUT_STEP_S
    step = max(1, int(np.floor(OUTPUT_STEP_S / spacing_s + 1e-9)))
    keep = np.zeros(t_s.size, dtype=bool)
    keep[::step] = True
    keep[-1] = True
    # every sample from the start and from each change to SETTLE_S after it: the stretches
    # marked by a running count of their starts and ends (a recorded flow may change at every sample)
    changes = np.flatnonzero(np.diff(flow_m3_s) != 0.0)
    starts = np.r_[0, changes]
    ends = np.searchsorted(t_s, np.r_[t_s[0], t_s[changes + 1]] + SETTLE_S, side="right")
    inside = np.zeros(t_s.size + 1, dtype=int)
    np.add.at(inside, starts, 1)
    np.add.at(inside, ends, -1)
    keep |= np.cumsum(inside)[:-1] > 0
    return np.flatnonzero(keep)


# -- needle -----------------------------------------------------------------------------
MEMBRANE_START_DIMPLING_M = 1e-3
MEMBRANE_SCAN_N = (0.005, 0.1)  # the extra membrane's rupture forces scanned on a brain-sized recording


def membrane_forces_N(force_N: np.ndarray) -> np.ndarray:
    """Rupture forces an extra membrane's scan tries: 0.005-0.1 N, up to half the recorded span when it is larger.

    A membrane deep in liver or a phantom ruptures at a force of the order of the capsule's
    (0.3-1.6 N, de Jong & Dankelman 2017); the grid keeps its step (a factor of 1.8) over the wider span.
    """
    low, high = MEMBRANE_SCAN_N
    top = max(high, 0.5 * float(np.nanmax(force_N) - np.nanmin(force_N)))
    step = (high / low) ** (1.0 / 5.0)
    return np.geomspace(low, top, int(round(np.log(top / low) / np.log(step))) + 1)


# A drift's grid: settling times from a warm-up of seconds to a linear drift, and the drift it reaches by the
# end of the recording as a share of the recorded force span, either sign (the rate follows from both)
DRIFT_TIMES_S = (*np.geomspace(2.0, 200.0, 9), 1e3, 1e5)  # the local fit hardly moves τ: a fine grid
DRIFT_SHARES = (0.01, 0.03, 0.1, 0.3)


def drift_options(t_s: np.ndarray, measured: np.ndarray) -> list:
    """(rate, settling time) pairs of a sensor drift s·τ·(1 − e^(−t/τ)) sized to the recording.

    One at a time, the rate's coarse scan over its whole range (±0.05 N/s) would try drifts
    of a newton or more on a brain recording of 0.1 N and keep none; a warm-up of seconds
    would then have no start in its basin. Rates beyond the range are clipped to it, and
    options that then coincide are tried once.
    """
    duration = float(t_s[-1] - t_s[0])
    span = float(np.nanmax(measured) - np.nanmin(measured))
    rate = NEEDLE_CATALOGUE["sensor_drift"].parameters[0]
    options = ((float(np.clip(sign * share * span / (settle * -np.expm1(-duration / settle)), rate.low, rate.high)),
                float(settle)) for settle in DRIFT_TIMES_S for share in DRIFT_SHARES for sign in (-1.0, 1.0))
    return list(dict.fromkeys(options))  # in order, each once


MIN_TRAVEL_M = 1e-3  # a needle recording must move at least this far to show any tissue physics

# Bounds of the needle's nominal refit: physical ranges spanning the tissues a needle recording
# may come from (brain, liver, phantoms, porcine tissue), not one parameter set's neighbourhood.
# Sources per bound; "to verify" marks magnitudes quoted in reviews whose tables still have to be
# read (docs/diagnosis.md, "Needle refit bounds").
NEEDLE_NOMINAL = (
    Free("contact_onset_m", -0.05, 0.25, log=False, in_candidates=False,
         source="where the tissue surface is in the recording's depth coordinate (depth often counted from the "
                "start position, de Jong & Dankelman 2017 data)"),
    Free("puncture_depth_m", 1e-4, 0.05, in_candidates=False,
         source="dimpling before puncture: ~1-5 mm brain (Casanova et al. 2014, to verify), 5-15 mm liver capsule "
                "(Okamura et al. 2004; Simone & Okamura 2002), up to ~30 mm in skin/prostate (van Gerwen et al. "
                "2012 review, to verify); ×3 margin each way"),
    Free("rupture_force_N", 1e-3, 30.0, in_candidates=False,
         source="0.03-0.22 N arachnoid (Marcus et al. 2014); ~0.5-1.6 N liver (Okamura et al. 2004; de Jong & "
                "Dankelman 2017); several N porcine skin and muscle (Maurin et al. 2004; van Gerwen et al. 2012 "
                "review, to verify); ×10 margin each way"),
    Free("contact_linear_share", 0.0, 1.0, log=False, gated=False, in_candidates=False,
         source="a1·δ_r/F_r of f = a1·δ + a2·δ² (Okamura et al. 2004): 0 purely quadratic, 1 purely linear"),
    Free("maxwell_stiffness_N_m2", 10.0, 1e9, vanish=True,
         source="K' of the deflection-scaled Maxwell branch (Mahvash & Dupont 2010); the low end is off "
                "(contact without a viscous branch), the high end lets it carry most of a 30 N contact force, "
                "and with the shortest maxwell_time_s a Kelvin-Voigt damping c = K'·τ up to 1e5 N s/m^2"),
    Free("maxwell_time_s", 1e-4, 30.0, gated=False, in_candidates=False,
         source="fast relaxation times of soft tissue, 0.1-1 s brain (Miller & Chinzei 1997) to ~10 s liver "
                "(Liu et al. 2007, ovine liver indentation, to verify); the low end, far below a sample, is the "
                "Kelvin-Voigt limit c·δ·δ̇ with c = K'·τ of a contact with a viscous term and no memory"),
    Free("rupture_speed_exponent", 0.0, 0.6, log=False, gated=False, in_candidates=False,
         source="F_r ∝ v^(−n) (Mahvash & Dupont 2010); 0 is a rupture at a fixed force (Okamura et al. 2004)"),
    Free("cutting_force_N", 1e-4, 10.0, vanish=True,
         source="0.015-0.02 N brain (needle_brain estimate); ~0.1-0.9 N liver (Okamura et al. 2004, to verify); "
                "the low end is off"),
    Free("friction_N_m", 1e-3, 1e3, vanish=True,
         source="0.15 N/m agarose brain phantom (needle_brain) to ~7 N/m brain-like; 5-40 N/m liver (Okamura "
                "et al. 2004; Simone & Okamura 2002, to verify); up to ~100 N/m porcine tissue (van Gerwen et al. "
                "2012 review, to verify); the low end is off"),
    Free("presliding_distance_m", 1e-8, 5e-3, gated=False, in_candidates=False,
         source="travel over which the shaft friction reverses: ~0 (below a sample's travel) is the Karnopp "
                "form's abrupt sign change (Karnopp 1985; Okamura et al. 2004), 0.1-1 mm a Dahl presliding "
                "transition (Dahl 1968; Kim & Lee 2016, modified Dahl model of needle friction)"),
    Free("tip_engagement_distance_m", 1e-8, 5e-3, gated=False, in_candidates=False,
         source="travel over which the tip force rebuilds after a rupture and unloads on retraction: ~0 is the "
                "Okamura form's immediate cutting force (Okamura et al. 2004), up to a few needle diameters"),
    Free("force_lead_s", -0.05, 0.05, log=False, gated=False, in_candidates=False,
         source="how far the force channel leads the depth channel: a nuisance of the recording, not of the "
                "tissue (force and position sampled by two devices, a filtered or differentiated channel); an "
                "input-output delay estimated with the model (Ljung 1999, System Identification, 2nd ed.)"),
)
DEEP_LAYERS = Free("deep_layers_factor", 0.1, 10.0, gated=False, in_candidates=False,
                   source="the deeper layers' cutting and friction against the first body layer's, as a factor on the "
                          "parameter set's ratios (1: the set's layering, e.g. white/grey matter 1.4, Budday et al. "
                          "2015; the data decide, a homogeneous tissue is 1/ratio)")
MEMBRANE_FIELDS = ("rupture_force_N", "puncture_depth_m", "contact_linear_share", "maxwell_stiffness_N_m2",
                   "maxwell_time_s")
LAYER_FAMILIES = ("cutting_force_N", "friction_N_m", "viscous_friction_N_s_m2")  # one value, the layers' ratios kept


class NeedleSubject(Subject):
    """The needle model as a diagnosis sees it.

    The nominal refit moves every parameter of the base formulation (contact onset,
    puncture depth and force, the contact's shape and viscous branch, the rupture's speed
    exponent, cutting force, friction per length) over physical ranges spanning decades
    (:data:`NEEDLE_NOMINAL`). The parameter set supplies the layers' structure and ratios
    (e.g. white matter's friction against grey matter's), the start values, and the
    parameters of the library's mechanisms.
    """

    kind = "needle"
    free_nominal = NEEDLE_NOMINAL
    # A sensor gain error scales every force of the model, and the rupture criterion compares two
    # model forces: it is the same as scaling the force parameters, so it is part of them.
    gain_range = (1.0, 1.0)
    nominal_evaluations = 160
    starts = 2  # local refinements from the best points of the event scan
    events_from_all = True  # a puncture in a held-out block still places the events (see Problem.fit)
    one_time_events = ("extra_membrane",)  # judged on every sample when it lies in a held-out block (engine)
    # a candidate's fit may move such a puncture by a sample: it must also beat its values without it (engine)
    ablated_reference = True
    # the recorded force span [N] a tissue within the refit's ranges may give: a rupture force's range
    force_span = next((item.low, item.high) for item in NEEDLE_NOMINAL if item.name == "rupture_force_N")
    far_start = False  # candidates start from the refit only (the parameter set is a start, not a prior)
    # One compiled step per layer structure serves every evaluation (tissue_models.needle_compiled);
    # "casadi" builds a step per evaluation, as before (benchmarks/diagnose_speed.py compares them).
    engine = "compiled"

    def __init__(self, parameters: NeedleParameters | None = None):
        self.parameters = parameters or load_needle_parameters("needle_brain").values
        layers = self.parameters.layers
        self._membrane = next((i for i, layer in enumerate(layers) if layer.has_membrane), 0)
        first = layers[self._membrane]
        if first.has_membrane:
            depth = deflection_at(first.rupture_force_N, first.stiffness_a1_N_m, first.stiffness_a2_N_m2)
            share = first.stiffness_a1_N_m * depth / first.rupture_force_N
        else:  # a set without a membrane: the first layer gets one, starting as a soft 2 mm dimple
            depth, share = 2e-3, 0.5
        self._initial = {"contact_onset_m": 0.0, "puncture_depth_m": float(depth),
                         "rupture_force_N": first.rupture_force_N if first.has_membrane else 0.05,
                         "contact_linear_share": float(np.clip(share, 0.0, 1.0)),
                         "maxwell_stiffness_N_m2": first.maxwell_stiffness_N_m2, "maxwell_time_s": first.maxwell_time_s}
        for family in LAYER_FAMILIES:
            self._initial[family] = next((getattr(l, family) for l in layers if getattr(l, family) > 0), 0.0)
        self._initial["deep_layers_factor"] = 1.0
        self._initial["force_lead_s"] = 0.0  # channels aligned until the recording says otherwise
        # the first layer past the membrane that cuts: the body whose cutting and friction are fitted
        self._body = next((i for i, layer in enumerate(layers) if layer.cutting_force_N > 0), len(layers) - 1)
        if any(not layer.has_membrane for layer in layers[self._body + 1:]):
            self.free_nominal = (*NEEDLE_NOMINAL, DEEP_LAYERS)
            deeper = next(layer for layer in layers[self._body + 1:] if not layer.has_membrane)
            ratio = deeper.friction_N_m / layers[self._body].friction_N_m if layers[self._body].friction_N_m else 1.0
            # the factor that gives the deeper layers the body's friction (the set's ratio undone)
            self._homogeneous = float(np.clip(1.0 / ratio if ratio > 0 else 1.0, DEEP_LAYERS.low, DEEP_LAYERS.high))

    def initial(self, name):
        if name == "extra_membrane_stiffness_a2_N_m2":  # start: rupture after 1 mm of dimpling, a local event
            return self.parameters.extra_membrane_rupture_force_N / MEMBRANE_START_DIMPLING_M**2
        if name in self._initial:
            return self._initial[name]
        return getattr(self.parameters, name)

    def scans(self, prepared) -> dict:
        """The events first: contact onset, puncture depth and force (with the levels after it).

        Read off the recording (:func:`event_options`: force drops and steps up) and tried
        jointly; the extra membrane's depth on a 0.25 mm grid with three strengths, then its
        force and stiffness (:func:`membrane_forces_N`, sized to the recording). All are refined
        by the local fit afterwards, except the membrane's depth.
        """
        z = prepared["motion"].z_m
        depths = np.arange(0.5e-3, np.ptp(z) - 0.25e-3, 0.25e-3)
        forces = membrane_forces_N(prepared["force"])
        membranes = [(force, force / dimpling**2) for force in forces
                     for dimpling in (0.3e-3, 0.6e-3, 1e-3, 2e-3)]  # rupture force and the dimpling it takes
        # the depth with a weak, a middling and a strong membrane: a depth scanned with one
        # strength alone lands where that strength fits, not where the recording's membrane is
        strengths = [(force, force / MEMBRANE_START_DIMPLING_M**2) for force in forces[[0, len(forces) // 2, -1]]]
        placed = [(depth, *strength) for depth in depths for strength in strengths]
        reading = (prepared["t"], z, prepared["force"], self.parameters.stick_speed_m_s, self.initial("maxwell_time_s"))
        names = ("contact_onset_m", "puncture_depth_m", "rupture_force_N", "contact_linear_share", "cutting_force_N",
                 "friction_N_m", "maxwell_stiffness_N_m2", "rupture_speed_exponent", "maxwell_time_s")
        events = [*event_options(*reading), tuple(self.initial(name) for name in names)]  # and the set's own
        # Another lab's tissue: the contact law fitted to the recording, each option also in a homogeneous
        # tissue, judged on the first inward stroke; refined apart from the set's start (Problem._fit)
        fitted = event_options(*reading, contact_law=True)
        if DEEP_LAYERS in self.free_nominal:
            events = [(*option, 1.0) for option in events]
            fitted = [(*option, deep) for option in fitted for deep in (1.0, self._homogeneous)]
            names = (*names, DEEP_LAYERS.name)
        return {names: (events, True, [(fitted, event_samples(z))]),
                ("sensor_drift_N_s", "sensor_drift_time_s"): (drift_options(prepared["t"], prepared["force"]), True),
                MEMBRANE: (placed, False),
                ("extra_membrane_rupture_force_N", "extra_membrane_stiffness_a2_N_m2"): (membranes, True)}

    def late_scans(self, prepared, values: dict) -> dict:
        """Grids tried from the refined fit: the contact's onset and shape, the transitions, the force lead
        (:func:`~bio2haptic.diagnose.needle_events.late_grids`)."""
        return late_grids(prepared["t"], values)

    def prepare(self, recording: Recording) -> dict:
        t = recording.table["t_s"].to_numpy() - recording.table["t_s"].iloc[0]
        z = recording.table["z_m"].to_numpy()
        if np.ptp(z) < MIN_TRAVEL_M:
            raise ParameterError(f"z_m [m] spans only {1e3 * np.ptp(z):.3g} mm: a needle diagnosis needs a motion "
                                 f"of at least {1e3 * MIN_TRAVEL_M:g} mm")
        kept = simulation_samples(t, z, self.parameters.stick_speed_m_s)
        return {"motion": NeedleMotion(t, z), "t": t, "simulated": NeedleMotion(t[kept], z[kept]),
                "force": recording.table["F_N"].to_numpy()}

    def parameters_with(self, values: dict) -> NeedleParameters:
        """The parameter set with the fitted values: the first membrane's own, the layers' in proportion."""
        p = self.parameters
        layers = list(p.layers)
        membrane = {name: values.get(name, self._initial[name]) for name in MEMBRANE_FIELDS}
        force, depth, share = membrane["rupture_force_N"], membrane["puncture_depth_m"], membrane["contact_linear_share"]
        ratio = force / self._initial["rupture_force_N"]
        deep = values.get("deep_layers_factor", 1.0)
        for index, layer in enumerate(layers):
            changes = {}
            for family in LAYER_FAMILIES:
                if family in values or (deep != 1.0 and index > self._body):
                    reference = self._initial[family]
                    target = values.get(family, reference)
                    changes[family] = (getattr(layer, family) * target / reference if reference > 0 else target)
                    if index > self._body:
                        changes[family] *= deep
            if index == self._membrane:
                changes.update(rupture_force_N=force, stiffness_a1_N_m=share * force / depth,
                               stiffness_a2_N_m2=(1.0 - share) * force / depth**2,
                               maxwell_stiffness_N_m2=membrane["maxwell_stiffness_N_m2"],
                               maxwell_time_s=membrane["maxwell_time_s"])
            elif layer.has_membrane:  # deeper membranes keep their ratio to the first one
                changes.update({name: getattr(layer, name) * ratio for name in
                                ("rupture_force_N", "stiffness_a1_N_m", "stiffness_a2_N_m2", "maxwell_stiffness_N_m2")})
            layers[index] = dataclasses.replace(layer, **changes)
        handled = {"contact_onset_m", "deep_layers_factor", "force_lead_s", *MEMBRANE_FIELDS, *LAYER_FAMILIES}
        plain = {name: value for name, value in values.items() if name not in handled}
        return dataclasses.replace(p, layers=tuple(layers), **plain)

    def predict(self, values: dict, mechanisms, prepared: dict) -> np.ndarray:
        model = NeedleModel(self.parameters_with(values), mechanisms=frozenset(mechanisms))
        simulated = prepared["simulated"]
        onset = values.get("contact_onset_m", 0.0)
        if onset:
            simulated = NeedleMotion(simulated.t_s, simulated.z_m - onset)
        force = model.simulate(simulated, engine=self.engine, events=False).measured_force_N
        return np.interp(prepared["t"] + values.get("force_lead_s", 0.0), simulated.t_s, force)

    def motion_phases(self, recording: Recording) -> np.ndarray:
        """Per sample: 'advancing', 'retracting' or 'still', from the recorded depth alone."""
        t, z = recording.table["t_s"].to_numpy(), recording.table["z_m"].to_numpy()
        v = np.gradient(z, t)
        stick = self.parameters.stick_speed_m_s
        return np.where(v > stick, "advancing", np.where(v < -stick, "retracting", "still")).astype(object)

    def labels(self, recording: Recording, predicted: np.ndarray, values: dict | None = None):
        values = values or {}
        model = NeedleModel(self.parameters_with(values), mechanisms=self.base)
        motion = self.prepare(recording)["motion"]
        onset = values.get("contact_onset_m", 0.0)
        result = model.simulate(NeedleMotion(motion.t_s, motion.z_m - onset) if onset else motion, engine=self.engine,
                                events=False)
        speed = np.abs(result.velocity_m_s)
        moving = speed > self.parameters.stick_speed_m_s
        threshold = np.median(speed[moving]) if moving.any() else 0.0
        pace = np.where(~moving, "at rest", np.where(speed > 1.5 * threshold, "fast", "slow"))
        depth = _tertiles(motion.z_m, ("shallow", "mid-depth", "deep"))
        return result.phase.astype(object), {"speed": pace.astype(object), "depth": depth}


# -- rotary actuator ----------------------------------------------------------------------
ANGLE_HARMONICS = 12  # of the rotor angle, for the black-box test (cogging has one per pole pair)


class ActuatorSubject(Subject):
    """The knob's actuator model as a diagnosis subject: torque T(t) [N mm] from duty or current.

    The base formulation is the coil's R-L circuit, the fluid's lag and the sensor's bandwidth;
    yield stress [Pa], seal torque [N mm] and the yield-stress exponent are refitted. Recordings
    longer than ``max_samples`` are averaged in blocks first.

    Parameters
    ----------
    parameters : ActuatorParameters, optional
        The values the fit starts from (default: ``mrf_knob``).
    """

    kind = "actuator"  # base formulation: coil R-L, fluid lag, sensor bandwidth
    free_nominal = (Free("yield_stress_at_reference_Pa", 300.0, 3e4), Free("seal_torque_Nmm", 0.5, 50.0),
                    Free("yield_stress_exponent", 1.0, 3.0, log=False))
    max_samples = 60_000  # a longer recording is averaged in blocks first (10 min at 10 ms)

    def __init__(self, parameters: ActuatorParameters | None = None):
        self.parameters = parameters or load_actuator_parameters().values
        self._plants = {}  # compiled simulations by (mechanisms, period)
        fitted = [item.name for items in (self.free_nominal, *self.free_mechanism.values()) for item in items]
        self._fitted_names = tuple(dict.fromkeys(name for name in fitted if name != "sensor_delay_s"))

    def initial(self, name):
        return getattr(self.parameters, name)

    def scans(self, prepared) -> dict:
        """The sensor delay is scanned first (a delay has many local optima), then refined."""
        return {"sensor_delay_s": (np.array([0.0, 1e-3, 2e-3, 4e-3, 7e-3, 1e-2, 1.5e-2, 2.5e-2, 4e-2]), True)}

    def prepare(self, recording: Recording) -> dict:
        table = recording.table
        t = table["t_s"].to_numpy()
        dt = float(np.median(np.diff(t)))
        if "alpha" in table:
            duty = check_duty(table["alpha"].to_numpy())
        else:  # a current-commanded recording: the steady duty that drives that current through the cold coil
            p = self.parameters
            duty = np.clip(table["i_A"].to_numpy() * p.coil_resistance_20C_ohm / p.supply_voltage_V, 0.0, 1.0)
        omega = table["omega_rad_s"].to_numpy() if "omega_rad_s" in table else np.ones_like(t)
        grid = t[0] + dt * np.arange(int(round((t[-1] - t[0]) / dt)) + 1)
        inputs = [np.interp(grid, t, duty), np.interp(grid, t, omega)]
        if recording.block_samples > 1:
            # A model step applies its input over the period ending at its sample; a block
            # mean is centred on its sample, so a step's input is the mean of two blocks.
            inputs = [np.r_[value[0], 0.5 * (value[1:] + value[:-1])] for value in inputs]
        return {"t": t, "grid": grid, "dt": dt, "alpha": inputs[0], "omega": inputs[1]}

    def predict(self, values: dict, mechanisms, prepared: dict) -> np.ndarray:
        """The torque reading at the recording's times; a sensor delay is a shift of the reading by τ_d.

        The shift equals the model's delay line for whole control periods and also resolves
        fractions of the simulation's period (recordings are often sampled faster than it).
        """
        delay_s = values.get("sensor_delay_s", self.parameters.sensor_delay_s) if "sensor_delay" in mechanisms else 0.0
        key = (frozenset(mechanisms) - {"sensor_delay"}, prepared["dt"])
        if key not in self._plants:
            self._plants[key] = ParameterisedPlant(self.parameters, self._fitted_names, prepared["dt"], key[0])
        values = {name: value for name, value in values.items() if name != "sensor_delay_s"}
        reading = self._plants[key].sensor_Nmm(values, prepared["alpha"], prepared["omega"])
        return np.interp(prepared["t"] - delay_s, prepared["grid"], reading)

    def regressors(self, recording: Recording) -> list:
        """Harmonics 1-12 of the rotor angle θ = ∫ω dt, for the black-box test of the verdict.

        A disturbance locked to the angle (cogging of the poles, runout of the disks) is
        neither a spectral line nor a function of the inputs when the speed varies.
        """
        table = recording.table
        if "omega_rad_s" not in table:
            return []
        angle = cumulative_trapezoid(table["omega_rad_s"].to_numpy(), table["t_s"].to_numpy(), initial=0.0)
        return [wave(k * angle) for k in range(1, ANGLE_HARMONICS + 1) for wave in (np.sin, np.cos)]

    def labels(self, recording: Recording, predicted: np.ndarray, values: dict | None = None):
        table = recording.table
        t = table["t_s"].to_numpy()
        drive = table["alpha"].to_numpy() if "alpha" in table else table["i_A"].to_numpy()
        rate = np.gradient(drive, t)
        still = np.abs(rate) < 1e-3 * (np.nanmax(np.abs(rate)) or 1.0)
        phase = np.where(still, "hold", np.where(rate > 0, "rising branch", "falling branch"))
        regimes = {"rate": np.where(still, "", _tertiles(np.abs(rate), ("low rate", "mid rate", "high rate"))),
                   "level": _tertiles(predicted, ("low torque", "mid torque", "high torque")),
                   "time": _tertiles(t - t[0], ("early", "middle", "late"))}
        if "temp_C" in table:
            regimes["temperature"] = _tertiles(table["temp_C"].to_numpy(), ("cool", "warm", "hot"))
        return phase.astype(object), {key: value.astype(object) for key, value in regimes.items()}


# -- linear MR damper -------------------------------------------------------------------
class DamperSubject(Subject):
    """The MR-damper model as a diagnosis subject: force F(t) [N] from the motion and the command.

    The base formulation is a Bingham body; viscous coefficient [N s/m], yield force [N],
    yield force per command [N per V or A] and smoothing speed [m/s] are refitted.

    Parameters
    ----------
    parameters : DamperParameters, optional
        The values the fit starts from (default: the built-in set).
    """

    kind = "damper"
    free_nominal = (Free("viscous_N_s_m", 1.0, 1e5), Free("yield_force_N", 0.0, 1e4, log=False),
                    Free("yield_force_per_command_N", 1.0, 1e5), Free("smoothing_speed_m_s", 1e-4, 0.1))

    def __init__(self, parameters: damper.DamperParameters | None = None):
        self.parameters = parameters or damper.load_damper_parameters().values

    def initial(self, name):
        return getattr(self.parameters, name)

    def scans(self, prepared) -> dict:
        return {}

    def prepare(self, recording: Recording) -> dict:
        table = recording.table
        x, v = damper.kinematics(table)
        command = table["u_V"].to_numpy() if "u_V" in table else table["i_A"].to_numpy()
        return {"t": table["t_s"].to_numpy(), "command": command, "x": x, "v": v}

    def predict(self, values: dict, mechanisms, prepared: dict) -> np.ndarray:
        p = self.parameters_with(values)
        return damper.damper_force(p, mechanisms, prepared["t"], prepared["command"], prepared["x"], prepared["v"])

    def labels(self, recording: Recording, predicted: np.ndarray, values: dict | None = None):
        prepared = self.prepare(recording)
        v = prepared["v"]
        phase = np.where(v >= 0, "extension", "compression")
        speed = np.abs(v)
        preyield = speed < 2.0 * self.parameters.smoothing_speed_m_s
        regimes = {"speed": np.where(preyield, "pre-yield (near reversal)",
                                     _tertiles(speed, ("low speed", "mid speed", "high speed"))),
                   "command": _tertiles(prepared["command"], ("low command", "mid command", "high command"))}
        return phase.astype(object), {key: value.astype(object) for key, value in regimes.items()}


SUBJECTS = {name: globals()[kind.subject] for name, kind in KINDS.items()}


def subject_for(kind: str, parameters=None):
    """The diagnosis subject of a kind (see :mod:`bio2haptic.kinds`), on ``parameters`` or its default set."""
    return SUBJECTS[kind_named(kind).name](parameters)
