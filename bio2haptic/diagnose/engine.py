"""Diagnose a recording: refit, locate, name the missing physics, refit with it, verdict.

1. **Refit** the nominal model's own parameters (and a sensor offset, always: a zero
   error is calibration, not physics). A mismatch a parameter change explains is not
   missing physics.
2. **Locate** where the refitted model's residual stands out of its AR(1) noise
   (:mod:`.locate`), by phase and regime.
3. **Name**: each library mechanism not already in the model is switched on and the
   model refitted jointly (a new parameter first scanned over its range). If a
   candidate wins, the nominal model is refitted from the candidate's values of the
   nominal parameters, so no candidate wins by a better optimum of parameters the
   nominal model has too. Candidates are scored on held-out data — a second recording
   with a different input, or else interleaved blocks of this one (8 blocks, the odd
   ones held out, so the score never rests on the tail alone).
4. **Evidence** is a log-likelihood ratio [nats] of the held-out residuals under AR(1)
   noise: (SSE_base − SSE_cand) / (2σ²·(1+ρ)/(1−ρ)), with σ, ρ estimated robustly, so n samples of correlated noise count as
   n·(1−ρ)/(1+ρ) independent ones; σ, ρ are those of the best held-out residual, one
   noise model for every candidate. A mechanism is accepted if its evidence exceeds
   :data:`EVIDENCE_NATS` *and* it cuts the held-out RMSE by at least
   :data:`MIN_IMPROVEMENT` (or, for a local effect, the squared error inside the held-out
   residual's mismatch windows by :data:`MIN_LOCAL_GAIN`), and it fits the fitted data no
   worse than the nominal model it nests (a worse fit failed; its held-out gain is not the
   mechanism's). It is also accepted on evidence alone when that is decisive: at least
   :data:`DECISIVE_NATS`, no worse a fit, and ahead of every other physics by the evidence
   threshold (:func:`_judged`). For the needle a candidate (and a pair's second mechanism)
   must also beat its own values with its mechanism off where those predict the held-out
   data better than the refit (a gain they keep is the nominal values'). The best winners are fitted
   further before they are compared, and a family's further form must beat the first
   forms by the evidence threshold (:mod:`.contenders`). When mismatch remains after the
   best single mechanism (a significant window, or a held-out RMSE above the smallest
   noise level of the fits, :func:`noise_floor`), every other mechanism is added to it
   (forward selection); the pair must win over the single by the same rule, and its second
   mechanism must remove at least :data:`MIN_SECOND_SHARE` of the held-out squared error the
   first one removed, or, acting mostly outside the first one's effect window, lower the
   held-out RMSE of the single, and of its own values without it, by :data:`MIN_SECOND_RMSE_GAIN`.
5. **Verdict**: the accepted mechanism(s) (where the refitted nominal model fails the
   fit-quality gate, :mod:`.quality`, only a mechanism with which the model passes it, else
   ``nominal_misfit``); ``none`` when the refitted nominal model
   leaves no significant mismatch; ``unexplained`` when significant mismatch remains
   that no mechanism of the library removes: windows above the noise with a held-out
   RMSE more than :data:`MIN_IMPROVEMENT` above the residual's robust noise level, or a
   periodic disturbance (a spectral line at the same frequency in the fitted and the
   held-out residual, :func:`.locate.periodic_line`), or a residual that a black-box
   regression on the recorded inputs (and, for the knob, harmonics of the rotor angle)
   predicts on held-out data (:func:`input_locked`). Where a mechanism is named, the
   span where it acts is reported too (:func:`_effect`). Without a second recording, a
   one-time event (a needle's second membrane) in a held-out block, which no fit on the other
   blocks can place, is fitted and judged on every sample before any of these
   (:func:`_seen_once`).
"""

from __future__ import annotations

import dataclasses
import functools
import time
from dataclasses import dataclass, field

import numpy as np

from kernel.validation import ParameterError

from .contenders import polish, preferred
from .fit import NOMINAL_EVALUATIONS, Model, Problem, free_parameters
from .locate import effect_window, mismatch_windows, noise_model, periodic_line
from .quality import at_bounds, fit_quality  # noqa: F401  (fit_quality is public here too)
from .recording import Recording, averaged
from .results import Candidate, Window
from .uncertainty import diagnosis_uncertainty

EVIDENCE_NATS = 12.0  # about a 1e-5 chance under the null for one candidate; several are tried
MIN_IMPROVEMENT = 0.1  # a clear win: at least 10 % lower held-out RMSE ...
MIN_LOCAL_GAIN = 0.3  # ... or 30 % less squared error inside the held-out mismatch windows
# The most evidence any null of the own blind benchmark gave its best candidate (52 nulls of four
# kinds, docs/diagnosis.md "Every null of the own blind benchmark"), and twice it for a decisive win
NULL_EVIDENCE_NATS = 33.7
DECISIVE_NATS = 2.0 * NULL_EVIDENCE_NATS
MIN_SECOND_SHARE = 0.25  # a pair's second mechanism removes at least a quarter of what the first removed ...
MIN_SECOND_RMSE_GAIN = 0.25  # ... or, acting mostly where the first does not, a quarter of the held-out RMSE (_apart_rmse)
MAX_SECOND_OVERLAP = 0.5  # "mostly": at most this fraction of the second's effect window inside the first's
LINE_P = 1e-3  # a spectral line this unlikely under coloured noise is a periodic disturbance
MIN_SHARE = 0.05  # mismatch windows carrying less of the error are not reported as significant
HELD_OUT_ONLY = 0.8  # of a mismatch window's samples in held-out blocks: an event the fits never saw
CANDIDATE_EVALUATIONS = 60  # for each candidate and start
FAR_FACTOR = 2.0  # a refit that moves a parameter this far may be absorbing missing physics
REFIT_ROUNDS = 2  # nominal refits from a winning candidate's values (see diagnose)


