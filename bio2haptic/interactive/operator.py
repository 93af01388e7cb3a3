"""A virtual operator: the surgeon's intent realised through the impedance of the hand.

The hand is a rotational impedance about the knob axis (Hogan 1985, Biol Cybern 52:315):
stiffness K and damping B about an equilibrium angle the operator moves, and the hand's
inertia added to the knob's. Three intents:

- ``depth`` (needle driver) or ``plunger`` (syringe driver) — a program of linear ramps of the
  needle depth or of the plunger travel from its start [m]. The equilibrium moves with the program and is
  corrected by the voluntary loop from the angle perceived one reaction time ago,
  dθ_eq/dt = ω_d + ω_c·(θ_d − θ)(t − t_r) (the crossover model of the human operator,
  McRuer & Jex 1967, IEEE Trans HFE 8:231: crossover ω_c of a few rad/s, effective delay
  0.1-0.2 s). Where the tissue resists, the knob lags the equilibrium and the motion slows.
- ``torque`` — a constant push torque until the depth (or plunger travel) perceived one
  reaction time ago reaches ``stop_depth_m``; then a hold (stiffness about the angle where the stop was
  decided) for ``hold_s``; then the same torque outwards until ``retract_to_m``; then rest.

Parameter files (``parameters/hand_default.toml``) have ``[meta]``, ``[hand]`` with a
``[sources]`` entry for every value, and ``[intent]``; unknown keys are refused.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from kernel.parameters import parse_meta
from kernel.validation import ParameterError, check_known_keys, check_positive, check_range, read_text

PARAMETER_DIR = Path(__file__).with_name("parameters")
DEFAULT_OPERATOR = "hand_default"
DEFAULT_OPERATORS = {"needle": DEFAULT_OPERATOR, "syringe": "hand_syringe"}  # by interactive mode
INTENTS = ("depth", "plunger", "torque")
PROGRAMS = ("depth", "plunger")  # a program of [duration_s, z_end_m] ramps: needle depth or plunger travel
INTENT_KEYS = {"depth": {"kind", "program"}, "plunger": {"kind", "program"},
               "torque": {"kind", "push_Nmm", "stop_depth_m", "hold_s", "retract_to_m", "duration_s"}}


@dataclass(frozen=True, kw_only=True)
class Hand:
    """Rotational impedance of the fingers and wrist about the knob axis, and the knob's inertia."""

    stiffness_Nmm_rad: float
    damping_Nmm_s_rad: float
    inertia_kg_m2: float
    reaction_time_s: float
    crossover_rad_s: float
    knob_inertia_kg_m2: float

    def __post_init__(self) -> None:
        check_positive("hand stiffness", self.stiffness_Nmm_rad, "N mm/rad", 1e5)
        check_range("hand damping", self.damping_Nmm_s_rad, "N mm s/rad", 0.0, 1e4, low_inclusive=True)
        check_positive("hand inertia", self.inertia_kg_m2, "kg m^2", 1.0)
        check_range("reaction time", self.reaction_time_s, "s", 0.0, 1.0, low_inclusive=True)
        check_range("voluntary crossover frequency", self.crossover_rad_s, "rad/s", 0.0, 50.0, low_inclusive=True)
        check_positive("knob inertia", self.knob_inertia_kg_m2, "kg m^2", 1.0)

    @property
    def total_inertia_Nmm_s2(self) -> float:
        """Hand plus knob inertia in N·mm·s²/rad (torques are in N·mm)."""
        return 1e3 * (self.inertia_kg_m2 + self.knob_inertia_kg_m2)


