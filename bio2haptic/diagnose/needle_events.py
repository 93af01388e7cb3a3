"""A needle recording's events, read off the recording before any fit: where the tissue is
touched, where it is punctured and with what force, and which samples a simulation needs.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import nnls

from tissue_models.needle import CATALOGUE, stick_times

from .locate import one_sample_steps

HOLD_TIME_STEP = 0.02  # while the needle is still, one simulated sample per 2 % of the time it has been still
EVENT_DROP_DEPTH_M = 0.5e-3  # a puncture is looked for as a force drop within this much further travel
EVENT_CANDIDATES = 3  # force drops tried as the puncture, plus "no puncture"
JUMP_CANDIDATES = 2  # and steps up of the force (a cutting force above the rupture force)
JUMP_NEIGHBOURS = 3  # a step's rise is compared with the median rise of this many samples each side
JUMP_NOISE = 6.0  # a step counts when its rise exceeds its neighbours' by this many noise levels
LINEAR_SHARES = (0.15, 0.85)  # contact shapes tried in the event scan: mostly quadratic, mostly linear
SCAN_MAXWELL_N_M2 = 300.0  # a viscous contact branch too weak to move the puncture, from where the fit can grow it
CONTACT_ONSETS = 60  # onsets tried by the contact's linear fit, between the first advancing sample and the puncture
# The Maxwell branch's time when the contact's fit finds a viscous term: far below a sample, so the branch is
# its Kelvin-Voigt limit c·δ·δ̇ with c = K'·τ (docs/diagnosis.md, "Needle refit bounds")
KELVIN_VOIGT_TIME_S = 1e-4
MIN_VISCOUS_SHARE = 0.05  # of the puncture force: a fitted viscous term below this is not taken as one
# At one speed v0 the viscous term c·δ·v0 is a spring of stiffness c·v0: the contact's samples tell c only
# where the part of δ·δ̇ that a1·δ + a2·δ² cannot draw is at least this share of it (speed smoothed first)
MIN_VISCOUS_INDEPENDENCE = 0.02
SPEED_SMOOTHING_SHARE = 0.05  # of the samples: the moving mean that takes a differentiated position's noise out


def simulation_samples(t_s: np.ndarray, z_m: np.ndarray, stick_speed_m_s: float) -> np.ndarray:
    """Indices of the samples a needle simulation needs: every one while moving, few while still.

    While the needle is still, the model's state follows closed forms of the time since it
    stopped (Prony relaxation, Maxwell decay e^(−dt/τ)), so a long step is exact there and
    the force in between is interpolated; samples around every start and stop are kept.
    """
    dt = np.diff(t_s, prepend=t_s[0] - (t_s[1] - t_s[0]))
    moving = np.abs(np.diff(z_m, prepend=z_m[0])) / dt > stick_speed_m_s
    still_s = stick_times(moving, dt)
    stage = np.floor(np.log1p(still_s / dt.min()) / np.log1p(HOLD_TIME_STEP))
    keep = moving | np.r_[moving[1:], True] | np.r_[True, stage[1:] != stage[:-1]]
    return np.flatnonzero(keep)


def deflection_at(force_N, a1, a2):
    """Deflection δ [m] at which a1·δ + a2·δ² reaches ``force_N``."""
    if a2 <= 0.0:
        return force_N / a1
    return (-a1 + np.sqrt(a1 * a1 + 4.0 * a2 * force_N)) / (2.0 * a2)


def force_drops(z_m: np.ndarray, force_N: np.ndarray) -> np.ndarray:
    """Per sample k: how far the force falls below F[k] within the next EVENT_DROP_DEPTH_M of travel
    (over later samples j with z[k] ≤ z[j] ≤ z[k] + EVENT_DROP_DEPTH_M; 0 where there is none)."""
    size = z_m.size
    drops = np.zeros(size)
    if size > 1 and np.all(np.diff(z_m) >= 0):
        # One stroke inward: the later samples in reach are the index range k+1..last[k]; their
        # minimum by a sparse table of minima over power-of-two spans (exact, O(N log N)).
        last = np.searchsorted(z_m, z_m + EVENT_DROP_DEPTH_M, side="right") - 1
        first = np.arange(1, size + 1)
        has = last >= first
        table = [force_N]
        while 2 ** len(table) <= size:
            half = 2 ** (len(table) - 1)
            table.append(np.minimum(table[-1][:-half], table[-1][half:]))
        k = np.flatnonzero(has)
        level = np.floor(np.log2(last[k] - first[k] + 1)).astype(int)
        lowest = np.empty(k.size)
        for j in np.unique(level):
            at = level == j
            lowest[at] = np.minimum(table[j][first[k][at]], table[j][last[k][at] - 2 ** j + 1])
        drops[k] = force_N[k] - lowest
        return drops
    for k in range(size):  # back and forth: every later sample in reach, one by one
        ahead = (z_m >= z_m[k]) & (z_m <= z_m[k] + EVENT_DROP_DEPTH_M) & (np.arange(size) > k)
        if ahead.any():
            drops[k] = force_N[k] - force_N[ahead].min()
    return drops


def contact_fit(z_m, v_m_s, force_N, z_puncture_m):
    """Onset and contact law f = a1·δ + a2·δ² + c·δ·δ̇ fitted to the samples before a puncture.

    At a given onset the law is linear in (a1, a2, c), so it is fitted by non-negative least
    squares (zero force before the onset) at each of :data:`CONTACT_ONSETS` onsets; the best
    onset wins. ``force_N`` is relative to the level before contact. Where the speed in
    contact hardly varies, c·δ·δ̇ cannot be told from a1·δ (:func:`viscous_identifiable`) and
    c is 0: any split of the two would be the noise's, and another speed would show it.
    Returns (onset [m], a1 [N/m], a2 [N/m²], c [N s/m²]) or None with too few samples.
    """
    if z_m.size < 5 or z_puncture_m - z_m[0] < 2e-4:
        return None
    speed = np.clip(v_m_s, 0.0, None)
    smoothed = moving_mean(speed, max(1, int(SPEED_SMOOTHING_SHARE * z_m.size)))
    best = None
    for onset in np.linspace(z_m[0], z_puncture_m - 1e-4, CONTACT_ONSETS):
        deflection = np.clip(z_m - onset, 0.0, None)
        touching = deflection > 0.0
        if touching.sum() < 3:
            continue
        d = deflection[touching]
        columns = [d, d**2]
        if viscous_identifiable(d, smoothed[touching]):
            columns.append(d * speed[touching])
        columns = np.column_stack(columns)
        scale = np.linalg.norm(columns, axis=0)
        scale[scale == 0.0] = 1.0
        coefficients, residual = nnls(columns / scale, force_N[touching])
        sse = residual**2 + float(force_N[~touching] @ force_N[~touching])
        if best is None or sse < best[0]:
            law = np.zeros(3)
            law[:coefficients.size] = coefficients / scale
            best = (sse, float(onset), *law)
    return None if best is None else best[1:]


def moving_mean(series: np.ndarray, width: int) -> np.ndarray:
    """Mean over ``width`` samples about each one (fewer at the ends), by cumulative sums."""
    width = int(np.clip(width, 1, max(series.size, 1)))
    sums = np.concatenate([[0.0], np.cumsum(series)])
    first = np.arange(series.size) - width // 2  # the window's first sample, before the ends cut it
    low, high = np.maximum(first, 0), np.minimum(first + width, series.size)
    return (sums[high] - sums[low]) / (high - low)


def viscous_identifiable(deflection_m, speed_m_s) -> bool:
    """Whether contact samples can tell a viscous term c·δ·δ̇ from the spring a1·δ + a2·δ².

    It can where the part of δ·δ̇ that the spring's two columns do not draw is at least
    :data:`MIN_VISCOUS_INDEPENDENCE` of it: at one speed it draws all of it.
    """
    viscous = deflection_m * speed_m_s
    norm = float(np.linalg.norm(viscous))
    if norm == 0.0:
        return False
    spring = np.column_stack([deflection_m, deflection_m**2])
    drawn = spring @ np.linalg.lstsq(spring, viscous, rcond=None)[0]
    return bool(np.linalg.norm(viscous - drawn) >= MIN_VISCOUS_INDEPENDENCE * norm)


def _punctures(zi, fi):
    """The level before contact, the noise and the candidate punctures (indices) of the advancing samples:
    the largest force drops, then the largest steps up (a cutting force above the rupture force, as
    Okamura et al. 2004's model gives when F_cut > F_rupture)."""
    level = float(np.median(fi[: max(3, zi.size // 50)]))
    noise = 1.4826 * float(np.median(np.abs(np.diff(fi) - np.median(np.diff(fi))))) / np.sqrt(2.0) or 1e-6
    punctures = []
    for score, least, most in ((force_drops(zi, fi), 3.0, EVENT_CANDIDATES),
                               (one_sample_steps(fi, JUMP_NEIGHBOURS), JUMP_NOISE, EVENT_CANDIDATES + JUMP_CANDIDATES)):
        for k in np.argsort(-score):
            if score[k] < least * noise or len(punctures) >= most:
                break
            if all(abs(zi[k] - zi[j]) > 1e-3 for j in punctures):
                punctures.append(int(k))
    return level, noise, punctures


def event_samples(z_m):
    """The samples that judge the event scan: from the start to where the tip first reaches its deepest point.

    Afterwards the force shows the hold and the retraction, whose transitions (presliding,
    tip engagement, the force channel's lead) are found from the refined fit
    (``NeedleSubject.late_scans``); at the scan's values their misfit would outweigh the
    contact's shape in the comparison.
    """
    return np.arange(z_m.size) <= int(np.argmax(z_m))


def event_options(t_s, z_m, force_N, stick_speed_m_s, maxwell_time_s=0.5, contact_law=False) -> list:
    """Starting points of the event scan, read off the recording (global, before any local fit).

    Candidate punctures are the largest force drops while the needle advances (and "no
    puncture"); candidate contact onsets are where the force first leaves its level at the
    start of the insertion by 3 noise levels or by 10 % / 40 % of the puncture force, or
    where the needle starts to move. Cutting force and friction per length come from a line
    F = F_cut + C·(z − z_onset) through the advancing samples after the puncture.
    The contact's viscous branch and the rupture's speed dependence start (almost) off, so
    the polynomial alone puts the puncture where the recording shows it.
    With ``contact_law`` each puncture is also given the onset and contact law of
    :func:`contact_fit`: its viscous term as the Maxwell branch's Kelvin–Voigt limit
    (τ = :data:`KELVIN_VOIGT_TIME_S`) and the polynomial's static deflection at the rupture
    force as the puncture depth.
    Returns tuples (onset, puncture depth, rupture force, linear share, cutting, friction,
    Maxwell stiffness, rupture speed exponent, Maxwell time); ``maxwell_time_s`` is the
    latter where the branch starts almost off.
    """
    v = np.gradient(z_m, t_s)
    inserting = np.flatnonzero(v > stick_speed_m_s)
    if inserting.size < 10:
        return []
    zi, fi = z_m[inserting], force_N[inserting]
    level, noise, punctures = _punctures(zi, fi)
    options = []
    for k in [*punctures, None]:
        if k is None:  # no puncture: the contact spring all the way (a rupture force above the peak)
            z_puncture, peak = float(zi.max()) + 1e-3, float(fi.max() - level)
        else:
            z_puncture, peak = float(zi[k]), float(fi[k] - level)
        peak = max(peak, 3.0 * noise, 1e-3)
        before = np.arange(zi.size) < (k if k is not None else zi.size)
        onsets = {float(zi[0])}
        for threshold in (3.0 * noise, 0.1 * peak, 0.4 * peak):
            above = np.flatnonzero(before & (fi - level > threshold))
            if above.size:
                onsets.add(float(zi[above[0]]))
        after = (~before) & (zi > z_puncture + EVENT_DROP_DEPTH_M)
        fitted = contact_fit(zi[before], v[inserting][before], fi[before] - level, z_puncture) if contact_law \
            else None
        if fitted is not None:
            onsets.add(fitted[0])
        for onset in sorted(onsets):
            if z_puncture - onset < 1e-4:
                continue
            cutting, friction = 0.1 * peak, 0.1 * peak / max(z_puncture - onset, 1e-3)
            if after.sum() >= 5:
                slope, intercept = np.polyfit(zi[after] - onset, fi[after] - level, 1)
                cutting, friction = max(float(intercept), 1e-4), max(float(slope), 1e-3)
            for share in LINEAR_SHARES:
                options.append((onset, z_puncture - onset, peak, share, cutting, friction, SCAN_MAXWELL_N_M2, 0.0,
                                maxwell_time_s))
            if fitted is not None and onset == fitted[0]:
                _, a1, a2, damping = fitted
                if a1 > 0.0 or a2 > 0.0:
                    static = float(deflection_at(peak, a1, a2))
                    share = float(np.clip(a1 * static / peak, 0.0, 1.0))
                    speed = float(np.median(v[inserting][before]))
                    # a viscous term that carries little at the puncture is left to the Maxwell branch's start
                    viscous = damping * (z_puncture - onset) * speed >= MIN_VISCOUS_SHARE * peak
                    options.append((onset, static, peak, share, cutting, friction,
                                    damping / KELVIN_VOIGT_TIME_S if viscous else SCAN_MAXWELL_N_M2, 0.0,
                                    KELVIN_VOIGT_TIME_S if viscous else maxwell_time_s))
    return options


# Tried on grids once the rest is refined (late_grids): the transition lengths from below any sample's
# travel (abrupt) to a few mm, the force lead in samples of the recording, the onset around the fitted one
TRANSITION_GRID_M = (1e-8, 3e-6, 1e-5, 3e-5, 1e-4, 3e-4, 1e-3, 3e-3)
LEAD_GRID_SAMPLES = (-1.0, -0.5, 0.0, 0.5, 1.0)
ONSET_SHIFTS_M = (-3e-3, -2e-3, -1e-3, -0.5e-3, -0.25e-3, 0.0, 0.25e-3, 0.5e-3, 1e-3)
SHARE_GRID = (0.0, 0.25, 0.5, 0.75, 1.0)  # contact_linear_share: purely quadratic to purely linear
MIN_DEFLECTION_M = 1e-4  # the low end of puncture_depth_m
# A second membrane's shape about the rupture its fit placed: the dimpling it takes (its surface that much
# above the rupture point) and its rupture force relative to the fitted one
MEMBRANE = ("extra_membrane_depth_m", "extra_membrane_rupture_force_N", "extra_membrane_stiffness_a2_N_m2")
MEMBRANE_DIMPLINGS_M = (0.3e-3, 0.6e-3, 1e-3, 1.5e-3, 2e-3, 3e-3, 4e-3, 5e-3)
MEMBRANE_FORCE_FACTORS = (0.5, 0.6, 0.7, 0.85, 1.0, 1.2, 1.4, 2.0)


def late_grids(t_s, values: dict) -> dict:
    """The needle's late scans, ``{names: (options, refine)}``, from the refined fit ``values``.

    - The onset with the puncture held where the fit put it (onset + deflection fixed),
      jointly with the contact's shape: the onset's range spans 300 mm, so the local fit's
      difference steps are millimetres and it trades an early quadratic contact for a late
      linear one. Refined afterwards with the rest.
    - The Dahl presliding distance and the tip engagement shape only the few samples after
      a reversal or a rupture. Refined with the rest, their difference steps move a puncture
      by a sample and the least squares leaves the basin the event scan found (two of the
      blind benchmark's nulls, docs/diagnosis.md "Needle refit bounds"). On the grid both
      ends are reached: the abrupt Karnopp reversal and Okamura's immediate tip force at
      the bottom. Not refined.
    - The force channel's lead over the depth, in half samples (a channel that switches a
      sample before the depth moves). Not refined.
    - A second membrane's dimpling and force with its rupture point held (surface + static
      dimpling √(F/a2)): its depth is scanned with a 1 mm dimpling, so a membrane that dimples
      further is placed too deep otherwise. Its force and stiffness are refined afterwards
      (their early scan's flag), its depth is not.
    """
    onset, depth = values.get("contact_onset_m"), values.get("puncture_depth_m")
    contact = []
    if onset is not None and depth is not None:
        punctured_at = onset + depth
        contact = [(onset + shift, punctured_at - onset - shift, share) for shift in ONSET_SHIFTS_M
                   for share in SHARE_GRID if punctured_at - onset - shift >= MIN_DEFLECTION_M]
    pairs = [(presliding, engagement) for presliding in TRANSITION_GRID_M for engagement in TRANSITION_GRID_M]
    membrane = []
    if all(name in values for name in MEMBRANE) and values[MEMBRANE[2]] > 0.0:
        surface, force, a2 = (values[name] for name in MEMBRANE)
        rupture_at = surface + np.sqrt(force / a2)
        ranges = [(item.low, item.high) for item in CATALOGUE["extra_membrane"].parameters]
        options = [(rupture_at - dimpling, factor * force, factor * force / dimpling**2)
                   for dimpling in MEMBRANE_DIMPLINGS_M for factor in MEMBRANE_FORCE_FACTORS]
        # an option outside a range is left out, not clipped: clipped, it would move the rupture point
        membrane = [option for option in options if all(low <= x <= high for x, (low, high) in zip(option, ranges))]
    dt = float(np.median(np.diff(t_s)))
    return {MEMBRANE: (membrane, False),  # the early scans' flags stand: force and stiffness refined, depth not
            ("contact_onset_m", "puncture_depth_m", "contact_linear_share"): (contact, True),
            ("presliding_distance_m", "tip_engagement_distance_m"): (pairs, False),
            ("force_lead_s",): ([(k * dt,) for k in LEAD_GRID_SAMPLES], False)}
