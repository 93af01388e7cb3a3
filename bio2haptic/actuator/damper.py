"""Linear MR damper: the Bingham model labs fit first, and the physics it leaves out.

Nominal (Bingham; Stanway, Sproston & Stevens 1987, J Electrostatics 20:167):

    F = c0·v + (F0 + k·u)·tanh(v / v_s) + F_offset

with the command u in volts (``u_V``) or amperes (``i_A``), k the field-dependent yield
force per command unit and v_s a small smoothing speed instead of sgn(v). Mechanisms
(options, all off in the nominal model):

- ``hysteresis``: pre-yield hysteresis. tanh(v/v_s) is replaced by a Dahl variable z,
  dz/dx = (sgn(v) − z)/x_y, so after each reversal the yield force builds up over a
  displacement x_y (Dahl 1976; for MR dampers Ikhouane & Dyke 2007, Nonlinear Dyn
  50:639). Solved exactly between reversals: z = s + (z_rev − s)·exp(−|x − x_rev|/x_y).
- ``field_lag``: the field follows the command through a first-order lag τ_f (coil
  inductance and eddy currents; Spencer et al. 1997, J Eng Mech 123:230, eq. for u).
- ``magnetic_saturation``: the yield force saturates, k·u → F_sat·tanh(k·u/F_sat).
- ``speed_dependent_viscous``: post-yield shear thinning, c0·v → c0·v_r·sgn(v)·(|v|/v_r)^n
  (Herschel–Bulkley; Wang & Gordaninejad 1999, Proc SPIE 3668:62).
- ``sensor_delay``: the force is read τ_d late (linear interpolation between samples).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.signal import lfilter

from kernel.parameters import ParameterSet, load_parameter_file
from kernel.mechanisms import Catalogue, Mechanism, MechanismParameter
from kernel.validation import ParameterError, bounded, check_bounds, store_floats

CATALOGUE = Catalogue("damper", [
    Mechanism("hysteresis", "pre-yield hysteresis: a Dahl variable builds the yield force up over x_y after each "
              "reversal", (MechanismParameter("preyield_displacement_m", "m", 1e-6, 1e-2),),
              source="Dahl 1976; Ikhouane & Dyke 2007"),
    Mechanism("field_lag", "the field follows the command through a first-order lag τ_f",
              (MechanismParameter("field_time_s", "s", 1e-4, 1.0),), source="Spencer et al. 1997"),
    Mechanism("magnetic_saturation", "the yield force saturates, k·u → F_sat·tanh(k·u/F_sat)",
              (MechanismParameter("saturation_force_N", "N", 10.0, 1e5),)),
    Mechanism("speed_dependent_viscous", "post-yield shear thinning, c0·v → c0·v_r·sgn(v)·(|v|/v_r)^n",
              (MechanismParameter("flow_index", "-", 0.1, 1.8, log=False),),
              source="Herschel–Bulkley; Wang & Gordaninejad 1999"),
    Mechanism("sensor_delay", "the force is read τ_d late",
              (MechanismParameter("sensor_delay_s", "s", 0.0, 0.05, log=False),)),
])
MECHANISMS = CATALOGUE.names
PARAMETERS = Path(__file__).with_name("parameters") / "mr_damper.toml"


@dataclass(frozen=True, kw_only=True)
class DamperParameters:
    """Parameters of the MR-damper model (a Bingham body with optional mechanisms), SI units.

    Every field declares its range (``bounded``); see docs/actuator-model.md for the equations
    and ``parameters/*.toml`` for the sources of the values. ``viscous_N_s_m`` [N s/m],
    ``yield_force_N`` and ``yield_force_per_command_N`` [N, N per V or A] set the Bingham force
    F = c0·v + (F0 + k·u)·tanh(v/v_s); the others belong to the library mechanisms
    (pre-yield hysteresis, field lag, magnetic saturation, shear thinning, sensor delay).
    """

    viscous_N_s_m: float = bounded("viscous coefficient c0", "N s/m", 0.0, 1e6, low_inclusive=True)
    # at zero command: residual field and seal friction
    yield_force_N: float = bounded("yield force F0", "N", 0.0, 1e5, low_inclusive=True)
    # per V (u_V) or per A (i_A)
    yield_force_per_command_N: float = bounded("yield force per command k", "N per command unit", 0.0, 1e5,
                                               low_inclusive=True)
    smoothing_speed_m_s: float = bounded("smoothing speed v_s", "m/s", 1e-6, 1.0, low_inclusive=True)
    force_offset_N: float = bounded("load-cell offset", "N", -1e5, 1e5, low_inclusive=True)
    preyield_displacement_m: float = bounded("pre-yield displacement x_y", "m", 1e-7, 0.1, low_inclusive=True)
    field_time_s: float = bounded("field time constant tau_f", "s", 1e-5, 10.0, low_inclusive=True)
    saturation_force_N: float = bounded("saturation force F_sat", "N", 1e-3, 1e6, low_inclusive=True)
    flow_index: float = bounded("flow index n", "-", 0.05, 2.0, low_inclusive=True)
    reference_speed_m_s: float = bounded("reference speed v_r", "m/s", 1e-4, 10.0, low_inclusive=True)
    sensor_delay_s: float = bounded("sensor delay tau_d", "s", 0.0, 1.0, low_inclusive=True)

    def __post_init__(self) -> None:
        store_floats(self, [f.name for f in dataclasses.fields(self)])
        check_bounds(self)


def load_damper_parameters(path: str | Path = PARAMETERS) -> ParameterSet[DamperParameters]:
    """Load an MR-damper parameter file.

    Parameters
    ----------
    path : str or Path
        A TOML file with ``[meta]`` and ``[parameters]`` (default: the built-in set).

    Returns
    -------
    ParameterSet[DamperParameters]
        The values, checked against their ranges, with the file's metadata.
    """
    return load_parameter_file(path, DamperParameters)


def first_order_lag(t_s: np.ndarray, u: np.ndarray, tau_s: float) -> np.ndarray:
    """Exact zero-order-hold response of τ·dy/dt = u − y, starting at y = u(0)."""
    steps = np.diff(t_s)
    if np.ptp(steps) <= 1e-9 * steps.mean():  # even sampling: one linear filter
        decay = float(np.exp(-steps.mean() / tau_s))
        y, _ = lfilter([0.0, 1.0 - decay], [1.0, -decay], u, zi=[decay * u[0]])
        return y
    decay = np.exp(-steps / tau_s)
    y = np.empty_like(u)
    y[0] = u[0]
    for index in range(1, u.size):
        y[index] = y[index - 1] * decay[index - 1] + u[index - 1] * (1.0 - decay[index - 1])
    return y


def _dahl(x_m: np.ndarray, v_m_s: np.ndarray, preyield_m: float) -> np.ndarray:
    """Dahl variable z(x): exact exponential approach to sgn(v) between velocity reversals."""
    direction = np.sign(v_m_s)
    direction[direction == 0] = 1.0
    starts = np.flatnonzero(np.concatenate([[True], direction[1:] != direction[:-1]]))
    ends = np.append(starts[1:], x_m.size)
    z = np.empty_like(x_m)
    previous = 0.0
    for start, end in zip(starts, ends):
        s = direction[start]
        origin = x_m[start - 1] if start else x_m[0]
        z[start:end] = s + (previous - s) * np.exp(-np.abs(x_m[start:end] - origin) / preyield_m)
        previous = z[end - 1]
    return z


def damper_force(p: DamperParameters, mechanisms, t_s, command, x_m, v_m_s) -> np.ndarray:
    """Force [N] for the command, displacement and velocity histories (one value per sample)."""
    mechanisms = CATALOGUE.check(mechanisms)
    t, u, x, v = (np.asarray(a, dtype=float) for a in (t_s, command, x_m, v_m_s))
    if "field_lag" in mechanisms:
        u = first_order_lag(t, u, p.field_time_s)
    field_force = p.yield_force_per_command_N * u
    if "magnetic_saturation" in mechanisms:
        field_force = p.saturation_force_N * np.tanh(field_force / p.saturation_force_N)
    shape = _dahl(x, v, p.preyield_displacement_m) if "hysteresis" in mechanisms else np.tanh(v / p.smoothing_speed_m_s)
    if "speed_dependent_viscous" in mechanisms:
        speed_ratio = np.abs(v) / p.reference_speed_m_s
        viscous = p.viscous_N_s_m * p.reference_speed_m_s * np.sign(v) * speed_ratio**p.flow_index
    else:
        viscous = p.viscous_N_s_m * v
    force = viscous + (p.yield_force_N + field_force) * shape + p.force_offset_N
    if "sensor_delay" in mechanisms and p.sensor_delay_s > 0:
        force = np.interp(t - p.sensor_delay_s, t, force)
    return force


def kinematics(table) -> tuple[np.ndarray, np.ndarray]:
    """Displacement and velocity of a damper recording: whichever is missing is derived."""
    t = table["t_s"].to_numpy()
    if "x_m" in table and "v_m_s" in table:
        return table["x_m"].to_numpy(), table["v_m_s"].to_numpy()
    if "x_m" in table:
        x = table["x_m"].to_numpy()
        return x, np.gradient(x, t)
    if "v_m_s" not in table:
        raise ParameterError("a damper recording needs x_m or v_m_s")
    v = table["v_m_s"].to_numpy()
    x = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(t))])
    return x, v
