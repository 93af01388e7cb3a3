"""Scaling modes and perceptual checks on signals with known answers."""

import numpy as np
import pytest

from bio2haptic import perception
from bio2haptic.reference import STEVENS_EXPONENT, Scaling, make_reference, scale
from kernel.validation import ParameterError


def test_physical_gain_keeps_ratios_and_clips_loudly():
    torque, clipped, excess = scale([0.0, 1000.0, 2000.0, 6000.0], Scaling(gain=56.0))
    np.testing.assert_allclose(torque, [20.0, 76.0, 132.0, 300.0])
    assert clipped == 1 and excess == pytest.approx(20.0 + 56.0 * 6.0 - 300.0)
    force, _, _ = scale([0.01, -0.02], Scaling(signal="force", gain=100.0))
    np.testing.assert_allclose(force, [20.0 + 0.01 * 50 * 100, 20.0 + 0.02 * 50 * 100])  # |F| through 50 mm


def test_log_scaling_gives_equal_ratios_for_equal_steps():
    torque, _, _ = scale(np.linspace(0.0, 1.0, 5), Scaling(mode="log"))
    ratios = torque[1:] / torque[:-1]
    np.testing.assert_allclose(ratios, ratios[0], rtol=1e-12)
    assert torque[0] == pytest.approx(20.0) and torque[-1] == pytest.approx(300.0)


def test_power_scaling_gives_equal_steps_of_perceived_magnitude():
    torque, _, _ = scale(np.linspace(0.0, 1.0, 5), Scaling(mode="power"))
    perceived = torque**STEVENS_EXPONENT
    np.testing.assert_allclose(np.diff(perceived), np.diff(perceived)[0], rtol=1e-12)


def test_time_compression_is_exact_and_stated():
    t = np.linspace(0.0, 1200.0, 2401)
    reference = make_reference(t, 1000.0 * np.ones_like(t), np.full(t.size, "infusion", dtype=object),
                               Scaling(), playback_s=60.0)
    assert reference.time_scale == pytest.approx(20.0)
    assert reference.t_s.size == 60001 and reference.model_t_s[-1] == pytest.approx(1200.0)
    with pytest.raises(ParameterError, match="playback duration"):
        make_reference(t, np.ones_like(t), np.full(t.size, "x", dtype=object), Scaling(), playback_s=5000.0)


def test_feature_check_uses_one_jnd_at_its_level():
    thresholds = perception.Thresholds()
    small = perception.Feature("step", 1.0, 100.0, 110.0, 1.0)  # 10 % < 12.7 %
    large = perception.Feature("step", 1.0, 100.0, 115.0, 1.0)
    brief = perception.Feature("step", 1.0, 100.0, 150.0, 0.05)
    assert perception.feature_check(small, thresholds).status == "fail"
    assert perception.feature_check(large, thresholds).status == "pass"
    assert perception.feature_check(brief, thresholds).status == "warn"


def test_feature_check_takes_the_level_before_the_change_as_the_standard():
    thresholds = perception.Thresholds()
    drop = perception.feature_check(perception.Feature("puncture", 1.0, 79.6, 20.9, 1.0), thresholds)
    assert drop.values["relative_change"] == pytest.approx((79.6 - 20.9) / 79.6)
    # 12 % of the level before, although 13.6 % of the level after: under one JND (12.7 %)
    small_drop = perception.Feature("drop", 1.0, 100.0, 88.0, 1.0)
    assert perception.feature_check(small_drop, thresholds).status == "fail"


def test_discriminability_and_fidelity():
    thresholds = perception.Thresholds()
    assert perception.discriminability_check(["a", "b", "c"], [100.0, 120.0, 150.0], thresholds).status == "pass"
    assert perception.discriminability_check(["a", "b"], [100.0, 110.0], thresholds).status == "fail"
    reference = np.full(1000, 100.0)
    rendered = reference.copy()
    rendered[:50] += 20.0  # 5 % of the time outside one JND
    check = perception.fidelity_check(reference, rendered, thresholds)
    assert check.status == "pass" and check.values["share_within_jnd"] == pytest.approx(0.95)
    rendered[:400] += 20.0
    assert perception.fidelity_check(reference, rendered, thresholds).status == "fail"