@dataclass(frozen=True)
class Intent:
    """What the virtual operator means to do with the knob.

    Attributes
    ----------
    kind : str
        ``depth`` or ``plunger`` (follow a program of the needle depth or the plunger's
        travel) or ``torque`` (push, hold, retract by torque).
    program : tuple of (float, float)
        Ramps (duration [s], end position [m]) for a ``depth`` or ``plunger`` intent.
    push_Nmm : float
        The torque the hand pushes with [N mm].
    stop_depth_m, retract_to_m : float
        Where it stops pushing and where it retracts to [m].
    hold_s, duration_s : float
        How long it holds and how long the session lasts [s].
    """

    kind: str
    program: tuple[tuple[float, float], ...] = ()  # depth or plunger: (duration_s, z_end_m) ramps
    push_Nmm: float = 0.0
    stop_depth_m: float = 0.0
    hold_s: float = 0.0
    retract_to_m: float = 0.0
    duration_s: float = 0.0


@dataclass(frozen=True)
class Operator:
    """A virtual operator: the hand's impedance and its intent, with their sources.

    Attributes
    ----------
    hand : Hand
        The hand's rotational stiffness, damping and inertia, reaction time and the knob's inertia.
    intent : Intent
    sources : dict
        Where the values come from.
    path : Path or None
        The operator file.
    """

    hand: Hand
    intent: Intent
    sources: dict
    path: Path | None = None

    def duration_s(self) -> float:
        if self.intent.kind in PROGRAMS:
            return float(sum(duration for duration, _ in self.intent.program))
        return self.intent.duration_s


