"""The scipy forms of the robust σ, moving sums and periodograms give what the hand-written ones gave.

Each old form is kept here as it was written in bio2haptic/diagnose/locate.py and
bio2haptic/perception.py, and compared with the library on random data. The one deliberate
difference: scipy scales the median absolute deviation by the exact 1/Φ⁻¹(3/4) =
1.482602218505602 where the old code used 1.4826, so σ is larger by the factor
1.482602218505602 / 1.4826 = 1 + 1.5e-6 (and every noise threshold with it).
"""

import numpy as np
import pytest
from scipy.stats import norm

from bio2haptic.diagnose.locate import mismatch_windows, noise_model, periodic_line
from bio2haptic.perception import feasibility_check
from kernel.signals import moving_sum, power_spectrum, robust_sigma

MAD_RATIO = (1.0 / norm.ppf(0.75)) / 1.4826
LENGTHS = (999, 1000, 4096, 20001)


def _old_sigma(r):
    r = r[np.isfinite(r)]
    return 1.4826 * np.median(np.abs(r - np.median(r)))


def _old_periodic_line(t_s, residual):
    t, r = np.asarray(t_s, dtype=float), np.asarray(residual, dtype=float)
    keep = np.isfinite(r)
    t, r = t[keep], r[keep] - np.mean(r[keep])
    w = 10
    power = np.abs(np.fft.rfft(r)) ** 2
    if power.size < 4 * w:
        return float("nan"), 1.0, 0.0
    ordinates = np.arange(w, power.size - w)
    window = np.convolve(power, np.ones(2 * w + 1), mode="same")
    neighbours = (window[ordinates] - power[ordinates]) / (2 * w)
    ratio = power[ordinates] / np.maximum(neighbours, 1e-300)
    best = int(np.argmax(ratio))
    p_value = float(min(1.0, ordinates.size * (1.0 + ratio[best] / (2 * w)) ** (-2 * w)))
    peak = ordinates[best]
    frequency = peak / (r.size * float(np.median(np.diff(t))))
    share = float(power[peak - 1: peak + 2].sum() / power[1:].sum())
    return float(frequency), p_value, share


def _old_f95(t, T):
    dt = t[1] - t[0]
    detrended = T - np.linspace(T[0], T[-1], T.size)
    power = np.abs(np.fft.rfft(detrended)) ** 2
    frequencies = np.fft.rfftfreq(T.size, dt)
    cumulative = np.cumsum(power[1:])
    return float(frequencies[1:][np.searchsorted(cumulative, 0.95 * cumulative[-1])])


def _noise(n, seed):
    rng = np.random.default_rng(seed)
    return np.cumsum(rng.normal(size=n)) * 0.05 + rng.standard_t(3, size=n)  # drift and heavy tails


@pytest.mark.parametrize("n", LENGTHS)
def test_the_primitives_equal_numpy(n):
    x = _noise(n, n)
    assert robust_sigma(x) == pytest.approx(_old_sigma(x) * MAD_RATIO, rel=1e-12)
    for window in (2, 24, 25, 51):
        old = np.convolve(x, np.ones(window), mode="same")
        assert np.max(np.abs(moving_sum(x, window) - old)) <= 1e-12 * np.max(np.abs(old))
    frequencies, power = power_spectrum(x, 1000.0)
    old = np.abs(np.fft.rfft(x)) ** 2 / n**2
    assert np.max(np.abs(power - old)) <= 1e-12 * old.max()
    assert np.array_equal(frequencies, np.fft.rfftfreq(n, 1e-3)) or np.allclose(frequencies, np.fft.rfftfreq(n, 1e-3),
                                                                                rtol=1e-12, atol=0)


@pytest.mark.parametrize("seed", range(4))
def test_noise_model_and_windows_as_before(seed):
    n = 5000
    t = np.arange(n) * 1e-3
    residual = _noise(n, seed)
    residual[1000:1200] += 6.0 * np.sin(np.linspace(0, 9, 200))  # a mismatch
    residual[3000:3010] = np.nan
    sigma, rho = noise_model(residual)
    assert sigma == pytest.approx(_old_sigma(residual) * MAD_RATIO, rel=1e-12)
    centred = residual[np.isfinite(residual)] - np.median(residual[np.isfinite(residual)])
    assert rho == pytest.approx(float(np.clip(np.corrcoef(centred[:-1], centred[1:])[0, 1], 0, 0.99)), rel=1e-12)
    # the moving sums, with the old σ given: the same windows
    found = mismatch_windows(t, residual, sigma=_old_sigma(residual), rho=rho)
    expected = _old_windows(t, residual, _old_sigma(residual), rho)
    assert [(w.t_start_s, w.t_end_s) for w in found] == [(w[0], w[1]) for w in expected]
    assert [w.share_of_error for w in found] == pytest.approx([w[2] for w in expected], rel=1e-12)
    assert found  # the mismatch is there


def _old_windows(t, r, sigma, rho, window=25):
    """The old mismatch_windows core (np.convolve moving sums) on the same levels."""
    from scipy.stats import chi2

    squared = np.where(np.isfinite(r), r, 0.0) ** 2
    counts = np.convolve(np.isfinite(r).astype(float), np.ones(window), mode="same")
    mean_square = np.convolve(squared, np.ones(window), mode="same") / np.maximum(counts, 1.0)
    effective = max(window * (1.0 - rho) / (1.0 + rho), 1.0)
    independent = max(r.size * (1.0 - rho) / (1.0 + rho) / effective, 1.0)
    limit = sigma**2 * chi2.ppf(1.0 - 0.01 / independent, effective) / effective
    extent = sigma**2 * chi2.ppf(1.0 - 0.1, effective) / effective
    loose = mean_square > extent
    edges = np.flatnonzero(np.diff(np.concatenate([[0], loose.astype(int), [0]])))
    runs = [[a, b] for a, b in zip(edges[::2], edges[1::2]) if np.any(mean_square[a:b] > limit)]
    merged = []
    for run in runs:
        if merged and run[0] - merged[-1][1] < window:
            merged[-1][1] = run[1]
        else:
            merged.append(run)
    total = float(squared.sum())
    found = [(float(t[a]), float(t[b - 1]), float(squared[a:b].sum() / total)) for a, b in merged]
    return sorted(found, key=lambda item: -item[2])


@pytest.mark.parametrize("n", LENGTHS)
def test_periodic_line_as_before(n):
    t = np.arange(n) * 1e-3 + 0.5
    for residual in (_noise(n, 7), _noise(n, 8) + 0.8 * np.sin(2 * np.pi * 37.0 * t)):
        frequency, p_value, share = periodic_line(t, residual)
        old = _old_periodic_line(t, residual)
        assert frequency == pytest.approx(old[0], rel=1e-12)
        assert p_value == pytest.approx(old[1], rel=1e-9, abs=1e-300)  # a power of a ratio: rounding grows
        assert share == pytest.approx(old[2], rel=1e-12)
    assert periodic_line(t[:50], residual[:50])[1] == 1.0 == _old_periodic_line(t[:50], residual[:50])[1]


@pytest.mark.parametrize("n", LENGTHS)
def test_feasibility_frequency_as_before(n):
    t = np.arange(n) * 1e-3
    rng = np.random.default_rng(n)
    for torque in (50 + np.cumsum(rng.normal(size=n)), 100 + 40 * np.tanh((t - t.mean()) * 8) + rng.normal(size=n)):
        check = feasibility_check(t, torque, 10.0, 1e5)
        assert check.values["f95_Hz"] == pytest.approx(_old_f95(t, torque), rel=1e-12)