def test_feasibility_flags_what_the_loop_cannot_follow():
    t = np.arange(0.0, 10.0, 1e-3)
    slow = 150.0 + 50.0 * np.sin(2 * np.pi * 0.5 * t)
    fast = 150.0 + 50.0 * np.sin(2 * np.pi * 30.0 * t)
    assert perception.feasibility_check(t, slow, 10.0, 6000.0).status == "pass"
    result = perception.feasibility_check(t, fast, 10.0, 6000.0)
    assert result.status == "warn" and result.values["f95_Hz"] == pytest.approx(30.0, abs=0.2)


def test_a_shared_log_scaling_makes_the_papers_family_discriminable():
    """The seed paper's three infusion cases are under one JND apart when rendered physically; a
    logarithmic scaling over the range they share keeps their order and sets them >= 1 JND apart."""
    from bio2haptic import pipeline
    from bio2haptic.cases import load_case

    family = [load_case(name) for name in ("infusion_low", "infusion_medium", "infusion_high")]
    physical = pipeline.render_family(family)
    shared = pipeline.render_family(family, scaling="log")
    assert physical.check.status == "fail" and shared.check.status == "pass"
    assert physical.axis.key == shared.axis.key == "flow.Q_peak_m3_s"  # a shared scaling is the same for all
    assert list(shared.table["plateau_Nmm"]) == sorted(shared.table["plateau_Nmm"])  # the order is kept
    assert min(shared.check.values["relative_steps"]) >= shared.check.values["jnd"]
    ranges = {rendering.reference.scaling.signal_range for rendering in shared.renderings}
    assert len(ranges) == 1 and next(iter(ranges))[0] == 0.0
    assert "shared by a family" in shared.renderings[0].report["scaling"]["description"]


def test_a_shared_scaling_is_refused_where_it_cannot_apply():
    from bio2haptic import pipeline
    from bio2haptic.cases import load_case

    with pytest.raises(ParameterError, match="must all be infusion or all needle"):
        pipeline.shared_scaling([load_case("infusion_low"), load_case("needle_fast")], "log")
    with pytest.raises(ParameterError, match="must be one of"):
        pipeline.shared_scaling([load_case("infusion_low"), load_case("infusion_high")], "physical")
    with pytest.raises(ParameterError, match="not 'physical'"):
        Scaling(mode="physical", signal_range=(0.0, 1.0))
    with pytest.raises(ParameterError, match="signal range high end"):
        Scaling(mode="log", signal_range=(10.0, 5.0))


def test_a_shared_scaling_of_one_case_is_refused_in_one_line(tmp_path, capsys):
    from bio2haptic.cli import main

    assert main(["render", "infusion_low", "--family-scaling", "log", "--out", str(tmp_path / "x")]) == 2
    assert "name at least two cases" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_a_procedures_tip_pressure_relaxes_on_until_the_tip_leaves_the_tissue():
    """It fell to 0 at the pump program's end, a 1.4 kPa step with the needle still at depth."""
    from bio2haptic.cases import load_case
    from bio2haptic.tissue import _needle, tissue_signal

    case = load_case("full_procedure")
    signal = tissue_signal(case)
    depth = _needle(case, hold_extra_s=sum(step[0] for step in case.program)).z_m
    after = signal.t_s >= signal.events["pump_stop"]
    in_tissue, out = after & (depth > 0.0), after & (depth <= 0.0)
    steps = np.abs(np.diff(signal.pressure_Pa[in_tissue]))
    assert in_tissue.sum() > 1000 and steps.max() < 20.0  # no step while the tip is in: a smooth relaxation
    assert np.all(np.diff(signal.pressure_Pa[in_tissue]) <= 1e-9)  # the pump is off: it only falls
    assert out.any() and np.all(signal.pressure_Pa[out] == 0.0)  # the tip out of the tissue reads 0
