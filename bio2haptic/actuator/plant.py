"""The PWM-driven MRF actuator as one step function per 1 ms control period.

Chain (equations and sources in ``docs/actuator-model.md``):

    duty α → H-bridge (15 V, freewheeling off-time) → coil  L di/dt = V(t) − R(T)·i, L(i) with flux_inductance
           → eddy-current lag  τ_e di_m/dt = i − i_m                     (field_lag)
           → Prandtl–Ishlinskii hysteresis  y = (1−s)·i_m + s·mean_k play_rk(i_m)  (hysteresis)
           → gap field  B = B_s·tanh(N·y/Θ_s), Θ_s in ampere-turns       (magnetic_saturation)
           → yield stress  τ_y = τ_ref·(|B|/B_ref)^n   (Ginder et al. 1996)
           → Bingham multi-disk torque  T_y = N(2π/3)(r_o³−r_i³)·τ_y·tanh(ω/ω_ε), lag τ_f  (fluid_lag)
           + seal torque + viscous torque N·π·μ(T)·ω·(r_o⁴−r_i⁴)/(2h)     (speed_dependent_viscous)
           → torque sensor: first-order bandwidth, noise, quantisation    (sensor_dynamics)
             with the bridge's noise before that filter                  (transducer_noise)
             and a pure delay of whole control periods                   (sensor_delay, an option)
    Joule heat i²R into a two-node thermal model; R(T) and μ(T) follow     (thermal_drift)

Below 5 kHz carrier the switching is simulated inside the period (sub-steps with the
exact on-time of each); from 5 kHz on the averaged drive is used, with the analytic ripple
amplitude shrinking the play thresholds (a dither of amplitude ΔI/2 lowers a play's
threshold by ΔI/2).

The module is long (about 470 lines) because the chain above is one step function: each
mechanism's equations sit next to the parameters and the state they use.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from functools import cached_property
from types import SimpleNamespace

import casadi as ca
import numpy as np

from kernel.ops import CasadiMath, PythonMath, RolledStep
from kernel.simulation import SeriesResult
from kernel.mechanisms import Catalogue, Mechanism, MechanismParameter
from kernel.validation import ParameterError, check_finite, check_range

from .parameters import ActuatorParameters, load_actuator_mechanisms, load_actuator_parameters

# The knob model is the nominal ones; the others are options (a case, a diagnosis or a calibrated
# parameter set's [mechanisms] table switches them on). shaft_ripple .. duty_quantisation are the test
# rig's: torque ripple locked to the shaft angle, the drive motor's speed ripple, the H-bridge's dead time
# and the duty's resolution; flux_inductance the coil's current-dependent inductance
# (docs/actuator-model.md, "Closed-loop calibration"). The diagnosis library comes first,
# in the order a diagnosis tries it.
_HYSTERESIS = (MechanismParameter("hysteresis_share", "-", 0.02, 0.9, log=False),
               MechanismParameter("hysteresis_threshold_A", "A", 0.005, 0.3))
CATALOGUE = Catalogue("actuator", [
    Mechanism("hysteresis", "Prandtl–Ishlinskii play operators between coil current and field", _HYSTERESIS,
              nominal=True, source="Prandtl–Ishlinskii (Brokate & Sprekels 1996)"),
    Mechanism("rate_dependent_hysteresis", "every play threshold widens with |di_m/dt|; implies the play operators",
              (*_HYSTERESIS, MechanismParameter("hysteresis_rate_time_s", "s", 1e-3, 1.0)),
              source="Al Janaideh, Rakheja & Su 2009"),
    Mechanism("field_lag", "eddy currents: the magnetising current lags the coil current, τ_e di_m/dt = i − i_m",
              (MechanismParameter("eddy_time_s", "s", 2e-4, 0.3),), nominal=True, source="τ = μ0μrσℓ²/π²"),
    Mechanism("thermal_drift", "coil resistance and fluid viscosity follow a two-node thermal model",
              (MechanismParameter("coil_heat_capacity_J_K", "J/K", 3.0, 3000.0),
               MechanismParameter("coil_to_housing_K_W", "K/W", 0.1, 20.0)), nominal=True,
              source="IEC 60028 (copper); Kubík et al. 2022"),
    Mechanism("sensor_delay", "the torque reading arrives sensor_delay_s late",
              (MechanismParameter("sensor_delay_s", "s", 0.0, 0.05, log=False),),
              source="NI 9229/9239 operating instructions (delta-sigma filter delay)"),
    Mechanism("speed_dependent_viscous", "the fluid's viscous torque N·π·μ(T)·ω·(r_o⁴ − r_i⁴)/(2h)",
              (MechanismParameter("fluid_viscosity_40C_Pa_s", "Pa s", 0.005, 5.0),), nominal=True,
              source="Kubík et al. 2022 (MRHCCS4)"),
    Mechanism("magnetic_saturation", "the gap field saturates, B = B_s·tanh(N·y/Θ_s)",
              (MechanismParameter("saturation_ampere_turns", "A-turns", 100.0, 2000.0),), nominal=True,
              source="seed paper (turns)"),
    Mechanism("fluid_lag", "the yield torque follows the field through a first-order lag τ_f", nominal=True,
              diagnosable=False, source="Kubík et al. 2022"),
    Mechanism("sensor_dynamics", "the torque sensor's first-order bandwidth", nominal=True, diagnosable=False,
              source="DYN-200 class (assumed)"),
    Mechanism("shaft_ripple", "disk run-out modulates the yield torque once per revolution; an eccentric seal adds "
              "an angle-locked ripple", diagnosable=False, source="rig; identified"),
    Mechanism("drive_speed_ripple", "the drive motor's speed loop: once-per-revolution speed ripple",
              diagnosable=False, source="rig; 5 % assumed"),
    Mechanism("driver_dead_time", "every PWM period loses the H-bridge's dead time", diagnosable=False,
              source="Cytron MDD10A class"),
    Mechanism("duty_quantisation", "the PWM counter's duty resolution, α ← q·round(α/q)", diagnosable=False,
              source="seed paper: 40 MHz FPGA clock, 10 kHz carrier"),
    Mechanism("transducer_noise", "the strain-gauge bridge's noise enters before the torque transmitter's output "
              "filter: the reading's noise is low-pass, with its power where a feedback loop has its sensitivity peak",
              (MechanismParameter("transducer_noise_Nmm", "N mm", 0.05, 20.0),), diagnosable=False,
              source="DYN-200 instructions (digital output filter after the bridge amplifier); level identified"),
    Mechanism("flux_inductance", "the coil's inductance is its flux linkage through the gaps, "
              "L(i) = L_0 + N²·A·(B_s/Θ_s)·sech²(N·i/Θ_s): slow at low current, fast in saturation",
              diagnosable=False,
              source="Faraday's law on the model's own gap field B_s·tanh(N·i/Θ_s), area π(r_o² − r_i²)"),
    Mechanism("driveline_mode", "the torque sensor reads the twist of a compliant driveline: a lightly damped "
              "torsional mode between the brake's rotor and the sensor, which only a loop with high gain near its "
              "frequency excites", (MechanismParameter("driveline_mode_Hz", "Hz", 5.0, 200.0),
                                    MechanismParameter("driveline_damping_ratio", "-", 0.01, 0.7)),
              diagnosable=False,
              source="two-inertia force-control model (Eppinger & Seering 1987); frequency and damping identified"),
])
MECHANISMS = CATALOGUE.names
DEFAULT_MECHANISMS = CATALOGUE.nominal
PLAYS = 8  # play operators of the Prandtl–Ishlinskii model, thresholds r_max·k/8
SWITCHING_BELOW_HZ = 5000.0  # carriers below this are simulated switch by switch
SUBSTEPS_PER_CARRIER_PERIOD = 32
MODE_SUBSTEPS = 4  # semi-implicit Euler steps of the driveline mode per sub-step (stable for ω_n·h < 2)
MODE_STATE = ("driveline_twist_Nmm", "driveline_rate_Nmm_s")  # after STATE, with driveline_mode
MIN_PWM_HZ, MAX_PWM_HZ = 1.0, 100e3

STATE = ("current_A", "magnetizing_A", *[f"play{k}_A" for k in range(1, PLAYS + 1)], "fluid_torque_Nmm",
         "coil_C", "housing_C", "sensor_Nmm", "pwm_phase", "shaft_angle_rad")
INPUTS = ("alpha", "omega_rad_s", "noise")
OUTPUTS = ("T_Nmm", "T_true_Nmm", "current_A", "field_T", "coil_C", "housing_C")  # T_Nmm: the sensor


@dataclass(frozen=True)
class DriveConfig:
    """How the drive is simulated: carrier, control period and sub-steps per period."""

    pwm_frequency_Hz: float
    dt_s: float

    @property
    def switching(self) -> bool:
        return self.pwm_frequency_Hz < SWITCHING_BELOW_HZ

    @property
    def substeps(self) -> int:
        if not self.switching:
            return 1
        return max(1, math.ceil(self.dt_s * self.pwm_frequency_Hz * SUBSTEPS_PER_CARRIER_PERIOD))


def coil_inductance_H(current_A, p: ActuatorParameters, mechanisms: frozenset, ops):
    """The coil's incremental inductance [H].

    Without ``flux_inductance``, the constant ``coil_inductance_H``. With it, the flux linkage
    λ = L_0·i + N·A·B(i) with the gap field of ``magnetic_saturation``, B = B_s·tanh(N·i/Θ_s)
    (the plant's field is driven by the lagged, hysteretic current; the coil's flux by i itself),
    through the disk face A = π(r_o² − r_i²): dλ/di = L_0 + N²·A·(B_s/Θ_s)·sech²(N·i/Θ_s)
    (``coil_inductance_H`` is then L_0, the flux that does not cross the gaps).
    """
    if "flux_inductance" not in mechanisms:
        return p.coil_inductance_H
    # without magnetic_saturation the field is linear in N·i and so is the flux linkage
    knee = ops.tanh(p.coil_turns * ops.fabs(current_A) / p.saturation_ampere_turns) \
        if "magnetic_saturation" in mechanisms else 0.0
    return p.coil_inductance_H + p.coil_turns ** 2 * p.gap_area_m2 * p.gap_field_saturation_T \
        / p.saturation_ampere_turns * (1.0 - knee * knee)


def ripple_amplitude_A(alpha, resistance_ohm, p: ActuatorParameters, pwm_frequency_Hz: float, ops,
                       inductance_H=None):
    """Peak-to-peak PWM current ripple of an R–L load with freewheeling off-time [A].

    ΔI = (V/R)(1 − e^(−αT/τ))(1 − e^(−(1−α)T/τ))/(1 − e^(−T/τ)), T = 1/f, τ = L/R
    (steady periodic solution of the two linear segments).
    """
    inductance = p.coil_inductance_H if inductance_H is None else inductance_H
    period_over_tau = resistance_ohm / (inductance * pwm_frequency_Hz)
    on = 1.0 - ops.exp(-alpha * period_over_tau)
    off = 1.0 - ops.exp(-(1.0 - alpha) * period_over_tau)
    return p.supply_voltage_V / resistance_ohm * on * off / (1.0 - ops.exp(-period_over_tau))


def transducer_noise_input_Nmm(noise, p: ActuatorParameters, drive: DriveConfig, mechanisms: frozenset, ops):
    """The bridge's noise ahead of the transmitter's filter [N·mm], held over the control period.

    Scaled so that its RMS after the first-order filter is ``transducer_noise_Nmm``: a held
    white input w through x ← a·x + (1 − a)·w has var x = (1 − a)/(1 + a)·var w, a = e^(−2π·f_c·dt)
    over the period. The same standard normal sample drives the white readout noise
    (``sensor_noise_Nmm``) after the filter; the sum is one coloured noise process.
    """
    if "transducer_noise" not in mechanisms:
        return 0.0
    if "sensor_dynamics" not in mechanisms:  # no filter: the bridge's noise reaches the reading white
        return p.transducer_noise_Nmm * noise
    a = ops.exp(-drive.dt_s * 2.0 * math.pi * p.sensor_bandwidth_Hz)
    return p.transducer_noise_Nmm * ((1.0 + a) / (1.0 - a)) ** 0.5 * noise


def _on_fraction(phase, alpha, step_phase, ops):
    """Share of the sub-step [phase, phase + step) (in carrier periods) with the switch on.

    The switch is on for the first ``alpha`` of every period; one wrap at most.
    """
    first = ops.fmax(0.0, ops.fmin(alpha, phase + step_phase) - phase)
    wrapped = ops.fmax(0.0, ops.fmin(alpha, phase + step_phase - 1.0))
    return (first + wrapped) / step_phase


def plant_step(state, inputs, p: ActuatorParameters, drive: DriveConfig, mechanisms: frozenset, ops):
    """One control period of the actuator: ``(state, outputs)`` after applying duty ``alpha``.

    ``state`` follows :data:`STATE`, then (with ``sensor_delay``) the delay line of readings;
    ``inputs`` :data:`INPUTS` (``noise`` is a standard normal sample for the sensor), outputs
    :data:`OUTPUTS`.
    """
    alpha, omega, noise = inputs
    alpha = ops.fmin(ops.fmax(alpha, 0.0), 1.0)  # what the H-bridge can do
    if "duty_quantisation" in mechanisms:  # the PWM generator's counter: duty in steps of duty_resolution
        alpha = ops.fmin(p.duty_resolution * ops.floor(alpha / p.duty_resolution + 0.5), 1.0)
    if "driver_dead_time" in mechanisms:  # every switching period loses the dead time; 100 % duty never switches
        alpha = ops.where(alpha >= 1.0, 1.0, ops.fmax(alpha - p.driver_dead_time_s * drive.pwm_frequency_Hz, 0.0))
    current, magnetizing = state[0], state[1]
    plays = list(state[2: 2 + PLAYS])
    fluid, coil_C, housing_C, sensor, phase, angle = state[2 + PLAYS: len(STATE)]
    mode = list(state[len(STATE): len(STATE) + mode_size(mechanisms)])  # driveline_mode: twist torque, its rate
    thermal = "thermal_drift" in mechanisms
    hysteretic = bool({"hysteresis", "rate_dependent_hysteresis"} & mechanisms)  # the rate form implies the plays
    h = drive.dt_s / drive.substeps
    step_phase = h * drive.pwm_frequency_Hz
    shear = ops.tanh(omega / p.speed_smoothing_rad_s)  # smooth sgn(ω), Bingham–Papanastasiou
    nominal_omega = omega
    sensor_decay = ops.exp(-h * 2.0 * math.pi * p.sensor_bandwidth_Hz)
    bridge_noise = transducer_noise_input_Nmm(noise, p, drive, mechanisms, ops)
    torque = 0.0
    field = 0.0
    for _ in range(drive.substeps):
        if "drive_speed_ripple" in mechanisms:  # the drive motor's speed loop: once-per-revolution speed ripple
            omega = nominal_omega * (1.0 + p.drive_speed_ripple_share * ops.sin(angle))
        resistance = p.coil_resistance_20C_ohm * (
            1.0 + p.copper_temperature_coefficient_1_K * ((coil_C if thermal else p.ambient_temperature_C) - 20.0))
        inductance = coil_inductance_H(current, p, mechanisms, ops)  # at the period's start: semi-implicit
        if drive.switching:
            voltage = p.supply_voltage_V * _on_fraction(phase, alpha, step_phase, ops)
            advanced = phase + step_phase
            phase = advanced - ops.floor(advanced)
            dither = 0.0
        else:
            voltage = p.supply_voltage_V * alpha
            dither = 0.5 * ripple_amplitude_A(alpha, resistance, p, drive.pwm_frequency_Hz, ops, inductance)
        previous = magnetizing
        decay = ops.exp(-h * resistance / inductance)
        current = current * decay + voltage / resistance * (1.0 - decay)
        if "field_lag" in mechanisms:
            lag = ops.exp(-h / p.eddy_time_s)
            magnetizing = magnetizing * lag + current * (1.0 - lag)
        else:
            magnetizing = current
        if hysteretic:
            # rate_dependent_hysteresis widens every play as r·(1 + τ·|dm/dt|/r_max)
            widening = 1.0 + p.hysteresis_rate_time_s * ops.fabs(magnetizing - previous) / h / p.hysteresis_threshold_A \
                if "rate_dependent_hysteresis" in mechanisms else 1.0
            for k in range(PLAYS):
                threshold = ops.fmax(p.hysteresis_threshold_A * (k + 1) / PLAYS * widening - dither, 0.0)
                plays[k] = ops.fmin(ops.fmax(plays[k], magnetizing - threshold), magnetizing + threshold)
            excitation = (1.0 - p.hysteresis_share) * magnetizing + p.hysteresis_share * sum(plays) / PLAYS
        else:
            excitation = magnetizing
        ampere_turns = p.coil_turns * excitation  # magnetomotive force N·i of the field path
        if "magnetic_saturation" in mechanisms:
            field = p.gap_field_saturation_T * ops.tanh(ampere_turns / p.saturation_ampere_turns)
        else:
            field = p.gap_field_saturation_T * ampere_turns / p.saturation_ampere_turns
        yield_stress = p.yield_stress_at_reference_Pa * (ops.fabs(field) / p.reference_field_T) ** p.yield_stress_exponent
        yield_torque = p.yield_torque_per_Pa_Nmm * yield_stress * shear
        if "shaft_ripple" in mechanisms:  # disk run-out modulates the gap field once per revolution
            yield_torque = yield_torque * (1.0 + p.runout_torque_share * ops.cos(angle))
        if "fluid_lag" in mechanisms:
            fluid_decay = ops.exp(-h / p.fluid_response_time_s)
            fluid = fluid * fluid_decay + yield_torque * (1.0 - fluid_decay)
        else:
            fluid = yield_torque
        fluid_C = housing_C if thermal else p.ambient_temperature_C
        viscosity = p.fluid_viscosity_40C_Pa_s * ops.exp(p.viscosity_temperature_coefficient_1_K * (fluid_C - 40.0))
        viscous = p.viscous_torque_per_Pa_s_rad_s_Nmm * viscosity * omega if "speed_dependent_viscous" in mechanisms \
            else 0.0
        torque = fluid + p.seal_torque_Nmm * shear + viscous
        if "shaft_ripple" in mechanisms:  # eccentric seal and shaft: an angle-locked ripple independent of the field
            torque = torque + p.seal_ripple_Nmm * ops.sin(angle)
        advanced_angle = angle + h * omega
        angle = advanced_angle - 2.0 * math.pi * ops.floor(advanced_angle / (2.0 * math.pi))
        if thermal:  # explicit Euler: the thermal time constants are minutes, h is at most 1 ms
            joule = current * current * resistance
            to_housing = (coil_C - housing_C) / p.coil_to_housing_K_W
            to_ambient = (housing_C - p.ambient_temperature_C) / p.housing_to_ambient_K_W
            coil_C = coil_C + h * (joule - to_housing) / p.coil_heat_capacity_J_K
            housing_C = housing_C + h * (to_housing - to_ambient) / p.housing_heat_capacity_J_K
        sensed = torque
        if mode:  # the sensor's torsion shaft carries the brake torque through the driveline's mode
            mode = driveline_step(mode, torque, h, p, ops)
            sensed = mode[0]
        sensor = sensor * sensor_decay + (sensed + bridge_noise) * (1.0 - sensor_decay) \
            if "sensor_dynamics" in mechanisms else sensed + bridge_noise
    measured = sensor + p.sensor_noise_Nmm * noise
    measured = p.sensor_resolution_Nmm * ops.floor(measured / p.sensor_resolution_Nmm + 0.5)
    new_state = [current, magnetizing, *plays, fluid, coil_C, housing_C, sensor, phase, angle]
    delay_line = list(state[len(STATE) + len(mode):])  # sensor_delay: the readings in transit, newest first
    if delay_line:
        measured, delay_line = delay_line[-1], [measured, *delay_line[:-1]]
    return [*new_state, *mode, *delay_line], [measured, torque, current, field, coil_C, housing_C]


def mode_size(mechanisms: frozenset) -> int:
    """States of the driveline mode after :data:`STATE` (0 without ``driveline_mode``)."""
    return len(MODE_STATE) if "driveline_mode" in mechanisms else 0


def driveline_step(mode, torque, h: float, p: ActuatorParameters, ops):
    """The twist torque x of the sensor shaft over h: x'' = ω_n²(T − x) − 2ζω_n·x' (unit static gain).

    The brake's rotor (inertia J) hangs on the torsion shaft and couplings (stiffness k) between
    it and the speed-controlled drive: ω_n = √(k/J), ζ from the couplings' and fluid's damping
    (two-inertia model of force control, Eppinger & Seering 1987). Semi-implicit Euler.
    """
    twist, rate = mode
    omega_n = 2.0 * math.pi * p.driveline_mode_Hz
    step = h / MODE_SUBSTEPS
    for _ in range(MODE_SUBSTEPS):
        rate = rate + step * (omega_n * omega_n * (torque - twist) - 2.0 * p.driveline_damping_ratio * omega_n * rate)
        twist = twist + step * rate
    return [twist, rate]


def check_duty(alpha) -> np.ndarray:
    """Duty as a float array: a non-empty 1-D sequence in [0, 1], or a :class:`ParameterError`."""
    duty = np.asarray(alpha, dtype=float)
    if duty.ndim != 1 or duty.size == 0:
        raise ParameterError("duty alpha must be a non-empty 1-D sequence")
    if not np.all(np.isfinite(duty)) or duty.min() < 0.0 or duty.max() > 1.0:
        bad = duty[~(np.isfinite(duty) & (duty >= 0.0) & (duty <= 1.0))][0]
        raise ParameterError(f"duty alpha [-] must lie in [0, 1], got {bad}")
    return duty


@dataclass(frozen=True, eq=False)
class OpenLoopRun(SeriesResult):
    """An open-loop run sampled at the control rate (``to_pandas()``: one column each)."""

    SERIES = ("alpha", "omega_rad_s", "T_Nmm", "T_true_Nmm", "current_A", "field_T", "coil_C", "housing_C")

    t_s: np.ndarray
    alpha: np.ndarray
    omega_rad_s: np.ndarray
    T_Nmm: np.ndarray  # sensor reading
    T_true_Nmm: np.ndarray  # torque at the shaft
    current_A: np.ndarray
    field_T: np.ndarray
    coil_C: np.ndarray
    housing_C: np.ndarray


@dataclass(frozen=True, eq=False)
class ActuatorModel:
    """The knob: parameters, carrier frequency, control period and switched-on mechanisms."""

    parameters: ActuatorParameters
    pwm_frequency_Hz: float = 10_000.0
    dt_s: float = 1e-3
    mechanisms: frozenset = DEFAULT_MECHANISMS

    def __post_init__(self) -> None:
        if not isinstance(self.parameters, ActuatorParameters):
            raise ParameterError("ActuatorModel needs ActuatorParameters (e.g. load_actuator_parameters().values), "
                                 f"got {type(self.parameters).__name__}")
        check_range("PWM carrier frequency", self.pwm_frequency_Hz, "Hz", MIN_PWM_HZ, MAX_PWM_HZ)
        check_range("control period dt", self.dt_s, "s", 1e-5, 0.1)
        object.__setattr__(self, "mechanisms", CATALOGUE.check(self.mechanisms))

    @property
    def drive(self) -> DriveConfig:
        return DriveConfig(float(self.pwm_frequency_Hz), float(self.dt_s))

    @property
    def delay_samples(self) -> int:
        """Control periods of sensor delay (``sensor_delay``), rounded."""
        if "sensor_delay" not in self.mechanisms:
            return 0
        return int(round(self.parameters.sensor_delay_s / self.dt_s))

    def initial_state(self) -> list[float]:
        """Coil off, fluid relaxed, everything at ambient temperature, no reading in transit."""
        p = self.parameters
        state = [0.0] * (len(STATE) + mode_size(self.mechanisms) + self.delay_samples)
        state[STATE.index("coil_C")] = p.ambient_temperature_C
        state[STATE.index("housing_C")] = p.ambient_temperature_C
        return state

    def step(self, state, alpha: float, omega_rad_s: float, noise: float = 0.0):
        """One control period in plain Python (the reference path)."""
        return plant_step(state, (alpha, omega_rad_s, noise), self.parameters, self.drive, self.mechanisms,
                          PythonMath)

    @cached_property
    def step_function(self) -> ca.Function:
        """The same step as a CasADi function ``(state, [alpha, omega, noise]) -> (state, outputs)``."""
        state, inputs = ca.SX.sym("state", len(self.initial_state())), ca.SX.sym("inputs", len(INPUTS))
        new_state, outputs = plant_step(ca.vertsplit(state), ca.vertsplit(inputs), self.parameters, self.drive,
                                        self.mechanisms, CasadiMath)
        return ca.Function("actuator_step", [state, inputs], [ca.vertcat(*new_state), ca.vertcat(*outputs)])

    @cached_property
    def _rolled(self) -> RolledStep:
        return RolledStep(self.step_function)

    def simulate(self, alpha, omega_rad_s=1.0, *, seed: int | None = 0, state=None,
                 engine: str = "casadi") -> OpenLoopRun:
        """Apply a duty sequence (one value per control period) and record the sensor.

        ``seed`` fixes the sensor noise (None: noise-free); ``state`` defaults to
        :meth:`initial_state`.
        """
        duty = check_duty(alpha)
        omega = np.broadcast_to(np.asarray(omega_rad_s, dtype=float), duty.shape)
        check_finite("rotor speed omega", float(np.max(np.abs(omega))), "rad/s")
        noise = np.zeros_like(duty) if seed is None else np.random.default_rng(seed).standard_normal(duty.size)
        inputs = np.vstack([duty, omega, noise])
        start = self.initial_state() if state is None else list(state)
        if engine == "casadi":
            outputs, _ = self._rolled.run(start, inputs)
        elif engine == "python":
            outputs = np.empty((len(OUTPUTS), duty.size))
            for index, column in enumerate(inputs.T.tolist()):
                start, outputs[:, index] = self.step(start, *column)
        else:
            raise ParameterError(f"engine must be 'casadi' or 'python', got {engine!r}")
        return OpenLoopRun(np.arange(duty.size) * self.dt_s, duty, np.array(omega), *outputs)


def load_actuator_model(name_or_path="mrf_knob", **options) -> ActuatorModel:
    """An :class:`ActuatorModel` of a parameter set with the mechanisms its ``[mechanisms]`` table names.

    ``mrf_knob`` (no table) gives the default mechanisms; ``mrf_knob_calibrated`` the rig-calibrated
    twin. ``options`` are passed on (``pwm_frequency_Hz``, ``dt_s``, or ``mechanisms`` to override).
    """
    mechanisms = load_actuator_mechanisms(name_or_path)
    if mechanisms is not None:
        options.setdefault("mechanisms", frozenset(mechanisms))
    return ActuatorModel(load_actuator_parameters(name_or_path).values, **options)


class ParameterisedPlant:
    """Open-loop runs of one mechanism set with some parameters as inputs: built and compiled once.

    A fit simulates the same model hundreds of times with other values of a few
    parameters; building a new step for each costs more than the run. Here the parameters
    ``names`` ride along in the state (unchanged by the step), so one compiled step serves
    every value. Values are checked as :class:`ActuatorParameters` before each run.
    """

    def __init__(self, parameters: ActuatorParameters, names, dt_s: float, mechanisms: frozenset):
        self.parameters = parameters
        self.names = tuple(names)
        self.model = ActuatorModel(parameters, dt_s=dt_s, mechanisms=mechanisms)
        if self.model.delay_samples:
            raise ParameterError("a parameterised plant has no sensor delay line; shift its reading instead")
        size = len(self.model.initial_state())
        state = ca.SX.sym("state", size + len(self.names))
        inputs = ca.SX.sym("inputs", len(INPUTS))
        # every field and derived property (geometry), the fitted ones as symbols
        values = {name: getattr(parameters, name) for name in dir(parameters) if not name.startswith("_")}
        values.update(zip(self.names, ca.vertsplit(state[size:])))
        new_state, outputs = plant_step(ca.vertsplit(state[:size]), ca.vertsplit(inputs), SimpleNamespace(**values),
                                        self.model.drive, self.model.mechanisms, CasadiMath)
        step = ca.Function("actuator_step_parameterised", [state, inputs],
                           [ca.vertcat(*new_state, state[size:]), ca.vertcat(*outputs)])
        self._rolled = RolledStep(step, compiled=True)

    def sensor_Nmm(self, values: dict, alpha: np.ndarray, omega_rad_s: np.ndarray) -> np.ndarray:
        """The noise-free sensor reading for duty ``alpha`` and speed ``omega`` with ``values`` set."""
        fixed = sorted(set(values) - set(self.names))
        if fixed:
            raise ParameterError(f"{', '.join(fixed)} are compiled into this plant; only {list(self.names)} can vary")
        checked = dataclasses.replace(self.parameters, **values)  # raises ParameterError on a bad value
        start = [*ActuatorModel(checked, dt_s=self.model.dt_s, mechanisms=self.model.mechanisms).initial_state(),
                 *(getattr(checked, name) for name in self.names)]
        duty = check_duty(alpha)
        inputs = np.vstack([duty, omega_rad_s, np.zeros_like(duty)])
        outputs, _ = self._rolled.run(start, inputs)
        return outputs[0]
