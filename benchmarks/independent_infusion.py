"""Infusion recordings made without the project's models: an independent method-of-lines generator.

Written from the published formulation only, with numpy, scipy and pandas; it imports nothing from
``bio2haptic`` or ``tissue_models``. The physics is the spherical poroelastic cavity problem
(Basser 1992, Microvasc Res 44:143; Smith & García 2009, J Biomech 42:2017): tissue
dilatation e = p/H, H = E(1−ν)/((1+ν)(1−2ν)), Darcy flow with κ = κ0·exp(M·e) (Lai & Mow
1980; used for brain by Chen & Sarntinoranont 2007), an elastic cavity wall of compliance
πa³/G, G = E/(2(1+ν)) (Lamé), drained at r = b. The discretisation differs from the
library's finite volumes with Kirchhoff fluxes: finite differences on a grid uniform in
s = ln(r/a), where the PDE reads (1/H)·∂p/∂t = r⁻³·∂s(r·(κ/μ)·∂s p), face permeability at
the mean strain of its two nodes, a one-sided second-order flux at the cavity, scipy's BDF.

Effects, each in another author's form than the library's:

- ``backflow``: a power-law leak along the cannula track, Q_b = G_n·(p − p_open)^n, n drawn in
  0.5-2.5 (n = 0.5 orifice flow, 1 Poiseuille flow in a fixed annular gap, > 1 a gap that
  opens with the pressure as in the cubic law of fracture flow, Witherspoon et al. 1980, Water
  Resour Res 16:1016); reflux along the catheter itself: Morrison et al. 1999, Am J Physiol
  277:R1218;
- ``tissue_viscoelasticity``: the whole solid (bulk and cavity wall) a standard linear solid:
  the strain creeps by a fraction φ of its elastic value with time τ (Zener 1948; minute-scale
  relaxation of brain: Cheng & Bilston 2007, J Biomech 40:117; Budday et al. 2017, Acta
  Biomater 48:319), the permeability following the total strain;
- ``line_compliance``: syringe and tubing compliance feeding the tip through the cannula's
  Poiseuille resistance (R = 8μL/(πr⁴)); the sensor is on the line;
- ``sensor_drift``: an exponential warm-up drift of the transducer, d·(1 − exp(−t/τ_d)).

Noise: white plus AR(1) (ρ 0.8-0.95), quantised to 1 Pa; the SNR is measured on the
recording: RMS of (recording with the effect − recording without it) over the noise σ.
``benchmarks/diagnose_independent.py --kind infusion`` diagnoses them.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
import pandas as pd
from scipy.integrate import solve_ivp
from scipy.sparse import bmat, diags, eye, lil_matrix

# (low, high) of each nominal quantity, drawn log-uniformly (ν uniformly).
RANGES = {
    "permeability_m2": (1e-18, 1e-16),  # brain white matter from microstructure (Vidotto et al. 2021, PNAS)
    "youngs_modulus_Pa": (500.0, 20e3),  # brain 0.5-3 kPa (Budday et al. 2015, 2017) to stiff gel phantoms
    "poisson_ratio": (0.3, 0.45),  # drained brain 0.35-0.45 (Basser 1992; REFERENCES: to verify per region)
    "cavity_radius_m": (0.1e-3, 0.5e-3),  # 32 G (0.12 mm) to 1 mm catheters (Morrison et al. 1999)
    "outer_radius_m": (20e-3, 40e-3),  # modelling choice: a fraction of a human brain's size
    "strain_coefficient_M": (2.0, 20.0),  # no brain value verified; the library's set uses 10
    "fluid_viscosity_Pa_s": (0.69e-3, 1.0e-3),  # water at 37 °C to 20 °C (International Critical Tables)
    "flow_m3_s": (0.5e-9 / 60, 5e-9 / 60),  # 0.5-5 uL/min, convection-enhanced delivery rates (Morrison 1999)
}
NOISE_SHARE = (0.003, 0.02)  # noise σ as a share of the plateau pressure
QUANTUM_PA = 1.0  # a 16-bit converter over about ±32 kPa
DT_S = 2.0
DURATION_S = 1200.0
EFFECTS = ("backflow", "line_compliance", "tissue_viscoelasticity", "sensor_drift")


@dataclass(frozen=True)
class Tissue:
    permeability_m2: float
    youngs_modulus_Pa: float
    poisson_ratio: float
    cavity_radius_m: float
    outer_radius_m: float
    strain_coefficient_M: float
    fluid_viscosity_Pa_s: float

    @property
    def aggregate_modulus_Pa(self) -> float:
        E, nu = self.youngs_modulus_Pa, self.poisson_ratio
        return E * (1 - nu) / ((1 + nu) * (1 - 2 * nu))

    @property
    def shear_modulus_Pa(self) -> float:
        return self.youngs_modulus_Pa / (2 * (1 + self.poisson_ratio))

    def steady_tip_pressure_Pa(self, flow_m3_s: float) -> float:
        """Closed form of the steady state (Kirchhoff transform): p = (H/M)·ln(1 + M·p_lin/H)."""
        a, b = self.cavity_radius_m, self.outer_radius_m
        linear = flow_m3_s * self.fluid_viscosity_Pa_s / (4 * np.pi * self.permeability_m2) * (1 / a - 1 / b)
        H, M = self.aggregate_modulus_Pa, self.strain_coefficient_M
        return linear if M == 0 else H / M * np.log1p(M * linear / H)


@dataclass(frozen=True)
class Effects:
    """The concealed physics; a parameter of 0 switches its effect off."""

    leak_coefficient: float = 0.0  # G_n [m^3/s/Pa^n]
    leak_exponent: float = 1.0
    leak_opening_Pa: float = 0.0
    creep_fraction: float = 0.0  # φ: long-term strain (1 + φ) times the elastic one
    creep_time_s: float = 100.0
    line_compliance_m3_Pa: float = 0.0
    line_resistance_Pa_s_m3: float = 1e12
    drift_Pa: float = 0.0
    drift_time_s: float = 300.0


def solve(tissue: Tissue, effects: Effects, times_s, flow_times_s, flows_m3_s, *, cells: int = 120,
          rtol: float = 1e-7) -> np.ndarray:
    """Pressure at the sensor [Pa] at ``times_s`` for a piecewise-constant pump program.

    ``flows_m3_s[k]`` runs from ``flow_times_s[k]`` to the next time (the last to the end).
    Unknowns: p at the grid nodes 0..N−1 (node 0 is the cavity, node N = b drained), then the
    creep strains of the nodes and of the wall (if φ > 0), then the line (if C_line > 0).
    """
    a, b = tissue.cavity_radius_m, tissue.outer_radius_m
    H, G = tissue.aggregate_modulus_Pa, tissue.shear_modulus_Pa
    M, k0 = tissue.strain_coefficient_M, tissue.permeability_m2 / tissue.fluid_viscosity_Pa_s
    ds = np.log(b / a) / cells
    s = np.arange(cells + 1) * ds
    r, r_face = a * np.exp(s), a * np.exp(s[:-1] + 0.5 * ds)
    wall = np.pi * a**3 / G
    creep, line = effects.creep_fraction > 0, effects.line_compliance_m3_Pa > 0
    n = cells
    size = n + (n if creep else 0) + (1 if line else 0)
    smooth = max(1.0, 0.01 * effects.leak_opening_Pa)  # softplus width of the leak's onset

    def rhs(t, y, flow):
        p = np.append(y[:n], 0.0)
        v = y[n:2 * n] if creep else np.zeros(n)
        strain = np.append(p[:n] / H + v, 0.0)
        face_k = k0 * np.exp(M * 0.5 * (strain[:-1] + strain[1:]))
        flux = r_face * face_k * np.diff(p)  # r·k·∂s p at the faces (times ds)
        dydt = np.zeros(size)
        v_rate = (effects.creep_fraction * p[:n] / H - v) / effects.creep_time_s if creep else np.zeros(n)
        # interior nodes: (1/H) ṗ + v̇ = r⁻³ ∂s(r k ∂s p)
        dydt[1:n] = H * ((flux[1:] - flux[:-1]) / (r[1:n] ** 3 * ds**2) - v_rate[1:])
        # the cavity: the wall's compliance (creeping like the solid) takes what the tissue does not
        k_wall = k0 * np.exp(M * strain[0])
        into_tissue = -4 * np.pi * a * k_wall * (-3 * p[0] + 4 * p[1] - p[2]) / (2 * ds)
        inflow = flow
        if line:
            inflow = (y[-1] - p[0]) / effects.line_resistance_Pa_s_m3
            dydt[-1] = (flow - inflow) / effects.line_compliance_m3_Pa
        leak = 0.0
        if effects.leak_coefficient > 0:
            excess = smooth * np.logaddexp(0.0, (p[0] - effects.leak_opening_Pa) / smooth)
            leak = effects.leak_coefficient * excess**effects.leak_exponent
        dydt[0] = (inflow - into_tissue - leak) / wall - H * v_rate[0]
        if creep:
            dydt[n:2 * n] = v_rate
        return dydt

    # tridiagonal couplings between neighbours, each block with itself and the others on its node
    bands = [np.ones(n - 1), np.ones(n), np.ones(n - 1)]
    pattern = diags(bands, [-1, 0, 1], shape=(n, n)).tolil()
    pattern[0, 2] = 1
    blocks = [[pattern, pattern if creep else None]]  # the face permeability sees the creep strains too
    if creep:
        blocks.append([eye(n), eye(n)])
    sparsity = bmat(blocks).tolil() if creep else pattern
    if line:
        grown = lil_matrix((size, size))
        grown[:size - 1, :size - 1] = sparsity
        grown[size - 1, size - 1] = grown[size - 1, 0] = grown[0, size - 1] = 1
        sparsity = grown
    times = np.asarray(times_s, dtype=float)
    out = np.zeros(times.size)
    y = np.zeros(size)
    edges = list(flow_times_s) + [times[-1]]
    for k, flow in enumerate(flows_m3_s):
        start, end = float(edges[k]), float(edges[k + 1])
        if end <= start:
            continue
        inside = (times >= start) & ((times < end) | (k == len(flows_m3_s) - 1))
        grid = times[inside]
        extra = not grid.size or grid[-1] != end
        grid = np.append(grid, end) if extra else grid  # the state at the change carries on
        solution = solve_ivp(rhs, (start, end), y, method="BDF", t_eval=grid, args=(float(flow),),
                             rtol=rtol, atol=1e-6, jac_sparsity=sparsity)
        if not solution.success:
            raise RuntimeError(f"independent infusion solver failed: {solution.message}")
        out[inside] = solution.y[-1 if line else 0, :grid.size - extra]
        y = solution.y[:, -1]
    return out + effects.drift_Pa * (1 - np.exp(-times / effects.drift_time_s))


@dataclass(frozen=True)
class Case:
    label: tuple  # concealed effects, () for a null
    seed: int
    tissue: Tissue = field(repr=False)
    effects: Effects = field(repr=False)
    flow_m3_s: float
    on_s: float

    @property
    def answer(self) -> str:
        return "+".join(sorted(self.label)) or "none"


def _log_uniform(rng, low_high):
    low, high = low_high
    return float(np.exp(rng.uniform(np.log(low), np.log(high))))


def draw(label: tuple, seed: int) -> Case:
    rng = np.random.default_rng(seed)
    values = {name: (float(rng.uniform(*span)) if name == "poisson_ratio" else _log_uniform(rng, span))
              for name, span in RANGES.items()}
    flow = values.pop("flow_m3_s")
    tissue = Tissue(**values)
    plateau = tissue.steady_tip_pressure_Pa(flow)
    effects = Effects()
    if "backflow" in label:  # a leak diverting 10-40 % of the flow at the plateau, opening below it
        exponent = float(rng.uniform(0.5, 2.5))
        opening = float(rng.uniform(0.3, 0.7)) * plateau
        coefficient = float(rng.uniform(0.1, 0.4)) * flow / (plateau - opening) ** exponent
        effects = replace(effects, leak_coefficient=coefficient, leak_exponent=exponent, leak_opening_Pa=opening)
    if "tissue_viscoelasticity" in label:
        effects = replace(effects, creep_fraction=float(rng.uniform(0.3, 2.0)),
                          creep_time_s=_log_uniform(rng, (30.0, 300.0)))
    if "line_compliance" in label:  # 0.1-1 uL/kPa of a stiff syringe and short tubing (estimate); cannulas of 0.1-0.2 mm bore, 5-10 cm
        effects = replace(effects, line_compliance_m3_Pa=_log_uniform(rng, (1e-13, 1e-12)),
                          line_resistance_Pa_s_m3=_log_uniform(rng, (3e11, 3e12)))
    if "sensor_drift" in label:
        effects = replace(effects, drift_Pa=float(rng.choice([-1, 1]) * rng.uniform(0.03, 0.1) * plateau),
                          drift_time_s=float(rng.uniform(100.0, 600.0)))
    return Case(tuple(sorted(label)), seed, tissue, effects, flow, float(rng.uniform(300.0, 700.0)))


def program(case: Case, holdout: bool):
    """Pump program (change times [s], flows [m^3/s]): one infusion, or a two-step one for the held-out run."""
    if holdout:
        return [0.0, 100.0, 350.0, 650.0], [0.0, 0.5 * case.flow_m3_s, 1.5 * case.flow_m3_s, 0.0]
    return [0.0, case.on_s], [case.flow_m3_s, 0.0]


def recordings(case: Case, noiseless: bool = False) -> tuple[pd.DataFrame, pd.DataFrame, float, tuple | None]:
    """(recording, held-out recording, SNR measured on the recording, effect window [s] or None).

    ``noiseless``: the same recordings without their noise (drawn all the same, so the effects
    stay those of the noisy ones).
    """
    rng = np.random.default_rng(case.seed + 1)
    t = np.arange(0.0, DURATION_S + DT_S / 2, DT_S)
    sigma = float(rng.uniform(*NOISE_SHARE)) * case.tissue.steady_tip_pressure_Pa(case.flow_m3_s)
    rho = float(rng.uniform(0.8, 0.95))
    tables, snr, window = [], float("nan"), None
    for holdout in (False, True):
        times, flows = program(case, holdout)
        affected = solve(case.tissue, case.effects, t, times, flows)
        noise = _noise(rng, t.size, sigma, rho)
        measured = affected if noiseless else QUANTUM_PA * np.round((affected + noise) / QUANTUM_PA)
        if not holdout:
            if case.label:
                clean = solve(case.tissue, Effects(), t, times, flows)
                effect = affected - clean
                snr = float(np.sqrt(np.mean(effect**2)) / np.std(noise))
                active = np.abs(effect) > 0.1 * np.abs(effect).max()
                window = (float(t[np.argmax(active)]), float(t[active.size - 1 - np.argmax(active[::-1])]))
        pump = np.asarray(flows)[np.searchsorted(times, t, side="right") - 1]
        tables.append(pd.DataFrame({"t_s": t, "Q_m3_s": pump, "p_Pa": measured}))
    return tables[0], tables[1], snr, window


def _noise(rng, samples: int, sigma: float, rho: float) -> np.ndarray:
    """Half the variance white, half AR(1) with coefficient ρ."""
    innovations = rng.normal(0.0, sigma * np.sqrt(0.5) * np.sqrt(1 - rho**2), samples)
    coloured = np.zeros(samples)
    for i in range(1, samples):
        coloured[i] = rho * coloured[i - 1] + innovations[i]
    return rng.normal(0.0, sigma * np.sqrt(0.5), samples) + coloured


# Two effects at once, after the singles (seeds 9024-9026): the identifiable ones of the singles
PAIRS = (("backflow", "sensor_drift"), ("sensor_drift", "tissue_viscoelasticity"),
         ("backflow", "tissue_viscoelasticity"))


def case_set(nulls: int = 8, per_effect: int = 4, first_seed: int = 9000) -> list[Case]:
    """The fixed list: nulls, each effect alone, then the :data:`PAIRS`."""
    plan = [()] * nulls + [(name,) for name in EFFECTS for _ in range(per_effect)] + list(PAIRS)
    return [draw(label, first_seed + i) for i, label in enumerate(plan)]
