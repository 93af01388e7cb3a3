"""Needle insertion recordings made without the project's models: an Okamura-type generator.

Written from the published model forms only, with numpy; it imports nothing from
``bio2haptic`` or ``tissue_models``, so the diagnosis meets forms and magnitudes it was not
built from:

- contact: f = a1·δ + a2·δ², δ = z − z_s, until f reaches a fixed rupture force F_r
  (Okamura, Simone & O'Leary 2004, IEEE TBME 51:1707; Simone & Okamura 2002, ICRA);
  optionally a viscous contact term c·δ·δ̇ (the Kelvin–Voigt limit of the branch of
  Mahvash & Dupont 2010, IEEE TBME 57:934);
- after the puncture: a constant cutting force while the needle advances, plus shaft
  friction ∝ inserted length with the Karnopp stick band (Karnopp 1985; Okamura 2004):
  F_fr = C·L·sgn(v) for |v| > Δv, held at its last value inside the band;
- retraction: friction only, −C·L (the tip no longer cuts);
- noise: white plus AR(1) (ρ drawn in 0.8-0.95), a sensor offset.

Magnitudes are drawn per tissue class over ranges quoted for that class (each range's
source in :data:`TISSUES`; ranges marked "to verify" are commonly quoted values whose
paper still has to be read).

Concealed effects (:class:`Effects`), each in another form than the library's and named by
the library mechanism it should be diagnosed as:

- ``velocity_dependent_friction``: friction per length rising as a power of the speed,
  (C + D·(|v|/v_ref)^m)·L with m 0.3-0.7 (the library's term is linear, b·|v|·L); the
  needle-tissue friction coefficient rises with the insertion speed (ASME MSEC 2021,
  V001T03A008, abstract: 0.12-0.34, rising with velocity, falling with pressure); a power
  law below 1 is the shear-thinning film of Herschel–Bulkley form, m to verify;
- ``tissue_relaxation``: a power-law (fractional) relaxation of the held force,
  F_h·(1 − g·(1 − (1 + t/t0)^(−α))), α 0.1-0.4 (fractional viscoelasticity of brain
  tissue: Kohandel et al. 2005, Phys Med Biol 50:2799, to verify; the library's is a
  two-term Prony series);
- ``extra_membrane``: a second layer boundary deeper in, a linear spring F_2·δ/δ_2 that
  ruptures at the fixed force F_2 after δ_2 of dimpling (Okamura et al. 2004's a1 term
  alone; the library's extra membrane is quadratic);
- ``sensor_drift``: a thermal warm-up of the load cell approaching a level exponentially,
  d·(1 − exp(−t/τ)), τ 5-30 s (first-order heating; the library's drift is a slope).

Each effect is linear in its amplitude (D, g, F_2, d), which is scaled so that the SNR
measured on the recording, RMS(recording with the effect − without it) / σ of the noise,
hits a target (in a pair, each effect alone hits it; the pair's SNR is measured). The insertion program has two speeds and a hold (:data:`MAIN`); the
held-out recording is the same tissue, sensor and effects under another program
(:data:`HELD_OUT`: the speeds in the other order, a shorter hold, a slower retraction).
``benchmarks/diagnose_independent.py --kind needle`` diagnoses them.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
import pandas as pd

# (low, high) of each quantity, drawn log-uniformly (share and fractions uniformly).
TISSUES = {
    # brain with a ~1 mm needle: pia/arachnoid rupture 0.03-0.22 N (Marcus et al. 2014, checked abstract);
    # tool-tissue forces 0.01-0.59 N on brain phantoms (Aggravi et al. 2016, checked abstract); friction
    # per length up to ~7 N/m as in the reported independent set; dimpling before puncture 1-5 mm (to verify,
    # Casanova et al. 2014 rat brain insertions)
    "brain": {"rupture_N": (0.03, 0.25), "deflection_m": (1e-3, 5e-3), "cutting_N": (0.005, 0.05),
              "friction_N_m": (0.5, 10.0), "depth_m": (15e-3, 40e-3), "speed_m_s": (0.5e-3, 3e-3)},
    # bovine / porcine liver: capsule puncture of order 0.5-1.5 N after 5-15 mm of dimpling, cutting
    # 0.1-0.9 N, friction growing to ~0.5-1 N over 40-60 mm (Okamura et al. 2004; Simone & Okamura 2002;
    # Maurin et al. 2004 in vivo porcine liver; to verify against their tables)
    "liver": {"rupture_N": (0.3, 1.5), "deflection_m": (4e-3, 15e-3), "cutting_N": (0.1, 0.9),
              "friction_N_m": (5.0, 40.0), "depth_m": (20e-3, 50e-3), "speed_m_s": (1e-3, 5e-3)},
    # gelatin / agarose phantoms: puncture 0.05-1 N, friction 5-50 N/m for 1-2 mm needles (van Gerwen,
    # Dankelman & van den Dobbelsteen 2012, Med Eng Phys 34:665 review; to verify per phantom)
    "phantom": {"rupture_N": (0.05, 1.0), "deflection_m": (2e-3, 10e-3), "cutting_N": (0.02, 0.3),
                "friction_N_m": (5.0, 50.0), "depth_m": (15e-3, 40e-3), "speed_m_s": (1e-3, 10e-3)},
}
STICK_BAND_M_S = 2e-5  # Karnopp band: below any insertion speed
ACCEL_M_S2 = 0.02  # of the insertion stage
REFERENCE_SPEED_M_S = 1e-3  # v_ref of the speed-dependent friction
DT_S = 0.01  # 100 Hz, as the recordings of the issue
NOISE_SHARE = (0.005, 0.02)  # noise σ as a share of the peak force


@dataclass(frozen=True)
class Insertion:
    tissue: str
    seed: int
    surface_m: float  # where the tissue surface is in the recording's depth coordinate
    rupture_N: float
    deflection_m: float
    linear_share: float  # a1·δ_r / F_r
    viscous_contact_N_s_m2: float
    cutting_N: float
    friction_N_m: float
    depth_m: float
    speed_m_s: float
    hold_s: float


def _log_uniform(rng, low_high):
    low, high = low_high
    return float(np.exp(rng.uniform(np.log(low), np.log(high))))


def draw(tissue: str, seed: int) -> Insertion:
    rng = np.random.default_rng(seed)
    ranges = TISSUES[tissue]
    return Insertion(tissue, seed, surface_m=float(rng.uniform(0.0, 5e-3)),
                     rupture_N=_log_uniform(rng, ranges["rupture_N"]),
                     deflection_m=_log_uniform(rng, ranges["deflection_m"]),
                     linear_share=float(rng.uniform(0.0, 1.0)),
                     viscous_contact_N_s_m2=float(rng.choice([0.0, _log_uniform(rng, (1e2, 1e4))])),
                     cutting_N=_log_uniform(rng, ranges["cutting_N"]),
                     friction_N_m=_log_uniform(rng, ranges["friction_N_m"]),
                     depth_m=_log_uniform(rng, ranges["depth_m"]), speed_m_s=_log_uniform(rng, ranges["speed_m_s"]),
                     hold_s=float(rng.uniform(2.0, 8.0)))


@dataclass(frozen=True)
class Program:
    """Insert-hold-retract: insertion speeds (as multiples of the drawn speed) over equal shares of
    the travel, a hold (a multiple of the drawn hold), a retraction speed (a multiple)."""

    insert_speeds: tuple
    hold_factor: float
    retract_speed: float


# Two speeds in one insertion so that friction ∝ length and friction rising with speed differ
# (many labs insert at 2-3 speeds); a hold of 6-24 s as in insert-hold-retract tests, long enough for a
# relaxation to show over the whole record; the held-out run swaps the speeds, holds half as long, retracts slower.
MAIN = Program((1.0, 2.5), 3.0, 2.0)
HELD_OUT = Program((2.5, 1.0), 1.5, 1.0)


@dataclass(frozen=True)
class Effects:
    """The concealed physics; an amplitude (the first of each group) of 0 switches its effect off."""

    friction_speed_N_m: float = 0.0  # D: friction per length added at v_ref
    friction_speed_exponent: float = 0.5  # m
    relaxation_share: float = 0.0  # g: the share of the held force that power-law relaxation can remove
    relaxation_exponent: float = 0.2  # α
    relaxation_time_s: float = 0.5  # t0
    membrane_force_N: float = 0.0  # F_2
    membrane_depth_m: float = 0.0  # below the tissue surface
    membrane_dimpling_m: float = 2e-3  # δ_2
    drift_N: float = 0.0  # d
    drift_time_s: float = 20.0  # τ


AMPLITUDES = {"velocity_dependent_friction": "friction_speed_N_m", "tissue_relaxation": "relaxation_share",
              "extra_membrane": "membrane_force_N", "sensor_drift": "drift_N"}
EFFECTS = tuple(AMPLITUDES)
MAX_RELAXATION_SHARE = 0.9  # a larger g would leave almost no force at the end of a hold


def _stroke(start: float, end: float, speeds, accel: float) -> np.ndarray:
    """Depths of one stroke at DT_S: speed-limited per share of the travel, accelerating and braking at ``accel``."""
    distance, sign = abs(end - start), np.sign(end - start)
    travelled, v, out = 0.0, 0.0, [start]
    while travelled < distance:
        segment = min(int(travelled / distance * len(speeds)), len(speeds) - 1)
        target = min(speeds[segment], np.sqrt(2.0 * accel * (distance - travelled)))
        v = min(target, v + accel * DT_S) if target >= v else target
        travelled = min(distance, travelled + max(v, 1e-6) * DT_S)  # a floor: the first step (v = 0) moves too
        out.append(start + sign * travelled)
    return np.array(out)


def motion(insertion: Insertion, program: Program | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Rest, insert to the depth, hold, retract to the start, rest.

    Without a program: one speed, a trapezoidal profile (20 mm/s²), the drawn hold.
    """
    if program is not None:
        start, end = -2e-3, insertion.surface_m + insertion.depth_m
        rest = np.full(int(round(1.0 / DT_S)), start)
        inserting = _stroke(start, end, [k * insertion.speed_m_s for k in program.insert_speeds], ACCEL_M_S2)
        hold = np.full(int(round(program.hold_factor * insertion.hold_s / DT_S)), end)
        retracting = _stroke(end, start, [program.retract_speed * insertion.speed_m_s], ACCEL_M_S2)
        z = np.concatenate([rest, inserting, hold, retracting, rest])
        return np.arange(z.size) * DT_S, z
    accel, speed = ACCEL_M_S2, insertion.speed_m_s
    start, end = -2e-3, insertion.surface_m + insertion.depth_m
    distance = end - start
    ramp = speed / accel
    cruise = distance / speed - ramp
    move_s = 2 * ramp + cruise
    t = np.arange(0.0, 1.0 + move_s + insertion.hold_s + move_s + 1.0, DT_S)

    def travelled(tau):
        tau = np.clip(tau, 0.0, move_s)
        return np.where(tau < ramp, 0.5 * accel * tau**2,
                        np.where(tau < ramp + cruise, 0.5 * speed * ramp + speed * (tau - ramp),
                                 distance - 0.5 * accel * (move_s - tau) ** 2))

    back = 1.0 + move_s + insertion.hold_s
    z = start + travelled(t - 1.0) - np.where(t > back, travelled(t - back), 0.0)
    return t, z