@dataclass(frozen=True, eq=False)
class Diagnosis:
    """The result of :func:`diagnose`: the verdict, where and why, and the fitted models.

    Attributes
    ----------
    kind, verdict : str
        The recording kind; the accepted mechanism(s) joined by ``+``, ``none``,
        ``unexplained`` or ``nominal_misfit``.
    baseline, improved : Model
        The refitted nominal model; the accepted model (or None).
    candidates : list of Candidate
        Every mechanism (and pair) tried, with its evidence [nats] and whether accepted.
    mismatch, remaining : list of Window
        Windows where the nominal model's (the final model's) residual stands out of its noise.
    effect : Window or None
        Where the named mechanism(s) act in the improved model (:func:`_effect`).
    explanation : str
        The plain-language summary.
    t_s, measured, phase : numpy.ndarray
        Time [s], the measured signal (unit of the kind: Pa, N, N mm) and phase labels.
    seconds : float
        Wall time [s].
    uncertainty : dict
        Standard errors of the fits (see :mod:`bio2haptic.diagnose.uncertainty`).
    """

    kind: str
    verdict: str
    baseline: Model
    candidates: list[Candidate]
    improved: Model | None
    mismatch: list[Window]
    remaining: list[Window]  # mismatch windows of the final model
    explanation: str
    t_s: np.ndarray
    measured: np.ndarray
    phase: np.ndarray
    seconds: float
    warnings: list = field(default_factory=list)
    quality: dict = field(default_factory=dict)  # how well the nominal refit captures the recording
    misfit: list = field(default_factory=list)  # reasons the nominal model does not suit it (verdict nominal_misfit)
    suggestion: str = ""
    recording: object = None  # the cleaned recording table (pandas), inputs included
    held_out: np.ndarray | None = None  # samples held out of the fits (None: a separate held-out recording)
    uncertainty: dict = field(default_factory=dict)  # standard errors of the fits (uncertainty.diagnosis_uncertainty)
    effect: Window | None = None  # where the named mechanism(s) act (:func:`_effect`)
    every_sample: bool = False  # the improved model was fitted and judged on every sample (:func:`_seen_once`)

    def to_pandas(self):
        """Per sample: time, phase, the recording, the refitted nominal model and the improved one (if any)."""
        import pandas as pd

        columns = {"t_s": self.t_s, "phase": self.phase, "measured": self.measured,
                   "nominal": self.baseline.prediction}
        if self.improved is not None:
            columns["improved"] = self.improved.prediction
        return pd.DataFrame(columns)



def evidence_nats(reference: Model, candidate: Model, noise: tuple[float, float]) -> float:
    """Held-out log-likelihood ratio [nats] of ``candidate`` over ``reference`` under AR(1) noise (σ, ρ)."""
    if not np.all(np.isfinite(candidate.holdout_residual)):
        return -np.inf
    return _nats(reference.holdout_residual, candidate.holdout_residual, noise)


def _nats(reference_residual, candidate_residual, noise: tuple[float, float]) -> float:
    """Log-likelihood ratio [nats] of two residuals under AR(1) noise (σ, ρ): the squared-error
    gain over twice the variance of a sum of correlated samples, σ²(1 + ρ)/(1 − ρ) each."""
    sigma, rho = noise
    variance = max(sigma, 1e-12) ** 2 * (1.0 + rho) / (1.0 - rho)
    return float((np.sum(reference_residual**2) - np.sum(candidate_residual**2)) / (2.0 * variance))


def _clear_win(reference: Model, candidate: Model, noise, local=None) -> tuple[float, bool]:
    """Evidence, and whether it is a clear win: enough evidence and a practical gain (:func:`_shortfall`)."""
    evidence, shortfall = _shortfall(reference, candidate, noise, local)
    return evidence, not shortfall


def _shortfall(reference: Model, candidate: Model, noise, local=None) -> tuple[float, str]:
    """Evidence, and what keeps ``candidate`` from a clear win over ``reference`` ("" for a clear win).

    A clear win has more than :data:`EVIDENCE_NATS` and a practical gain: a
    :data:`MIN_IMPROVEMENT` lower held-out RMSE, or, for an effect confined to a few windows
    of the held-out residual (``local``, a mask), a :data:`MIN_LOCAL_GAIN` lower squared
    error inside them.
    """
    evidence = evidence_nats(reference, candidate, noise)
    # A candidate nests its reference: fitting the fitted data worse, it is a fit that failed,
    # and a held-out gain is not the mechanism's (on independent needle null 7109 such a fit
    # moved the held-out puncture by one sample and won 756 nats with the mechanism at its
    # smallest; the same values without it won as much).
    if candidate.rmse_fit > reference.rmse_fit:
        return evidence, "fits the fitted data worse than the model it extends"
    if not evidence > EVIDENCE_NATS:
        return evidence, f"evidence not above {EVIDENCE_NATS:g} nats"
    better = candidate.rmse_holdout <= (1.0 - MIN_IMPROVEMENT) * reference.rmse_holdout
    if local is not None and local.any():
        inside = np.sum(reference.holdout_residual[local] ** 2)
        better = better or np.sum(candidate.holdout_residual[local] ** 2) <= (1.0 - MIN_LOCAL_GAIN) * inside
    if not better:
        return evidence, f"held-out RMSE not {100 * MIN_IMPROVEMENT:.0f} % lower"
    return evidence, ""


