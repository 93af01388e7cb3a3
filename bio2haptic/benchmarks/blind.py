"""Blind test of the diagnosis: recordings with hidden effects, and a scorer.

Every case is fixed by its kind, label, effect size and seed before anything is
diagnosed; the diagnosis sees only the recordings (and the case's nominal model), never
the label. Each case is a recording plus a held-out recording of the same hidden physics
with another input.

Nuisances in every case: the nominal model's parameters off by up to ±30 % (log-uniform),
white plus AR(1) coloured noise (ρ = 0.9), a sensor offset and quantisation. Effect size
is set by the noise: σ = RMS(visible effect over the samples where it exceeds 10 % of its
peak) / SNR, the visible effect being what remains of the noise-free effect after a refit
of the nominal model's parameters (a part a parameter change explains is not missing
physics, so it cannot count towards the SNR).

Where possible an effect is generated with another functional form than the library's
(marked ``other form`` in :data:`EFFECT_FORMS`), so the test is not circular; effects
outside the library have ``unexplained`` as the right answer.

The module is long (about 490 lines) because each kind's generator states its hidden
effects in its own functional form, next to the scorer that reads the labels they set.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import pandas as pd

from bio2haptic.actuator import damper
from bio2haptic.actuator.plant import ActuatorModel
from tissue_models.infusion import DEFAULT_MECHANISMS as INFUSION_NOMINAL
from tissue_models.infusion import InfusionModel
from tissue_models.needle import NeedleModel, NeedleMotion
from tissue_models.schedules import FlowSchedule

from bio2haptic.diagnose.engine import Problem, diagnose
from bio2haptic.diagnose.recording import check_recording
from bio2haptic.diagnose.subjects import subject_for

SNRS = (0.5, 1.0, 2.0, 4.0, 8.0)
NULL_CASES = 13
PAIR_CASES = 4
OUTSIDE_CASES = 4
NUISANCE_SPREAD = 0.3
COLOURED_RHO = 0.9

EFFECT_FORMS = {
    "infusion": {"backflow": "other form: leak ∝ (p − p_open)^1.5",
                 "line_compliance": "library form, random compliance and resistance (a flow lag is not what a line does)",
                 "tissue_viscoelasticity": "library form, random fraction and time",
                 "sensor_drift": "other form: exponential warm-up drift",
                 "outside": "respiratory pressure oscillation (0.25 Hz)"},
    "needle": {"tissue_relaxation": "other form: power-law decay during the hold",
               "velocity_dependent_friction": "other form: friction ∝ depth·√speed",
               "extra_membrane": "other form: linear force ramp over 1 mm, rupture, exponential re-engagement dip",
               "sensor_drift": "other form: exponential warm-up drift",
               "outside": "hand tremor (6 Hz) superposed on the force"},
    "actuator": {"hysteresis": "library form, random share and threshold",
                 "rate_dependent_hysteresis": "library form, random rate time",
                 "field_lag": "other form: duty through two cascaded lags",
                 "thermal_drift": "other form: exponential torque fade",
                 "sensor_delay": "library form, random fractional delay",
                 "speed_dependent_viscous": "other form: viscous torque ∝ ω^0.8",
                 "magnetic_saturation": "library form, random saturation",
                 "outside": "cogging ripple ∝ sin(6θ) of the rotor angle"},
    "damper": {"hysteresis": "other form: Bouc–Wen pre-yield (n = 2)",
               "field_lag": "other form: command through two cascaded lags",
               "magnetic_saturation": "other form: 1 − exp saturation",
               "speed_dependent_viscous": "other form: viscous force ∝ √speed",
               "sensor_delay": "library form, random fractional delay",
               "outside": "gas-spring (accumulator) stiffness k·x"},
}
# The infusion cases were fixed with these two nuisances (the refit now also frees the geometry).
INFUSION_NUISANCE = ("permeability_m2", "youngs_modulus_Pa")
NOISE_FLOOR = {"infusion": 8.0, "needle": 0.002, "actuator": 0.8, "damper": 15.0}  # σ of the null cases


@dataclass(frozen=True)
class BlindCase:
    """One synthetic recording of the blind benchmark: its kind, the truth hidden in it, noise and seed.

    Attributes
    ----------
    kind : str
        The recording kind.
    label : tuple of str
        The hidden mechanisms; ``()`` for a null case, ``("outside",)`` for an effect outside the library.
    snr : float or None
        Signal-to-noise ratio of the added sensor noise (None: the kind's default).
    seed : int
        Seed of the generator.
    """

    kind: str
    label: tuple  # hidden mechanisms, () for a null case, ("outside",) for an effect outside the library
    snr: float | None
    seed: int

    @property
    def answer(self) -> str:
        if not self.label:
            return "none"
        return "unexplained" if self.label == ("outside",) else "+".join(sorted(self.label))


def cases(per_kind: dict | None = None) -> list[BlindCase]:
    """The fixed case list: nulls, singles at every SNR, pairs and outside effects, per kind."""
    found, seed = [], 1000
    for kind, forms in EFFECT_FORMS.items():
        library = [name for name in forms if name != "outside"]
        plan = [((), None)] * NULL_CASES
        plan += [((name,), snr) for name in library for snr in SNRS]
        pairs = [(library[i], library[(i + 1 + i // len(library)) % len(library)]) for i in range(PAIR_CASES)]
        plan += [(tuple(sorted(pair)), 4.0) for pair in pairs]
        plan += [(("outside",), snr) for snr in (2.0, 4.0, 8.0, 8.0)[:OUTSIDE_CASES]]
        for label, snr in plan:
            seed += 1
            found.append(BlindCase(kind, label, snr, seed))
    if per_kind is not None:
        found = [case for case in found if case in per_kind.get(case.kind, ())]
    return found


# -- generators: inputs, truth with and without the hidden effect ---------------------------
# The needle cases' nuisance: one factor on each force family of every layer of the brain set
# (the cases were fixed with these four factors; the diagnosis now fits absolute parameters).
NEEDLE_FACTORS = {"stiffness_scale": ("stiffness_a1_N_m", "stiffness_a2_N_m2", "maxwell_stiffness_N_m2"),
                  "rupture_scale": ("rupture_force_N",), "cutting_scale": ("cutting_force_N",),
                  "friction_scale": ("friction_N_m",)}


def _needle_tissue(parameters, factors):
    layers = tuple(dataclasses.replace(layer, **{field: getattr(layer, field) * factors[name]
                                                 for name in NEEDLE_FACTORS for field in NEEDLE_FACTORS[name]})
                   for layer in parameters.layers)
    return dataclasses.replace(parameters, layers=layers)


def _perturbed(subject, rng):
    values = {}
    if subject.kind == "needle":
        for name in NEEDLE_FACTORS:
            values[name] = float(np.exp(rng.uniform(-np.log(1 + NUISANCE_SPREAD), np.log(1 + NUISANCE_SPREAD))))
        return values
    for item in subject.free_nominal:
        if subject.kind == "infusion" and item.name not in INFUSION_NUISANCE:
            continue
        nominal = subject.initial(item.name)
        factor = float(np.exp(rng.uniform(-np.log(1 + NUISANCE_SPREAD), np.log(1 + NUISANCE_SPREAD))))
        values[item.name] = float(np.clip(nominal * factor if nominal else item.high * 0.05 * factor,
                                          item.low, item.high))
    return values


def _lag(t, u, tau):
    return damper.first_order_lag(t, u, tau)


def _drift(t, rng, scale):
    return scale * (1.0 - np.exp(-(t - t[0]) / rng.uniform(0.3, 0.8) / (t[-1] - t[0])))


class _Infusion:
    def __init__(self, subject):
        self.subject = subject

    def inputs(self, rng, holdout):
        t = np.arange(0.0, 1200.0, 1.0)
        if holdout:
            schedule = FlowSchedule.from_program([(200.0, 0.0, 1.5e-10), (400.0, 1.5e-10, 1.5e-10), (600.0, 0.0, 0.0)])
        else:
            schedule = FlowSchedule.constant(rng.uniform(0.8e-10, 1.2e-10), 600.0, 600.0)
        return {"t": t, "schedule": schedule}

    def truth(self, values, label, inputs, rng):
        p = dataclasses.replace(self.subject.parameters, **values)
        mechanisms = set(INFUSION_NOMINAL)
        t, schedule = inputs["t"], inputs["schedule"]
        flow = schedule.flow_at(t)
        if "tissue_viscoelasticity" in label:
            mechanisms.add("tissue_viscoelasticity")
            p = dataclasses.replace(p, viscoelastic_fraction=rng.uniform(0.5, 2.0),
                                    viscoelastic_time_s=rng.uniform(30.0, 200.0))
        if "line_compliance" in label:
            mechanisms.add("line_compliance")
            p = dataclasses.replace(p, line_compliance_m3_Pa=rng.uniform(2e-12, 1e-11),
                                    line_resistance_Pa_s_m3=10 ** rng.uniform(9.0, 11.0))
        pressure = InfusionModel(p, mechanisms=frozenset(mechanisms)).solve(FlowSchedule.from_series(t, flow), t)
        pressure = pressure.measured_pressure_Pa
        if "backflow" in label:
            opening = rng.uniform(1500.0, 1900.0)  # Pa, below the plateaus of 2.2-2.6 kPa
            for _ in range(3):  # fixed point of the leak that the pressure opens
                leak = 3e-14 * np.clip(pressure - opening, 0.0, None) ** 1.5 / np.sqrt(500.0)
                reduced = np.clip(flow - leak, 0.0, None)
                pressure = InfusionModel(p, mechanisms=frozenset(mechanisms)).solve(
                    FlowSchedule.from_series(t, reduced), t).measured_pressure_Pa
        if "sensor_drift" in label:
            pressure = pressure + _drift(t, rng, rng.choice([-1, 1]) * 100.0)
        if "outside" in label:
            pressure = pressure + 30.0 * np.sin(2 * np.pi * 0.25 * t + rng.uniform(0, 6.28))
        return t, pressure

    def table(self, inputs, measured):
        return pd.DataFrame({"t_s": inputs["t"], "Q_m3_s": inputs["schedule"].flow_at(inputs["t"]), "p_Pa": measured})


class _Needle:
    def __init__(self, subject):
        self.subject = subject

    def inputs(self, rng, holdout):
        speed = 3e-3 if holdout else rng.uniform(1.2e-3, 2e-3)
        motion = NeedleMotion.standard(depth_m=18e-3, speed_m_s=speed, hold_s=8.0, dt_s=1e-2)
        return {"motion": motion}

    def truth(self, values, label, inputs, rng):
        mechanisms = set(self.subject.base)
        motion = inputs["motion"]
        result = NeedleModel(_needle_tissue(self.subject.parameters, values),
                             mechanisms=frozenset(mechanisms)).simulate(motion)
        force, t, z = result.force_N.copy(), motion.t_s, motion.z_m
        velocity = result.velocity_m_s
        hold = result.phase == "hold"
        if "tissue_relaxation" in label and hold.any():
            start = t[np.argmax(hold)]
            factor = (1.0 + np.clip(t - start, 0.0, None) / 0.5) ** -0.15
            after = t >= start
            force[after] = force[after] * factor[after]
        if "velocity_dependent_friction" in label:
            force = force + 0.02 * np.clip(z, 0.0, None) / 0.02 * np.sign(velocity) * np.sqrt(
                np.abs(velocity) / 2e-3)
        if "extra_membrane" in label:
            depth = rng.uniform(7e-3, 13e-3)
            inserting = velocity > 0
            ramp = np.clip((z - (depth - 1e-3)) / 1e-3, 0.0, 1.0) * (z <= depth) * inserting
            # after the rupture the tip has to re-engage the tissue: a dip that recovers over 0.4 mm
            dip = np.exp(-np.clip(z - depth, 0.0, None) / 0.4e-3) * (z > depth) * inserting
            force = force + 0.02 * ramp - 0.012 * dip
        if "sensor_drift" in label:
            force = force + _drift(t, rng, rng.choice([-1, 1]) * 0.006)
        if "outside" in label:
            force = force + 0.004 * np.sin(2 * np.pi * 6.0 * t)
        return t, force

    def table(self, inputs, measured):
        motion = inputs["motion"]
        return pd.DataFrame({"t_s": motion.t_s, "z_m": motion.z_m, "F_N": measured})


class _Actuator:
    DT_S = 5e-3

    def __init__(self, subject):
        self.subject = subject

    def inputs(self, rng, holdout):
        t = np.arange(0.0, 24.0, self.DT_S)
        f1, f2 = (0.5, 2.3) if holdout else (rng.uniform(0.15, 0.3), rng.uniform(1.2, 1.8))
        alpha = np.clip(0.5 + 0.33 * np.sin(2 * np.pi * f1 * t) + 0.12 * np.sin(2 * np.pi * f2 * t), 0.0, 1.0)
        omega = 1.5 + 1.2 * np.sin(2 * np.pi * 0.07 * t + (1.0 if holdout else 0.0))
        return {"t": t, "alpha": alpha, "omega": omega}

    def truth(self, values, label, inputs, rng):
        p = dataclasses.replace(self.subject.parameters, **values)
        mechanisms = set(self.subject.base)
        t, alpha, omega = inputs["t"], inputs["alpha"], inputs["omega"]
        if "hysteresis" in label:
            mechanisms.add("hysteresis")
            p = dataclasses.replace(p, hysteresis_share=min(0.9, rng.uniform(0.1, 0.3)))
        if "rate_dependent_hysteresis" in label:
            mechanisms.add("rate_dependent_hysteresis")
            p = dataclasses.replace(p, hysteresis_share=min(0.9, 0.15),
                                    hysteresis_rate_time_s=rng.uniform(0.1, 0.4))
        if "magnetic_saturation" in label:
            mechanisms.add("magnetic_saturation")
            p = dataclasses.replace(p, saturation_ampere_turns=420.0 / 1.0 * rng.uniform(1.5, 3.0))
        if "field_lag" in label:
            tau = rng.uniform(0.01, 0.03)
            alpha = _lag(t, _lag(t, alpha, tau), tau)
        torque = ActuatorModel(p, dt_s=self.DT_S, mechanisms=frozenset(mechanisms)).simulate(
            alpha, omega, seed=None).T_Nmm
        if "thermal_drift" in label:
            torque = torque * (1.0 - 0.04 * (1.0 - np.exp(-t / rng.uniform(5.0, 15.0))))
        if "speed_dependent_viscous" in label:
            torque = torque + 3.0 * omega**0.8
        if "sensor_delay" in label:
            delay = rng.uniform(0.004, 0.012)
            torque = np.interp(t - delay, t, torque)
        if "outside" in label:
            angle = np.cumsum(omega) * self.DT_S
            torque = torque + 2.0 * np.sin(6.0 * angle)
        return t, torque

    def table(self, inputs, measured):
        return pd.DataFrame({"t_s": inputs["t"], "alpha": inputs["alpha"], "omega_rad_s": inputs["omega"],
                             "T_Nmm": measured})


class _Damper:
    def __init__(self, subject):
        self.subject = subject

    def inputs(self, rng, holdout):
        t = np.arange(0.0, 6.0, 1e-3)
        frequency = 2.0 if holdout else rng.uniform(0.8, 1.2)
        x = 0.008 * np.sin(2 * np.pi * frequency * t)
        levels = np.array([0.1, 0.6, 0.3, 0.9, 0.45, 0.75]) if holdout else np.array([0.2, 0.8, 0.5, 0.35, 0.65, 0.95])
        command = levels[np.minimum((t / t[-1] * levels.size).astype(int), levels.size - 1)]
        return {"t": t, "x": x, "v": np.gradient(x, t), "command": command}

    def truth(self, values, label, inputs, rng):
        p = dataclasses.replace(self.subject.parameters, **values)
        t, x, v, u = inputs["t"], inputs["x"], inputs["v"], inputs["command"]
        if "field_lag" in label:
            tau = rng.uniform(0.004, 0.01)
            u = _lag(t, _lag(t, u, tau), tau)
        field = p.yield_force_per_command_N * u
        if "magnetic_saturation" in label:
            limit = field.max() / 0.3
            field = limit * (1.0 - np.exp(-field / limit))
        shape = np.tanh(v / p.smoothing_speed_m_s)
        if "hysteresis" in label:  # Bouc–Wen, n = 2, integrated in displacement
            scale = rng.uniform(0.2e-3, 0.5e-3)
            z = np.zeros_like(x)
            for i in range(1, x.size):
                dx = x[i] - x[i - 1]
                z[i] = z[i - 1] + dx / scale * (1.0 - 0.5 * z[i - 1] ** 2 * (1 + np.sign(dx * z[i - 1])))
                z[i] = np.clip(z[i], -1.0, 1.0)
            shape = z
        viscous = p.viscous_N_s_m * v
        if "speed_dependent_viscous" in label:
            viscous = viscous + 60.0 * np.sign(v) * np.sqrt(np.abs(v) / 0.05)
        force = viscous + (p.yield_force_N + field) * shape
        if "sensor_delay" in label:
            force = np.interp(t - rng.uniform(0.0015, 0.003), t, force)
        if "outside" in label:
            force = force + 4000.0 * x
        return t, force

    def table(self, inputs, measured):
        return pd.DataFrame({"t_s": inputs["t"], "i_A": inputs["command"], "x_m": inputs["x"], "F_N": measured})


GENERATORS = {"infusion": _Infusion, "needle": _Needle, "actuator": _Actuator, "damper": _Damper}


def _noisy(signal, sigma, rng):
    white = rng.normal(0.0, sigma * np.sqrt(0.5), signal.size)
    innovations = rng.normal(0.0, sigma * np.sqrt(0.5) * np.sqrt(1 - COLOURED_RHO**2), signal.size)
    coloured = np.zeros_like(signal)
    for i in range(1, signal.size):
        coloured[i] = COLOURED_RHO * coloured[i - 1] + innovations[i]
    offset = rng.uniform(-2.0, 2.0) * sigma
    step = 0.5 * sigma
    return step * np.round((signal + white + coloured + offset) / step)


def _unabsorbed(subject, table, case) -> np.ndarray:
    """The part of a noise-free effect that a refit of the nominal model cannot absorb.

    SNR is defined on this part: an effect a parameter change explains is invisible as
    physics, however large it is.
    """
    recording = check_recording(table, case.kind)
    nominal = _nominal(case) or subject.base
    baseline = Problem(subject, recording, None).fit(nominal, {})
    return recording.table[recording.measured].to_numpy() - baseline.prediction


def generate(case: BlindCase):
    """(recording, held-out recording, true effect window [s] or None) of a case."""
    rng = np.random.default_rng(case.seed)
    subject = subject_for(case.kind)
    generator = GENERATORS[case.kind](subject)
    values = _perturbed(subject, rng)
    recordings, window = [], None
    for holdout in (False, True):
        inputs = generator.inputs(rng, holdout)
        t, clean = generator.truth(values, (), inputs, None)
        affected = clean
        if case.label:  # the same hidden physics (same seed) in both recordings
            _, affected = generator.truth(values, case.label, inputs, np.random.default_rng(case.seed + 7))
        if not holdout:  # the noise level is set on the recording and kept for the held-out one
            sigma = NOISE_FLOOR[case.kind]
            if case.label:
                effect = affected - clean
                active = np.abs(effect) > 0.1 * np.abs(effect).max()
                window = (float(t[np.argmax(active)]), float(t[active.size - 1 - np.argmax(active[::-1])]))
                visible = _unabsorbed(subject, generator.table(inputs, affected), case)
                shown = np.abs(visible) > 0.1 * np.abs(visible).max()
                sigma = float(np.sqrt(np.mean(visible[shown] ** 2)) / case.snr)
        recordings.append(check_recording(generator.table(inputs, _noisy(affected, sigma, rng)), case.kind))
    return recordings[0], recordings[1], window


LOCAL = {"extra_membrane"}  # effects confined to a window, scored by overlap


def _nominal(case: BlindCase):
    """The model a case is diagnosed against: an infusion recording against the infusion model's
    nominal mechanisms, as a case's recording would be; the other kinds against their base
    formulation (None: the subject's base)."""
    return INFUSION_NOMINAL if case.kind == "infusion" else None


def run_case(case: BlindCase) -> dict:
    """Generate one blind case, diagnose it here and score the verdict.

    Parameters
    ----------
    case : BlindCase

    Returns
    -------
    dict
        See :func:`case_result`.
    """
    from bio2haptic.diagnose.report import report_dict

    recording, holdout, window = generate(case)
    d = diagnose(subject_for(case.kind), recording, nominal_mechanisms=_nominal(case), holdout=holdout)
    return case_result(case, window, report_dict(d))


def window_iou(window: tuple, located: dict | None) -> float:
    """Intersection over union of a true window (start, end) [s] and a located one
    (``t_start_s``, ``t_end_s``; None: nothing located, 0)."""
    if located is None:
        return 0.0
    overlap = max(0.0, min(window[1], located["t_end_s"]) - max(window[0], located["t_start_s"]))
    union = max(window[1], located["t_end_s"]) - min(window[0], located["t_start_s"])
    return overlap / union if union > 0 else 0.0


def case_result(case: BlindCase, window, report: dict) -> dict:
    """A case's result from its diagnosis report (``report_dict`` or diagnose-batch's JSON) and its true window.

    Returns
    -------
    dict
        ``kind``, ``answer`` (the truth), ``verdict``, ``snr``, ``correct``, ``iou`` (overlap of
        the located window with the true one: where the named mechanism acts, or the top
        mismatch window where none is named), ``local`` (a mechanism confined to a window),
        ``holdout_ratio`` (improved over nominal held-out RMSE), ``seconds`` and ``seed``.
    """
    located = report.get("effect_window") or (report["mismatch"][0] if report["mismatch"] else None)
    iou = None if window is None else window_iou(window, located)
    improved = report["improved"]
    ratio = (improved["rmse_holdout"] / report["baseline"]["rmse_holdout"]
             if improved is not None and not report.get("every_sample") else 1.0)  # every sample: no check
    return {"kind": case.kind, "answer": case.answer, "verdict": report["verdict"], "snr": case.snr,
            "correct": report["verdict"] == case.answer, "iou": iou, "local": bool(set(case.label) & LOCAL),
            "holdout_ratio": ratio,
            "seconds": report["seconds"], "seed": case.seed}


def score(results: list[dict]) -> dict:
    """The benchmark's scores from per-case results."""
    singles = [r for r in results if r["answer"] not in ("none", "unexplained") and "+" not in r["answer"]]
    strong = [r for r in singles if r["snr"] >= 2.0]
    nulls = [r for r in results if r["answer"] == "none"]
    effects = [r for r in results if r["answer"] not in ("none", "unexplained")]  # an improvement is possible
    ious = [r["iou"] for r in results if r["iou"] is not None]
    local_ious = [r["iou"] for r in results if r["iou"] is not None and r["local"]]
    local = [r for r in results if r["answer"] in LOCAL]

    def share(items, test):
        return float(np.mean([test(r) for r in items])) if items else float("nan")

    return {
        "cases": len(results),
        "top1_single_snr_ge_2": share(strong, lambda r: r["correct"]),
        "top1_single_all": share(singles, lambda r: r["correct"]),
        "false_naming_null": share(nulls, lambda r: r["verdict"] not in ("none", "unexplained")),
        "null_correct": share(nulls, lambda r: r["correct"]),
        "pairs_correct": share([r for r in results if "+" in r["answer"]], lambda r: r["correct"]),
        "unexplained_correct": share([r for r in results if r["answer"] == "unexplained"], lambda r: r["correct"]),
        "median_iou": float(np.median(ious)) if ious else float("nan"),
        "median_iou_local": float(np.median(local_ious)) if local_ious else float("nan"),
        "local_cases": len(local),
        "median_holdout_ratio_effects": float(np.median([r["holdout_ratio"] for r in effects])) if effects else 1.0,
        "max_seconds": max(r["seconds"] for r in results),
    }


def confusion(results: list[dict]) -> pd.DataFrame:
    """Truth against verdict counts of blind-benchmark results.

    Parameters
    ----------
    results : list of dict
        As returned by :func:`run_case`.

    Returns
    -------
    pandas.DataFrame
        Rows the true answers, columns the verdicts, cells the counts.
    """
    table = pd.crosstab(pd.Series([r["answer"] for r in results], name="truth"),
                        pd.Series([r["verdict"] for r in results], name="verdict"))
    return table
