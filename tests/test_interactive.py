"""Interactive needle driver: online step = batch model, passivity, virtual operator, play command."""

import json
from pathlib import Path

import numpy as np
import pytest

from bio2haptic import cli, tissue
from bio2haptic.cases import load_case
from bio2haptic.interactive import play
from bio2haptic.interactive.operator import PARAMETER_DIR, load_operator
from tissue_models.needle import NeedleMotion
from kernel.validation import ParameterError

DEFAULT = (PARAMETER_DIR / "hand_default.toml").read_text()


def operator_file(tmp_path: Path, name: str, replace: dict[str, str]) -> Path:
    text = DEFAULT
    for old, new in replace.items():
        assert old in text
        text = text.replace(old, new)
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    return path


def program(insert_s: float, depth_m: float = 0.005) -> str:
    return f"program = [[0.2, -0.001], [{insert_s}, {depth_m}], [0.3, {depth_m}], [0.8, {depth_m - 0.0015}]]"


PROGRAM_LINE = "program = [[0.3, -0.001], [4.0, 0.007], [1.0, 0.007], [4.0, -0.001], [0.3, -0.001]]"


@pytest.fixture(scope="module")
def case():
    return load_case("needle_interactive")


@pytest.fixture(scope="module")
def default_play(case):
    return play.simulate(case, load_operator())


def test_online_step_equals_the_batch_model(case):
    interactive = play.interactive_for(case)
    motion = NeedleMotion.standard(depth_m=0.006, speed_m_s=0.002, hold_s=0.5, start_m=-0.001, rest_s=0.1)
    batch = interactive.model.simulate(motion)
    theta = interactive.driver.angle_rad(motion.z_m)
    omega = np.diff(theta, prepend=theta[0]) / interactive.dt_s  # the speed the batch model differences
    online = interactive.replay(theta, omega, np.zeros_like(theta))
    scale = np.max(np.abs(batch.force_N))
    assert scale > 0.01  # the membrane was pressed and ruptured: a real comparison
    np.testing.assert_allclose(online["F_N"], batch.force_N, rtol=1e-9, atol=1e-9 * scale)
    np.testing.assert_allclose(online["z_m"], motion.z_m, rtol=0, atol=1e-12)
    assert set(interactive.phase_names(online["phase"])) >= {"contact", "puncture", "insertion", "hold", "retraction"}


TORQUE_INTENT = ('[intent]\nkind = "torque"\npush_Nmm = 250.0\nstop_depth_m = 0.003\nhold_s = 0.3\n'
                 'retract_to_m = 0.0\nduration_s = 3.0\n')


@pytest.mark.parametrize("replace", [
    {PROGRAM_LINE: program(1.5, 0.003)},  # depth program, 0.15 s reaction time: blocks of 150 samples
    {PROGRAM_LINE: program(1.5, 0.003), "reaction_time_s = 0.15": "reaction_time_s = 0.0"},  # no delay
    {DEFAULT[DEFAULT.index("[intent]"):]: TORQUE_INTENT},  # push, hold, retract, rest
], ids=["program", "no-delay", "torque"])
def test_the_rolled_world_equals_the_reference_loop(case, tmp_path, replace):
    operator = load_operator(operator_file(tmp_path, "hand", replace))
    reference = play.simulate(case, operator, engine="python").table
    for engine in ("compiled", "casadi"):
        rolled = play.simulate(case, operator, engine=engine).table
        assert list(rolled.columns) == list(reference.columns)
        for name in ("phase", "operator"):
            assert (rolled[name] == reference[name]).all(), name
        # the sensor error's sign follows the torque transmitted in the period before the reading; where that
        # torque is zero (to a denormal) the sign is arbitrary
        loaded = np.abs(np.concatenate([[1.0], reference["T_shaft_Nmm"].to_numpy()[:-1]])) > 1e-300
        for name in reference.columns.drop(["phase", "operator"]):
            expected, got = reference[name].to_numpy(), rolled[name].to_numpy()
            if name == "T_Nmm":
                expected, got = expected[loaded], got[loaded]
            scale = max(np.max(np.abs(expected)), 1e-12)
            np.testing.assert_allclose(got, expected, rtol=0, atol=1e-9 * scale, err_msg=f"{engine}: {name}")
    assert reference["z_m"].max() > 0.0025  # the knob really drove the needle into the tissue
    if "[intent]" not in next(iter(replace)):
        assert set(reference["operator"]) == {"program"}
    else:
        assert set(reference["operator"]) == {"push", "hold", "retract", "rest"}


