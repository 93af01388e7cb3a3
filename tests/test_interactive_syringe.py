"""Interactive syringe driver: online infusion step = batch solver, pressure under the hand, passivity, bad input."""

import json
from pathlib import Path

import numpy as np
import pytest

from bio2haptic import cli
from bio2haptic.cases import load_case
from bio2haptic.interactive import play, syringe
from bio2haptic.interactive.operator import PARAMETER_DIR, load_operator
from tissue_models.schedules import FlowSchedule

PLUNGER = (PARAMETER_DIR / "hand_default.toml").read_text().replace('kind = "depth"', 'kind = "plunger"')
PROGRAM_LINE = next(line for line in PLUNGER.splitlines() if line.startswith("program ="))


def operator_file(tmp_path: Path, name: str, program: str, text: str = PLUNGER) -> Path:
    path = tmp_path / f"{name}.toml"
    path.write_text(text.replace(PROGRAM_LINE, f"program = {program}"))
    return path


@pytest.fixture(scope="module")
def case():
    return load_case("infusion_interactive")


@pytest.fixture(scope="module")
def interactive(case):
    return play.interactive_for(case)


def test_online_step_matches_the_batch_solver_at_1_kHz(interactive):
    model, dt = interactive.model, interactive.dt_s
    assert "backflow" in model.mechanisms  # the track opens: the nonlinear part is exercised
    flow = 5e-10  # 30 uL/min for 4 s, then the plunger stops for 2 s
    schedule = FlowSchedule.from_program([[4.0, flow, flow], [2.0, 0.0, 0.0]])
    steps = 6000
    t = dt * np.arange(1, steps + 1)
    batch = model.solve(schedule, t, rtol=1e-8, atol_Pa=1e-6).tip_pressure_Pa
    flows = np.where(t <= 4.0 + 1e-12, flow, 0.0)  # implicit Euler: the flow over each step
    rolled = interactive.infusion_step.mapaccum("roll", steps)
    online = np.asarray(rolled(np.zeros(model.unknowns), flows[None, :])[0])[0]
    assert batch.max() > model.parameters.backflow_opening_Pa  # the track did open
    error = np.max(np.abs(online - batch)) / batch.max()
    assert error < 0.01, f"online tip pressure within {100 * error:.3f} % of the batch solve"
    # one Newton step per sample is the exact implicit-Euler step to rounding (the rootfinder's)
    state, exact = model.initial_state(), []
    for value in flows[:300]:
        state, tip = model.step(state, float(value), dt)
        exact.append(tip)
    np.testing.assert_allclose(online[:300], exact, rtol=1e-6, atol=1e-6 * max(exact))


def _play(case, tmp_path, name, program):
    return play.simulate(case, load_operator(operator_file(tmp_path, name, program))).table


def test_pushing_faster_raises_the_pressure(case, tmp_path):
    slow = _play(case, tmp_path, "slow", "[[0.2, 0.0], [6.0, 0.0006], [1.0, 0.0006]]")  # 0.1 uL/s
    fast = _play(case, tmp_path, "fast", "[[0.2, 0.0], [2.0, 0.0006], [5.0, 0.0006]]")  # 0.3 uL/s
    half = 0.5 * slow["V_m3"].max()
    at_half = [run["p_Pa"][(run["V_m3"] >= half) & (run["Q_m3_s"] > 0)].iloc[0] for run in (slow, fast)]
    # the same volume pushed faster: less has drained away (a small effect over seconds: the cavity's
    # elastic compliance sets most of the pressure)
    assert at_half[1] > 1.005 * at_half[0], at_half
    assert fast["p_Pa"].max() > slow["p_Pa"].max()
    # at the end of the fast push the hand feels more than one JND more than the slow push gives then
    end = int(round(2.2 / 1e-3))
    assert fast["T_ref_Nmm"].iloc[end] > (1 + 0.127) * slow["T_ref_Nmm"].iloc[end]
    assert fast["Q_m3_s"].max() > 2.0 * slow["Q_m3_s"].max()


def test_stopping_lets_the_pressure_relax_and_the_knob_only_resists(case, tmp_path):
    run = _play(case, tmp_path, "stop", "[[0.2, 0.0], [4.0, 0.0005], [3.0, 0.0005]]")
    pushing = np.flatnonzero(run["Q_m3_s"].to_numpy() > 0)
    stop = pushing[-1] + 1
    after = run["p_Pa"].to_numpy()[stop:]
    assert after[0] > 1000.0  # a real pressure was built up
    assert after[-1] < 0.95 * after[0]  # and relaxes once the plunger stops
    assert np.all(np.diff(after[200:]) <= 1e-9)  # steadily (the hand has settled)
    # The brake's torque on the knob is -T_shaft: its power -T_shaft*omega never feeds the hand.
    assert np.all(run["T_shaft_Nmm"] * run["omega_rad_s"] >= -1e-9)
    # The relaxing pressure would push the plunger back: not rendered, and flagged as such.
    resting = run["phase"].to_numpy()[stop + 500:] == "relaxation"
    assert resting.all() and np.all(run["unrenderable"].to_numpy()[stop + 500:] == 1)
    inserting = (run["phase"] == "infusion") & (run["Q_m3_s"] > 0)
    assert inserting.sum() > 1000 and np.all(run["unrenderable"][inserting] == 0)


