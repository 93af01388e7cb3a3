"""The needle diagnosis on recordings its own models did not make (benchmarks/independent_needle.py)."""

import dataclasses
import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest

from bio2haptic.cli import main
from bio2haptic.diagnose.engine import Problem, diagnose, fit_quality
from bio2haptic.diagnose.recording import check_recording
from bio2haptic.diagnose.report import report_dict
from bio2haptic.diagnose.subjects import subject_for

_spec = importlib.util.spec_from_file_location(
    "independent_needle", Path(__file__).resolve().parents[1] / "benchmarks" / "independent_needle.py")
generator = importlib.util.module_from_spec(_spec)
sys.modules[_spec.name] = generator  # dataclasses look their module up there
_spec.loader.exec_module(generator)

# The example: Okamura form, brain-like magnitudes for a ~1 mm needle, 37 mm insertion.
BRAIN_LIKE = generator.Insertion("brain", 11, surface_m=1e-3, rupture_N=0.18, deflection_m=3e-3, linear_share=0.3,
                                 viscous_contact_N_s_m2=0.0, cutting_N=0.02, friction_N_m=7.0, depth_m=37e-3,
                                 speed_m_s=2e-3, hold_s=3.0)


def test_okamura_form_with_brain_like_magnitudes_is_reached_by_the_nominal_refit():
    """The old refit, held within x[0.2, 5] of needle_brain, reached 0.065 N of the 0.32 N recorded."""
    table = generator.recording(BRAIN_LIKE)
    subject = subject_for("needle")
    problem = Problem(subject, check_recording(table, "needle"), None)
    fit = problem.fit(subject.base, {})
    quality, reasons, _ = fit_quality(subject, problem, fit)
    assert quality["explained_variance"] >= 0.95, (quality, fit.values)
    assert reasons == [], reasons
    assert fit.prediction.max() == pytest.approx(table.F_N.max(), rel=0.15)
    # the friction per length where most of the shaft is (the set's deepest layer)
    assert subject.parameters_with(fit.values).layers[-1].friction_N_m == pytest.approx(7.0, rel=0.3)
    clean = generator.force(BRAIN_LIKE, *generator.motion(BRAIN_LIKE))
    t = table.t_s.to_numpy()  # the puncture where the recording has it (the onset alone is weakly identified)
    assert t[np.argmax(fit.prediction)] == pytest.approx(t[np.argmax(clean)], abs=0.25)


def test_force_in_millinewtons_is_a_nominal_misfit_with_the_unit_named(tmp_path, capsys):
    table = generator.recording(BRAIN_LIKE)
    table["F_N"] = 1e3 * table["F_N"]  # mN written as N (peak ~320 "N", below the 1 kN unit hint)
    path = tmp_path / "needle.csv"
    table.to_csv(path, index=False)
    report = tmp_path / "report.json"
    assert main(["diagnose", str(path), "--kind", "needle", "--json", str(report)]) == 0
    printed = capsys.readouterr().out
    result = json.loads(report.read_text())
    assert result["verdict"] == "nominal_misfit"
    # the mechanisms are tried, but none is named: none makes the model capture a recording in mN
    assert result["candidates"] and not any(c["accepted"] for c in result["candidates"])
    assert result["improved"] is None
    reasons = " ".join(result["misfit"]["reasons"])
    assert "at the upper end of its physical range" in reasons and "mN rather than N" in reasons
    assert result["misfit"]["suggestion"]
    assert "misfit" in printed and "nominal_misfit" in printed


def test_a_phase_the_model_does_not_draw_is_named_as_not_reproduced():
    """A sensor that reads |F|: the retraction pulls, yet the recording stays positive."""
    from bio2haptic.diagnose.engine import Model
    insertion = dataclasses.replace(BRAIN_LIKE, depth_m=20e-3, hold_s=1.0)
    table = generator.recording(insertion)
    subject = subject_for("needle")
    drawn = table["F_N"].to_numpy().copy()  # a model that draws the recording, pulling on the way out
    table["F_N"] = np.abs(table["F_N"])
    problem = Problem(subject, check_recording(table, "needle"), None)
    model = Model(subject.base, {item.name: subject.initial(item.name) for item in subject.free_nominal}, 0.0, drawn,
                  0.0, 0.0, np.zeros(3), 0)
    quality, reasons, suggestion = fit_quality(subject, problem, model)
    assert any(reason.startswith("the retracting phase is not reproduced") for reason in reasons), reasons
    assert quality["phases"]["retracting"]["recorded_mean"] > 0 > quality["phases"]["retracting"]["model_mean"]
    assert not any("advancing" in reason for reason in reasons), reasons
    assert suggestion


def test_a_force_parameter_at_its_top_on_a_recording_of_plausible_forces_is_no_unit_suspicion():
    """A stiffness at the top of its range is reported, but a 0.3 N recording is no mN written as N."""
    from bio2haptic.diagnose.engine import Model
    table = generator.recording(BRAIN_LIKE)
    subject = subject_for("needle")
    problem = Problem(subject, check_recording(table, "needle"), None)
    values = {item.name: subject.initial(item.name) for item in subject.free_nominal}
    values["maxwell_stiffness_N_m2"] = 1e9  # the top of its range
    model = Model(subject.base, values, 0.0, table["F_N"].to_numpy(), 0.0, 0.0, np.zeros(3), 0)
    _, reasons, _ = fit_quality(subject, problem, model)
    assert any(reason.startswith("maxwell_stiffness_N_m2 = 1e+09 is at the upper end") for reason in reasons), reasons
    assert not any("unit suspicion" in reason for reason in reasons), reasons


