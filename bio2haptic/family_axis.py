"""The x axis of a family figure: the one case input that differs between the members.

A family (``render A B C``) is usually a sweep of one input: the flow Q, the permeability κ,
Young's modulus E, the insertion speed. Its plateaus are then plotted against that input, on
a log axis when the values span a decade or more. When more than one input differs, or the
one that differs is not a number, the members are plotted by name.

The inputs compared are everything that sets a member's torque reference: the resolved
tissue parameters (overrides applied), the flow program (its peak Q and its shape), the
needle motion, the mechanisms and the scaling. Playback speed and controller are left out:
the plateau is read on model time from the reference, which neither changes.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from kernel.validation import ParameterError

from .cases import Case, families
from .tissue import case_parameters

__all__ = ["FamilyAxis", "family_axis", "family_cases", "case_inputs_flat"]

LOG_SPAN = 10.0  # max/min at or above this: a log axis (the values span a decade)
SAME_RELATIVE = 1e-9  # numbers closer than this (relative) are the same input

# Axis labels of the inputs a family usually sweeps; any other input is labelled by its key,
# whose last part carries the unit (e.g. ``infusion.fluid_viscosity_Pa_s``).
LABELS = {
    "flow.Q_peak_m3_s": "peak flow Q [m³/s]",
    "infusion.permeability_m2": "permeability κ [m²]",
    "infusion.youngs_modulus_Pa": "Young's modulus E [Pa]",
    "infusion.cavity_radius_m": "cavity (tip) radius a [m]",
    "infusion.fluid_viscosity_Pa_s": "fluid viscosity μ [Pa·s]",
    "infusion.poisson_ratio": "Poisson ratio ν [-]",
    "motion.speed_m_s": "insertion speed [m/s]",
    "motion.depth_m": "insertion depth [m]",
    "scaling.gain": "scaling gain [N·mm/kPa]",
}


@dataclass(frozen=True)
class FamilyAxis:
    """What a family's members are plotted against.

    Attributes
    ----------
    key : str or None
        The input that differs (e.g. ``flow.Q_peak_m3_s``); None when plotted by name.
    label : str
        The axis label (with unit), or ``case`` for names.
    values : tuple of float or None
        The input's value per member, in the members' order; None when plotted by name.
    log : bool
        A log axis: the values span a decade or more.
    reason : str
        Why this axis, in words (shown on the figure).
    """

    key: str | None
    label: str
    values: tuple[float, ...] | None
    log: bool
    reason: str


def _flatten(prefix: str, value, out: dict) -> None:
    """Nested dataclasses, dicts, lists into ``out`` as ``prefix.key`` -> scalar."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        value = {f.name: getattr(value, f.name) for f in dataclasses.fields(value)}
    if isinstance(value, dict):
        for key, item in value.items():
            _flatten(f"{prefix}.{key}", item, out)
    elif isinstance(value, (list, tuple)):
        for index, item in enumerate(value):
            _flatten(f"{prefix}[{index}]", item, out)
    else:
        out[prefix] = value


def case_inputs_flat(case: Case) -> dict:
    """Every input that sets the case's torque reference, as ``key -> scalar`` (SI values)."""
    out: dict = {"kind": case.kind, "mechanisms": case.mechanisms, "needle_mechanisms": case.needle_mechanisms}
    for model, parameters in case_parameters(case).items():
        _flatten(model, parameters, out)
    if case.program:
        peak = max(abs(q) for _, *flows in case.program for q in flows)
        out["flow.Q_peak_m3_s"] = peak
        # the program's shape apart from its peak: a different shape is a different, non-numeric input
        shape = tuple((duration, *(q / peak if peak else q for q in flows)) for duration, *flows in case.program)
        out["flow.program_shape"] = str(shape)
    _flatten("motion", dict(case.motion), out)
    _flatten("scaling", dict(case.scaling), out)
    return out


def _same(a, b) -> bool:
    if isinstance(a, (int, float)) and isinstance(b, (int, float)) and not isinstance(a, bool):
        return math.isclose(a, b, rel_tol=SAME_RELATIVE, abs_tol=0.0)
    return a == b


def _is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def family_axis(cases: list[Case]) -> FamilyAxis:
    """The input the members differ in, with its values; names when it is not exactly one number."""
    inputs = [case_inputs_flat(case) for case in cases]
    keys = sorted(set().union(*inputs))
    missing = object()  # a key one member has and another lacks counts as differing
    differing = [key for key in keys
                 if not all(_same(inputs[0].get(key, missing), other.get(key, missing)) for other in inputs[1:])]
    if len(differing) != 1:
        reason = ("no input differs between the members" if not differing else
                  f"{len(differing)} inputs differ ({', '.join(map(_named, differing[:4]))}"
                  f"{', …' if len(differing) > 4 else ''})")
        return FamilyAxis(None, "case", None, False, f"placed by name, not along one input: {reason}")
    key = differing[0]
    values = [member.get(key) for member in inputs]
    if not all(_is_number(value) for value in values):
        return FamilyAxis(None, "case", None, False, f"placed by name: {_named(key)} differs but is not a number")
    values = tuple(float(value) for value in values)
    log = min(values) > 0.0 and max(values) / min(values) >= LOG_SPAN
    return FamilyAxis(key, LABELS.get(key, key), values, log, f"only {_named(key)} differs between the members")


def _named(key: str) -> str:
    """An input in words where it has a label ("peak flow Q [m³/s]"), else its key."""
    return LABELS.get(key, key)


def family_cases(family: str, cases: list[Case] | None = None) -> list[Case]:
    """The members of a family the case library declares, ordered along the input they differ in.

    ``render --family NAME`` and the console's library read families here, so both show the
    same members in the same order: by the axis value when one number differs (neighbours
    are then the levels a hand compares), by name otherwise.

    Parameters
    ----------
    family : str
        A family name (``[case] family`` of its members).
    cases : list of Case, optional
        The cases to look in (default: the case library, see :func:`bio2haptic.cases.families`).

    Raises
    ------
    ParameterError
        When no case declares ``family``, naming the families there are.
    """
    declared = families(cases)
    if family not in declared:
        known = ", ".join(declared) or "none"
        raise ParameterError(f"unknown family {family!r}; the case library declares: {known}")
    members = declared[family]
    axis = family_axis(members) if len(members) > 1 else None
    if axis is None or axis.values is None:
        return members
    return [member for _, member in sorted(zip(axis.values, members), key=lambda pair: pair[0])]
