"""The puncture candidates: force drops (the fast path for one inward stroke equals the plain search) and steps up."""

import numpy as np
import pytest

from bio2haptic.diagnose.locate import one_sample_steps
from bio2haptic.diagnose.needle_events import EVENT_DROP_DEPTH_M, JUMP_NOISE, event_options, force_drops
from bio2haptic.diagnose.subjects import membrane_forces_N


def plain_drops(z, force):
    drops = np.zeros(z.size)
    for k in range(z.size):
        ahead = (z >= z[k]) & (z <= z[k] + EVENT_DROP_DEPTH_M) & (np.arange(z.size) > k)
        if ahead.any():
            drops[k] = force[k] - force[ahead].min()
    return drops


@pytest.mark.parametrize("samples", [1, 2, 9, 3000])
def test_one_inward_stroke_gives_the_plain_search_s_drops(samples):
    rng = np.random.default_rng(samples)
    z = np.sort(np.r_[rng.uniform(0.0, 0.02, samples - samples // 4), np.full(samples // 4, 0.01)])  # with repeats
    force = rng.normal(size=samples)
    assert np.array_equal(force_drops(z, force), plain_drops(z, force))


def test_back_and_forth_is_searched_sample_by_sample():
    z = np.r_[np.linspace(0.0, 0.01, 400), np.linspace(0.01, 0.002, 100), np.linspace(0.002, 0.015, 500)]
    force = np.random.default_rng(0).normal(size=z.size)
    assert np.array_equal(force_drops(z, force), plain_drops(z, force))
    puncture = np.r_[np.linspace(0.0, 1.0, 300), np.full(200, 0.4)]  # a 0.6 N drop at the peak
    assert force_drops(np.linspace(0.0, 0.01, 500), puncture)[299] == pytest.approx(0.6)


def _step_up_insertion(noise_N=0.002):
    """An Okamura-type insertion whose cutting force exceeds the rupture force: a step up at 10 mm."""
    t = np.arange(0.0, 12.0, 0.01)
    z = np.clip(t - 1.0, 0.0, None) * 2e-3  # 2 mm/s after 1 s at rest
    delta = np.clip(z - 2e-3, 0.0, None)  # the surface at 2 mm
    contact = 0.3 * (delta / 8e-3) ** 2  # 0.3 N after 8 mm of dimpling
    force = np.where(z < 10e-3, contact, 0.45 + 10.0 * delta)  # cutting 0.45 N, friction 10 N/m
    return t, z, force + np.random.default_rng(1).normal(0.0, noise_N, t.size)


def test_a_step_up_is_a_puncture_candidate():
    t, z, force = _step_up_insertion()
    jumps = one_sample_steps(force)
    step = int(np.flatnonzero(z < 10e-3)[-1])
    assert int(np.argmax(jumps)) == step
    assert jumps[step] == pytest.approx(force[step + 1] - force[step], abs=0.02)
    options = event_options(t, z, force, 2e-5)
    depths = [onset + depth for onset, depth, *_ in options]
    near = [option for option, at in zip(options, depths) if abs(at - z[step]) < 0.1e-3]
    assert near, "the step up is not among the puncture candidates"
    assert near[0][2] == pytest.approx(0.3, abs=0.02)  # the rupture force: the contact's force before the step


def test_a_smooth_contact_has_no_step_up():
    t, z, force = _step_up_insertion()
    smooth = np.where(z < 10e-3, force, force[np.flatnonzero(z < 10e-3)[-1]])  # no puncture at all
    noise = 0.002
    assert one_sample_steps(smooth).max() < JUMP_NOISE * noise


def test_the_membrane_scan_is_sized_to_the_recording():
    """Brain-sized recordings keep the 5-100 mN grid; a liver's reaches half its span with the same step."""
    brain = membrane_forces_N(np.array([0.0, 0.08]))
    np.testing.assert_allclose(brain, np.geomspace(0.005, 0.1, 6))
    liver = membrane_forces_N(np.array([-0.1, 1.9, np.nan]))
    assert liver[0] == pytest.approx(0.005) and liver[-1] == pytest.approx(1.0)
    np.testing.assert_allclose(np.diff(np.log(liver)), np.log(20.0) / 5, rtol=0.1)
