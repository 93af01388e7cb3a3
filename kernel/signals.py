"""Signal statistics shared by the checks and the diagnosis, computed by scipy.

:func:`robust_sigma` (the median absolute deviation scaled to a normal's σ),
:func:`moving_sum` (a centred running sum with zeros beyond the ends) and
:func:`power_spectrum` (the periodogram |X_k|²/N² per ordinate) are the forms the
perceptual checks and the mismatch search were written with.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage, signal, stats


def robust_sigma(values) -> float:
    """σ of normal noise from the median absolute deviation: MAD / Φ⁻¹(3/4) (= 1.4826·MAD).

    ``scipy.stats.median_abs_deviation(scale="normal")``; NaN is not ignored (drop it first).
    """
    return float(stats.median_abs_deviation(np.asarray(values, dtype=float), scale="normal"))


def moving_sum(values, window: int) -> np.ndarray:
    """Sum over ``window`` samples centred on each one, zeros beyond the ends (``np.convolve`` 'same').

    ``scipy.ndimage.uniform_filter1d`` (a running mean) times the window; for an even window
    the extra sample is on the left, as ``np.convolve(values, np.ones(window), "same")``.
    """
    values = np.asarray(values, dtype=float)
    return window * ndimage.uniform_filter1d(values, size=window, mode="constant", cval=0.0)


def power_spectrum(values, sample_rate_Hz: float) -> tuple[np.ndarray, np.ndarray]:
    """Frequencies [Hz] and power |X_k|²/N² of each non-negative ordinate of ``values``.

    ``scipy.signal.periodogram`` (boxcar window, no detrending, ``scaling="spectrum"``),
    whose one-sided spectrum doubles every ordinate but zero (and Nyquist for an even
    length); the doubling is undone so each ordinate weighs as in a two-sided spectrum
    and ratios between neighbours, the Nyquist one included, are those of |X_k|².
    """
    values = np.asarray(values, dtype=float)
    frequencies, power = signal.periodogram(values, fs=sample_rate_Hz, window="boxcar", detrend=False,
                                            scaling="spectrum")
    doubled = np.ones(power.size, dtype=bool)
    doubled[0] = False
    if values.size % 2 == 0:
        doubled[-1] = False
    return frequencies, np.where(doubled, 0.5 * power, power)
