"""The diagnosis end to end: verdicts, report schema, CLI behaviour, and a reduced blind benchmark."""

import dataclasses
import hashlib
import json

import numpy as np
import pandas as pd
import pytest

from bio2haptic.actuator.damper import damper_force
from bio2haptic.cases import load_case
from bio2haptic.cli import main
from bio2haptic.benchmarks.blind import cases, run_case, score
from bio2haptic.diagnose.engine import diagnose, forms, named
from bio2haptic.diagnose.recording import check_recording
from bio2haptic.diagnose.report import report_dict
from bio2haptic.diagnose.subjects import DamperSubject, subject_for

NOISE_N = 15.0


def damper_recording(mechanisms, frequency_Hz=1.0, seed=0):
    subject = DamperSubject()
    truth = dataclasses.replace(subject.parameters, viscous_N_s_m=2600.0, yield_force_per_command_N=1500.0)
    t = np.arange(0.0, 6.0, 1e-3)
    x = 0.01 * np.sin(2 * np.pi * frequency_Hz * t)
    command = 0.3 + 0.3 * (np.sin(2 * np.pi * 0.5 * t) > 0) + 0.2 * (t > 3.0)
    force = damper_force(truth, mechanisms, t, command, x, np.gradient(x, t))
    force = force + np.random.default_rng(seed).normal(0.0, NOISE_N, t.size)
    return pd.DataFrame({"t_s": t, "i_A": command, "x_m": x, "F_N": force})


@pytest.fixture(scope="module")
def hysteretic():
    return diagnose(DamperSubject(), check_recording(damper_recording(("hysteresis",))),
                    holdout=check_recording(damper_recording(("hysteresis",), frequency_Hz=1.7, seed=1)))


def test_bingham_recording_needs_no_mechanism():
    d = diagnose(DamperSubject(), check_recording(damper_recording(())))
    assert d.verdict == "none"
    assert d.baseline.rmse_holdout < 1.1 * NOISE_N
    assert d.baseline.values["viscous_N_s_m"] == pytest.approx(2600.0, rel=0.05)  # the refit absorbed it
    assert not any(c.accepted for c in d.candidates)


def test_hidden_hysteresis_is_named_located_and_refitted(hysteretic):
    d = hysteretic
    assert d.verdict == "hysteresis"
    assert d.improved.rmse_holdout < 0.3 * d.baseline.rmse_holdout
    assert d.improved.values["preyield_displacement_m"] == pytest.approx(0.5e-3, rel=0.1)
    # the mismatch sits where the velocity reverses: the pre-yield regime
    assert d.mismatch and all("low speed" in w.regime or "pre-yield" in w.regime for w in d.mismatch[:3])


def test_report_follows_the_documented_schema(hysteretic):
    report = json.loads(json.dumps(report_dict(hysteretic)))
    assert {"kind", "verdict", "mismatch", "baseline", "candidates", "improved", "explanation"} <= set(report)
    assert set(report["mismatch"][0]) == {"t_start_s", "t_end_s", "phase", "regime", "share_of_error"}
    assert {"params", "rmse_fit", "rmse_holdout"} <= set(report["baseline"])
    assert {"mechanism", "params", "rmse_fit", "rmse_holdout", "evidence", "accepted", "reason"} == \
        set(report["candidates"][0])
    # every candidate says why: the named one, the other winners why not, the rest what they lacked
    reasons = {c["mechanism"]: c["reason"] for c in report["candidates"]}
    assert reasons["hysteresis"] == "named"
    assert all(c["reason"] for c in report["candidates"])
    assert all(c["reason"].startswith("not named") for c in report["candidates"]
               if c["accepted"] and c["mechanism"] != "hysteresis")
    assert report["improved"]["mechanisms"] == ["hysteresis"]
    # hysteresis acts at every reversal: over the whole recording
    assert report["effect_window"]["t_start_s"] == 0.0 and report["effect_window"]["t_end_s"] > 5.5
    assert "hysteresis" in report["explanation"]


