"""Closed-form solutions of the infusion model, used to verify the numerics.

All are for a spherical cavity of radius a in an infinite (or, for the steady states,
drained at b) biphasic medium; derivations in ``docs/infusion-model.md``.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.special import erfcx


def linear_plateau_Pa(flow_m3_s, viscosity_Pa_s, permeability_m2, cavity_radius_m, outer_radius_m=math.inf):
    """Steady tip pressure of the linear model, p_lin = Qμ/(4πκ0)·(1/a − 1/b) [Pa]."""
    return flow_m3_s * viscosity_Pa_s / (4.0 * math.pi * permeability_m2) * (
        1.0 / cavity_radius_m - 1.0 / outer_radius_m
    )


def rigid_cavity_pressure_Pa(t_s, flow_m3_s, viscosity_Pa_s, permeability_m2, aggregate_modulus_Pa,
                             cavity_radius_m, stop_s=math.inf):
    """p(a, t) for constant flux from t = 0 (stopping at ``stop_s``), rigid cavity wall.

    p = p_ss·[1 − erfcx(√(ct)/a)], p_ss = Qμ/(4πκ0·a), c = κ0·H/μ (Carslaw & Jaeger 1959,
    *Conduction of Heat in Solids*, §9.10, sphere with constant flux into an infinite
    medium). After the pump stops, the same solution delayed by ``stop_s`` is subtracted
    (superposition; the equation is linear).
    """
    t = np.asarray(t_s, dtype=float)
    a = cavity_radius_m
    plateau = linear_plateau_Pa(flow_m3_s, viscosity_Pa_s, permeability_m2, a)
    c = permeability_m2 * aggregate_modulus_Pa / viscosity_Pa_s

    def constant_flux(time):
        time = np.maximum(time, 0.0)
        return plateau * (1.0 - erfcx(np.sqrt(c * time) / a))

    return constant_flux(t) - np.where(t > stop_s, constant_flux(t - stop_s), 0.0)


def compliant_cavity_pressure_Pa(t_s, flow_m3_s, viscosity_Pa_s, permeability_m2, aggregate_modulus_Pa,
                                 shear_modulus_Pa, cavity_radius_m):
    """p(a, t) for constant flux from t = 0 into an elastic cavity, by numerical inverse Laplace.

    Transform of the linear problem with the flux condition
    Q/(4πa²) = w(a) + (a/(4G))·dp/dt:
    p̄(a, s) = (Q/(4πa²))·a / ( s·[ (κ0/μ)(1 + a√(s/c)) + s·a²/(4G) ] ),
    inverted with Talbot's method (mpmath, 30 significant digits).
    """
    try:
        import mpmath  # a verification dependency only: the test extra has it
    except ModuleNotFoundError:
        raise ModuleNotFoundError("compliant_cavity_pressure_Pa needs mpmath: pip install 'bio2haptic[test]'") from None
    a, mobility = cavity_radius_m, permeability_m2 / viscosity_Pa_s
    c = mobility * aggregate_modulus_Pa
    flux = flow_m3_s / (4.0 * math.pi * a**2)

    def transform(s):
        return flux * a / (s * (mobility * (1 + a * mpmath.sqrt(s / c)) + s * a**2 / (4 * shear_modulus_Pa)))

    with mpmath.workdps(30):
        return np.array([float(mpmath.invertlaplace(transform, float(t), method="talbot"))
                         for t in np.ravel(t_s)])


def nonlinear_plateau_Pa(flow_m3_s, viscosity_Pa_s, permeability_m2, aggregate_modulus_Pa, strain_coefficient_M,
                         cavity_radius_m, outer_radius_m=math.inf):
    """Steady tip pressure with κ = κ0·exp(M·p/H): p(a) = (H/M)·ln(1 + M·p_lin/H) [Pa].

    Kirchhoff transform of the steady equation r²κ(p)∂p/∂r = −Qμ/(4π) (Lai & Mow
    exponential permeability; cf. Chen & Sarntinoranont 2007, Ann Biomed Eng 35:2145).
    """
    p_lin = linear_plateau_Pa(flow_m3_s, viscosity_Pa_s, permeability_m2, cavity_radius_m, outer_radius_m)
    H, M = aggregate_modulus_Pa, strain_coefficient_M
    return (H / M) * math.log1p(M * p_lin / H)
