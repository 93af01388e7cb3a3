"""Where a recording departs from its model: windows of the residual above its noise.

The residual's noise is estimated robustly (median absolute deviation, scaled to a normal's σ) and its
autocorrelation at lag 1 (ρ) is taken into account: the moving RMS over a window of
``w`` samples of AR(1) noise has a spread set by the *effective* number of independent
samples, w·(1 − ρ)/(1 + ρ), so the threshold does not fire on slow but ordinary noise.
The threshold is the χ² quantile that noise alone exceeds with probability 1 % anywhere in
the recording (Bonferroni over its independent windows). A window that reaches it extends
to where the moving RMS falls below the level noise exceeds in one window in ten (a
two-level, hysteresis threshold: the strict level decides whether, the loose one where).
Windows closer than one window length are merged; each reports its share of the total
squared error and the phase most of its samples are in.
"""

from __future__ import annotations

import numpy as np
from scipy.stats import chi2

from kernel.signals import moving_sum, power_spectrum, robust_sigma

from .results import Window

FALSE_ALARM = 0.01  # chance that noise alone raises one window anywhere in the recording
EXTENT_LEVEL = 0.1  # a found window extends while its moving RMS stays above this one-window noise level


def noise_model(residual: np.ndarray) -> tuple[float, float]:
    """Robust standard deviation and lag-1 autocorrelation of a residual (NaN ignored)."""
    r = residual[np.isfinite(residual)]
    centred = r - np.median(r)
    sigma = robust_sigma(r)
    rho = float(np.corrcoef(centred[:-1], centred[1:])[0, 1]) if r.size > 3 and np.std(centred) > 0 else 0.0
    return float(sigma), float(np.clip(rho, 0.0, 0.99))


def one_sample_steps(series: np.ndarray, neighbours: int = 3) -> np.ndarray:
    """Per sample k: how much more the series changes to sample k+1 than the median change of
    ``neighbours`` samples each side (signed; 0 at the last sample): a step within one sample."""
    change = np.diff(series)
    steps = np.zeros(series.size)
    if change.size < 2 * neighbours + 1:
        return steps
    windows = np.lib.stride_tricks.sliding_window_view(np.pad(change, neighbours, mode="edge"), 2 * neighbours + 1)
    steps[:-1] = change - np.median(np.delete(windows, neighbours, axis=1), axis=1)
    return steps


def mismatch_windows(t_s, residual, *, phase=None, sigma: float | None = None, rho: float | None = None,
                     window: int = 25) -> list[Window]:
    """Time windows where the residual stands out of its noise, largest share first."""
    t = np.asarray(t_s, dtype=float)
    r = np.asarray(residual, dtype=float)
    estimated_sigma, estimated_rho = noise_model(r)
    sigma = estimated_sigma if sigma is None else sigma
    rho = estimated_rho if rho is None else rho
    if sigma <= 0 or r.size < 2 * window:
        return []
    squared = np.where(np.isfinite(r), r, 0.0) ** 2
    counts = moving_sum(np.isfinite(r), window)
    mean_square = moving_sum(squared, window) / np.maximum(counts, 1.0)
    effective = max(window * (1.0 - rho) / (1.0 + rho), 1.0)
    # under noise alone the window's mean square is sigma²·chi²(n_eff)/n_eff; the level is
    # set for the whole recording (Bonferroni over its independent windows)
    independent = max(r.size * (1.0 - rho) / (1.0 + rho) / effective, 1.0)
    limit = sigma**2 * chi2.ppf(1.0 - FALSE_ALARM / independent, effective) / effective
    # a window found at that level extends while it stays above what noise exceeds in one
    # window in ten: the strict level decides whether, the loose one how far
    extent = sigma**2 * chi2.ppf(1.0 - EXTENT_LEVEL, effective) / effective
    loose = mean_square > extent
    edges = np.flatnonzero(np.diff(np.concatenate([[0], loose.astype(int), [0]])))
    runs = [[start, end] for start, end in zip(edges[::2], edges[1::2]) if np.any(mean_square[start:end] > limit)]
    merged = []
    for run in runs:
        if merged and run[0] - merged[-1][1] < window:
            merged[-1][1] = run[1]
        else:
            merged.append(run)
    total = float(squared.sum()) or 1.0
    found = []
    for start, end in merged:
        found.append(Window(float(t[start]), float(t[end - 1]), _most_common(phase, start, end),
                            float(squared[start:end].sum() / total)))
    return sorted(found, key=lambda item: -item.share_of_error)