def _captured(problem: Problem, candidates: list[Candidate], misfit: list) -> list[Candidate]:
    """Where the nominal refit failed the fit-quality gate (``misfit``), a candidate (or pair) wins only
    if the model with it passes the gate: a mechanism that does not make the model capture the
    recording is not named on it."""
    if not misfit:
        return candidates
    out = []
    for c in candidates:
        reasons = fit_quality(problem.subject, problem, c.model)[1] if c.accepted else []
        if reasons:
            c = c._replace(accepted=False,
                           reason=f"the model with it still fails the fit-quality gate: {'; '.join(reasons)}")
        out.append(c)
    return out


def _ranked(problem: Problem, baseline: Model, fitted: list, noise, local, misfit: list) -> tuple[list, list]:
    """Every candidate judged (:func:`_judged`, :func:`_captured`), and the accepted ones, most evidence first."""
    judged = _captured(problem, _judged(problem.subject, baseline, fitted, noise, local, _off(problem, baseline)),
                       misfit)
    return judged, sorted((c for c in judged if c.accepted), key=lambda c: -c.evidence_nats)


def _judged(subject, reference: Model, fitted: list, noise, local, off=None) -> list[Candidate]:
    """Each fitted candidate with its evidence and whether it wins: a clear win, or a decisive one.

    A decisive win has :data:`DECISIVE_NATS` of evidence, twice the most that any null of the
    own blind benchmark gave its best candidate, fits the fitted data no worse, and leads
    every candidate of another physics by :data:`EVIDENCE_NATS`: a held-out gain that several
    physics reproduce alike is the nominal model's misfit, not one mechanism's. It names an
    effect that the nominal refit absorbed in part, which the 10 % held-out gain misses when
    the noise dominates the held-out RMSE. Only for subjects with ``decisive_wins``.

    With ``off`` (for subjects with ``ablated_reference``) a candidate must also earn a gain of
    its own: where its values with its mechanism off (``off(model)``, :func:`_switched_off`)
    predict the held-out data better than the reference, it must beat them too, by a clear win
    or by :data:`DECISIVE_NATS`. A gain they keep is the nominal values', not the mechanism's.
    Its evidence (the ranking) stays that over the reference.
    """
    judged = []
    for model in fitted:
        evidence, shortfall = _shortfall(reference, model, noise, local)
        # only a candidate that could be accepted is simulated with its mechanism off
        without = off(model) if off is not None and (not shortfall or evidence >= DECISIVE_NATS) else None
        own = _earns_own(reference, model, without, noise, local)
        judged.append((model, named(subject, model.mechanisms - reference.mechanisms), evidence, shortfall, own))
    out = []
    for model, family, evidence, shortfall, own in judged:
        decisive = (getattr(subject, "decisive_wins", False) and evidence >= DECISIVE_NATS
                    and model.rmse_fit <= reference.rmse_fit
                    and all(evidence - other >= EVIDENCE_NATS for _, rival, other, *_ in judged if rival != family))
        if shortfall and not decisive:
            reason = shortfall
        elif not own:
            reason = "its values with the mechanism off predict as well: the gain is the nominal parameters'"
        else:
            reason = "" if not shortfall else f"decisive evidence ({DECISIVE_NATS:g} nats or more, ahead of the rest)"
        out.append(Candidate(model, evidence, bool((not shortfall or decisive) and own), reason))
    return out


def _earns_own(reference: Model, model: Model, without: Model | None, noise, local=None) -> bool:
    """Whether ``model`` gains over its own values with its mechanism off (``without``), where those
    predict the held-out data better than ``reference``: by a clear win or :data:`DECISIVE_NATS`."""
    if without is None or without.rmse_holdout >= reference.rmse_holdout:
        return True
    evidence, win = _clear_win(without, model, noise, local)
    return win or evidence >= DECISIVE_NATS


def _off(problem: Problem, reference: Model):
    """For subjects with ``ablated_reference``: model → :func:`_switched_off` against ``reference``; else None."""
    if not getattr(problem.subject, "ablated_reference", False):
        return None
    return functools.partial(_switched_off, problem, reference)


def _switched_off(problem: Problem, reference: Model, model: Model) -> Model | None:
    """The reference's mechanisms at ``model``'s fitted values: the candidate with its mechanism off.

    Independent needle null 7101, blocks held out: a sensor drift's fit moved the rupture force by
    0.5 % and with it the puncture in a held-out block, and won 223 nats; over the same values
    without the drift it won 5.
    """
    try:
        return problem.model_of(reference.mechanisms, _its_values(reference, model))
    except ParameterError:
        return None


def _its_values(reference: Model, model: Model) -> dict:
    """``model``'s fitted values of ``reference``'s parameters: ``model`` with its added mechanisms off."""
    return {name: value for name, value in model.values.items() if name in reference.values}