def force(insertion: Insertion, t: np.ndarray, z: np.ndarray, effects: Effects = Effects()) -> np.ndarray:
    """The noise-free axial force of the Okamura-type model with ``effects`` [N] (the sensor's drift aside)."""
    a1 = insertion.linear_share * insertion.rupture_N / insertion.deflection_m
    a2 = (1.0 - insertion.linear_share) * insertion.rupture_N / insertion.deflection_m**2
    v = np.gradient(z, t)
    out = np.zeros_like(z)
    punctured, membrane = False, effects.membrane_force_N > 0
    held_N, held_since_s = 0.0, None
    for i in range(z.size):
        delta = z[i] - insertion.surface_m
        if not punctured:
            if delta <= 0.0:
                continue
            contact = a1 * delta + a2 * delta**2 + insertion.viscous_contact_N_s_m2 * delta * max(v[i], 0.0)
            if contact >= insertion.rupture_N and v[i] > 0:
                punctured = True
            else:
                out[i] = contact
                continue
        length = max(delta, 0.0)
        per_length = insertion.friction_N_m + effects.friction_speed_N_m * (
            abs(v[i]) / REFERENCE_SPEED_M_S) ** effects.friction_speed_exponent
        if abs(v[i]) > STICK_BAND_M_S:
            held_since_s = None
        if v[i] > STICK_BAND_M_S:
            tip = insertion.cutting_N
            if membrane and delta > effects.membrane_depth_m:
                pressed = effects.membrane_force_N * (delta - effects.membrane_depth_m) / effects.membrane_dimpling_m
                if pressed >= effects.membrane_force_N:
                    membrane = False  # ruptured: the tip cuts on
                else:
                    tip += pressed
            out[i] = tip + per_length * length
        elif v[i] < -STICK_BAND_M_S:
            out[i] = -per_length * length
        else:  # stick: the force is held, relaxing as a power law with the effect
            if held_since_s is None:
                held_N, held_since_s = (out[i - 1] if i else 0.0), t[i]
            decay = 1.0 - (1.0 + (t[i] - held_since_s) / effects.relaxation_time_s) ** (-effects.relaxation_exponent)
            out[i] = held_N * (1.0 - effects.relaxation_share * decay)
    return out


