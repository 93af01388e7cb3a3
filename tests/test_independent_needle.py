"""The independent needle generator (benchmarks/independent_needle.py): its effects are what they claim."""

import dataclasses
import functools
import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

PATH = Path(__file__).resolve().parents[1] / "benchmarks" / "independent_needle.py"
_spec = importlib.util.spec_from_file_location("independent_needle", PATH)
generator = importlib.util.module_from_spec(_spec)
sys.modules[_spec.name] = generator  # dataclasses look their module up there
_spec.loader.exec_module(generator)

CASES = generator.case_set()
EFFECT_CASES = [case for case in CASES if len(case.label) == 1]
PAIR_CASES = [case for case in CASES if len(case.label) == 2]


def _null_of(case):
    return dataclasses.replace(case, label=(), target_snr=None, effects=generator.Effects())


@functools.lru_cache(maxsize=None)
def _effect(case):
    """(time, depth, the recording with the effect minus the same recording without it, the noise's std)."""
    table, _, snr, window = generator.recordings(case)
    null = generator.recordings(_null_of(case))[0]  # the same seed: the same noise and sensor zero
    t, z, clean = generator._reading(_null_of(case), generator.Effects(), generator.MAIN)
    return t, z, (table.F_N - null.F_N).to_numpy(), float(np.std(null.F_N.to_numpy() - clean)), snr, window


def test_generator_is_independent_of_the_models():
    imports = {line.split()[1].split(".")[0] for line in PATH.read_text().splitlines()
               if line.strip().startswith(("import ", "from "))}
    assert imports == {"__future__", "dataclasses", "numpy", "pandas"}


def test_the_case_list_is_fixed_nulls_then_each_effect_at_each_snr():
    assert [c.answer for c in CASES].count("none") == 10 and len(CASES) == 33
    assert sorted((c.answer, c.target_snr) for c in EFFECT_CASES) == sorted(
        (name, snr) for name in generator.EFFECTS for snr in (0.5, 1.0, 2.0, 4.0, 8.0))
    assert len(PAIR_CASES) == 3
    assert [c.seed for c in generator.case_set()] == [c.seed for c in CASES]


@pytest.mark.parametrize("case", EFFECT_CASES, ids=lambda c: f"{c.answer}-{c.target_snr:g}")
def test_zero_amplitude_is_the_null_and_the_measured_snr_is_the_target(case):
    amplitude = generator.AMPLITUDES[case.label[0]]
    off = dataclasses.replace(case.effects, **{amplitude: 0.0})  # the drawn shape, switched off
    for program in (generator.MAIN, generator.HELD_OUT):
        np.testing.assert_array_equal(generator._reading(case, off, program)[2],
                                      generator._reading(case, generator.Effects(), program)[2])
    t, _, effect, noise_std, snr, window = _effect(case)
    assert np.sqrt(np.mean(effect**2)) / noise_std == pytest.approx(case.target_snr, rel=1e-6)
    assert snr == pytest.approx(case.target_snr, rel=1e-6)
    # the window holds every sample where the effect exceeds a tenth of its peak, and most of its energy
    inside = (t >= window[0]) & (t <= window[1])
    assert np.all(np.abs(effect[~inside]) <= 0.1 * np.abs(effect).max() + 1e-12)
    assert np.sum(effect[inside] ** 2) >= 0.97 * np.sum(effect**2)


def test_each_effect_of_a_pair_alone_has_the_target_snr_and_the_pair_is_measured():
    for case in PAIR_CASES:
        t, _, effect, noise_std, snr, _ = _effect(case)
        assert snr == pytest.approx(np.sqrt(np.mean(effect**2)) / noise_std, rel=1e-6)
        effects = generator.scaled(case, noise_std)
        for name in case.label:
            amplitude = generator.AMPLITUDES[name]
            others = {generator.AMPLITUDES[other]: 0.0 for other in case.label if other != name}
            alone = generator._reading(case, dataclasses.replace(effects, **others), generator.MAIN)[2]
            clean = generator._reading(case, generator.Effects(), generator.MAIN)[2]
            assert getattr(effects, amplitude) != 0.0
            assert np.sqrt(np.mean((alone - clean) ** 2)) / noise_std == pytest.approx(case.target_snr, rel=1e-6)


def _one(name, snr=4.0):
    return next(c for c in EFFECT_CASES if c.answer == name and c.target_snr == snr)


def _scaled(case):
    return generator.scaled(case, _effect(case)[3])


def test_speed_friction_is_a_power_law_of_speed_per_inserted_length():
    case = _one("velocity_dependent_friction")
    effects = _scaled(case)
    t, z, effect, *_ = _effect(case)
    v = np.gradient(z, t)
    length = z - case.insertion.surface_m
    speed = case.insertion.speed_m_s
    per_length = {}
    for k in generator.MAIN.insert_speeds:  # cruising at each insertion speed, past the puncture
        cruising = (np.abs(v - k * speed) < 1e-3 * speed) & (effect != 0.0)
        assert cruising.sum() > 20
        per_length[k] = np.median(effect[cruising] / length[cruising])
    m = effects.friction_speed_exponent
    assert per_length[1.0] == pytest.approx(effects.friction_speed_N_m * (speed / 1e-3) ** m, rel=1e-6)
    assert per_length[2.5] / per_length[1.0] == pytest.approx(2.5**m, rel=1e-6)
    assert np.median(effect[v < -1e-4]) < 0  # the extra friction opposes the retraction too