def _effect(problem: Problem, baseline: Model, improved: Model, phase) -> Window | None:
    """Where the improved model's added mechanisms act: the span over which its prediction departs
    from its own values with them off (:func:`~.locate.effect_window`). For an effect that acts
    over the whole record (a drift, speed friction, a relaxing hold) the mismatch windows are
    pieces of it, where the nominal refit could not absorb the effect."""
    without = problem.simulate(_its_values(baseline, improved), baseline.mechanisms)
    if without is None:
        return None
    contribution = improved.prediction - (improved.gain * without + improved.offset)
    contribution = np.where(problem.recording.usable, contribution, np.nan)
    residual = np.where(problem.recording.usable, problem.measured - baseline.prediction, np.nan)
    return effect_window(problem.recording.table["t_s"].to_numpy(), contribution, residual, phase)


def _second_shortfall(baseline: Model, single: Model, pair: Model, noise, apart=None,
                      first_name: str = "the first mechanism") -> str:
    """What keeps a pair's second mechanism from acceptance over the single ("" when accepted): it must
    be a clear win, and of weight.

    It must remove at least :data:`MIN_SECOND_SHARE` of the held-out squared error that the
    first mechanism removed. A smaller gain is more likely the second mechanism bending to the
    first one's form (a library law that differs from the true one) than physics. The share is
    relative to the first mechanism, so the better the first fits, the harder a second passes
    it: independent needle 7131's true relaxation removed 14 % of what its membrane removed.

    A second mechanism that acts mostly where the first does not cannot be bending to the
    first one's residual: for it ``apart()`` (:func:`_apart_rmse`, called only when the pair
    could pass) gives a held-out RMSE, and it is also accepted if it lowers that by
    :data:`MIN_SECOND_RMSE_GAIN`. 7131: 0.67 of the
    single's RMSE, 0.70 of its own values'. Without these conditions the RMSE rule named false
    pairs on the own blind infusion set: 1028 (creep; line compliance removed 11 % of what the
    creep removed, 56 % of its RMSE), acting over the same record as the creep, and 1032
    (drift; backflow 18 %, 31 %), which contributed nothing of its own; 1032's line compliance
    acts over the first 24 s, where the drift does not, but its 0.71 of the single's RMSE was
    0.93 of its own values'.
    """
    _, shortfall = _shortfall(single, pair, noise)
    if shortfall:
        return f"over {first_name} alone: {shortfall}"
    first = np.sum(baseline.holdout_residual**2) - np.sum(single.holdout_residual**2)
    second = np.sum(single.holdout_residual**2) - np.sum(pair.holdout_residual**2)
    if second >= MIN_SECOND_SHARE * first:
        return ""
    too_small = (f"the second mechanism removes {100 * second / first:.0f} % of the held-out squared error the "
                 f"first removed (at least {100 * MIN_SECOND_SHARE:.0f} %, or {100 * MIN_SECOND_RMSE_GAIN:.0f} % "
                 "lower held-out RMSE acting apart from the first)")
    # the RMSE apart is at most the single's: below a quarter of that, it cannot pass
    if apart is None or pair.rmse_holdout > (1.0 - MIN_SECOND_RMSE_GAIN) * single.rmse_holdout:
        return too_small
    reference = apart()
    return "" if reference is not None and pair.rmse_holdout <= (1.0 - MIN_SECOND_RMSE_GAIN) * reference else too_small


def _apart_rmse(problem: Problem, baseline: Model, single: Model, pair: Model, phase) -> float | None:
    """For a pair's second mechanism that acts mostly outside the first one's effect window
    (:func:`mostly_outside`), the held-out RMSE it must lower: the single's, or that of the
    pair's own values with it off where those predict better (the gain must be its own, not
    that of the shared parameters it moved); None for a second acting where the first does."""
    first, second = _effect(problem, baseline, single, phase), _effect(problem, single, pair, phase)
    if first is None or second is None or not mostly_outside(first, second):
        return None
    without = _switched_off(problem, single, pair)
    return single.rmse_holdout if without is None else min(single.rmse_holdout, without.rmse_holdout)


def mostly_outside(first: Window, second: Window) -> bool:
    """Whether at most :data:`MAX_SECOND_OVERLAP` of window ``second`` lies inside ``first``."""
    inside = max(0.0, min(first.t_end_s, second.t_end_s) - max(first.t_start_s, second.t_start_s))
    return bool(inside <= MAX_SECOND_OVERLAP * (second.t_end_s - second.t_start_s))