def test_cli_writes_report_and_figure_and_refuses_bad_input(tmp_path, capsys):
    recording = tmp_path / "damper.csv"
    damper_recording(("field_lag",)).to_csv(recording, index=False)
    report, figure = tmp_path / "report.json", tmp_path / "diagnosis.png"
    assert main(["diagnose", str(recording), "--kind", "damper", "--json", str(report), "--figure", str(figure)]) == 0
    written = json.loads(report.read_text())
    assert written["verdict"] == "field_lag"
    assert written["provenance"]["inputs"] == {
        "recording": {"path": str(recording), "sha256": hashlib.sha256(recording.read_bytes()).hexdigest()}}
    assert written["provenance"]["parameters"] == {} and written["provenance"]["seed"] is None
    assert figure.stat().st_size > 10_000
    out = capsys.readouterr().out
    assert "verdict         field_lag" in out
    assert "acts over" in out and "(the named mechanism)" in out
    before = report.read_text()
    assert main(["diagnose", str(recording), "--kind", "damper", "--json", str(report)]) == 2  # no --force
    assert report.read_text() == before
    assert main(["diagnose", str(recording), "--kind", "needle"]) == 2  # missing z_m
    assert "needs column(s) ['z_m']" in capsys.readouterr().err
    assert main(["diagnose", str(tmp_path / "missing.csv"), "--kind", "damper"]) == 2
    assert main(["diagnose", str(recording), "--case", "full_procedure"]) == 2  # not a diagnosable case
    still = tmp_path / "still.csv"
    force = 0.01 + np.random.default_rng(0).normal(0.0, 1e-3, 500)
    pd.DataFrame({"t_s": np.arange(0.0, 5.0, 0.01), "z_m": 0.004, "F_N": force}).to_csv(still, index=False)
    capsys.readouterr()
    assert main(["diagnose", str(still), "--kind", "needle"]) == 2  # a needle that never moves
    assert "a needle diagnosis needs a motion of at least 1 mm" in capsys.readouterr().err


def test_reduced_blind_benchmark_scores():
    """Per kind: the first null case, the first library mechanism and the outside effect at SNR 8.

    The thresholds are the goals where the full benchmark meets them; top-1 is checked
    at the level the full benchmark reaches (see the closing numbers in docs/diagnosis.md).
    """
    chosen = []
    for kind in ("infusion", "needle", "actuator", "damper"):
        of_kind = [case for case in cases() if case.kind == kind]
        first_mechanism = next(case.label for case in of_kind if case.label and case.label != ("outside",))
        chosen.append(next(case for case in of_kind if not case.label))
        chosen += [case for case in of_kind if case.label in (first_mechanism, ("outside",)) and case.snr == 8.0][:2]
    results = [run_case(case) for case in chosen]
    scores = score(results)
    assert scores["false_naming_null"] == 0.0, results
    assert scores["null_correct"] == 1.0, results
    assert scores["top1_single_snr_ge_2"] >= 0.75, results
    assert scores["unexplained_correct"] == 1.0, results
    assert scores["median_holdout_ratio_effects"] <= 0.7, results