def test_relaxation_acts_only_in_the_hold_as_a_power_law():
    case = _one("tissue_relaxation")
    effects = _scaled(case)
    t, z, effect, *_ = _effect(case)
    still = np.abs(np.gradient(z, t)) <= generator.STICK_BAND_M_S
    assert np.all(effect[~still] == 0.0)
    hold = np.flatnonzero(still & (z == z.max()))
    held_N = generator._reading(case, generator.Effects(), generator.MAIN)[2][hold[0]]
    elapsed = t[hold] - t[hold[0]]
    expected = -held_N * effects.relaxation_share * (
        1 - (1 + elapsed / effects.relaxation_time_s) ** -effects.relaxation_exponent)
    np.testing.assert_allclose(effect[hold], expected, atol=1e-12)


def test_second_membrane_is_a_linear_spring_that_ruptures_at_its_force():
    case = _one("extra_membrane")
    effects = _scaled(case)
    t, z, effect, *_ = _effect(case)
    pressed = np.flatnonzero(effect != 0.0)
    depth = z[pressed] - case.insertion.surface_m - effects.membrane_depth_m
    np.testing.assert_allclose(effect[pressed], effects.membrane_force_N * depth / effects.membrane_dimpling_m,
                               rtol=1e-9)
    assert np.all(np.diff(z[pressed]) > 0)  # one stretch while advancing
    step = np.max(np.diff(z))  # it ruptures on reaching F_2, within one sample's travel
    assert effects.membrane_force_N * (1 - step / effects.membrane_dimpling_m) <= effect.max() < effects.membrane_force_N


def test_drift_is_an_exponential_warm_up_from_the_recordings_start():
    case = _one("sensor_drift")
    effects = _scaled(case)
    t, _, effect, *_ = _effect(case)
    np.testing.assert_allclose(effect, effects.drift_N * (1 - np.exp(-t / effects.drift_time_s)), atol=1e-12)
    assert np.sign(effects.drift_N) == case.effects.drift_N  # scaling keeps the drawn sign


def test_the_held_out_run_is_the_same_tissue_under_another_program():
    case = _one("velocity_dependent_friction", 2.0)
    table, held, _, _ = generator.recordings(case)
    assert list(held.columns) == ["t_s", "z_m", "F_N"]
    assert held.z_m.max() == pytest.approx(table.z_m.max())  # the same depth in the same coordinate
    v_main, v_held = (np.gradient(x.z_m, x.t_s) for x in (table, held))
    speed = case.insertion.speed_m_s
    first = lambda v, z: np.median(v[(v > 0.5 * speed) & (z < 0.3 * z.max())])  # noqa: E731
    assert first(v_main, table.z_m.to_numpy()) == pytest.approx(speed, rel=1e-3)
    assert first(v_held, held.z_m.to_numpy()) == pytest.approx(2.5 * speed, rel=1e-3)
    still = lambda x: int(np.sum(np.abs(np.gradient(x.z_m, x.t_s)) <= generator.STICK_BAND_M_S))  # noqa: E731
    assert still(held) < still(table)  # a shorter hold


def test_the_scores_localise_only_the_effects_confined_to_a_window(monkeypatch):
    """median_iou over every effect, median_iou_local over the membranes alone (as the own blind benchmark)."""
    monkeypatch.syspath_prepend(str(PATH.parent))
    import pandas as pd
    from diagnose_independent import scores
    frame = pd.DataFrame({"answer": ["none", "extra_membrane", "extra_membrane", "sensor_drift", "sensor_drift"],
                          "verdict": ["none", "extra_membrane", "unexplained", "sensor_drift", "none"],
                          "correct": [True, True, False, True, False], "snr": [float("nan"), 4.0, 2.0, 4.0, 8.0],
                          "iou": [None, 0.8, 0.6, 0.02, 0.0], "holdout_ratio": [1.0, 0.6, 1.0, 0.8, 1.0],
                          "seconds": [1.0] * 5})
    result = scores(frame)
    assert result["median_iou_local"] == pytest.approx(0.7)
    assert result["median_iou"] == pytest.approx(0.31)


def test_the_noise_free_recordings_are_the_noisy_ones_without_their_noise():
    case = _one("sensor_drift", 4.0)
    noisy, noisy_held, snr, window = generator.recordings(case)
    clean, clean_held, clean_snr, clean_window = generator.recordings(case, noiseless=True)
    assert (clean_snr, clean_window) == (snr, window)
    _, _, effect, sigma, _, _ = _effect(case)
    assert np.std(noisy.F_N - clean.F_N) == pytest.approx(sigma, rel=1e-9)
    assert np.std(noisy_held.F_N - clean_held.F_N) == pytest.approx(sigma, rel=0.3)  # another draw, same level
    clean_null = generator.recordings(_null_of(case), noiseless=True)[0]
    assert np.allclose(clean.F_N - clean_null.F_N, effect, rtol=0, atol=1e-12)  # the effect kept whole


def test_top1_where_the_effect_survives_the_refit(monkeypatch):
    monkeypatch.syspath_prepend(str(PATH.parent))
    import pandas as pd
    from diagnose_independent import scores
    frame = pd.DataFrame({"answer": ["none", "tissue_relaxation", "tissue_relaxation", "sensor_drift"],
                          "verdict": ["none", "unexplained", "tissue_relaxation", "sensor_drift"],
                          "correct": [True, False, True, True], "snr": [float("nan"), 2.0, 4.0, 1.0],
                          "snr_unabsorbed": [float("nan"), 0.8, 2.5, 3.0], "iou": [None, 0.0, 0.9, 0.9],
                          "holdout_ratio": [1.0, 1.0, 0.7, 0.8], "seconds": [1.0] * 4})
    result = scores(frame)
    assert result["top1_snr_ge_2"] == pytest.approx(0.5)
    assert result["top1_unabsorbed_ge_2"] == 1.0 and result["unabsorbed_ge_2_cases"] == 2
    assert result["strong_but_absorbed"] == 1