def drift(effects: Effects, t: np.ndarray) -> np.ndarray:
    """The load cell's warm-up drift [N], from the recording's start."""
    return effects.drift_N * -np.expm1(-t / effects.drift_time_s)


def _noise(rng, samples: int, sigma: float) -> np.ndarray:
    """Half the variance white, half AR(1) with ρ drawn in 0.8-0.95."""
    rho = float(rng.uniform(0.8, 0.95))
    innovations = rng.normal(0.0, sigma * np.sqrt(0.5) * np.sqrt(1 - rho**2), samples)
    coloured = np.zeros(samples)
    for i in range(1, samples):
        coloured[i] = rho * coloured[i - 1] + innovations[i]
    return rng.normal(0.0, sigma * np.sqrt(0.5), samples) + coloured


def recording(insertion: Insertion) -> pd.DataFrame:
    """A null recording at one speed (the motion without a program)."""
    rng = np.random.default_rng(insertion.seed + 1)
    t, z = motion(insertion)
    clean = force(insertion, t, z)
    sigma = float(rng.uniform(*NOISE_SHARE)) * float(np.max(np.abs(clean)))
    measured = clean + _noise(rng, t.size, sigma) + rng.uniform(-0.05, 0.05) * clean.max()
    return pd.DataFrame({"t_s": t, "z_m": z, "F_N": measured})


