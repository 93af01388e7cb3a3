"""The kinds of recording bio2haptic reads and diagnoses: one entry per kind, every table read from here.

A kind names its columns (unit-suffixed, as recordings carry them), the measured signal,
the model module that declares its mechanisms (``CATALOGUE``) and the diagnosis subject
that drives that model. Adding a kind is one entry here plus its subject
(docs/architecture.md, "Add a kind").
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass

from kernel.mechanisms import Catalogue
from kernel.validation import ParameterError


@dataclass(frozen=True)
class Kind:
    """One recording kind: its columns, its measured signal, its model and its diagnosis subject.

    Attributes
    ----------
    name : str
    required : tuple of str
        Columns every recording of the kind has (unit-suffixed, e.g. ``t_s``).
    alternatives : tuple of tuple of str
        Groups of which at least one column must be present.
    measured, measured_unit : str
        The column a model predicts and its unit.
    model : str
        The module declaring the model's mechanisms.
    subject : str
        The class in :mod:`bio2haptic.diagnose.subjects`.
    docs : str
        The page whose mechanism table is the catalogue's.
    """

    name: str
    required: tuple[str, ...]  # columns every recording of the kind has
    alternatives: tuple[tuple[str, ...], ...]  # of each group, at least one column
    measured: str  # the column a model predicts
    measured_unit: str
    model: str  # the module declaring the model's mechanisms
    subject: str  # the class in bio2haptic.diagnose.subjects
    docs: str  # the page whose mechanism table is the catalogue's (between <!-- mechanisms:NAME --> markers)

    def catalogue(self) -> Catalogue:
        """The model's mechanisms, as its module declares them now."""
        return importlib.import_module(self.model).CATALOGUE

    def columns(self) -> str:
        """The columns in words, for messages: 't_s, F_N, u_V or i_A'."""
        return ", ".join([*self.required, *(" or ".join(group) for group in self.alternatives)])


KINDS = {kind.name: kind for kind in (
    Kind("infusion", ("t_s", "Q_m3_s", "p_Pa"), (), "p_Pa", "Pa", "tissue_models.infusion", "InfusionSubject",
         "docs/infusion-model.md"),
    Kind("needle", ("t_s", "z_m", "F_N"), (), "F_N", "N", "tissue_models.needle", "NeedleSubject",
         "docs/needle-model.md"),
    Kind("actuator", ("t_s", "T_Nmm"), (("alpha", "i_A"),), "T_Nmm", "N·mm", "bio2haptic.actuator.plant",
         "ActuatorSubject", "docs/actuator-model.md"),
    Kind("damper", ("t_s", "F_N"), (("u_V", "i_A"), ("x_m", "v_m_s")), "F_N", "N", "bio2haptic.actuator.damper",
         "DamperSubject", "docs/diagnosis.md"),
)}


def kind_named(name: str) -> Kind:
    """The kind called ``name``, else a ParameterError listing the kinds."""
    if name not in KINDS:
        raise ParameterError(f"kind must be one of {list(KINDS)}, got {name!r}")
    return KINDS[name]
