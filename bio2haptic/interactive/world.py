"""One control period of the whole simulated interaction as one step function.

The step composes, per 1 ms period, what ``play``'s reference loop (:func:`reference_loop`)
does in Python: the interactive step (rig side), the actuator model's step, the operator's
hand torque and Karnopp's stick-slip update of knob and hand (Karnopp 1985, J Dyn Syst Meas
Control 107:100; docs/interactive.md). Written once over a math namespace, it is built as a
CasADi function and rolled over blocks of samples (``mapaccum``), compiled to C when a
compiler is there.

The operator perceives the knob angle one reaction time late. A block no longer than that
delay needs only angles of earlier blocks, so those come in as inputs and the block runs
without leaving the compiled code; without a delay the perceived angle is the current one.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from kernel.ops import CasadiMath, RolledStep

from ..actuator.plant import plant_step
from .operator import PROGRAMS, Operator, VirtualOperator, depth_program

SLIP_SPEED_FACTOR = 5.0  # tanh(5) = 0.9999: the plant's Bingham torque fully developed
MOTION = ("theta_rad", "omega_rad_s", "T_Nmm", "capacity_Nmm", "hand_Nmm", "hand_eq_rad", "T_shaft_Nmm")
MODES = ("push", "hold", "retract", "rest")  # torque intent; a depth program is "program"
INPUTS = ("perceived_rad", "theta_d_lagged_rad", "omega_d_rad_s", "noise", "t_s")
MAX_BLOCK = 1000


def hand_torque(hand_state, theta, omega, inputs, operator: Operator, m_per_rad: float, z0_m: float,
                dt_s: float, ops):
    """(hand state, τ_hand [N·mm], equilibrium [rad], mode code): :class:`VirtualOperator` over ``ops``.

    ``hand_state`` = [θ_eq, mode, mode start time, hold angle]; ``inputs`` as :data:`INPUTS`.
    """
    hand, intent = operator.hand, operator.intent
    theta_eq, mode, start, hold = hand_state
    perceived, theta_d_lagged, omega_d, _, t = inputs
    if intent.kind in PROGRAMS:  # crossover model (McRuer & Jex 1967)
        omega_eq = omega_d + hand.crossover_rad_s * (theta_d_lagged - perceived)
        theta_eq = theta_eq + dt_s * omega_eq
        torque = hand.stiffness_Nmm_rad * (theta_eq - theta) + hand.damping_Nmm_s_rad * (omega_eq - omega)
        return [theta_eq, mode, start, hold], torque, theta_eq, -1.0
    depth = z0_m + m_per_rad * perceived
    to_hold = ops.all_of(mode == 0.0, depth >= intent.stop_depth_m)
    to_retract = ops.all_of(mode == 1.0, t - start >= intent.hold_s)
    to_rest = ops.all_of(mode == 2.0, depth <= intent.retract_to_m)
    mode = ops.where(to_hold, 1.0, ops.where(to_retract, 2.0, ops.where(to_rest, 3.0, mode)))
    start = ops.where(to_hold, t, start)
    hold = ops.where(ops.any_of(to_hold, to_rest), perceived, hold)
    damping = hand.damping_Nmm_s_rad * omega
    pushing = ops.any_of(mode == 0.0, mode == 2.0)
    torque = ops.where(mode == 0.0, intent.push_Nmm - damping,
                       ops.where(mode == 2.0, -intent.push_Nmm - damping,
                                 hand.stiffness_Nmm_rad * (hold - theta) - damping))
    return [theta_eq, mode, start, hold], torque, ops.where(pushing, theta, hold), mode


def knob_step(plant_state, theta, omega, measured, hand_state, alpha, inputs, driver, plant, operator: Operator,
              ops):
    """The world around the rig for one period at duty ``alpha``: the brake (actuator model), the hand and
    Karnopp's stick-slip of knob and hand. Returns (plant state, θ, ω, sensor reading, hand state, motion
    outputs of :data:`MOTION` and the operator's mode code)."""
    slip_speed = SLIP_SPEED_FACTOR * plant.parameters.speed_smoothing_rad_s
    plant_state, plant_out = plant_step(plant_state, (alpha, ops.fmax(ops.fabs(omega), slip_speed), inputs[3]),
                                        plant.parameters, plant.drive, plant.mechanisms, ops)
    capacity, sensor_error = plant_out[1], plant_out[0] - plant_out[1]
    dt, inertia = plant.dt_s, operator.hand.total_inertia_Nmm_s2
    hand_state, torque, equilibrium, mode = hand_torque(hand_state, theta, omega, inputs, operator, driver.m_per_rad,
                                                        driver.z0_m, dt, ops)
    momentum = inertia * omega + dt * torque  # the knob's angular momentum if the brake let go
    sticks = ops.fabs(momentum) <= dt * capacity
    direction = ops.where(momentum >= 0.0, 1.0, -1.0)
    transmitted = ops.where(sticks, momentum / dt, direction * capacity)
    omega_new = ops.where(sticks, 0.0, (momentum - dt * transmitted) / inertia)
    measured_new = transmitted + ops.where(transmitted >= 0.0, 1.0, -1.0) * sensor_error
    motion = [theta, omega_new, measured, capacity, torque, equilibrium, transmitted, mode]
    return plant_state, theta + dt * omega_new, omega_new, measured_new, hand_state, motion