def null_set(cases: int, first_seed: int = 7000) -> list[Insertion]:
    names = list(TISSUES)
    return [draw(names[i % len(names)], first_seed + i) for i in range(cases)]


@dataclass(frozen=True)
class Case:
    label: tuple  # library names of the concealed effects, () for a null
    seed: int
    target_snr: float | None
    insertion: Insertion = field(repr=False)
    effects: Effects = field(repr=False)  # shapes drawn, amplitudes 1 (scaled to the target SNR by `recordings`)

    @property
    def answer(self) -> str:
        return "+".join(sorted(self.label)) or "none"


def draw_case(label: tuple, tissue: str, seed: int, target_snr: float | None = None) -> Case:
    insertion = draw(tissue, seed)
    rng = np.random.default_rng(seed + 2)
    effects = Effects()
    if "velocity_dependent_friction" in label:
        effects = replace(effects, friction_speed_N_m=1.0, friction_speed_exponent=float(rng.uniform(0.3, 0.7)))
    if "tissue_relaxation" in label:
        effects = replace(effects, relaxation_share=1.0, relaxation_exponent=float(rng.uniform(0.1, 0.4)),
                          relaxation_time_s=_log_uniform(rng, (0.1, 1.0)))
    if "extra_membrane" in label:  # between the first puncture and the end, with room for its dimpling
        dimpling = _log_uniform(rng, (1e-3, 3e-3))
        room = insertion.depth_m - insertion.deflection_m - 2 * dimpling
        effects = replace(effects, membrane_force_N=1.0, membrane_dimpling_m=dimpling,
                          membrane_depth_m=insertion.deflection_m + float(rng.uniform(0.3, 0.7)) * max(room, 0.0))
    if "sensor_drift" in label:
        effects = replace(effects, drift_N=float(rng.choice([-1.0, 1.0])), drift_time_s=float(rng.uniform(5.0, 30.0)))
    return Case(tuple(sorted(label)), seed, target_snr, insertion, effects)


