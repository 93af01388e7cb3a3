"""The exported C interactive step (needle and syringe driver) equals the Python step, sample by sample."""

import shutil
import subprocess

import numpy as np
import pytest

from bio2haptic import cli
from bio2haptic.cases import load_case
from bio2haptic.interactive import play
from bio2haptic.interactive.export_c import FILES, export_interactive_c
from kernel.ops import RolledStep

COMPILER = shutil.which("cc") or shutil.which("gcc")


def _knob_motion(samples: int, turns: float, seed: int):
    """An insertion, a pause, a partial reversal; a noisy torque sensor."""
    t = np.arange(samples) * 1e-3
    theta = 2 * np.pi * turns * np.clip(t / (0.6 * t[-1]), 0, 1) - 2 * np.pi * 0.2 * turns * np.clip(
        (t - 0.8 * t[-1]) / (0.2 * t[-1]), 0, 1)
    omega = np.gradient(theta, 1e-3)
    omega[(t > 0.6 * t[-1]) & (t < 0.8 * t[-1])] = 0.0
    measured = 80.0 * np.sign(omega) + np.random.default_rng(seed).normal(0.0, 2.0, samples)
    return theta, omega, measured


@pytest.mark.skipif(COMPILER is None, reason="no C compiler on this machine")
@pytest.mark.parametrize("case_name, turns, signal", [("needle_interactive", 1.6, "F_N"),
                                                       ("infusion_interactive", 4.0, "p_Pa")])
def test_exported_interactive_step_matches_python_to_1e_9(tmp_path, case_name, turns, signal):
    interactive = play.interactive_for(load_case(case_name))
    files = export_interactive_c(case_name, interactive, tmp_path)
    assert sorted(path.name for path in files) == sorted(FILES)
    core = (tmp_path / "interactive_core.c").read_text()
    assert "malloc" not in core and "#include <math.h>" in core
    binary = tmp_path / "interactive_example"
    subprocess.run([COMPILER, "-std=c99", "-O2", "-Wall", "-Werror", *(str(tmp_path / name) for name in
                    ("example_main.c", "interactive.c", "interactive_core.c")), "-lm", "-o", str(binary)],
                   check=True, capture_output=True)
    theta, omega, measured = _knob_motion(3000, turns, seed=3)
    lines = "".join(f"{a!r},{b!r},{c!r}\n" for a, b, c in zip(theta.tolist(), omega.tolist(), measured.tolist()))
    completed = subprocess.run([str(binary)], input=lines, capture_output=True, text=True, check=True)
    from_c = np.array([[float(value) for value in line.split(",")] for line in completed.stdout.splitlines()])
    # the Python step: the CasADi function of the Python definition, with the case's parameters as constants,
    # on CasADi's virtual machine
    table, _ = RolledStep(interactive.step_function).run(interactive.initial_state(),
                                                         np.vstack([theta, omega, measured]))
    python = dict(zip(interactive.outputs, table))
    assert from_c.shape == (theta.size, len(interactive.outputs))
    for index, name in enumerate(interactive.outputs):
        scale = max(np.max(np.abs(python[name])), 1e-30)
        np.testing.assert_allclose(from_c[:, index], python[name], rtol=0, atol=1e-9 * scale, err_msg=name)
    assert np.ptp(python[signal]) > 0 and np.ptp(python["alpha"]) > 0.05  # the tissue really answered
    refused = subprocess.run([str(binary)], input="0.1,nan,3.0\n", capture_output=True, text=True)
    assert refused.returncode == 1 and refused.stdout == ""  # a non-finite input is refused, not stepped


