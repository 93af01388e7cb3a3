"""What a diagnosis needs to know about each kind of model.

A subject turns a recording's inputs into the model's prediction of its measured signal
for a set of switched-on mechanisms and a dict of parameter values. It names the
parameters a fit may move (the nominal model's own, and each library mechanism's) with
their ranges, and labels every sample with its phase and regimes, so a mismatch can be
reported as "falling branch at high rate" or "after the pump stops".

Ranges are physical ranges of the parameter checks, narrowed to what a recording of the
kind can tell apart; ``log`` parameters are fitted on their logarithm. ``scans`` names
the parameters that move events in time, which are scanned over a grid first.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from scipy.integrate import cumulative_trapezoid

from bio2haptic.actuator import damper
from bio2haptic.actuator.parameters import ActuatorParameters, load_actuator_parameters
from bio2haptic.actuator.plant import DEFAULT_MECHANISMS as KNOB_MECHANISMS
from bio2haptic.actuator.plant import ParameterisedPlant, check_duty
from tissue_models.infusion import InfusionModel, InfusionParameters
from tissue_models.needle import NeedleModel, NeedleMotion, NeedleParameters, load_needle_parameters, stick_times
from tissue_models.parameters import load_parameter_set
from tissue_models.schedules import FlowSchedule
from tissue_models.validation import ParameterError

from .recording import Recording


@dataclass(frozen=True)
class Free:
    """A parameter a fit may move: its name, range and whether it is fitted on a log scale."""

    name: str
    low: float
    high: float
    log: bool = True


def _labels(values, names):
    """Index array ``values`` (0, 1, ...) into its names."""
    return np.asarray(names, dtype=object)[np.asarray(values, dtype=int)]


def _tertiles(signal, names=("low", "mid", "high")):
    edges = np.nanpercentile(signal, [33.3, 66.7])
    return _labels(np.digitize(signal, edges), names)


# -- infusion ---------------------------------------------------------------------------
class InfusionSubject:
    kind = "infusion"
    library = ("strain_dependent_permeability", "cavity_compliance", "backflow", "line_compliance",
               "tissue_viscoelasticity", "sensor_drift")
    base = frozenset()  # the formulation with every library mechanism off: linear Darcy, rigid cavity
    free_nominal = (Free("permeability_m2", 1e-20, 1e-15), Free("youngs_modulus_Pa", 100.0, 1e5))
    free_mechanism = {
        "strain_dependent_permeability": (Free("strain_coefficient_M", 0.1, 40.0),),
        "cavity_compliance": (),
        "backflow": (Free("backflow_conductance_m3_Pa_s", 1e-16, 1e-11), Free("backflow_opening_Pa", 10.0, 3e4)),
        "line_compliance": (Free("line_compliance_m3_Pa", 1e-15, 1e-10), Free("line_resistance_Pa_s_m3", 1e8, 1e14)),
        "tissue_viscoelasticity": (Free("viscoelastic_fraction", 0.05, 20.0), Free("viscoelastic_time_s", 2.0, 3000.0)),
        "sensor_drift": (Free("sensor_drift_Pa_s", -5.0, 5.0, log=False),),
    }
    cells = 60  # a coarse grid: about 1 % error in the fast transient, below a recording's noise

    def __init__(self, parameters: InfusionParameters | None = None):
        self.parameters = parameters or load_parameter_set("brain_white_matter", InfusionParameters).values

    def initial(self, name):
        return getattr(self.parameters, name)

    def scans(self, prepared) -> dict:
        return {}

    def prepare(self, recording: Recording) -> dict:
        t = recording.table["t_s"].to_numpy()
        flow = np.clip(recording.table["Q_m3_s"].to_numpy(), 0.0, None)
        return {"t": t - t[0], "schedule": FlowSchedule.from_series(t - t[0], flow)}

    def predict(self, values: dict, mechanisms, prepared: dict) -> np.ndarray:
        parameters = dataclasses.replace(self.parameters, **values)
        model = InfusionModel(parameters, mechanisms=frozenset(mechanisms), n_cells=self.cells)
        return model.solve(prepared["schedule"], prepared["t"], rtol=1e-5, atol_Pa=1e-2).measured_pressure_Pa

    def labels(self, recording: Recording, predicted: np.ndarray) -> tuple[np.ndarray, dict]:
        flow = recording.table["Q_m3_s"].to_numpy()
        started = np.maximum.accumulate(flow > 0)
        phase = np.where(flow > 0, "infusing", np.where(started, "after the pump stops", "before infusion"))
        slope = np.gradient(predicted, recording.table["t_s"].to_numpy())
        scale = np.nanmax(np.abs(slope)) or 1.0
        trend = np.where(slope > 0.02 * scale, "rising pressure",
                         np.where(slope < -0.02 * scale, "falling pressure", "steady pressure"))
        return phase.astype(object), {"trend": trend.astype(object),
                                      "level": _tertiles(predicted, ("low pressure", "mid pressure", "high pressure"))}


# -- needle -----------------------------------------------------------------------------
SCALES = {  # nominal needle parameters: one factor on each force family of every layer
    "stiffness_scale": ("stiffness_a1_N_m", "stiffness_a2_N_m2", "maxwell_stiffness_N_m2"),
    "rupture_scale": ("rupture_force_N",),
    "cutting_scale": ("cutting_force_N",),
    "friction_scale": ("friction_N_m",),
    "viscous_friction_scale": ("viscous_friction_N_s_m2",),
}


MEMBRANE_START_DIMPLING_M = 1e-3
MIN_TRAVEL_M = 1e-3  # a needle recording must move at least this far to show any tissue physics
HOLD_TIME_STEP = 0.02  # while the needle is still, one simulated sample per 2 % of the time it has been still


def simulation_samples(t_s: np.ndarray, z_m: np.ndarray, stick_speed_m_s: float) -> np.ndarray:
    """Indices of the samples a needle simulation needs: every one while moving, few while still.

    While the needle is still, the model's state follows closed forms of the time since it
    stopped (Prony relaxation, Maxwell decay e^(−dt/τ)), so a long step is exact there and
    the force in between is interpolated; samples around every start and stop are kept.
    """
    dt = np.diff(t_s, prepend=t_s[0] - (t_s[1] - t_s[0]))
    moving = np.abs(np.diff(z_m, prepend=z_m[0])) / dt > stick_speed_m_s
    still_s = stick_times(moving, dt)
    stage = np.floor(np.log1p(still_s / dt.min()) / np.log1p(HOLD_TIME_STEP))
    keep = moving | np.r_[moving[1:], True] | np.r_[True, stage[1:] != stage[:-1]]
    return np.flatnonzero(keep)


class NeedleSubject:
    kind = "needle"
    library = ("tissue_relaxation", "velocity_dependent_friction", "extra_membrane", "sensor_drift")
    base = frozenset({"contact_viscoelasticity", "rate_dependent_rupture"})
    free_nominal = (Free("stiffness_scale", 0.2, 5.0), Free("rupture_scale", 0.2, 5.0),
                    Free("cutting_scale", 0.2, 5.0), Free("friction_scale", 0.2, 5.0))
    free_mechanism = {
        "tissue_relaxation": (Free("relaxation_g1", 0.02, 0.6, log=False), Free("relaxation_tau1_s", 0.05, 5.0),
                              Free("relaxation_g2", 0.02, 0.38, log=False), Free("relaxation_tau2_s", 5.0, 300.0)),
        "velocity_dependent_friction": (Free("viscous_friction_scale", 0.05, 50.0),),
        "extra_membrane": (Free("extra_membrane_depth_m", 1e-4, 0.3, log=False),
                           Free("extra_membrane_rupture_force_N", 0.002, 0.5),
                           Free("extra_membrane_stiffness_a2_N_m2", 100.0, 1e5)),
        "sensor_drift": (Free("sensor_drift_N_s", -0.01, 0.01, log=False),),
    }

    def __init__(self, parameters: NeedleParameters | None = None):
        self.parameters = parameters or load_needle_parameters("needle_brain").values

    def initial(self, name):
        if name == "extra_membrane_stiffness_a2_N_m2":  # start: rupture after 1 mm of dimpling, a local event
            return self.parameters.extra_membrane_rupture_force_N / MEMBRANE_START_DIMPLING_M**2
        return 1.0 if name in SCALES else getattr(self.parameters, name)

    def scans(self, prepared) -> dict:
        """Rupture force and contact stiffness move the punctures; the extra membrane's depth places one.

        They shift events in time, so they are scanned before any derivative is taken: the
        factors and the membrane's force and stiffness then refined, the depth kept on its
        0.25 mm grid.
        """
        z = prepared["motion"].z_m
        depths = np.arange(max(z.min(), 0.0) + 0.5e-3, z.max() - 0.25e-3, 0.25e-3)
        factors = np.geomspace(0.5, 2.0, 13)
        pairs = [(stiffness, rupture) for stiffness in factors for rupture in factors]  # they trade off
        membranes = [(force, force / dimpling**2) for force in np.geomspace(0.005, 0.1, 6)
                     for dimpling in (0.3e-3, 0.6e-3, 1e-3, 2e-3)]  # rupture force and the dimpling it takes
        return {("stiffness_scale", "rupture_scale"): (pairs, True), "extra_membrane_depth_m": (depths, False),
                ("extra_membrane_rupture_force_N", "extra_membrane_stiffness_a2_N_m2"): (membranes, True)}

    def prepare(self, recording: Recording) -> dict:
        t = recording.table["t_s"].to_numpy() - recording.table["t_s"].iloc[0]
        z = recording.table["z_m"].to_numpy()
        if np.ptp(z) < MIN_TRAVEL_M:
            raise ParameterError(f"z_m [m] spans only {1e3 * np.ptp(z):.3g} mm: a needle diagnosis needs a motion "
                                 f"of at least {1e3 * MIN_TRAVEL_M:g} mm")
        kept = simulation_samples(t, z, self.parameters.stick_speed_m_s)
        return {"motion": NeedleMotion(t, z), "t": t, "simulated": NeedleMotion(t[kept], z[kept])}

    def tissue(self, values: dict) -> NeedleParameters:
        scales = {name: values[name] for name in SCALES if name in values}
        plain = {name: value for name, value in values.items() if name not in SCALES}
        layers = tuple(dataclasses.replace(layer, **{field: getattr(layer, field) * factor
                                                     for name, factor in scales.items() for field in SCALES[name]})
                       for layer in self.parameters.layers)
        return dataclasses.replace(self.parameters, layers=layers, **plain)

    def predict(self, values: dict, mechanisms, prepared: dict) -> np.ndarray:
        model = NeedleModel(self.tissue(values), mechanisms=frozenset(mechanisms))
        simulated = prepared["simulated"]
        return np.interp(prepared["t"], simulated.t_s, model.simulate(simulated).measured_force_N)

    def labels(self, recording: Recording, predicted: np.ndarray) -> tuple[np.ndarray, dict]:
        model = NeedleModel(self.parameters, mechanisms=self.base)
        motion = self.prepare(recording)["motion"]
        result = model.simulate(motion)
        speed = np.abs(result.velocity_m_s)
        moving = speed > self.parameters.stick_speed_m_s
        threshold = np.median(speed[moving]) if moving.any() else 0.0
        pace = np.where(~moving, "at rest", np.where(speed > 1.5 * threshold, "fast", "slow"))
        depth = _tertiles(motion.z_m, ("shallow", "mid-depth", "deep"))
        return result.phase.astype(object), {"speed": pace.astype(object), "depth": depth}


# -- rotary actuator ----------------------------------------------------------------------
ANGLE_HARMONICS = 12  # of the rotor angle, for the black-box test (cogging has one per pole pair)


class ActuatorSubject:
    kind = "actuator"
    library = ("hysteresis", "rate_dependent_hysteresis", "field_lag", "thermal_drift", "sensor_delay",
               "speed_dependent_viscous", "magnetic_saturation")
    base = frozenset(KNOB_MECHANISMS - set(library))  # coil R-L, fluid lag, sensor bandwidth
    free_nominal = (Free("yield_stress_at_reference_Pa", 300.0, 3e4), Free("seal_torque_Nmm", 0.5, 50.0),
                    Free("yield_stress_exponent", 1.0, 3.0, log=False))
    free_mechanism = {
        "hysteresis": (Free("hysteresis_share", 0.02, 0.9, log=False), Free("hysteresis_threshold_A", 0.005, 0.3)),
        "rate_dependent_hysteresis": (Free("hysteresis_share", 0.02, 0.9, log=False),
                                      Free("hysteresis_threshold_A", 0.005, 0.3),
                                      Free("hysteresis_rate_time_s", 1e-3, 1.0)),
        "field_lag": (Free("eddy_time_s", 2e-4, 0.3),),
        "thermal_drift": (Free("coil_heat_capacity_J_K", 3.0, 3000.0), Free("coil_to_housing_K_W", 0.1, 20.0)),
        "sensor_delay": (Free("sensor_delay_s", 0.0, 0.05, log=False),),
        "speed_dependent_viscous": (Free("fluid_viscosity_40C_Pa_s", 0.005, 5.0),),
        "magnetic_saturation": (Free("saturation_ampere_turns", 100.0, 2000.0),),
    }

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

    def labels(self, recording: Recording, predicted: np.ndarray) -> tuple[np.ndarray, dict]:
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
class DamperSubject:
    kind = "damper"
    library = damper.MECHANISMS
    base = frozenset()
    free_nominal = (Free("viscous_N_s_m", 1.0, 1e5), Free("yield_force_N", 0.0, 1e4, log=False),
                    Free("yield_force_per_command_N", 1.0, 1e5), Free("smoothing_speed_m_s", 1e-4, 0.1))
    free_mechanism = {
        "hysteresis": (Free("preyield_displacement_m", 1e-6, 1e-2),),
        "field_lag": (Free("field_time_s", 1e-4, 1.0),),
        "magnetic_saturation": (Free("saturation_force_N", 10.0, 1e5),),
        "speed_dependent_viscous": (Free("flow_index", 0.1, 1.8, log=False),),
        "sensor_delay": (Free("sensor_delay_s", 0.0, 0.05, log=False),),
    }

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
        p = dataclasses.replace(self.parameters, **values)
        return damper.damper_force(p, mechanisms, prepared["t"], prepared["command"], prepared["x"], prepared["v"])

    def labels(self, recording: Recording, predicted: np.ndarray) -> tuple[np.ndarray, dict]:
        prepared = self.prepare(recording)
        v = prepared["v"]
        phase = np.where(v >= 0, "extension", "compression")
        speed = np.abs(v)
        preyield = speed < 2.0 * self.parameters.smoothing_speed_m_s
        regimes = {"speed": np.where(preyield, "pre-yield (near reversal)",
                                     _tertiles(speed, ("low speed", "mid speed", "high speed"))),
                   "command": _tertiles(prepared["command"], ("low command", "mid command", "high command"))}
        return phase.astype(object), {key: value.astype(object) for key, value in regimes.items()}


SUBJECTS = {"infusion": InfusionSubject, "needle": NeedleSubject, "actuator": ActuatorSubject,
            "damper": DamperSubject}


def subject_for(kind: str, parameters=None):
    if kind not in SUBJECTS:
        raise ParameterError(f"kind must be one of {list(SUBJECTS)}, got {kind!r}")
    return SUBJECTS[kind](parameters)
