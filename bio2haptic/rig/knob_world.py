"""The simulated rig's world in interactive mode: the brake, the knob and the virtual operator's hand.

The rig (Python ``RigCore`` or the C library) runs the interactive step; this is what is
outside it on a real rig: the MR brake at the rig's duty (the actuator model), the knob
and the hand stepped with Karnopp's stick-slip rule, and the operator's intent through the
hand's impedance. It is the same function ``play`` composes with the interactive step
(:func:`bio2haptic.interactive.world.knob_step`), run one period at a time, so that rig-sim
and ``play`` simulate the same knob and operator. The operator's program starts at the
first period the rig runs; before it and after the program the hand rests.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from kernel.ops import CasadiMath

from ..interactive.operator import PROGRAMS, Operator, depth_program
from ..interactive.world import INPUTS, MOTION, knob_step
from .interactive import buffered

HAND_STATE = 4  # θ_eq, mode, mode start time, hold angle (world.hand_torque)


class KnobWorld:
    """Knob, brake and hand, one period per :meth:`step`; ``theta_rad`` is what the encoder reads."""

    def __init__(self, interactive, plant, operator: Operator, duration_s: float | None = None):
        self.plant, self.operator, self.driver = plant, operator, interactive.driver
        self.dt_s = plant.dt_s
        self.delay = int(round(operator.hand.reaction_time_s / self.dt_s))
        samples = int(round((operator.duration_s() if duration_s is None else duration_s) / self.dt_s)) + 1
        t = np.arange(samples) * self.dt_s
        self.theta_d = self.omega_d = np.zeros(samples)
        if operator.intent.kind in PROGRAMS:
            z, v = depth_program(operator.intent, self.driver.z0_m, t)
            self.theta_d, self.omega_d = (z - self.driver.z0_m) / self.driver.m_per_rad, v / self.driver.m_per_rad
        n_plant = len(plant.initial_state())
        plant_state, knob = ca.SX.sym("plant", n_plant), ca.SX.sym("knob", 3)
        hand, alpha, inputs = ca.SX.sym("hand", HAND_STATE), ca.SX.sym("alpha"), ca.SX.sym("inputs", len(INPUTS))
        theta, omega, measured = ca.vertsplit(knob)
        new_plant, theta_new, omega_new, measured_new, new_hand, motion = knob_step(
            ca.vertsplit(plant_state), theta, omega, measured, ca.vertsplit(hand), alpha, ca.vertsplit(inputs),
            self.driver, plant, operator, CasadiMath)
        function = ca.Function("knob_world", [plant_state, knob, hand, alpha, inputs],
                               [ca.vertcat(*new_plant), ca.vertcat(theta_new, omega_new, measured_new),
                                ca.vertcat(*new_hand), ca.vertcat(*motion)])
        self._step = buffered(function)
        self.ring = np.zeros(self.delay + 1)  # the knob angle of the last samples: the hand perceives it late
        self.knob = np.zeros(3)  # θ [rad], ω [rad/s], sensor reading [N·mm]
        self.hand = np.zeros(HAND_STATE)
        self.motion = np.zeros(len(MOTION) + 1)
        self.k = 0

    @property
    def theta_rad(self) -> float:
        return float(self.knob[0])

    @property
    def measured_Nmm(self) -> float:
        return float(self.knob[2])

    def step(self, plant_state: np.ndarray, alpha: float, noise: float) -> tuple[np.ndarray, np.ndarray]:
        """One period at duty ``alpha``: (new plant state, :data:`MOTION` and the operator's mode code)."""
        k, size = self.k, self.delay + 1
        self.ring[k % size] = self.knob[0]
        perceived = self.ring[(k - self.delay) % size] if k >= self.delay else self.ring[0]
        program = min(k, self.theta_d.size - 1)  # after the program: its end, at rest
        inputs = [perceived, self.theta_d[max(program - self.delay, 0)],
                  self.omega_d[k] if k < self.omega_d.size else 0.0, noise, k * self.dt_s]
        new_plant, knob, hand, motion = self._step(plant_state, self.knob, self.hand, alpha, inputs)
        self.knob, self.hand, self.motion = knob.copy(), hand.copy(), motion.copy()
        self.k += 1
        return new_plant.copy(), self.motion
