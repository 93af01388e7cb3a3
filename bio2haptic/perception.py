"""Perceptual-threshold checks run on every render: will the hand feel what the model says?

Thresholds (configurable through :class:`Thresholds`):

| quantity | value | source |
|---|---|---|
| torque JND | 12.7 % | Jandura & Srinivasan 1994 (thumb–index, 60 mN·m) |
| force JND | 7 % | Pang, Tan & Durlach 1991 (2.5–10 N) |
| Weber fraction, wrist / elbow | 0.11 / 0.13 | Feyzabadi et al. 2013, IEEE Trans Haptics |
| shortest feature | 0.1 s | assumption: a change must last of the order of a voluntary reaction to be judged |

Each check returns ``pass``, ``warn`` or ``fail`` with its numbers:

- **range**: the reference inside [T_lo, T_hi] (clipped samples: warn up to 1 %, fail above);
- **features**: each salient change (puncture drop, plateau onset, relaxation, hold) is
  larger than one JND of the level it departs from, |ΔT|/T_before > JND, and lasts at
  least the shortest feature time (shorter: warn). The level before the change is the
  standard, as in the JND studies, which present a change on a standard the hand holds
  (Jandura & Srinivasan 1994; Pang, Tan & Durlach 1991); for a drop it is the larger of
  the two levels, so a drop is judged conservatively;
- **discriminability** (a family of cases): neighbouring plateaus differ by more than a JND;
- **feasibility**: the reference's 95 %-power frequency below the closed loop's bandwidth
  and its fastest rate below what the command slew limit allows (above: warn);
- **fidelity**: the share of time the rendered torque is within one JND of the reference
  (≥ 90 % pass, ≥ 70 % warn) and the RMSE in JND units.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from kernel.signals import power_spectrum
from kernel.validation import ParameterError, check_range

PASS, WARN, FAIL = "pass", "warn", "fail"


@dataclass(frozen=True)
class Thresholds:
    """Perceptual thresholds of the checks (sources in the module docstring).

    Attributes
    ----------
    torque_jnd, force_jnd : float
        Just-noticeable differences as fractions [-] (12.7 %, 7 %).
    wrist_weber, elbow_weber : float
        Weber fractions [-].
    shortest_feature_s : float
        The shortest change a hand is taken to judge [s].
    fidelity_pass_share, fidelity_warn_share : float
        Shares of time within one JND for pass and warn [-].
    """

    torque_jnd: float = 0.127  # Jandura & Srinivasan 1994
    force_jnd: float = 0.07  # Pang, Tan & Durlach 1991
    wrist_weber: float = 0.11  # Feyzabadi et al. 2013
    elbow_weber: float = 0.13  # Feyzabadi et al. 2013
    shortest_feature_s: float = 0.1  # assumption, see module docstring
    fidelity_pass_share: float = 0.9
    fidelity_warn_share: float = 0.7

    def __post_init__(self) -> None:
        for name in ("torque_jnd", "force_jnd", "wrist_weber", "elbow_weber"):
            check_range(name, getattr(self, name), "-", 0.0, 1.0)
        check_range("shortest feature", self.shortest_feature_s, "s", 0.0, 10.0)


@dataclass(frozen=True)
class Check:
    """The outcome of one perceptual check.

    Attributes
    ----------
    name : str
    status : str
        ``pass``, ``warn`` or ``fail``.
    message : str
        The numbers in words.
    values : dict
        The numbers (unit-suffixed keys).
    """

    name: str
    status: str
    message: str
    values: dict

    def as_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class Feature:
    """A salient change of the reference: level before and after, when, and how long it lasts."""

    name: str
    t_s: float
    before_Nmm: float
    after_Nmm: float
    duration_s: float
    lasts: str = ""  # what ends it, when that is not plain (e.g. "to the end: it never regains its level")


def range_check(torque_Nmm, clipped_samples: int, low: float, high: float, clipped_max_Nmm: float = 0.0) -> Check:
    """Is the reference inside the knob's range? Clipped samples: warn up to 1 %, fail above.

    Parameters
    ----------
    torque_Nmm : array_like
        The (clipped) reference [N mm].
    clipped_samples : int
        Samples the scaling clipped.
    low, high : float
        The range [N mm].
    clipped_max_Nmm : float
        The largest excess clipped away [N mm].

    Returns
    -------
    Check
    """
    share = clipped_samples / max(len(torque_Nmm), 1)
    status = PASS if clipped_samples == 0 else (WARN if share <= 0.01 else FAIL)
    excess = f", by up to {clipped_max_Nmm:.1f} N mm" if clipped_samples else ""
    return Check("range", status,
                 f"{clipped_samples} samples ({100 * share:.2f} %) clipped into [{low:g}, {high:g}] N mm{excess}",
                 {"clipped_samples": clipped_samples, "clipped_share": share, "clipped_max_Nmm": clipped_max_Nmm,
                  "low_Nmm": low, "high_Nmm": high})


def feature_check(feature: Feature, thresholds: Thresholds) -> Check:
    """Is a salient change larger than one JND of the level before it, and long enough to be felt?

    Parameters
    ----------
    feature : Feature
        The change: levels before and after [N mm], its time and duration [s].
    thresholds : Thresholds

    Returns
    -------
    Check
        fail under one JND, warn when shorter than ``shortest_feature_s``.
    """
    level = max(feature.before_Nmm, 1e-9)  # the standard the change departs from (module docstring)
    relative = abs(feature.after_Nmm - feature.before_Nmm) / level
    jnds = relative / thresholds.torque_jnd
    if jnds < 1.0:
        status = FAIL
    elif feature.duration_s < thresholds.shortest_feature_s:
        status = WARN
    else:
        status = PASS
    return Check(f"feature: {feature.name}", status,
                 f"{feature.before_Nmm:.1f} -> {feature.after_Nmm:.1f} N mm at {feature.t_s:.2f} s: "
                 f"{100 * relative:.1f} % = {jnds:.1f} JND, lasting {feature.duration_s:.2f} s"
                 + (f" ({feature.lasts})" if feature.lasts else ""),
                 {"t_s": feature.t_s, "before_Nmm": feature.before_Nmm, "after_Nmm": feature.after_Nmm,
                  "relative_change": relative, "jnd_steps": jnds, "duration_s": feature.duration_s})


def discriminability_check(names, plateaus_Nmm, thresholds: Thresholds) -> Check:
    """Do neighbouring plateaus of a family differ by more than a torque JND?

    Parameters
    ----------
    names : list of str
        The cases.
    plateaus_Nmm : list of float
        Their plateau torques [N mm].
    thresholds : Thresholds

    Returns
    -------
    Check
        pass when every step between neighbours (in order of level) exceeds one JND.
    """
    order = np.argsort(plateaus_Nmm)
    levels = np.asarray(plateaus_Nmm, dtype=float)[order]
    ratios = np.diff(levels) / levels[:-1]
    pairs = [f"{names[order[i]]} -> {names[order[i + 1]]}: {100 * r:.1f} % ({r / thresholds.torque_jnd:.2f} JND)"
             for i, r in enumerate(ratios)]
    status = PASS if np.all(ratios > thresholds.torque_jnd) else FAIL
    return Check("discriminability", status, "; ".join(pairs),
                 {"cases": [names[i] for i in order], "plateaus_Nmm": levels.tolist(),
                  "relative_steps": ratios.tolist(), "jnd": thresholds.torque_jnd})


def feasibility_check(t_s, torque_Nmm, bandwidth_Hz: float, max_rate_Nmm_s: float) -> Check:
    """Can the loop follow the reference? Its 95 %-power frequency and fastest rate.

    Parameters
    ----------
    t_s, torque_Nmm : array_like
        The reference, evenly sampled [s, N mm].
    bandwidth_Hz : float
        The closed loop's bandwidth [Hz].
    max_rate_Nmm_s : float
        The fastest change the command slew limit allows [N mm/s].

    Returns
    -------
    Check
        warn when the frequency exceeds the bandwidth or the rate the slew limit.
    """
    t, T = np.asarray(t_s, dtype=float), np.asarray(torque_Nmm, dtype=float)
    dt = t[1] - t[0]
    detrended = T - np.linspace(T[0], T[-1], T.size)
    frequencies, power = power_spectrum(detrended, 1.0 / dt)
    cumulative = np.cumsum(power[1:])
    f95 = float(frequencies[1:][np.searchsorted(cumulative, 0.95 * cumulative[-1])]) if cumulative[-1] > 0 else 0.0
    rate = float(np.max(np.abs(np.diff(T))) / dt)
    status = PASS if (f95 <= bandwidth_Hz and rate <= max_rate_Nmm_s) else WARN
    return Check("feasibility", status,
                 f"95 % of the reference's power below {f95:.2f} Hz (loop bandwidth {bandwidth_Hz:.1f} Hz); "
                 f"fastest change {rate:.0f} N mm/s (command slew allows {max_rate_Nmm_s:.0f})",
                 {"f95_Hz": f95, "bandwidth_Hz": bandwidth_Hz, "max_rate_Nmm_s": rate,
                  "allowed_rate_Nmm_s": max_rate_Nmm_s})


def fidelity_check(reference_Nmm, rendered_Nmm, thresholds: Thresholds) -> Check:
    """How much of the time the rendered torque is within one JND of the reference.

    Parameters
    ----------
    reference_Nmm, rendered_Nmm : array_like
        Sampled together [N mm].
    thresholds : Thresholds

    Returns
    -------
    Check
        pass at ``fidelity_pass_share`` or more, warn at ``fidelity_warn_share``, with the RMSE
        in N mm and in JND units.
    """
    reference = np.asarray(reference_Nmm, dtype=float)
    rendered = np.asarray(rendered_Nmm, dtype=float)
    band = thresholds.torque_jnd * np.abs(reference)
    within = float(np.mean(np.abs(rendered - reference) <= band))
    rmse = float(np.sqrt(np.mean((rendered - reference) ** 2)))
    rmse_jnd = rmse / float(np.mean(band))
    status = PASS if within >= thresholds.fidelity_pass_share else (
        WARN if within >= thresholds.fidelity_warn_share else FAIL)
    return Check("fidelity", status,
                 f"{100 * within:.1f} % of the time within one JND of the reference; RMSE {rmse:.2f} N mm "
                 f"= {rmse_jnd:.2f} JND",
                 {"share_within_jnd": within, "rmse_Nmm": rmse, "rmse_jnd": rmse_jnd})


def overall(checks) -> str:
    """The worst status of ``checks``: ``fail``, else ``warn``, else ``pass``.

    Parameters
    ----------
    checks : iterable of Check

    Returns
    -------
    str
    """
    statuses = {check.status for check in checks}
    return FAIL if FAIL in statuses else (WARN if WARN in statuses else PASS)


def refuse_failed(case_name: str, checks, force: bool) -> None:
    """A case that fails a perceptual check is not streamed to the knob unless forced."""
    failed = [check for check in checks if check.status == "fail"]
    if failed and not force:
        raise ParameterError(f"case {case_name!r} fails its perceptual check {failed[0].name!r} "
                             f"({failed[0].message}); pass --force to stream it anyway")