def test_case_file_sets_the_nominal_model_and_hidden_creep_is_found(tmp_path, capsys, white_matter):
    """infusion_medium already has strain-dependent permeability and cavity compliance on."""
    from tissue_models.infusion import DEFAULT_MECHANISMS, InfusionModel
    from tissue_models.schedules import FlowSchedule

    t = np.arange(0.0, 1200.0, 2.0)
    schedule = FlowSchedule.constant(1e-10, 600.0, 600.0)
    creeping = dataclasses.replace(white_matter, viscoelastic_fraction=1.5, viscoelastic_time_s=80.0)
    pressure = InfusionModel(creeping, mechanisms=DEFAULT_MECHANISMS | {"tissue_viscoelasticity"}).solve(
        schedule, t).measured_pressure_Pa
    noisy = pressure + np.random.default_rng(4).normal(0.0, 5.0, t.size)
    recording = tmp_path / "infusion.csv"
    pd.DataFrame({"t_s": t, "Q_m3_s": schedule.flow_at(t), "p_Pa": noisy}).to_csv(recording, index=False)
    report = tmp_path / "report.json"
    assert main(["diagnose", str(recording), "--case", "infusion_medium", "--json", str(report)]) == 0
    result = json.loads(report.read_text())
    assert result["nominal_mechanisms"] == ["cavity_compliance", "strain_dependent_permeability"]
    case_file = load_case("infusion_medium").path
    assert result["provenance"]["inputs"]["case"]["sha256"] == hashlib.sha256(case_file.read_bytes()).hexdigest()
    assert result["provenance"]["parameters"]["infusion"]["permeability_m2"] == pytest.approx(1e-17, rel=1e-12)
    assert {c["mechanism"] for c in result["candidates"]} >= {"backflow", "line_compliance", "tissue_viscoelasticity",
                                                             "sensor_drift"}
    assert result["verdict"] == "tissue_viscoelasticity"
    assert result["improved"]["rmse_holdout"] < 0.7 * result["baseline"]["rmse_holdout"]


def test_a_verdict_names_the_physics_family_and_the_report_its_form():
    subject = subject_for("infusion")
    assert named(subject, {"bulk_viscoelasticity"}) == "tissue_viscoelasticity"
    assert named(subject, {"tissue_viscoelasticity"}) == "tissue_viscoelasticity"
    assert named(subject, {"bulk_viscoelasticity", "backflow"}) == "backflow+tissue_viscoelasticity"
    assert forms(subject, {"bulk_viscoelasticity", "backflow"}) == "bulk_viscoelasticity"
    assert forms(subject, {"backflow"}) == ""
    assert {"tissue_viscoelasticity", "bulk_viscoelasticity"} <= set(subject.library)


def test_a_needle_warm_up_drift_of_a_few_millinewtons_is_named():
    """Blind case 1074: a drift of 6 mN settling over a third of a brain recording whose force spans 0.1 N
    (SNR 8). One at a time, the drift rate's coarse scan tried ±0.02 and ±0.04 N/s, a newton over the
    recording, and kept none: the verdict was unexplained. The needle's drift grid is sized to the recording."""
    case = next(case for case in cases() if case.seed == 1074)
    assert case.label == ("sensor_drift",)
    result = run_case(case)
    assert result["verdict"] == "sensor_drift", result


def test_an_infusion_recorded_in_kilopascals_is_a_nominal_misfit_for_its_unit():
    """kPa written as Pa: the refit may fit it well (the example's creep was then named with a fraction
    of 11), so the recording's unit hint alone gates the naming, for subjects without phases too."""
    from bio2haptic.diagnose.engine import Model, Problem, fit_quality

    subject = subject_for("infusion")
    t = np.arange(0.0, 1200.0, 2.0)
    pressure_Pa = 5e3 * (1.0 - np.exp(-t / 60.0)) * (t < 600.0) + 5e3 * np.exp(-(t - 600.0) / 60.0) * (t >= 600.0)
    for scale, doubted in ((1.0, False), (1e-3, True)):
        table = pd.DataFrame({"t_s": t, "Q_m3_s": 1e-10 * (t < 600.0), "p_Pa": scale * pressure_Pa})
        problem = Problem(subject, check_recording(table, "infusion"), None)
        model = Model(subject.base, {}, 0.0, problem.measured, 0.0, 0.0, np.zeros(3), 0)
        _, reasons, suggestion = fit_quality(subject, problem, model)
        if doubted:
            assert reasons == ["unit suspicion: p_Pa peaks below 50 Pa: is it in kPa or mmHg?"]
            assert "units" in suggestion
        else:
            assert reasons == [] and suggestion == ""