def test_a_warm_up_drift_is_named_where_the_contact_speed_cannot_tell_a_viscous_term():
    """Independent case 7128: liver, a contact without a viscous term pressed at one speed, a warm-up drift
    (τ 24 s, SNR 4). The refit drew the contact with a Kelvin-Voigt damping of 1.7e4 N s/m², so the held-out
    run, punctured at 2.5 times the speed, ruptured early; that error hid the drift (verdict unexplained)."""
    case = next(case for case in generator.case_set() if case.seed == 7128)
    table, held, _, _ = generator.recordings(case)
    d = diagnose(subject_for("needle"), check_recording(table, "needle"), holdout=check_recording(held, "needle"))
    assert d.verdict == "sensor_drift"
    damping = d.baseline.values["maxwell_stiffness_N_m2"] * d.baseline.values["maxwell_time_s"]
    assert damping < 1e3, d.baseline.values  # N s/m²: no Kelvin-Voigt term the recording did not ask for
    assert d.improved.rmse_holdout < 0.9 * d.baseline.rmse_holdout


def test_a_gain_the_candidates_values_keep_without_its_mechanism_names_nothing():
    """Independent null 7101 with blocks held out: a drift's fit moved the rupture force by 0.5 % and with it
    the puncture in a held-out block. It won over 200 nats over the refit, 5 over its own values without the
    drift, and was named sensor_drift."""
    from bio2haptic.diagnose.engine import DECISIVE_NATS
    case = next(case for case in generator.case_set() if case.seed == 7101)
    assert case.label == ()
    table, _, _, _ = generator.recordings(case)
    d = diagnose(subject_for("needle"), check_recording(table, "needle"))
    drift = next(c for c in d.candidates if c.model.mechanisms - d.baseline.mechanisms == {"sensor_drift"})
    assert drift.evidence_nats > DECISIVE_NATS and not drift.accepted
    assert d.verdict in ("none", "unexplained")


def test_a_pairs_second_mechanism_must_earn_its_own_gain_too():
    """Independent case 7112 (speed friction, SNR 2) with blocks held out: relaxation was named with a drift
    whose gain over the relaxation alone its values kept with the drift off."""
    case = next(case for case in generator.case_set() if case.seed == 7112)
    table, _, _, _ = generator.recordings(case)
    d = diagnose(subject_for("needle"), check_recording(table, "needle"))
    pairs = [c for c in d.candidates if len(c.model.mechanisms - d.baseline.mechanisms) == 2]
    assert pairs and not any(c.accepted for c in pairs if "sensor_drift" in c.model.mechanisms)
    assert "sensor_drift" not in d.verdict


def test_a_second_mechanism_is_tried_where_the_first_widened_the_residual_to_look_like_noise():
    """Independent case 7131 (membrane + relaxation, SNR 5.7): with the membrane, the held-out residual's
    robust level (0.043 N) took in the unmodelled relaxation, and its RMSE stood within 10 % of it, so no
    pair was tried. Now it is. The relaxation removes only 14 % of what the membrane removed, short of the
    25 % share, but it acts in the hold, apart from the membrane, and lowers by more than a quarter the
    held-out RMSE of the membrane and of its own values with it off."""
    case = next(case for case in generator.case_set() if case.seed == 7131)
    table, held, _, window = generator.recordings(case)
    d = diagnose(subject_for("needle"), check_recording(table, "needle"), holdout=check_recording(held, "needle"))
    assert d.verdict == "extra_membrane+tissue_relaxation"
    single = next(c.model for c in d.candidates if c.model.mechanisms - d.baseline.mechanisms == {"extra_membrane"})
    assert d.improved.rmse_holdout < 0.75 * single.rmse_holdout
    # where the two act (the generator's window: its effects above a tenth of their peak, 12.3-24.3 s);
    # the top mismatch window is the membrane's half second
    assert (d.effect.t_start_s, d.effect.t_end_s) == pytest.approx(window, abs=0.2)
    assert d.mismatch[0].t_end_s - d.mismatch[0].t_start_s < 1.0
    assert "with them the held-out RMSE falls" in d.explanation and "They act over 12.35" in d.explanation


def test_a_membrane_in_a_held_out_block_is_judged_on_every_sample():
    """Independent case 7123 (a second membrane, SNR 4) with blocks held out: the membrane lies in a held-out
    block, so no fit on the other blocks can place it. Fitted and judged on every sample it is named, and
    the diagnosis says its held-out RMSE is no check."""
    case = next(case for case in generator.case_set() if case.seed == 7123)
    table, _, _, window = generator.recordings(case)
    d = diagnose(subject_for("needle"), check_recording(table, "needle"))
    assert d.verdict == "extra_membrane" and d.every_sample
    assert (d.effect.t_start_s, d.effect.t_end_s) == pytest.approx(window, abs=0.05)
    assert "judged on every sample" in d.explanation and "not a check" in d.explanation
    assert report_dict(d)["every_sample"] is True


def test_a_mismatch_in_a_held_out_block_is_said_to_need_a_second_recording():
    """Independent cases with blocks held out whose largest mismatch lies in a held-out block and is no
    membrane: null 7108 (its fitted membrane gave 12 nats over every sample) and drift 7129. They stay
    unexplained, and the verdict says how to judge them."""
    for seed in (7108, 7129):
        case = next(case for case in generator.case_set() if case.seed == seed)
        table, _, _, _ = generator.recordings(case)
        d = diagnose(subject_for("needle"), check_recording(table, "needle"))
        assert d.verdict == "unexplained" and not d.every_sample
        (warning,) = [w for w in d.warnings if "held-out block" in w]
        assert "--holdout" in warning