def _number(where: str, table: dict, key: str, unit: str) -> float:
    if key not in table:
        raise ParameterError(f"{where}: missing key {key!r} [{unit}]")
    value = table[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ParameterError(f"{where}: {key} must be a finite number [{unit}], got {value!r}")
    return float(value)


def load_operator(name_or_path: str | Path = DEFAULT_OPERATOR) -> Operator:
    """An operator file by name (``parameters/NAME.toml``) or path; every key checked."""
    path = Path(name_or_path)
    if path.suffix != ".toml":
        path = PARAMETER_DIR / f"{name_or_path}.toml"
    if not path.exists():
        raise ParameterError(f"operator file not found: {path}")
    try:
        data = tomllib.loads(read_text(path, "an operator (TOML)"))
    except tomllib.TOMLDecodeError as error:
        raise ParameterError(f"{path}: not valid TOML ({error})") from None
    where = str(path)
    check_known_keys(where, data, {"meta", "hand", "sources", "intent"})
    for table in ("meta", "hand", "sources", "intent"):
        if not isinstance(data.get(table), dict):
            raise ParameterError(f"{where}: needs a [{table}] table")
    fields = {field.name: field.name.rsplit("_", 1)[-1] for field in dataclasses.fields(Hand)}
    check_known_keys(f"{where} [hand]", data["hand"], set(fields))
    values = {name: _number(f"{where} [hand]", data["hand"], name, "as named") for name in fields}
    check_known_keys(f"{where} [sources]", data["sources"], set(fields))
    unsourced = sorted(set(fields) - set(data["sources"]))
    if unsourced:
        raise ParameterError(f"{where} [sources]: no source for {unsourced}")
    hand = Hand(**values)
    intent = _intent(f"{where} [intent]", data["intent"])
    return Operator(hand, intent, dict(data["sources"]) | {"meta": dataclasses.asdict(parse_meta(data, where))},
                    path)


def _intent(where: str, table: dict) -> Intent:
    kind = table.get("kind")
    if kind not in INTENTS:
        raise ParameterError(f"{where}: kind must be one of {list(INTENTS)}, got {kind!r}")
    check_known_keys(where, table, INTENT_KEYS[kind])
    if kind in PROGRAMS:
        program = table.get("program")
        try:
            steps = tuple((float(duration), float(depth)) for duration, depth in program)
        except (TypeError, ValueError):
            raise ParameterError(f"{where}: program must be a list of [duration_s, z_end_m] pairs") from None
        if not steps:
            raise ParameterError(f"{where}: program must have at least one [duration_s, z_end_m] pair")
        for duration, depth in steps:
            check_positive("program segment duration", duration, "s", 600.0)
            check_range("program depth", depth, "m", -0.05, 0.05, low_inclusive=True)
        return Intent(kind, program=steps)
    push = _number(where, table, "push_Nmm", "N mm")
    check_positive("push torque", push, "N mm", 2000.0)
    stop = _number(where, table, "stop_depth_m", "m")
    check_range("stop depth", stop, "m", 0.0, 0.05)
    hold = _number(where, table, "hold_s", "s")
    check_range("hold duration", hold, "s", 0.0, 600.0, low_inclusive=True)
    retract = _number(where, table, "retract_to_m", "m")
    check_range("retraction end depth", retract, "m", -0.05, stop, low_inclusive=True, high_inclusive=False)
    duration = _number(where, table, "duration_s", "s")
    check_positive("duration", duration, "s", 600.0)
    return Intent(kind, push_Nmm=push, stop_depth_m=stop, hold_s=hold, retract_to_m=retract, duration_s=duration)


def depth_program(intent: Intent, z0_m: float, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Intended depth [m] and speed [m/s] of a depth program (linear ramps from ``z0_m``)."""
    times = np.concatenate([[0.0], np.cumsum([duration for duration, _ in intent.program])])
    depths = np.concatenate([[z0_m], [depth for _, depth in intent.program]])
    z = np.interp(t_s, times, depths)
    speeds = np.diff(depths) / np.diff(times)
    segment = np.clip(np.searchsorted(times, t_s, side="right") - 1, 0, len(speeds) - 1)
    v = np.where(t_s < times[-1], speeds[segment], 0.0)
    return z, v


class VirtualOperator:
    """The operator's hand torque [N·mm], one control period at a time (the world, not the rig)."""

    def __init__(self, operator: Operator, m_per_rad: float, z0_m: float, t_s: np.ndarray, dt_s: float):
        self.hand, self.intent, self.dt_s = operator.hand, operator.intent, dt_s
        self.m_per_rad, self.z0_m = m_per_rad, z0_m
        self.delay = int(round(self.hand.reaction_time_s / dt_s))
        self.history = np.zeros(t_s.size)  # perceived angle: the knob angle, reaction time late
        if self.intent.kind in PROGRAMS:
            z, v = depth_program(self.intent, z0_m, t_s)
            self.theta_d, self.omega_d = (z - z0_m) / m_per_rad, v / m_per_rad
        self.theta_eq = 0.0
        self.mode, self.mode_start_s, self.hold_rad = "push", 0.0, 0.0
        self.modes = np.empty(t_s.size, dtype=object)

    def torque(self, k: int, theta: float, omega: float) -> tuple[float, float]:
        """(hand torque [N·mm], hand equilibrium angle [rad]) at sample ``k`` for knob state θ, ω."""
        hand = self.hand
        self.history[k] = theta
        perceived = self.history[max(k - self.delay, 0)]
        if self.intent.kind in PROGRAMS:
            lagged = max(k - self.delay, 0)
            omega_eq = self.omega_d[k] + hand.crossover_rad_s * (self.theta_d[lagged] - perceived)
            self.theta_eq += self.dt_s * omega_eq
            self.modes[k] = "program"
            return hand.stiffness_Nmm_rad * (self.theta_eq - theta) + hand.damping_Nmm_s_rad * (omega_eq - omega), \
                self.theta_eq
        depth = self.z0_m + self.m_per_rad * perceived
        t = k * self.dt_s
        if self.mode == "push" and depth >= self.intent.stop_depth_m:
            self.mode, self.mode_start_s, self.hold_rad = "hold", t, perceived
        elif self.mode == "hold" and t - self.mode_start_s >= self.intent.hold_s:
            self.mode = "retract"
        elif self.mode == "retract" and depth <= self.intent.retract_to_m:
            self.mode, self.hold_rad = "rest", perceived
        self.modes[k] = self.mode
        if self.mode == "push":
            return self.intent.push_Nmm - hand.damping_Nmm_s_rad * omega, theta
        if self.mode == "retract":
            return -self.intent.push_Nmm - hand.damping_Nmm_s_rad * omega, theta
        return hand.stiffness_Nmm_rad * (self.hold_rad - theta) - hand.damping_Nmm_s_rad * omega, self.hold_rad
