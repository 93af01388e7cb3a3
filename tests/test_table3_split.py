"""Table III bookkeeping: the calibration/held-out split, the ±30 % rule and the HHC-vs-PID sign."""

import pytest

from bio2haptic import table3


def paper_cells(scale=1.0):
    return {(metric, name): scale * table3.paper(metric, name) for metric in table3.METRICS
            for name in table3.CONTROLLERS}


def test_split_is_ten_calibration_and_seventeen_held_out_cells():
    assert len(table3.CALIBRATION) == 10
    assert all(metric.startswith("square") and name in ("pid", "ffpi") for metric, name in table3.CALIBRATION)
    s = table3.score(paper_cells())
    assert (s.total, s.calibration_total, s.held_out_total) == (27, 10, 17)


def test_paper_values_score_full_and_signs_match():
    s = table3.score(paper_cells())
    assert (s.matched, s.sign_matches, s.response_times_within) == (27, 9, 3)
    assert table3.calibration_loss(paper_cells()) == pytest.approx(0.0, abs=1e-15)


@pytest.mark.parametrize("scale, inside", [(1.29, True), (0.71, True), (1.31, False), (0.69, False)])
def test_thirty_percent_rule(scale, inside):
    assert table3.score(paper_cells(scale)).matched == (27 if inside else 0)


def test_sign_of_hhc_vs_pid_flips_when_hhc_loses():
    cells = paper_cells()
    metric = "square steady-state RMSE [N mm]"
    cells[(metric, "hhc")] = 2.0 * cells[(metric, "pid")]
    assert not table3.hhc_vs_pid_sign_matches(cells, metric)
    assert table3.score(cells).sign_matches == 8


@pytest.mark.parametrize("edit", ["missing", "out of range"])
def test_table3_with_a_bad_parameter_set_fails_with_one_line(tmp_path, edit):
    import subprocess
    import sys
    from pathlib import Path

    from bio2haptic.actuator.parameters import resolve

    root = Path(__file__).resolve().parents[1]
    lines = resolve("mrf_knob_calibrated").read_text(encoding="utf-8").splitlines()
    if edit == "missing":
        lines = [line for line in lines if not line.startswith("eddy_time_s = 0")]
    else:
        lines = [("eddy_time_s = 5.0" if line.startswith("eddy_time_s = 0") else line) for line in lines]
    bad = tmp_path / "twin.toml"
    bad.write_text("\n".join(lines) + "\n", encoding="utf-8")
    done = subprocess.run([sys.executable, str(root / "benchmarks" / "table3.py"), "--actuator", str(bad)],
                          capture_output=True, text=True, cwd=root, env={"PYTHONPATH": str(root), "PATH": ""},
                          timeout=120)
    assert done.returncode == 2
    assert done.stdout == "" and len(done.stderr.strip().splitlines()) == 1
    assert "eddy" in done.stderr and ("missing" in done.stderr or "(0, 1]" in done.stderr)


def test_closed_loop_factors_set_each_baselines_simc_time_in_multiples_of_theta():
    from bio2haptic.actuator.plant import load_actuator_model
    from bio2haptic.tuning import simc_gains, step_test

    plant = load_actuator_model("mrf_knob_calibrated")
    theta = max(step_test(plant).dead_time_s, 1e-3)
    gains = table3.baseline_gains(plant, None, None, "simc", closed_loop_factors={"pid": 2.0})
    model = step_test(plant)
    assert gains["pid"] == simc_gains("pid", model, closed_loop_time_s=2.0 * theta)
    assert gains["ffpi"] == simc_gains("ffpi", model)  # no factor: SIMC's tau_c = theta
    assert gains["pid"].proportional_per_Nmm < simc_gains("pid", model).proportional_per_Nmm


def test_study_scripts_get_the_twin_and_the_baselines_options_from_one_command_line():
    from bio2haptic.actuator.parameters import load_baseline_setup
    from bio2haptic.control.hhc import load_hhc_parameters

    args, plant, hhc, options = table3.study_from_command_line("a study", "study", ["--seed", "3"])
    assert (args.actuator, args.hhc, args.seed) == ("mrf_knob_calibrated", "hhc_table2_zero_rate", 3)
    assert "driveline_mode" in plant.mechanisms  # the calibrated twin
    assert hhc == load_hhc_parameters("hhc_table2_zero_rate").values
    assert options == {"seed": 3, **table3.baseline_options(load_baseline_setup("mrf_knob_calibrated"))}


@pytest.mark.parametrize("arguments, words", [
    (["--actuator", "nosuch"], "study: error: unknown actuator parameter set 'nosuch'"),
    (["--hhc", "nosuch"], "study: error: unknown controller parameter set 'nosuch'"),
])
def test_a_study_script_with_a_bad_set_ends_with_one_line_and_exit_2(capsys, arguments, words):
    with pytest.raises(SystemExit) as stopped:
        table3.study_from_command_line("a study", "study", arguments)
    assert stopped.value.code == 2
    captured = capsys.readouterr()
    assert captured.out == "" and captured.err.startswith(words) and len(captured.err.strip().splitlines()) == 1
