"""Mismatch windows: found where an effect hides, absent in noise alone (white or coloured)."""

import numpy as np
import pytest

from bio2haptic.diagnose.locate import effect_window, mismatch_windows, noise_model, periodic_line


def ar1_series(rng, n, sigma, rho):
    """AR(1) noise of stationary standard deviation ``sigma`` and lag-1 correlation ``rho``."""
    innovations = rng.normal(0.0, sigma * np.sqrt(1 - rho**2), n)
    noise = np.empty(n)
    noise[0] = rng.normal(0.0, sigma)
    for k in range(1, n):
        noise[k] = rho * noise[k - 1] + innovations[k]
    return noise


def ar1_noise(n, rho, sigma, seed):
    return ar1_series(np.random.default_rng(seed), n, sigma, rho)


def iou(a, b):
    overlap = max(0.0, min(a[1], b[1]) - max(a[0], b[0]))
    return overlap / (max(a[1], b[1]) - min(a[0], b[0]))


def test_noise_model_recovers_sigma_and_rho():
    sigma, rho = noise_model(ar1_noise(20000, 0.6, 3.0, seed=1))
    assert abs(sigma - 3.0) < 0.15 and abs(rho - 0.6) < 0.03


def test_a_hidden_bump_is_located():
    t = np.arange(0.0, 1000.0, 1.0)
    residual = ar1_noise(t.size, 0.5, 5.0, seed=2) + np.where((t >= 300) & (t < 400), 12.0, 0.0)
    phase = np.where(t < 600, "infusion", "relaxation")
    windows = mismatch_windows(t, residual, phase=phase)
    assert windows and iou((windows[0].t_start_s, windows[0].t_end_s), (300.0, 400.0)) >= 0.5
    assert windows[0].phase == "infusion"
    assert windows[0].share_of_error > 0.3  # 10 % of the time carries far more than 10 % of the error


def test_a_weak_bump_is_located_over_its_extent_not_just_its_peak():
    # a triangle peaking at 2.4 sigma: only its top reaches the detection level, the window
    # then extends to where the moving RMS falls back into the noise
    t = np.arange(0.0, 2000.0, 1.0)
    bump = 12.0 * np.clip(1.0 - np.abs(t - 1000.0) / 150.0, 0.0, None)
    support = (t[bump > 1.2][0], t[bump > 1.2][-1])  # above 10 % of its peak, as the blind benchmark scores
    overlaps = []
    for seed in range(10):
        windows = mismatch_windows(t, ar1_noise(t.size, 0.5, 5.0, seed) + bump)
        overlaps.append(iou((windows[0].t_start_s, windows[0].t_end_s), support) if windows else 0.0)
    assert np.median(overlaps) >= 0.5


def test_noise_alone_gives_no_windows_white_or_coloured():
    t = np.arange(0.0, 2000.0, 1.0)
    false_alarms = sum(bool(mismatch_windows(t, ar1_noise(t.size, rho, 5.0, seed)))
                       for seed in range(20) for rho in (0.0, 0.8))
    assert false_alarms <= 2  # of 40 noise-only residuals


def test_periodic_line_is_rare_in_coloured_noise_and_found_when_present():
    t = np.arange(6000) * 1e-3
    white = np.random.default_rng(9)
    p_values = [periodic_line(t, ar1_noise(t.size, 0.9, 1.0, seed) + white.normal(0.0, 1.0, t.size))[1]
                for seed in range(100)]
    assert np.mean(np.array(p_values) < 1e-3) <= 0.02  # the level is a bound over all ordinates
    tremor = ar1_noise(t.size, 0.9, 1.0, 200) + white.normal(0.0, 1.0, t.size) + 1.0 * np.sin(2 * np.pi * 6.0 * t)
    frequency, p_value, share = periodic_line(t, tremor)
    assert abs(frequency - 6.0) < 0.2 and p_value < 1e-6 and share > 0.05


def test_a_mechanisms_window_spans_where_its_contribution_exceeds_a_tenth_of_its_peak():
    t = np.arange(0.0, 100.0, 0.5)
    drift = np.where(t >= 20.0, 1.0 - np.exp(-(t - 20.0) / 10.0), 0.0)  # a warm-up from 20 s to the end
    residual = np.where(t >= 60.0, 1.0, 0.1)
    phase = np.where(t < 50.0, "insertion", "hold")
    window = effect_window(t, -drift, residual, phase)
    assert window.t_start_s == t[drift > 0.1][0] and window.t_end_s == 99.5  # 1 - e^(-x) = 0.1 at x = 1.05 s
    assert window.phase == "hold"
    inside = t >= window.t_start_s
    assert window.share_of_error == pytest.approx(np.sum(residual[inside] ** 2) / np.sum(residual**2))
    assert effect_window(t, np.where(t < 30.0, np.nan, 0.0), residual) is None  # it contributes nothing


def test_a_window_over_alternating_phases_is_named_after_both():
    """A damper's cycles: a whole-record window is 'extension and compression', not whichever has a sample more."""
    t = np.linspace(0.0, 4.0, 4000)
    cycles = np.where(np.sin(2 * np.pi * t) >= 0.0, "extension", "compression")
    contribution = np.ones_like(t)
    assert effect_window(t, contribution, contribution, cycles).phase == "extension and compression"
    mostly = np.where(t < 3.0, "hold", "retraction")  # three quarters in one phase: that phase
    assert effect_window(t, contribution, contribution, mostly).phase == "hold"