@pytest.mark.parametrize("stiffness", ["5000.0", "200.0"])
def test_the_loop_is_stable_with_a_stiff_and_a_soft_operator(case, tmp_path, stiffness):
    path = operator_file(tmp_path, "hand", {"stiffness_Nmm_rad = 1000.0": f"stiffness_Nmm_rad = {stiffness}",
                                            PROGRAM_LINE: program(2.5)})
    run = play.simulate(case, load_operator(path)).table
    assert np.all(np.isfinite(run[["theta_rad", "omega_rad_s", "T_Nmm", "alpha"]].to_numpy()))
    # the knob follows the hand: the depth reaches the target and the speed stays of the program's order
    assert run["z_m"].max() == pytest.approx(0.005, abs=0.3e-3)
    assert run["v_m_s"].abs().max() < 5 * 0.0024
    # the final part of the run settles: no growing oscillation
    late = run["omega_rad_s"].to_numpy()[-200:]
    assert np.max(np.abs(late)) < np.max(np.abs(run["omega_rad_s"].to_numpy()))


def test_reversing_the_knob_gives_retraction_friction_of_the_right_sign(default_play):
    run = default_play.table
    retracting = (run["phase"] == "retraction") & (run["v_m_s"] < -1e-3) & (run["z_m"] > 1e-3)
    late = retracting & (run["t_s"] > run["t_s"][retracting].min() + 1.0)  # the tip has unloaded
    assert late.sum() > 500
    assert np.all(run["F_N"][late] < 0)  # friction follows the outward motion
    assert np.all(run["T_shaft_Nmm"][late] < 0)  # the brake opposes the reversed rotation
    assert np.all(run["unrenderable"][late] == 0)  # friction against the motion is passive


def test_pushing_faster_raises_the_insertion_force(case, tmp_path):
    forces = []
    for name, insert_s in (("slow", 6.0), ("fast", 1.5)):  # 1 and 4 mm/s
        path = operator_file(tmp_path, name, {PROGRAM_LINE: program(insert_s)})
        run = play.simulate(case, load_operator(path)).table
        inserting = (run["phase"] == "insertion") & (run["z_m"] > 0.004) & (run["z_m"] < 0.0045)
        assert inserting.sum() > 10
        forces.append(run["F_N"][inserting].mean())
    assert forces[1] > forces[0] * 1.05


def test_the_puncture_is_felt(default_play):
    check = default_play.report["checks"][0]
    assert check["name"] == "puncture felt" and len(check["events"]) == 1
    event = check["events"][0]
    assert event["relative_drop"] >= 0.127 and check["status"] == "pass"
    assert event["before_Nmm"] > 150.0  # it dropped from the rupture force, not from the floor


def test_passivity_is_reported_where_the_tissue_would_push_back(default_play):
    passivity = default_play.report["passivity"]
    assert 0.0 < passivity["unrenderable_share"] < 0.5
    assert set(passivity["by_phase_Nmm_s"]) <= {"hold", "retraction"}  # relaxation and recoil, never insertion
    run = default_play.table
    inserting = run["phase"].isin(["contact", "insertion"]) & (run["v_m_s"] > 1e-3)
    assert np.all(run["unrenderable"][inserting] == 0)


def test_the_figure_names_every_phase_and_the_hand_torque():
    played = play.simulate(load_case("infusion_interactive"), load_operator("hand_syringe"))
    motion, phases, *_ = play.draw_play(played).axes
    shaded = {text.get_text() for text in phases.get_legend().get_texts()}
    assert shaded == set(played.table["phase"])  # backflow and withdrawal too, not only infusion and relaxation
    assert "hand torque" in [text.get_text() for text in motion.get_legend().get_texts()]