def world_step(state, inputs, interactive, plant, operator: Operator, delayed: bool, ops):
    """One period: ``state`` = [interactive step, plant, θ, ω, T_meas, hand state]; outputs
    the interactive step's (``interactive.outputs``), :data:`MOTION` and the operator's mode code."""
    n_step, n_plant = len(interactive.initial_state()), len(plant.initial_state())
    step_state, plant_state = state[:n_step], state[n_step:n_step + n_plant]
    theta, omega, measured = state[n_step + n_plant:n_step + n_plant + 3]
    hand_state = state[n_step + n_plant + 3:]
    if not delayed:  # no reaction time: the hand perceives the current angle
        inputs = [theta, *inputs[1:]]
    step_state, outputs = interactive.step(step_state, [theta, omega, measured], ops)
    alpha = outputs[interactive.outputs.index("alpha")]
    plant_state, theta_new, omega_new, measured_new, hand_state, motion = knob_step(
        plant_state, theta, omega, measured, hand_state, alpha, inputs, interactive.driver, plant, operator, ops)
    new_state = [*step_state, *plant_state, theta_new, omega_new, measured_new, *hand_state]
    return new_state, [*outputs, *motion]


class World:
    """The interaction built as one CasADi step and rolled over blocks of samples."""

    def __init__(self, interactive, plant, operator: Operator, *, compiled: bool = True):
        self.interactive, self.plant, self.operator = interactive, plant, operator
        self.delay = int(round(operator.hand.reaction_time_s / plant.dt_s))
        self.block = min(self.delay, MAX_BLOCK) if self.delay > 0 else MAX_BLOCK
        size = len(self.initial_state())
        state, inputs = ca.SX.sym("state", size), ca.SX.sym("inputs", len(INPUTS))
        new_state, outputs = world_step(ca.vertsplit(state), ca.vertsplit(inputs), interactive, plant, operator,
                                        self.delay > 0, CasadiMath)
        function = ca.Function("interactive_world", [state, inputs], [ca.vertcat(*new_state), ca.vertcat(*outputs)])
        self.rolled = RolledStep(function, self.block, compiled=compiled)

    def initial_state(self) -> list[float]:
        """Everything at rest at θ = 0; the torque intent starts pushing."""
        return [*self.interactive.initial_state(0.0), *self.plant.initial_state(), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]

    def run(self, t_s: np.ndarray, noise: np.ndarray) -> np.ndarray:
        """One row per sample: interactive outputs, :data:`MOTION`, mode code."""
        samples, driver = t_s.size, self.interactive.driver
        lagged = np.maximum(np.arange(samples) - self.delay, 0)
        theta_d = omega_d = np.zeros(samples)
        if self.operator.intent.kind in PROGRAMS:
            z, v = depth_program(self.operator.intent, driver.z0_m, t_s)
            theta_d, omega_d = (z - driver.z0_m) / driver.m_per_rad, v / driver.m_per_rad
        inputs = np.vstack([np.zeros(samples), theta_d[lagged], omega_d, noise, t_s])
        # zeros: the first block's perceived angles are row 0's angle, the initial θ = 0, before row 0 is written
        rows = np.zeros((samples, len(self.interactive.outputs) + len(MOTION) + 1))
        theta_column = len(self.interactive.outputs)
        state = self.initial_state()
        for begin in range(0, samples, self.block):
            end = min(begin + self.block, samples)
            # perceived angles of this block all come from earlier blocks (block <= delay)
            inputs[0, begin:end] = rows[lagged[begin:end], theta_column] if self.delay > 0 else 0.0
            table, state = self.rolled.run(state, inputs[:, begin:end])
            rows[begin:end] = table.T
        return rows


def reference_loop(interactive, plant, operator: Operator, t_s: np.ndarray, noise: np.ndarray) -> np.ndarray:
    """The same interaction as a plain loop (the world in Python around the compiled step); rows as :meth:`World.run`.

    Slow (a few times real time); the reference the rolled world is tested against.
    """
    driver, hand, dt = interactive.driver, operator.hand, plant.dt_s
    samples = t_s.size
    world = VirtualOperator(operator, driver.m_per_rad, driver.z0_m, t_s, dt)
    step = interactive.step_function
    slip_speed = SLIP_SPEED_FACTOR * plant.parameters.speed_smoothing_rad_s
    inertia = hand.total_inertia_Nmm_s2
    state = np.array(interactive.initial_state(0.0))
    plant_state = plant.initial_state()
    theta = omega = measured = 0.0
    record = np.empty((samples, len(interactive.outputs)))
    motion = np.empty((samples, len(MOTION)))
    for k in range(samples):
        state_dm, out = step(state, [theta, omega, measured])
        state, outputs = np.asarray(state_dm).ravel(), np.asarray(out).ravel()
        record[k] = outputs
        alpha = float(outputs[interactive.outputs.index("alpha")])
        plant_state, plant_out = plant.step(plant_state, alpha, max(abs(omega), slip_speed), float(noise[k]))
        capacity, sensor_error = plant_out[1], plant_out[0] - plant_out[1]
        torque, equilibrium = world.torque(k, theta, omega)
        momentum = inertia * omega + dt * torque
        if abs(momentum) <= dt * capacity:
            transmitted, omega = momentum / dt, 0.0
        else:
            transmitted = math.copysign(capacity, momentum)
            omega = (momentum - dt * transmitted) / inertia
        motion[k] = theta, omega, measured, capacity, torque, equilibrium, transmitted
        measured = transmitted + (1.0 if transmitted >= 0.0 else -1.0) * sensor_error  # the error's sign at 0: +
        theta = theta + dt * omega
    codes = np.array([MODES.index(mode) if mode in MODES else -1 for mode in world.modes], dtype=float)
    return np.column_stack([record, motion, codes])


def mode_names(codes) -> np.ndarray:
    """Operator mode names of mode codes (-1 for a program, then the torque intents).

    Parameters
    ----------
    codes : array_like of float

    Returns
    -------
    numpy.ndarray of str
    """
    names = np.array(("program", *MODES), dtype=object)
    return names[np.rint(np.asarray(codes)).astype(int) + 1]