EFFECT_LEVEL = 0.1  # a named mechanism acts where its contribution exceeds this share of its peak


def effect_window(t_s, contribution, residual, phase=None) -> Window | None:
    """Where a fitted mechanism acts: from the first to the last sample at which its contribution
    to the prediction (``contribution``, the model with it minus the same values without it)
    exceeds :data:`EFFECT_LEVEL` of its peak; None if it contributes nothing.

    The window's share is that of ``residual``'s (the nominal refit's) squared error inside it.
    """
    size = np.abs(np.asarray(contribution, dtype=float))
    size = np.where(np.isfinite(size), size, 0.0)
    if not size.max(initial=0.0) > 0.0:
        return None
    active = np.flatnonzero(size > EFFECT_LEVEL * size.max())
    start, end = int(active[0]), int(active[-1]) + 1
    squared = np.where(np.isfinite(residual), residual, 0.0) ** 2
    t = np.asarray(t_s, dtype=float)
    return Window(float(t[start]), float(t[end - 1]), _most_common(phase, start, end),
                  float(squared[start:end].sum() / (squared.sum() or 1.0)))


MOSTLY_ONE_PHASE = 0.6  # a window is named after one phase when it holds this share of its samples ...
SHARED_PHASE = 0.2  # ... else after every phase holding this share ("extension and compression")


def _most_common(phase, start: int, end: int) -> str | None:
    """The phase label of samples ``start:end``: the most common one, or, where none holds most of them
    (a damper's cycles), the common ones joined by "and"; None without labels."""
    if phase is None or end <= start:
        return None
    values, first, counts = np.unique(np.asarray(phase, dtype=object)[start:end].astype(str), return_index=True,
                                      return_counts=True)
    shares = counts / counts.sum()
    if shares.max() >= MOSTLY_ONE_PHASE:
        return str(values[np.argmax(counts)])
    return " and ".join(str(values[i]) for i in np.argsort(first) if shares[i] >= SHARED_PHASE)  # in order of time


LINE_NEIGHBOURS = 10  # ordinates on each side that set the local spectral level


def periodic_line(t_s, residual) -> tuple[float, float, float]:
    """The strongest spectral line of a residual: (frequency [Hz], p-value, share of its variance).

    Each periodogram ordinate is compared with the mean of its 2w = 20 neighbours, the
    local level of a smooth (coloured-noise) spectrum. Under such noise the ordinates are
    independent exponentials, so the ratio is F(2, 4w)-distributed, P(ratio > x) =
    (1 + x/(2w))^(−2w), and the largest of m ratios exceeds x with probability at most m
    times that (a local-level form of Fisher's 1929 g test for periodicity, Proc R Soc A
    125:54).
    Uneven or gapped samples are used as if evenly spaced at their median step.
    """
    t = np.asarray(t_s, dtype=float)
    r = np.asarray(residual, dtype=float)
    keep = np.isfinite(r)
    t, r = t[keep], r[keep] - np.mean(r[keep])
    w = LINE_NEIGHBOURS
    if r.size // 2 + 1 < 4 * w:  # too few ordinates for a local level
        return float("nan"), 1.0, 0.0
    frequencies, power = power_spectrum(r, 1.0 / float(np.median(np.diff(t))))
    ordinates = np.arange(w, power.size - w)
    window = moving_sum(power, 2 * w + 1)
    neighbours = (window[ordinates] - power[ordinates]) / (2 * w)
    ratio = power[ordinates] / np.maximum(neighbours, 1e-300)
    best = int(np.argmax(ratio))
    p_value = float(min(1.0, ordinates.size * (1.0 + ratio[best] / (2 * w)) ** (-2 * w)))
    peak = ordinates[best]
    frequency = frequencies[peak]
    share = float(power[peak - 1: peak + 2].sum() / power[1:].sum())
    return float(frequency), p_value, share