def test_play_writes_all_outputs(tmp_path, capsys):
    operator = operator_file(tmp_path, "short", {PROGRAM_LINE: program(1.5, 0.002)})
    assert cli.main(["play", "needle_interactive", "--operator", str(operator), "--out", str(tmp_path / "out")]) == 0
    written = sorted(path.name for path in (tmp_path / "out").iterdir())
    assert written == ["figure.png", "play.csv", "report.json"]
    header = (tmp_path / "out" / "play.csv").read_text().splitlines()[0].split(",")
    assert header == list(play.COLUMNS["needle"])
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert "unrenderable_share" in report["passivity"]
    assert cli.main(["play", "needle_interactive", "--operator", str(operator), "--out", str(tmp_path / "out")]) == 2


def _case_file(tmp_path, kind_block: str, interactive: str) -> Path:
    path = tmp_path / "bad.toml"
    path.write_text('[case]\ntitle = "t"\ncontext = "c"\nsources = ["s"]\n' + kind_block
                    + '[scaling]\nmode = "physical"\n' + interactive)
    return path


NEEDLE = '[model]\nkind = "needle"\n[motion]\ndepth_m = 0.005\n'
INFUSION = '[model]\nkind = "infusion"\n[schedule]\nprogram = [[10.0, 1e-10, 1e-10]]\n'


@pytest.mark.parametrize("model, interactive, words", [
    (INFUSION, '[interactive]\nmode = "needle"\nlead_mm_per_turn = 5.0\nz0_m = -0.001\n', "needle cases only"),
    (NEEDLE, '[interactive]\nmode = "needle"\nlead_mm_per_turn = 0.0\nz0_m = -0.001\n', "must be positive"),
    (NEEDLE, '[interactive]\nmode = "needle"\nlead_mm_per_turn = -3.0\nz0_m = -0.001\n', "must be positive"),
    (NEEDLE, '[interactive]\nmode = "needle"\nlead_mm_per_turn = 50.0\nz0_m = -0.001\n', "[2, 10]"),
    (NEEDLE, '[interactive]\nmode = "syringe"\nlead_mm_per_turn = 5.0\nz0_m = -0.001\n', "syringe"),
    (NEEDLE, '[interactive]\nmode = "needle"\nlead_mm = 5.0\nz0_m = -0.001\n', "unknown key 'lead_mm'"),
    (NEEDLE, "", "no [interactive] table"),
])
def test_bad_interactive_input_is_one_line_and_exit_2(tmp_path, capsys, model, interactive, words):
    path = _case_file(tmp_path, model, interactive)
    assert cli.main(["play", str(path), "--out", str(tmp_path / "out")]) == 2
    error = capsys.readouterr().err
    assert words in error and len(error.strip().splitlines()) == 1 and "Traceback" not in error
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("replace, words", [
    ({"crossover_rad_s = 2.0": "crossover_rad_s = 2.0\nstifness_Nmm_rad = 3.0"}, "did you mean 'stiffness_Nmm_rad'"),
    ({"stiffness_Nmm_rad = 1000.0": "stiffness_Nmm_rad = -1.0"}, "hand stiffness"),
    ({'kind = "depth"': 'kind = "wish"'}, "kind must be one of"),
    ({"reaction_time_s = \"0.15 s": "reaction_tim = \"0.15 s"}, "unknown key 'reaction_tim'"),
])
def test_bad_operator_files_are_refused(tmp_path, replace, words):
    with pytest.raises(ParameterError, match=None) as error:
        load_operator(operator_file(tmp_path, "bad", replace))
    assert words in str(error.value)


def test_the_interactive_step_needs_physical_scaling(case):
    import dataclasses

    normalized = dataclasses.replace(case, scaling={"mode": "normalized"})
    with pytest.raises(ParameterError, match="physical force scaling"):
        play.interactive_for(normalized)
    assert tissue.case_scaling(case).mode == "physical"
