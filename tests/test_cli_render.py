"""`bio2haptic render` and `bio2haptic cases`: files, reports, exit codes; never a traceback."""

import json
import os
import subprocess
import sys

import pandas as pd
import pytest

from bio2haptic.cases import case_names, load_case
from bio2haptic.cli import main


def run_cli(*arguments, cwd=None):
    return subprocess.run([sys.executable, "-m", "bio2haptic", *arguments], capture_output=True, text=True, cwd=cwd)


def test_main_job_writes_all_outputs(tmp_path, capsys):
    out = tmp_path / "medium"
    assert main(["render", "--Q", "1e-10", "--kappa", "1e-17", "--out", str(out), "--infuse-s", "120",
                 "--relax-s", "120", "--playback-s", "12"]) == 0
    reference = pd.read_csv(out / "reference.csv")
    assert list(reference.columns) == ["t_s", "model_t_s", "p_Pa", "T_ref_Nmm", "phase"]
    assert reference.t_s.iloc[-1] == pytest.approx(12.0) and reference.model_t_s.iloc[-1] == pytest.approx(240.0)
    assert reference.T_ref_Nmm.between(20.0, 300.0).all()
    assert set(reference.phase) == {"infusion", "relaxation"}
    loop = pd.read_csv(out / "closed_loop.csv")
    for column in ("t_s", "T_ref_Nmm", "T_Nmm", "alpha", "current_A", "coil_C", "alpha_hys", "span"):
        assert column in loop.columns
    report = json.loads((out / "report.json").read_text())
    assert report["scaling"]["time_scale"] == pytest.approx(20.0)
    assert {check["name"] for check in report["checks"]} >= {"range", "feasibility", "fidelity"}
    assert (out / "figure.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    printed = capsys.readouterr().out
    assert "verdict" in printed and "20x faster" in printed


@pytest.mark.parametrize("name", case_names())
def test_every_library_case_renders_with_a_perceptual_report(tmp_path, name):
    case = load_case(name)
    assert case.title and case.context and case.sources
    assert main(["render", name, "--out", str(tmp_path / name)]) == 0
    report = json.loads((tmp_path / name / "report.json").read_text())
    checks = {check["name"]: check for check in report["checks"]}
    assert checks["range"]["status"] == "pass"
    assert checks["fidelity"]["status"] in ("pass", "warn")
    assert checks["fidelity"]["values"]["share_within_jnd"] > 0.7
    features = [check for check in report["checks"] if check["name"].startswith("feature")]
    assert features, "every case has salient features to check"
    assert all(check["values"]["jnd_steps"] > 1.0 for check in features)
    for check in features:  # a drop the torque never recovers from is said to last to the end, not for its length
        if check["name"] == "feature: puncture drop":
            assert "(until the torque regains" in check["message"] or "(to the end: the torque never" in check["message"]


def test_the_papers_three_flows_are_not_discriminable_with_a_physical_gain(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["render", "--family", "paper_infusion"]) == 0  # the family the library declares, by Q
    family = pd.read_csv(tmp_path / "render_paper_infusion" / "family.csv")
    assert family.case.tolist() == ["infusion_low", "infusion_medium", "infusion_high"]
    steps = family.plateau_Nmm.diff().dropna() / family.plateau_Nmm.iloc[:-1].to_numpy()
    assert (steps > 0).all() and (steps < 0.127).all()  # ordered, but each step below one torque JND
    assert family["flow.Q_peak_m3_s"].tolist() == [5e-11, 1e-10, 1.5e-10]  # the input the figure plots along
    assert "family          fail" in capsys.readouterr().out
    # --strict: the same outputs, and exit code 1 for a script to act on
    assert main(["render", "--family", "paper_infusion", "--strict", "--force"]) == 1
    assert "--strict: a check failed" in capsys.readouterr().err
    assert (tmp_path / "render_paper_infusion" / "family.png").exists()


def test_render_refuses_to_overwrite_without_force(tmp_path, capsys):
    arguments = ["render", "needle_fast", "--out", str(tmp_path)]
    assert main(arguments) == 0
    before = (tmp_path / "reference.csv").read_bytes()
    assert main(arguments) == 2
    assert "--force" in capsys.readouterr().err
    assert (tmp_path / "reference.csv").read_bytes() == before


@pytest.mark.parametrize("arguments, words", [
    (["render", "--Q", "-1e-10", "--kappa", "1e-17"], "flow rate Q [m^3/s] = -1e-10 is outside the accepted range (0, 1e-08]"),
    (["render", "--Q", "1", "--kappa", "1e-17"], "flow rate Q [m^3/s] = 1 is outside the accepted range (0, 1e-08]"),
    (["render", "--Q", "1e-10", "--kappa", "1e-11"], "mm^2"),
    (["render", "--Q", "nan", "--kappa", "1e-17"], "finite"),
    (["render", "--Q", "1e-10"], "--kappa"),
    (["render", "--Q", "1e-10", "--kappa", "1e-17", "--params", "nonexistent"], "unknown parameter set"),
    (["render", "infusion_mediun"], "did you mean infusion_medium"),
    (["render", "needle_fast", "--forse"], "render: error: unrecognized arguments: --forse (did you mean --force?) "
                                           "(see bio2haptic render --help)"),
    (["render", "--Q", "1e-10", "--kappa", "1e-17", "--set", "youngs_modulis_Pa=1400"],
     "unknown key 'youngs_modulis_Pa' (did you mean 'youngs_modulus_Pa'?)"),
    (["render", "--Q", "0", "--kappa", "1e-17"], "must be positive"),
    (["render", "needle_fast", "needle_fast"], "named more than once"),
    (["render"], "name a case"),
    (["render", "needle_fast", "--seed", "-1"], "--seed must be a non-negative integer, got -1"),
    (["cases", "show", "needle_fst"], "did you mean needle_fast"),
    (["render", "--family", "paper_infusoin"], "unknown family 'paper_infusoin'; the case library declares: "
                                               "cannula_size, needle_speed, paper_infusion"),
    (["render", "--family", "paper_infusion", "infusion_low"], "give case names, --family or --Q/--kappa, not two"),
])
def test_bad_input_gives_one_line_and_exit_2(tmp_path, arguments, words):
    completed = run_cli(*arguments, "--out", str(tmp_path / "o")) if arguments[0] == "render" else run_cli(*arguments)
    assert completed.returncode == 2
    assert words in completed.stderr
    assert "Traceback" not in completed.stderr and len(completed.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("edit, words", [
    (lambda text: text.replace("[scaling]", "[scaling]\ngian = 3.0"), "unknown key 'gian' (did you mean 'gain'?)"),
    (lambda text: text.replace('kind = "infusion"', 'kind = "infusion'), "not valid TOML"),
    (lambda text: text.replace("title =", "titel ="), "unknown key 'titel'"),
    (lambda text: text.replace("permeability_m2 = 1e-17", "permeability_m2 = 1e-11"), "mm^2"),
    (lambda text: text.replace("[model.overrides]\npermeability_m2 = 1e-17", "overrides = 5"), "table of numbers"),
    (lambda text: text.replace('controller = "hhc"', 'controller = "lqr"'), "controller must be one of"),
    (lambda text: text.replace('kind = "infusion"', 'kind = "infusion"\nneedle_mechanisms = ["tissue_relaxation"]'),
     "needle_mechanisms applies to needle and procedure cases"),
    (lambda text: text.replace("[600.0, 5e-11, 5e-11]", "[600.0, 0.0, 0.0]"), "never infuses"),
    (lambda text: text.replace('family = "paper_infusion"', 'family = "Paper infusion"'),
     "[case]: family must be a name of lower-case letters, digits and underscores"),
])
def test_bad_case_files_are_named(tmp_path, edit, words):
    text = load_case("infusion_low").path.read_text()
    broken = tmp_path / "broken.toml"
    broken.write_text(edit(text))
    completed = run_cli("render", str(broken), "--out", str(tmp_path / "o"))
    assert completed.returncode == 2 and words in completed.stderr
    assert "Traceback" not in completed.stderr
    assert not (tmp_path / "o").exists()


def test_unwritable_output_is_one_line_and_keeps_the_old_files(tmp_path):
    out = tmp_path / "run"
    assert run_cli("render", "needle_fast", "--out", str(out)).returncode == 0
    before = (out / "reference.csv").read_bytes()
    (out / "figure.png").unlink()
    (out / "figure.png").mkdir()  # the figure cannot be written
    completed = run_cli("render", "needle_slow", "--out", str(out), "--force")
    assert completed.returncode == 2 and "Traceback" not in completed.stderr
    assert len(completed.stderr.strip().splitlines()) <= 3  # progress lines, then one error line
    assert (out / "reference.csv").read_bytes() == before  # nothing half-written
    assert not [path for path in out.iterdir() if path.name.startswith(".")]  # no temporary left behind


def test_cases_lists_and_shows(capsys):
    assert main(["cases"]) == 0
    listing = capsys.readouterr().out.splitlines()
    assert len(listing) == len(case_names()) >= 10
    assert main(["cases", "show", "full_procedure"]) == 0
    assert "procedure" in capsys.readouterr().out
    assert main(["cases", "show", "infusion_high"]) == 0
    shown = capsys.readouterr().out
    assert "family          paper_infusion (bio2haptic render --family paper_infusion)" in shown
    # the program, scaling and playback in words and units, not as Python lists
    assert "pump program    600 s at 1.5e-10 m³/s, then 600 s at 0 m³/s" in shown
    assert "scaling         physical: T = 20 + 56 N mm/kPa * p" in shown and "playback in 60 s" in shown
    assert main(["cases", "families"]) == 0
    families = {line.split()[0]: line for line in capsys.readouterr().out.splitlines()}
    assert sorted(families) == ["cannula_size", "needle_speed", "paper_infusion"]
    assert "infusion_low, infusion_medium, infusion_high  (only peak flow Q [m³/s] differs" in families["paper_infusion"]


def test_a_reader_that_goes_away_stops_the_listing_quietly():
    """``bio2haptic cases | head``: no error message, the shell's code for a closed pipe (141)."""
    reader, writer = os.pipe()
    os.close(reader)  # gone before the first line is written
    try:
        completed = subprocess.run([sys.executable, "-m", "bio2haptic", "cases"], stdout=writer,
                                   stderr=subprocess.PIPE, text=True)
    finally:
        os.close(writer)
    assert (completed.returncode, completed.stderr) == (141, "")


def test_render_takes_another_actuator_parameter_set_and_says_which(tmp_path, capsys):
    from bio2haptic import pipeline
    from bio2haptic.cases import load_case
    from bio2haptic.cli import main
    from bio2haptic.knob import load_knob

    case = load_case("needle_fast")
    nominal = pipeline.render(case, load_knob("mrf_knob"))
    calibrated = pipeline.render(case, load_knob("mrf_knob_calibrated"))
    assert nominal.report["actuator"]["parameter_set"] == "mrf_knob"
    assert calibrated.report["actuator"]["parameter_set"] == "mrf_knob_calibrated"
    assert "shaft_ripple" in calibrated.report["actuator"]["mechanisms"]
    assert "shaft_ripple" not in nominal.report["actuator"]["mechanisms"]
    assert calibrated.report["provenance"]["inputs"]["actuator_parameters"]["path"].endswith("mrf_knob_calibrated.toml")
    # the calibrated twin is slower and noisier: it tracks the same reference visibly worse
    assert calibrated.report["tracking"]["rmse_Nmm"] > 1.5 * nominal.report["tracking"]["rmse_Nmm"]
    assert main(["render", "needle_fast", "--actuator", "no_such_set", "--out", str(tmp_path / "x")]) == 2
    assert "unknown actuator parameter set 'no_such_set'" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_render_and_rig_sim_take_a_lab_actuator_file(tmp_path, capsys):
    """A lab's own actuator parameter file (here a copy of the built-in knob) for render and rig-sim."""
    import json
    import os
    import socket

    from bio2haptic.actuator.parameters import ACTUATOR_SETS
    from bio2haptic.cli import main

    lab = tmp_path / "lab_knob.toml"
    lab.write_text(ACTUATOR_SETS.resolve("mrf_knob").read_text(encoding="utf-8"), encoding="utf-8")
    assert main(["render", "needle_fast", "--actuator", str(lab), "--out", str(tmp_path / "r")]) == 0
    report = json.loads((tmp_path / "r" / "report.json").read_text())
    assert report["actuator"]["parameter_set"] == str(lab) and report["actuator"]["file"] == str(lab)
    assert f"({lab})" in capsys.readouterr().out

    key = tmp_path / "key"
    key.write_bytes(os.urandom(32))
    key.chmod(0o600)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    assert main(["rig-sim", "--key-file", str(key), "--listen", f"127.0.0.1:{port}", "--duration-s", "0.2",
                 "--actuator", str(lab)]) == 0
    assert f"on {lab}" in capsys.readouterr().out


def test_render_help_gives_the_accepted_ranges_with_the_units():
    completed = run_cli("render", "--help")
    text = " ".join(completed.stdout.split())
    assert completed.returncode == 0
    assert "[m^3/s] of an infusion case, in (0, 1e-08]" in text  # the ranges the checks apply
    assert "at zero strain [m^2], in [1e-21, 1e-15]" in text
