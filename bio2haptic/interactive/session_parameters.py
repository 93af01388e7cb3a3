"""The interactive step's run-time parameter vector: mapping, scaling and tissue, each with its range.

The exported C step (``export-c --interactive``) and the rig's CONFIGURE message
(docs/rig-protocol.md) take one vector of doubles: the driver's mapping and the scaling
(``step.PARAMETERS`` / ``syringe.PARAMETERS``), then the tissue's parameters that the step
depends on. Every entry keeps the range declared where the value is defined: the
``kernel.validation.Bounds`` of the tissue dataclasses (``NeedleLayer``, ``NeedleParameters``,
``InfusionParameters``), the driver checks (``NeedleDriver``, ``SyringeDriver``) and
``reference.Scaling``. The rig refuses a vector with a value outside its range.

What stays compiled in is the structure: the layers and which of them carry a membrane, the
mechanisms, the infusion grid (cavity and outer radius) and the permeability law with its
exponent M. So a membrane's rupture force stays above 0 and the first layer's top at 0 m.
Ranges that bind two values (layer tops increasing, g1 + g2 < 1, T_lo < T_hi) are checked by
the host, which builds the tissue from the vector before it sends it (:func:`check_vector`).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from types import SimpleNamespace

import casadi as ca

from tissue_models.infusion import InfusionModel, InfusionParameters, unknown_capacitances
from tissue_models.needle import NeedleLayer, NeedleParameters
from tissue_models.permeability import PermeabilityLaw
from kernel.validation import Bounds, ParameterError, bounds_of

# Mapping and scaling: the ranges of NeedleDriver / SyringeDriver and reference.Scaling.
NEEDLE_MAPPING = (Bounds("needle-driver lead", "m per turn", 2e-3, 10e-3, low_inclusive=True),
                  Bounds("needle depth at zero knob angle z0", "m", -0.05, 0.0, low_inclusive=True))
SYRINGE_MAPPING = (Bounds("syringe-driver lead", "m per turn", 0.1e-3, 5e-3, low_inclusive=True),
                   Bounds("plunger area", "m^2", math.pi / 4 * 0.1e-3**2, math.pi / 4 * 30e-3**2))
SCALING = (Bounds("scaling gain", "N mm per kPa, or per N mm of arm torque", 0.0, 1e6),
           Bounds("torque range low end", "N mm", 0.0, 1e4), Bounds("torque range high end", "N mm", 0.0, 1e4))
# The infusion parameters that enter the online step without changing its structure.
INFUSION_RUN_TIME = ("permeability_m2", "fluid_viscosity_Pa_s", "youngs_modulus_Pa", "poisson_ratio",
                     "backflow_opening_Pa", "backflow_conductance_m3_Pa_s")


@dataclass(frozen=True)
class Entry:
    """One value of the run-time parameter vector: its name, its value and its declared range."""

    name: str
    value: float
    bounds: Bounds


def needle_candidates(tissue: NeedleParameters) -> list[Entry]:
    """Every numeric value of the needle tissue the step could read, with its declared range."""
    shared = bounds_of(NeedleParameters)
    entries = [Entry(name, getattr(tissue, name), bounds) for name, bounds in shared.items()]
    layer_bounds = bounds_of(NeedleLayer)
    for index, layer in enumerate(tissue.layers):
        for name, bounds in layer_bounds.items():
            if index == 0 and name == "top_m":  # the first layer starts at the tissue surface
                bounds = dataclasses.replace(bounds, low=0.0, high=0.0, low_inclusive=True, high_inclusive=True)
            if name == "rupture_force_N" and layer.has_membrane:  # a membrane stays a membrane
                bounds = dataclasses.replace(bounds, low_inclusive=False)
            entries.append(Entry(f"{layer.name}.{name}", getattr(layer, name), bounds))
    return entries


def needle_view(tissue: NeedleParameters, values: dict) -> SimpleNamespace:
    """The tissue with the named values (numbers or symbols) in place of its own; structure kept."""
    def layer_view(layer):
        fields = {name: values.get(f"{layer.name}.{name}", getattr(layer, name)) for name in bounds_of(NeedleLayer)}
        return SimpleNamespace(name=layer.name, has_membrane=layer.has_membrane, **fields)

    shared = {name: values.get(name, getattr(tissue, name)) for name in bounds_of(NeedleParameters)}
    return SimpleNamespace(layers=tuple(layer_view(layer) for layer in tissue.layers), **shared)


def infusion_candidates(model: InfusionModel) -> list[Entry]:
    """The infusion tissue's values the syringe step reads at run time, with their declared ranges."""
    declared = bounds_of(InfusionParameters)
    return [Entry(name, getattr(model.parameters, name), declared[name]) for name in INFUSION_RUN_TIME]


def infusion_view(model: InfusionModel, values: dict) -> SimpleNamespace:
    """What ``InfusionModel.net_inflow`` reads, rebuilt from the named values (numbers or symbols).

    The same formulas as ``InfusionModel.__post_init__`` (H, G, the capacitances of
    :func:`~tissue_models.infusion.unknown_capacitances`, the face
    conductances κ/μ·4π/(1/r_i − 1/r_{i+1})) on the model's own grid and permeability law.
    """
    p = SimpleNamespace(**{f.name: values.get(f.name, getattr(model.parameters, f.name))
                           for f in dataclasses.fields(InfusionParameters)})
    E, nu, a = p.youngs_modulus_Pa, p.poisson_ratio, p.cavity_radius_m
    aggregate = E * (1.0 - nu) / ((1.0 + nu) * (1.0 - 2.0 * nu))
    shear = E / (2.0 * (1.0 + nu))
    law = dataclasses.replace(model.law, aggregate_modulus_Pa=aggregate) if isinstance(model.law, PermeabilityLaw) \
        else model.law
    capacitance = ca.vertcat(*unknown_capacitances(p, model.grid.volumes_m3, model.mechanisms, aggregate, shear))
    conductance = ca.vertcat(*[g * p.permeability_m2 / p.fluid_viscosity_Pa_s
                               for g in model.grid.geometric_conductance_m])
    return SimpleNamespace(parameters=p, mechanisms=model.mechanisms, grid=model.grid, law=law,
                           _conductance_m3_s_Pa=conductance, unknowns=model.unknowns,
                           _creeping=model._creeping, _wall_store=model._wall_store,
                           creep_compliance_m3_Pa=p.viscoelastic_fraction * math.pi * a**3 / shear,
                           _capacitance_m3_Pa=capacitance, capacitance_m3_Pa=capacitance)


def used(entries: list[Entry], build) -> list[Entry]:
    """The entries that ``build(symbols by name)`` (an SX expression) depends on."""
    symbols = {entry.name: ca.SX.sym(entry.name) for entry in entries}
    expression = build(symbols)
    return [entry for entry in entries if ca.depends_on(expression, symbols[entry.name])]


def check_vector(names, bounds, vector) -> list[float]:
    """The vector as floats if it has one value per name, each inside its range; else one line saying which."""
    values = [float(value) for value in vector]
    if len(values) != len(names):
        raise ParameterError(f"the parameter vector has {len(values)} values; this step takes {len(names)} "
                             f"({', '.join(names)})")
    for name, bound, value in zip(names, bounds, values):
        try:
            bound.check(value)
        except ParameterError as error:
            raise ParameterError(f"parameter {name}: {error}") from None
    return values
