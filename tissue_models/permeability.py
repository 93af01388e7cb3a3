"""Permeability laws κ(e) of a biphasic tissue, as functions of pore pressure.

Each law gives the relative permeability k_rel = κ/κ0 and its Kirchhoff integral
Φ(p) = ∫_0^p k_rel(p') dp' [Pa]; with e = p/H (infinite-domain small-strain relation,
see ``docs/infusion-model.md``) both are functions of the pore pressure p alone.
Using Φ in the finite-volume fluxes makes the discrete steady state exact. The same
methods accept numpy arrays and CasADi symbols, so the numeric checks, the integrator
and any generated code share one definition.

Laws
----
``constant``     κ = κ0.
``exponential``  κ = κ0·exp(M·e)  (Lai & Mow 1980, Biorheology 17:111; used for brain by
                 Chen & Sarntinoranont 2007, Ann Biomed Eng 35:2145).
``holmes_mow``   κ = κ0·((J − φ0)/(1 − φ0))^α·exp(M(J² − 1)/2), J = 1 + e, φ0 the
                 referential solid volume fraction (Holmes & Mow 1990, J Biomech
                 23:1145; FEBio theory manual, "Holmes-Mow" permeability).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from kernel.validation import ParameterError

LAWS = ("constant", "exponential", "holmes_mow")

# Gauss–Legendre nodes on [0, 1] for the Holmes–Mow Kirchhoff integral (no closed form);
# 16 points integrate the smooth integrand to 4e-14 relative up to p = H (2e-6 at 2H, 2e-3 at 3H);
# tip pressures here stay below H.
_GL_X, _GL_W = np.polynomial.legendre.leggauss(16)
_GL_X = 0.5 * (_GL_X + 1.0)
_GL_W = 0.5 * _GL_W


def _ops(value):
    """The math namespace for ``value``: CasADi for symbols, numpy otherwise."""
    return ca if isinstance(value, (ca.SX, ca.MX, ca.DM)) else np


def _as_input(value):
    return value if _ops(value) is ca else np.asarray(value, dtype=float)


@dataclass(frozen=True)
class PermeabilityLaw:
    """κ(p)/κ0 for a tissue of aggregate modulus ``aggregate_modulus_Pa`` (H).

    Parameters
    ----------
    law : {"constant", "exponential", "holmes_mow"}
    aggregate_modulus_Pa : float
        H = E(1−ν)/((1+ν)(1−2ν)) [Pa], links pressure to dilatation, e = p/H.
    strain_coefficient_M : float
        M [-] of the exponential and Holmes–Mow laws.
    holmes_mow_alpha : float
        α [-] of the Holmes–Mow law.
    solid_fraction_0 : float
        φ0 [-], referential solid volume fraction (Holmes–Mow only).
    """

    law: str
    aggregate_modulus_Pa: float
    strain_coefficient_M: float = 0.0
    holmes_mow_alpha: float = 0.0
    solid_fraction_0: float = 0.0

    def __post_init__(self) -> None:
        if self.law not in LAWS:
            raise ParameterError(f"permeability law {self.law!r} is unknown; choose one of {LAWS}")

    def relative(self, pressure_Pa):
        """k_rel = κ(p)/κ0 [-]."""
        ops, pressure = _ops(pressure_Pa), _as_input(pressure_Pa)
        dilatation = pressure / self.aggregate_modulus_Pa
        if self.law == "constant":
            return 0.0 * dilatation + 1.0
        if self.law == "exponential":
            return ops.exp(self.strain_coefficient_M * dilatation)
        jacobian = 1.0 + dilatation
        phi0 = self.solid_fraction_0
        pore_ratio = ops.fmax((jacobian - phi0) / (1.0 - phi0), 1e-12)
        return pore_ratio**self.holmes_mow_alpha * ops.exp(
            0.5 * self.strain_coefficient_M * (jacobian * jacobian - 1.0)
        )

    def kirchhoff(self, pressure_Pa):
        """Φ(p) = ∫_0^p k_rel(p') dp' [Pa]."""
        ops, pressure = _ops(pressure_Pa), _as_input(pressure_Pa)
        M, H = self.strain_coefficient_M, self.aggregate_modulus_Pa
        if self.law == "constant" or (self.law == "exponential" and M == 0.0):
            return 1.0 * pressure
        if self.law == "exponential":
            return (H / M) * ops.expm1(M * pressure / H)
        return pressure * sum(float(w) * self.relative(pressure * float(x)) for x, w in zip(_GL_X, _GL_W))