def test_export_interactive_cli_and_bad_input(tmp_path, capsys):
    out = tmp_path / "c"
    assert cli.main(["export-c", "--interactive", "needle_interactive", "--out", str(out)]) == 0
    assert sorted(path.name for path in out.iterdir()) == sorted(FILES)
    header = (out / "interactive.h").read_text()
    assert "lead_m_per_turn, z0_m, gain, torque_low_Nmm, torque_high_Nmm" in header
    capsys.readouterr()
    assert cli.main(["export-c", "--interactive", "infusion_medium", "--out", str(tmp_path / "x")]) == 2
    error = capsys.readouterr().err
    assert "no [interactive] table" in error and len(error.strip().splitlines()) == 1
    assert not (tmp_path / "x").exists()


@pytest.mark.skipif(COMPILER is None, reason="no C compiler on this machine")
@pytest.mark.parametrize("case_name, turns, changes", [
    ("needle_interactive", 1.6, {"pia_arachnoid.rupture_force_N": 0.08, "white_matter.cutting_force_N": 0.04,
                                 "lead_m_per_turn": 0.004}),
    ("infusion_interactive", 4.0, {"permeability_m2": 3e-17, "backflow_opening_Pa": 800.0})])
def test_tissue_parameters_are_a_run_time_vector_equal_to_python(tmp_path, case_name, turns, changes):
    """Another tissue through the same compiled step: C with the vector equals the Python step with it;
    a value outside its declared range is refused by the C step and by the host's check."""
    from bio2haptic.interactive.export_c import core_function
    from kernel.validation import ParameterError

    interactive = play.interactive_for(load_case(case_name))
    names, vector = interactive.parameters, interactive.parameter_vector()
    assert len(names) > 5 and set(changes) <= set(names)  # the tissue's values are in the vector
    for name, value in changes.items():
        vector[names.index(name)] = value
    interactive.check_parameters(vector)
    export_interactive_c(case_name, interactive, tmp_path)
    binary = tmp_path / "interactive_example"
    subprocess.run([COMPILER, "-std=c99", "-O2", "-Wall", "-Werror", *(str(tmp_path / name) for name in
                    ("example_main.c", "interactive.c", "interactive_core.c")), "-lm", "-o", str(binary)],
                   check=True, capture_output=True)
    theta, omega, measured = _knob_motion(1200, turns, seed=4)
    lines = "".join(f"{a!r},{b!r},{c!r}\n" for a, b, c in zip(theta.tolist(), omega.tolist(), measured.tolist()))
    run = subprocess.run([str(binary), *map(repr, vector)], input=lines, capture_output=True, text=True, check=True)
    from_c = np.array([[float(value) for value in line.split(",")] for line in run.stdout.splitlines()])
    rolled = core_function(interactive).mapaccum("rolled", theta.size)  # the Python step, sample after sample
    state = np.array(interactive.initial_state(), dtype=float)
    state[0] = vector[1] if interactive.mode == "needle" else state[0]  # depth at θ = 0 from this z0
    _, outputs = rolled(state, np.vstack([theta, omega, measured]), np.tile(np.array(vector)[:, None], theta.size))
    python = np.asarray(outputs).T
    scale = np.maximum(np.max(np.abs(python), axis=0), 1e-30)
    np.testing.assert_allclose(from_c / scale, python / scale, rtol=0, atol=1e-9)
    case_run, _ = RolledStep(interactive.step_function).run(interactive.initial_state(),
                                                            np.vstack([theta, omega, measured]))
    signal = interactive.outputs.index("F_N" if interactive.mode == "needle" else "p_Pa")
    assert np.max(np.abs(python[:, signal] - case_run[signal])) > 1e-3 * np.max(np.abs(case_run[signal]))  # it mattered
    bad = list(vector)
    bad[-1] = -1.0  # every tissue value here is non-negative by its declared range
    refused = subprocess.run([str(binary), *map(repr, bad)], input="0,0,0\n", capture_output=True, text=True)
    assert refused.returncode == 2 and names[-1] in refused.stderr and refused.stdout == ""
    with pytest.raises(ParameterError, match=names[-1].replace(".", r"\.")):
        interactive.check_parameters(bad)
    assert subprocess.run([str(binary), "0.005"], input="", capture_output=True, text=True).returncode == 2
