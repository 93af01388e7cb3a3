"""The fit-quality gate: whether a refitted nominal model captures a recording before any mechanism is named.

:func:`fit_quality` judges the variance explained where the input acts, each phase, and
parameters left at an end of their physical range (docs/diagnosis.md, "Fit-quality gate").
"""

from __future__ import annotations

import numpy as np

from .fit import Model, Problem, to_unit
from .locate import noise_model
from .recording import UNIT_DOUBTS

BOUND_UNITS = 0.01  # a refitted parameter this close to an end of its (log) range is at its bound


def bound_ends(subject, model: Model) -> list:
    """(parameter, 'lower' | 'upper') for gated nominal parameters the refit left at an end of their range.

    A vanishing parameter at its low end is a term switched off, not a bound.
    """
    found = []
    for item in subject.free_nominal:
        if not getattr(item, "gated", True) or item.name not in model.values:
            continue
        place = to_unit(item, model.values[item.name])
        if place <= BOUND_UNITS and not getattr(item, "vanish", False):
            found.append((item, "lower"))
        elif place >= 1.0 - BOUND_UNITS:
            found.append((item, "upper"))
    return found


def at_bounds(subject, model: Model) -> list:
    """Warnings for nominal parameters the refit left at an end of their range.

    There the parameter set itself may not suit the recording (another tissue, another
    device), and a mechanism may be named only because it stands in for a value out of range.
    """
    return [f"the refit left {item.name} at the {end} end of its range ({model.values[item.name]:.4g}): "
            "the parameter set may not suit this recording, and a mechanism may stand in for it"
            for item, end in bound_ends(subject, model)]


MIN_EXPLAINED = 0.75  # below this share of the variance where the input acts, the refit misses the structure
PHASE_MISS = 0.5  # a phase whose residual RMS exceeds half the recorded level there is not reproduced
MIN_PHASE_SHARE = 0.03  # phases with fewer of the samples are not judged
PHASE_NOISE = 3.0  # ... nor phases whose residual stays within this many noise levels
NOISE_MARGIN = 2.0  # the variance rule needs a residual RMS this many sample-to-sample noise levels
FORCE_WORDS = ("_N", "_N_m", "_N_m2")  # parameters in force units, for the unit check


def fit_quality(subject, problem: Problem, model: Model) -> tuple[dict, list, str]:
    """Whether the refitted nominal model captures the recording's main structure, before any naming.

    Judged where the subject's input acts (:meth:`motion_phases`; subjects without it are
    not gated): the share of the variance explained (at least :data:`MIN_EXPLAINED`, unless
    the residual stays within :data:`NOISE_MARGIN` sample-to-sample noise levels), each
    phase reproduced (its residual RMS under :data:`PHASE_MISS` of the recorded level
    about the sensor zero, or within :data:`PHASE_NOISE` noise levels), and no gated
    parameter at an end of its physical range. Returns (quality, reasons, suggestion); with
    any reason a mechanism is named only if the model with it passes too, else the verdict is
    ``nominal_misfit`` (engine.diagnose).

    For every subject, a recording whose magnitude suggests another unit (pressure peaking
    below 50 Pa: kPa or mmHg written as Pa; a sign flipped; :data:`~bio2haptic.diagnose.recording.UNIT_HINTS`)
    is a misfit too: a model refitted to it may fit well and still name physics that is the
    unit's (a creep fraction of 11 on the example infusion written in kPa).
    """
    recorded_units = [warning for warning in problem.recording.warnings if warning in UNIT_DOUBTS]
    if not hasattr(subject, "motion_phases"):
        if not recorded_units:
            return {}, [], ""
        return {}, ["unit suspicion: " + "; ".join(recorded_units)], (
            "Check the recording's units and its sensor zero; if they are right, give a case whose parameter set "
            "suits the tissue (--case) and diagnose again. No mechanism is named on a recording whose unit is in "
            "doubt.")
    phases = subject.motion_phases(problem.recording)
    usable = problem.recording.usable
    measured, residual = problem.measured, problem.measured - model.prediction
    sigma, _ = noise_model(residual[usable])
    acting = usable & (phases != "still")
    centred = measured[acting] - measured[acting].mean()
    explained = 1.0 - float(residual[acting] @ residual[acting]) / max(float(centred @ centred), 1e-300)
    steps = np.diff(measured[acting])
    fast_noise = 1.4826 * float(np.median(np.abs(steps - np.median(steps)))) / np.sqrt(2.0)
    misfit_rms = float(np.sqrt(np.mean(residual[acting] ** 2)))
    quality = {"explained_variance": explained, "noise": sigma, "sample_noise": fast_noise,
               "residual_rms": misfit_rms, "phases": {}}
    reasons = []
    # a noisy recording leaves variance unexplained by any model: only a residual well above the
    # sample-to-sample noise (free of any slow misfit) counts
    if explained < MIN_EXPLAINED and misfit_rms > NOISE_MARGIN * fast_noise:
        reasons.append(f"the refitted nominal model explains {100 * explained:.0f} % of the recording's variance "
                       f"while the input acts (at least {100 * MIN_EXPLAINED:.0f} % needed)")
    for name in dict.fromkeys(phases[acting]):
        inside = usable & (phases == name)
        if inside.sum() < MIN_PHASE_SHARE * usable.sum():
            continue
        recorded = measured[inside] - model.offset
        level = float(np.sqrt(np.mean(recorded**2)))
        miss = float(np.sqrt(np.mean(residual[inside] ** 2)))
        quality["phases"][name] = {"recorded_rms": level, "residual_rms": miss,
                                   "recorded_mean": float(recorded.mean()),
                                   "model_mean": float(np.mean(model.prediction[inside] - model.offset))}
        if miss > PHASE_MISS * level and miss > PHASE_NOISE * sigma:
            entry = quality["phases"][name]
            reasons.append(f"the {name} phase is not reproduced: the recording averages {entry['recorded_mean']:.3g}, "
                           f"the refitted model {entry['model_mean']:.3g} (residual RMS {miss:.3g}, "
                           f"{100 * miss / level:.0f} % of the recorded level)")
    units = []
    # a force parameter at a bound hints at the unit only where the recorded span itself lies outside the
    # forces the refit's ranges allow (a liver's 1.6 N with its contact damping at the top is no unit error)
    span = getattr(subject, "force_span", None)  # None: every force parameter at a bound is a doubt
    force_unit_doubt = span is None or not span[0] <= float(np.ptp(measured[usable])) <= span[1]
    for item, end in bound_ends(subject, model):
        value = model.values[item.name]
        reasons.append(f"{item.name} = {value:.4g} is at the {end} end of its physical range "
                       f"[{item.low:.3g}, {item.high:.3g}]")
        if item.name.endswith(FORCE_WORDS):
            if force_unit_doubt:
                units.append("mN rather than N" if end == "upper" else "kN or another unit rather than N")
        elif item.name.endswith("_m"):
            units.append("mm rather than m" if end == "upper" else "another unit than m")
    units += recorded_units
    if units:
        reasons.append("unit suspicion: " + "; ".join(dict.fromkeys(units)))
    suggestion = ""
    if reasons:
        suggestion = ("Check the recording's units, its sensor zero and the depth's origin; if they are right, the "
                      "base formulation does not describe this tissue or protocol: give a case whose layers and "
                      "parameter set suit it (--case), and diagnose again. No mechanism is named on a model that "
                      "does not capture the recording.")
    return quality, reasons, suggestion