def _reading(case: Case, effects: Effects, program: Program) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t, z = motion(case.insertion, program)
    return t, z, force(case.insertion, t, z, effects) + drift(effects, t)


def scaled(case: Case, noise_sigma_N: float) -> Effects:
    """The case's effects with each amplitude set so that it alone has the target SNR on the main program."""
    t, z, clean = _reading(case, Effects(), MAIN)
    effects = case.effects  # each labelled amplitude is ±1 here (the drift's sign), every other one 0
    for name in case.label:
        others = {AMPLITUDES[other]: 0.0 for other in case.label if other != name}
        unit = _reading(case, replace(case.effects, **others), MAIN)[2] - clean
        value = case.target_snr * noise_sigma_N / np.sqrt(np.mean(unit**2))  # the effects are linear in it
        if name == "tissue_relaxation":
            value = min(value, MAX_RELAXATION_SHARE)
        effects = replace(effects, **{AMPLITUDES[name]: getattr(case.effects, AMPLITUDES[name]) * value})
    return effects


def recordings(case: Case, noiseless: bool = False) -> tuple[pd.DataFrame, pd.DataFrame, float, tuple | None]:
    """(recording, held-out recording, SNR measured on the recording, effect window [s] or None).

    ``noiseless``: the same recordings without their noise (drawn all the same, so the sensor
    zeros and the effects stay those of the noisy ones).
    """
    rng = np.random.default_rng(case.seed + 1)
    t, z, clean = _reading(case, Effects(), MAIN)
    sigma = float(rng.uniform(*NOISE_SHARE)) * float(np.max(np.abs(clean)))
    noise = _noise(rng, t.size, sigma)
    effects = scaled(case, float(np.std(noise))) if case.label else Effects()
    snr, window = float("nan"), None
    tables = []
    for program in (MAIN, HELD_OUT):
        t, z, reading = _reading(case, effects, program)
        if program is MAIN:
            if case.label:
                effect = reading - clean
                snr = float(np.sqrt(np.mean(effect**2)) / np.std(noise))
                active = np.abs(effect) > 0.1 * np.abs(effect).max()
                window = (float(t[np.argmax(active)]), float(t[active.size - 1 - np.argmax(active[::-1])]))
        else:
            noise = _noise(rng, t.size, sigma)
        offset = rng.uniform(-0.05, 0.05) * float(np.max(np.abs(clean)))  # each recording its own sensor zero
        tables.append(pd.DataFrame({"t_s": t, "z_m": z, "F_N": reading + (0.0 if noiseless else noise) + offset}))
    return tables[0], tables[1], snr, window


SNRS = (0.5, 1.0, 2.0, 4.0, 8.0)
PAIRS = (("sensor_drift", "velocity_dependent_friction"), ("extra_membrane", "tissue_relaxation"),
         ("tissue_relaxation", "velocity_dependent_friction"))


def case_set(nulls: int = 10, first_seed: int = 7100) -> list[Case]:
    """The fixed list: nulls, each effect alone at each SNR of :data:`SNRS`, then :data:`PAIRS` (each
    effect of a pair at SNR 4 alone); tissues in turn."""
    plan = ([((), None)] * nulls + [((name,), snr) for name in EFFECTS for snr in SNRS]
            + [(pair, 4.0) for pair in PAIRS])
    names = list(TISSUES)
    return [draw_case(label, names[i % len(names)], first_seed + i, snr) for i, (label, snr) in enumerate(plan)]