def _window_length(samples: int) -> int:
    """Moving-RMS window for locating mismatch: 0.5 % of the samples, 10 to 500."""
    return int(np.clip(samples // 200, 10, 500))


def _holdout_windows(problem: Problem, model: Model) -> np.ndarray:
    """Mask over the held-out samples: the significant mismatch windows of ``model``'s held-out residual."""
    t = problem.holdout_t_s
    mask = np.zeros(t.size, dtype=bool)
    for item in significant(mismatch_windows(t, model.holdout_residual, window=_window_length(t.size))):
        mask |= (t >= item.t_start_s) & (t <= item.t_end_s)
    return mask


def _noise(models) -> tuple[float, float]:
    """One AR(1) noise model for all candidates: that of the best held-out residual."""
    best = min(models, key=lambda model: model.rmse_holdout)
    return noise_model(best.holdout_residual)


def above_noise(model: Model, sigma: float | None = None) -> bool:
    """Whether the held-out RMSE exceeds the noise level (default: the residual's robust one) by a clear margin."""
    if sigma is None:
        sigma, _ = noise_model(model.holdout_residual)
    return bool(model.rmse_holdout > (1.0 + MIN_IMPROVEMENT) * sigma)


def noise_floor(models) -> float:
    """The smallest robust noise level of the models' held-out residuals.

    A broad misfit widens a residual's core and with it its robust level; a residual that
    misses the signal only in a few windows keeps the noise's. Independent needle 7131
    (membrane and relaxation): with the membrane the residual's level was 0.043 N, its RMSE
    1.05 times that; with the relaxation alone the level was 0.020 N.
    """
    return min(noise_model(model.holdout_residual)[0] for model in models
               if np.all(np.isfinite(model.holdout_residual)))  # a failed held-out simulation is inf


def significant(windows) -> list:
    """The windows that carry at least ``MIN_SHARE`` of the squared error.

    Parameters
    ----------
    windows : list of Window

    Returns
    -------
    list of Window
    """
    return [window for window in windows if window.share_of_error >= MIN_SHARE]


def _windows(problem: Problem, model: Model, phase, regimes) -> list:
    residual = np.where(problem.recording.usable, problem.measured - model.prediction, np.nan)
    t = problem.recording.table["t_s"].to_numpy()
    labelled = []
    for item in mismatch_windows(t, residual, phase=phase, window=_window_length(t.size)):
        inside = (t >= item.t_start_s) & (t <= item.t_end_s)
        words = []
        for labels in regimes.values():
            values, counts = np.unique(labels[inside].astype(str), return_counts=True)
            top = values[np.argmax(counts)] if values.size else ""
            if top:
                words.append(top)
        labelled.append(item.with_regime(", ".join(words)))
    return labelled


def _held_out_only(problem: Problem, mismatch) -> list:
    """A warning when the largest significant mismatch window lies in the recording's held-out blocks.

    If it is an event that happens once, no mechanism fitted on the other blocks can place it
    (independent needle 7123's membrane, in block 2 of 8: its blocked fit sat at 4.5 mm instead of
    14.2 mm); a second membrane is then judged on every sample (:func:`_seen_once`), any other
    event is not. The held-out blocks' residual is the larger, so before that rule 14 of the 15
    ``unexplained`` verdicts of the ``--interleaved`` set carried this warning.
    """
    windows = significant(mismatch)
    if problem.holdout is not None or not windows:
        return []
    top = max(windows, key=lambda window: window.share_of_error)
    if _held_out_share(problem, top) < HELD_OUT_ONLY:
        return []
    return [f"the largest mismatch, {top.span_text()} ({top.phase}), lies in a held-out block, where the fits saw "
            "no data: if it is an event that happens once (a membrane, a rupture), no fit on the other blocks can "
            "place it; a second recording held out (--holdout) can judge it"]


def _held_out_share(problem: Problem, window: Window) -> float:
    """The share of a window's usable samples that lie in the recording's held-out blocks (0 if none)."""
    t = problem.recording.table["t_s"].to_numpy()
    inside = (t >= window.t_start_s) & (t <= window.t_end_s) & problem.recording.usable
    return float(problem.holdout_mask[inside].mean()) if inside.any() else 0.0


def _seen_once(problem: Problem, baseline: Model, phase, say) -> Candidate | None:
    """A one-time event (``subject.one_time_events``) in the held-out blocks, judged on every sample.

    Without a second recording no fit on the fitted blocks can place an event that happens once
    in a held-out block, and no held-out block can check one fitted there. So the nominal model
    and the mechanism are both fitted on every usable sample, and the mechanism is accepted if
    its event acts where the blocked fits saw no data (at least :data:`HELD_OUT_ONLY` of its
    effect window in held-out blocks), with :data:`DECISIVE_NATS` of evidence over every sample
    and a :data:`MIN_IMPROVEMENT` lower RMSE there. Measured on the single recordings of both
    needle sets (docs/diagnosis.md, "A mismatch in a held-out block"): it names independent
    7122 and 7123 and own blind 1069, and nothing falsely; without the window's condition it
    named speed friction 1061 and 1062 as membranes (their fitted membranes act over 8.5 s,
    half in held-out blocks).
    """
    every = problem.recording.usable
    nominal = problem.fit_every_sample(baseline.mechanisms, baseline.values,
                                       getattr(problem.subject, "nominal_evaluations", NOMINAL_EVALUATIONS))
    nominal_residual = (problem.measured - nominal.prediction)[every]
    noise = noise_model(nominal_residual)
    best = None
    for mechanism in getattr(problem.subject, "one_time_events", ()):
        say(f"trying {mechanism} on every sample")
        model = problem.fit_every_sample(nominal.mechanisms | {mechanism}, nominal.values, CANDIDATE_EVALUATIONS,
                                         hold=True)
        residual = (problem.measured - model.prediction)[every]
        evidence = _nats(nominal_residual, residual, noise)
        lower = np.sqrt(np.mean(residual**2)) <= (1.0 - MIN_IMPROVEMENT) * np.sqrt(np.mean(nominal_residual**2))
        say(f"{mechanism} on every sample: {evidence:.1f} nats")
        window = _effect(problem, nominal, model, phase)
        if window is None or not lower or evidence < DECISIVE_NATS:
            continue
        if _held_out_share(problem, window) >= HELD_OUT_ONLY and (best is None or evidence > best.evidence_nats):
            best = Candidate(model, evidence, True, "fitted on every sample: a one-time event in a held-out block")
    return best


def _moved_far(subject, values: dict) -> bool:
    """Whether a refit moved a (log-scaled) parameter by more than :data:`FAR_FACTOR`."""
    for item in subject.free_nominal:
        if item.log and item.name in values:
            ratio = values[item.name] / subject.initial(item.name)
            if ratio <= 0.0 or max(ratio, 1.0 / ratio) > FAR_FACTOR:  # 0: a term the refit switched off
                return True
    return False


def _periodic(problem: Problem, model: Model) -> Window | None:
    """A periodic disturbance: one spectral line, at the same frequency on fitted and held-out data."""
    t = problem.recording.table["t_s"].to_numpy()
    residual = np.where(problem.fit_mask, problem.measured - model.prediction, np.nan)
    frequency, p_fit, share = periodic_line(t, residual)
    held_frequency, p_held, _ = periodic_line(problem.holdout_t_s, model.holdout_residual)
    if p_fit > LINE_P or p_held > LINE_P or abs(held_frequency - frequency) > 0.05 * frequency:
        return None
    return Window(float(t[0]), float(t[-1]), "whole recording", share, f"periodic at {frequency:.3g} Hz")


def _features(subject, recording: Recording) -> np.ndarray:
    """Regressors from the recorded inputs: each input, its rate, its magnitude, and a constant.

    A subject may add its own (:meth:`regressors`), e.g. harmonics of a rotor's angle.
    """
    table = recording.table
    t = table["t_s"].to_numpy()
    columns = [np.ones(t.size)]
    for name in table.columns:
        if name in ("t_s", recording.measured):
            continue
        value = table[name].to_numpy()
        scale = np.std(value) or 1.0
        rate = np.gradient(value, t)
        columns += [value / scale, np.abs(value) / scale, rate / (np.std(rate) or 1.0)]
    if hasattr(subject, "regressors"):
        columns += subject.regressors(recording)
    return np.column_stack(columns)


def input_locked(problem: Problem, model: Model, models) -> bool:
    """Whether the residual is predictable from the recorded inputs on held-out data.

    A linear regression of the fitted residual on the inputs (:func:`_features`) is a
    black box, never a diagnosis; but if it wins clearly on held-out data (the same rule
    as a mechanism, with the noise model of the best held-out residual of ``models`` and
    the regression's), the model misses something systematic.
    """
    features = _features(problem.subject, problem.recording)
    residual = problem.measured - model.prediction
    coefficients, *_ = np.linalg.lstsq(features[problem.fit_mask], residual[problem.fit_mask], rcond=None)
    if problem.holdout is None:
        predicted = (features @ coefficients)[problem.holdout_mask]
    else:
        predicted = (_features(problem.subject, problem.holdout[0]) @ coefficients)[problem.holdout_mask]
        predicted = predicted - predicted.mean()
    corrected = dataclasses.replace(model, holdout_residual=model.holdout_residual - predicted,
                                    rmse_holdout=float(np.sqrt(np.mean((model.holdout_residual - predicted) ** 2))))
    return _clear_win(model, corrected, _noise([*models, corrected]))[1]


def diagnose(subject, recording: Recording, *, nominal_mechanisms=None, holdout: Recording | None = None,
             progress=None) -> Diagnosis:
    """The whole diagnosis of ``recording`` against ``subject``'s model (see the module text)."""
    started = time.perf_counter()
    say = progress or (lambda message: None)
    if recording.kind != subject.kind:
        raise ParameterError(f"the {subject.kind} diagnosis needs a recording of that kind, got {recording.kind}")
    if holdout is not None and holdout.kind != recording.kind:
        raise ParameterError(f"the held-out recording is a {holdout.kind} recording, not {recording.kind}")
    nominal = frozenset(subject.base if nominal_mechanisms is None else nominal_mechanisms)
    limit = getattr(subject, "max_samples", None)
    if limit is not None:
        recording = averaged(recording, limit)
        holdout = None if holdout is None else averaged(holdout, limit)
    problem = Problem(subject, recording, holdout)
    say(f"refitting the nominal model ({', '.join(sorted(nominal)) or 'base formulation'})")
    baseline = problem.fit(nominal, {})
    phase, regimes = subject.labels(recording, baseline.prediction, baseline.values)
    mismatch = _windows(problem, baseline, phase, regimes)
    quality, misfit, suggestion = fit_quality(subject, problem, baseline)
    if misfit:
        say("the refitted nominal model does not capture the recording: a mechanism is named only if the "
            "model with it does")
    # Candidates start from the refitted values; if the refit went far from the parameter
    # set (it may be bending the nominal model to mimic the missing physics), or missed the
    # recording's structure (a long relaxing hold may outweigh the insertion and push the
    # puncture away), they also start from the parameter set's own values: there the
    # events are scanned again with the mechanism on, on the fitted samples (not shared
    # with the refit, as the events of a start from the refit are).
    starts = [baseline.values]
    if misfit or (getattr(subject, "far_start", True) and _moved_far(subject, baseline.values)):
        starts.append({})
    fitted = []
    budget = getattr(subject, "candidate_evaluations", CANDIDATE_EVALUATIONS)
    for mechanism in subject.library:
        if mechanism in nominal:
            continue
        say(f"trying {mechanism}")
        fits = [problem.fit(nominal | {mechanism}, start, budget, hold=True) for start in starts]
        fitted.append(min(fits, key=lambda model: model.rmse_fit))
    noise = _noise([baseline, *fitted])
    nominal_names = {item.name for item in free_parameters(subject, nominal)}
    candidates, polished = [], False
    for _ in range(REFIT_ROUNDS if fitted else 0):
        # the local rule only where the fitted data show a significant window too
        local = _holdout_windows(problem, baseline) if significant(mismatch) else None
        candidates, accepted = _ranked(problem, baseline, fitted, noise, local, misfit)
        if accepted and not polished and getattr(subject, "polish_winners", False):  # contenders.py
            fitted = polish(problem, fitted, accepted, budget, say)
            noise, polished = _noise([baseline, *fitted]), True
            candidates, accepted = _ranked(problem, baseline, fitted, noise, local, misfit)
        if not accepted:
            break
        # A candidate may win only because its fit found better values of the nominal
        # parameters: refit the nominal model from there; if it improves, it is the new
        # baseline and every candidate is judged against it again.
        say("refitting the nominal model from the best candidate's values")
        start = {name: value for name, value in accepted[0].model.values.items() if name in nominal_names}
        again = problem.fit(nominal, {**baseline.values, **start})
        if again.rmse_fit >= baseline.rmse_fit:
            break
        baseline = again
        mismatch = _windows(problem, baseline, phase, regimes)
        quality, misfit, suggestion = fit_quality(subject, problem, baseline)
    improved = preferred(subject, accepted, nominal, EVIDENCE_NATS).model if fitted and accepted else None
    if improved is not None and (significant(_windows(problem, improved, phase, regimes))
                                 or above_noise(improved, noise_floor([baseline, *fitted]))):
        # forward selection: every other mechanism added to the best single, even one that
        # did nothing alone (the first mechanism's mismatch may have hidden it)
        best_single = improved
        first_family = named(subject, best_single.mechanisms - nominal)
        for other, *_ in sorted(candidates, key=lambda c: -c.evidence_nats):
            if other is best_single:
                continue
            (extra,) = other.mechanisms - nominal
            if named(subject, {extra}) == first_family:  # two forms of one physics are not a pair
                continue
            say(f"trying {sorted(best_single.mechanisms - nominal)[0]} with {extra}")
            pair = problem.fit(best_single.mechanisms | {extra}, {**other.values, **best_single.values},
                               CANDIDATE_EVALUATIONS, hold=True)
            if pair.rmse_fit > best_single.rmse_fit:  # it nests the single: that start led elsewhere
                again = problem.fit(best_single.mechanisms | {extra}, best_single.values, CANDIDATE_EVALUATIONS,
                                    hold=True)
                pair = min(pair, again, key=lambda model: model.rmse_fit)
            shortfall = _second_shortfall(baseline, best_single, pair, noise,
                                          functools.partial(_apart_rmse, problem, baseline, best_single, pair, phase),
                                          "+".join(sorted(best_single.mechanisms - nominal)))
            off = _off(problem, best_single)
            if not shortfall and off is not None and not _earns_own(best_single, pair, off(pair), noise):
                shortfall = ("its values with the second mechanism off predict as well: the gain is the shared "
                             "parameters'")
            (judged,) = _captured(problem, [Candidate(pair, evidence_nats(baseline, pair, noise), not shortfall,
                                                      shortfall)], misfit)
            candidates.append(judged)
            if judged.accepted and (improved is best_single or pair.rmse_holdout < improved.rmse_holdout):
                improved = pair
    every_sample = False
    if improved is None and problem.holdout is None and not misfit and significant(mismatch):
        once = _seen_once(problem, baseline, phase, say)
        if once is not None:
            candidates.append(once)
            improved, every_sample = once.model, True
    final = improved or baseline
    remaining = significant(_windows(problem, final, phase, regimes))
    line = _periodic(problem, baseline)
    if line is not None:
        mismatch.append(line)
    warnings = [*recording.warnings, *at_bounds(subject, baseline)]
    if misfit and improved is not None:
        # the mechanism completes the nominal model: the verdict is the mechanism, and what the
        # nominal model alone missed is said
        warnings.append(f"the nominal model alone does not capture the recording: {'; '.join(misfit)}. "
                        f"With {named(subject, improved.mechanisms - nominal)} it does")
        misfit, suggestion = [], ""
    if misfit:
        verdict = "nominal_misfit"
    elif improved is not None:
        verdict = named(subject, improved.mechanisms - nominal)
    elif (line is not None or (significant(mismatch) and above_noise(baseline))
          or input_locked(problem, baseline, [baseline, *fitted])):
        verdict = "unexplained"
    else:
        verdict = "none"
    if verdict == "unexplained":
        warnings.extend(_held_out_only(problem, mismatch))
    candidates = _decided(candidates, improved, baseline.mechanisms)
    diagnosis = Diagnosis(subject.kind, verdict, baseline, candidates, improved, mismatch, remaining, "",
                          recording.table["t_s"].to_numpy(), problem.measured, phase,
                          time.perf_counter() - started, warnings,
                          quality, misfit, suggestion, recording.table,
                          None if problem.holdout is not None else problem.holdout_mask,
                          diagnosis_uncertainty(problem, baseline, improved),
                          None if improved is None else _effect(problem, baseline, improved, phase), every_sample)
    return dataclasses.replace(diagnosis, explanation=explain(diagnosis, subject, nominal, recording.measured))


def _decided(candidates: list[Candidate], improved: Model | None, nominal) -> list[Candidate]:
    """The accepted candidates' reasons say whether the verdict names them and, if not, why."""
    named_evidence = next((c.evidence_nats for c in candidates if c.model is improved), None)
    out = []
    for c in candidates:
        if c.accepted:
            if c.model is improved:
                decision = "named"
            elif improved is not None and c.model.mechanisms < improved.mechanisms:
                decision = "not named alone: the verdict names the pair it is part of"
            elif len(c.model.mechanisms - nominal) > 1:
                decision = "not named: the named pair predicts the held-out data better"
            elif named_evidence is not None and c.evidence_nats > named_evidence:
                decision = f"not named: a further form, and a first form comes within {EVIDENCE_NATS:g} nats"
            else:
                decision = "not named: less evidence than the named"
            c = c._replace(reason=decision + (f"; {c.reason}" if c.reason else ""))
        out.append(c)
    return out


def named(subject, mechanisms) -> str:
    """The verdict for added ``mechanisms``: the physics each is a form of, joined by ``+``."""
    return "+".join(sorted({subject.catalogue.family(name) for name in mechanisms}))


def forms(subject, mechanisms) -> str:
    """The forms behind a verdict, where they differ from the family's name (e.g. "bulk_viscoelasticity")."""
    return ", ".join(sorted(name for name in mechanisms if subject.catalogue.family(name) != name))


def explain(d: Diagnosis, subject, nominal, unit_column: str) -> str:
    """The plain-language explanation of a diagnosis.

    Parameters
    ----------
    d : Diagnosis
        The diagnosis (its explanation still empty).
    subject : Subject
        The diagnosis subject, for the names of the fitted parameters.
    nominal : frozenset of str
        The nominal mechanisms.
    unit_column : str
        The measured column (``p_Pa``, ``F_N``, ``T_Nmm``), whose suffix gives the unit.

    Returns
    -------
    str
    """
    unit = unit_column.split("_", 1)[1].replace("Nmm", "N mm")
    parts = [f"The refitted nominal model ({', '.join(sorted(nominal)) or 'base formulation'}) leaves an RMSE of "
             f"{d.baseline.rmse_fit:.4g} {unit} on the fitted data and {d.baseline.rmse_holdout:.4g} {unit} on held-out "
             "data."]
    shown = significant(d.mismatch)[:3]
    if shown:
        where = "; ".join(f"{w.span_text()} ({w.phase}, {w.regime}, "
                          f"{100 * w.share_of_error:.0f} % of the error)" for w in shown)
        parts.append(f"The recording departs from it at {where}.")
    elif d.improved is None and d.verdict != "nominal_misfit":
        parts.append("Its residual stays within the recording's noise.")
    else:  # the misfit sets the residual's own noise estimate, so no window stands out of it
        parts.append("No window of its residual stands out from the rest: the misfit is spread over the whole "
                     "recording.")
    if d.improved is not None:
        added = sorted(d.improved.mechanisms - nominal)
        fitted = ", ".join(f"{name} = {value:.4g}" for name, value in d.improved.values.items()
                           if any(name in [f.name for f in subject.free_mechanism.get(m, ())] for m in added))
        ratio = d.improved.rmse_holdout / d.baseline.rmse_holdout
        form = forms(subject, added)
        physics = " and ".join(named(subject, added).split("+")) + (f", in the form {form}" if form else "")
        several = len(added) > 1
        if d.every_sample:
            evidence = next(c.evidence_nats for c in d.candidates if c.model is d.improved)
            parts.append(f"The missing physics is {physics} ({fitted}). Its event lies in a held-out block, where "
                         "the fits on the other blocks saw no data, so it was fitted and judged on every sample "
                         f"({evidence:.0f} nats): its held-out RMSE is not a check.")
        else:
            parts.append(f"The missing physics is {physics} ({fitted}): with {'them' if several else 'it'} the "
                         f"held-out RMSE falls to {d.improved.rmse_holdout:.4g} {unit} ({100 * ratio:.0f} % of the "
                         "nominal model's).")
        if d.effect is not None:
            acting = "They act" if several else "It acts"
            phase = d.effect.phase
            where = ("" if not phase else f" (across the phases {phase})" if " and " in phase
                     else f" (mostly in the phase '{phase}')")
            parts.append(f"{acting} over {d.effect.span_text()}{where}, which "
                         f"holds {100 * d.effect.share_of_error:.0f} % of the nominal model's squared error.")
        if d.remaining:
            parts.append("Some mismatch remains that the library does not remove.")
    elif d.verdict == "nominal_misfit":
        doubt_only = all(reason.startswith("unit suspicion") for reason in d.misfit)
        lead = ("The recording's unit is in doubt, so no mechanism is named: " if doubt_only else
                "The refitted nominal model does not capture the recording's main structure, so no mechanism is "
                "named: ")
        reasons = "; ".join(d.misfit)
        parts.append(lead + reasons + ("" if reasons.endswith(("?", ".")) else ".") + " " + d.suggestion)
    elif d.verdict == "unexplained":
        parts.append("No mechanism of the library removes it clearly on held-out data: the missing physics is "
                     "outside the library (or the recording has an artefact).")
    else:
        parts.append("No mechanism is needed: the nominal model explains the recording to within its noise.")
    return " ".join(parts)