def test_the_syringe_world_equals_the_reference_loop(case, tmp_path):
    operator = load_operator(operator_file(tmp_path, "short", "[[0.2, 0.0], [1.0, 0.0003], [0.3, 0.0003]]"))
    reference = play.simulate(case, operator, engine="python").table
    rolled = play.simulate(case, operator).table
    assert (rolled["phase"] == reference["phase"]).all()
    loaded = np.abs(np.concatenate([[1.0], reference["T_shaft_Nmm"].to_numpy()[:-1]])) > 1e-300
    for name in reference.columns.drop(["phase", "operator"]):
        expected, got = reference[name].to_numpy(), rolled[name].to_numpy()
        if name == "T_Nmm":
            expected, got = expected[loaded], got[loaded]
        np.testing.assert_allclose(got, expected, rtol=0, atol=1e-9 * max(np.max(np.abs(expected)), 1e-30),
                                   err_msg=name)
    assert reference["p_Pa"].max() > 500.0


def test_pushing_too_fast_opens_the_track_and_the_pressure_gives_way(tmp_path, capsys):
    out = tmp_path / "out"
    operator = operator_file(tmp_path, "push", "[[0.2, 0.0], [4.0, 0.0008], [8.0, 0.002], [1.0, 0.002]]")
    assert cli.main(["play", "infusion_interactive", "--operator", str(operator), "--out", str(out)]) == 0
    assert sorted(path.name for path in out.iterdir()) == ["figure.png", "play.csv", "report.json"]
    assert (out / "play.csv").read_text().splitlines()[0].split(",") == list(play.COLUMNS["syringe"])
    report = json.loads((out / "report.json").read_text())
    checks = {check["name"]: check for check in report["checks"]}
    assert checks["pressure rise felt"]["status"] == "pass"
    give_way = checks["backflow give-way felt"]
    assert give_way["status"] == "pass" and give_way["jnd_steps"] >= 1.0
    assert give_way["sealed_Nmm"] > give_way["open_Nmm"]
    assert report["motion"]["backflow_m3"] > 0.0 and report["mapping"]["mode"] == "syringe"


def _case_file(tmp_path, interactive: str, mechanisms: str = "") -> Path:
    path = tmp_path / "bad.toml"
    path.write_text('[case]\ntitle = "t"\ncontext = "c"\nsources = ["s"]\n[model]\nkind = "infusion"\n' + mechanisms
                    + '[schedule]\nprogram = [[10.0, 1e-10, 1e-10]]\n[scaling]\nmode = "physical"\n'
                    + '[interactive]\nmode = "syringe"\n' + interactive)
    return path


@pytest.mark.parametrize("interactive, mechanisms, words", [
    ('lead_mm_per_turn = 0.5\nsyringe_bore_mm = 0.0\n', "", "syringe_bore_mm must be positive"),
    ('lead_mm_per_turn = 0.5\nsyringe_bore_mm = -1.0\n', "", "syringe_bore_mm must be positive"),
    ('lead_mm_per_turn = 0.5\nsyringe = "hamilton_3ul"\n', "", "syringe 'hamilton_3ul' is unknown"),
    ('lead_mm_per_turn = 0.0\nsyringe = "hamilton_100ul"\n', "", "lead_mm_per_turn must be positive"),
    ('lead_mm_per_turn = 0.5\n', "", "give one of syringe"),
    ('lead_mm_per_turn = 0.5\nsyringe = "bd_1ml"\n', 'mechanisms = ["cavity_compliance", "line_compliance"]\n',
     "online syringe step supports"),
])
def test_bad_syringe_input_is_one_line_and_exit_2(tmp_path, capsys, interactive, mechanisms, words):
    path = _case_file(tmp_path, interactive, mechanisms)
    assert cli.main(["play", str(path), "--out", str(tmp_path / "out")]) == 2
    error = capsys.readouterr().err
    assert words in error and len(error.strip().splitlines()) == 1 and "Traceback" not in error
    assert not (tmp_path / "out").exists()


def test_an_operator_of_the_other_mode_is_refused(tmp_path, capsys):
    needle_operator = PARAMETER_DIR / "hand_default.toml"  # a depth program
    assert cli.main(["play", "infusion_interactive", "--operator", str(needle_operator),
                     "--out", str(tmp_path / "out")]) == 2
    error = capsys.readouterr().err
    assert "'plunger'" in error and len(error.strip().splitlines()) == 1
    assert syringe.SyringeDriver(0.5e-3, 1.457e-3).m3_per_rad * 2 * np.pi == pytest.approx(0.8336e-9, rel=1e-3)
