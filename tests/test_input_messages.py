"""Bad input gives one line naming the file and the column or field, and exit code 2."""

import numpy as np
import pandas as pd
import pytest

from bio2haptic.knob import load_knob
from bio2haptic.actuator.plant import ActuatorModel
from bio2haptic.cli import main
from bio2haptic.reference import Scaling, make_reference
from kernel.validation import ParameterError

BINARY = bytes(range(256)) * 8


def one_error_line(capsys) -> str:
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    return err


@pytest.fixture(scope="module")
def sweep_table():
    model = load_knob().plant
    t = np.arange(0.0, 30.0, 1e-3)
    alpha = 0.5 - 0.5 * np.cos(2 * np.pi * 0.1 * t)
    return pd.DataFrame({"t_s": t, "alpha": alpha, "T_Nmm": model.simulate(alpha, seed=1).T_Nmm})


def test_actuator_model_needs_parameters():
    with pytest.raises(ParameterError, match="ActuatorModel needs ActuatorParameters .*got NoneType"):
        ActuatorModel(None)


@pytest.mark.parametrize("signal", [np.full(50, np.nan), np.r_[np.ones(20), np.nan, np.ones(29)]])
def test_a_non_finite_tissue_signal_is_refused(signal):
    with pytest.raises(ParameterError, match=r"tissue pressure \[Pa\] must be finite: .* samples are not"):
        make_reference(np.linspace(0.0, 10.0, 50), signal, np.full(50, "infusion"), Scaling())


@pytest.mark.parametrize("command", [
    ["identify", "{file}", "--out", "{tmp}/t.toml"],
    ["render", "{file}"],
    ["export-c", "--tables", "{file}", "--out", "{tmp}/c"],
    ["identify", "--model", "--actuator", "{file}", "--out", "{tmp}/t.toml"],
    ["diagnose", "{file}", "--kind", "damper"],
])
def test_a_binary_file_is_named(tmp_path, capsys, command):
    suffix = ".csv" if command[0] in ("identify", "diagnose") and "--model" not in command else ".toml"
    path = tmp_path / f"binary{suffix}"
    path.write_bytes(BINARY)
    arguments = [part.format(file=path, tmp=tmp_path) for part in command]
    assert main(arguments) == 2
    err = one_error_line(capsys)
    assert f"{path}: not a text file (byte 0x80 at offset 128 is not UTF-8)" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == [path.name]


def test_text_in_a_sweep_is_named_by_column_and_line(tmp_path, capsys, sweep_table):
    table = sweep_table.astype({"T_Nmm": object})
    table.loc[5, "T_Nmm"] = "12,5"  # a decimal comma, quoted
    path = tmp_path / "sweep.csv"
    table.to_csv(path, index=False)
    assert main(["identify", str(path), "--out", str(tmp_path / "t.toml")]) == 2
    assert one_error_line(capsys) == f"bio2haptic identify: error: {path}: column T_Nmm, line 7: '12,5' is not a number\n"


def test_text_in_a_recording_is_named_by_column_and_line(tmp_path, capsys):
    table = pd.DataFrame({"t_s": np.arange(0.0, 1.0, 0.01), "i_A": 0.5, "x_m": 0.0, "F_N": 1.0}).astype({"x_m": object})
    table.loc[3, "x_m"] = "0.0.1"
    path = tmp_path / "damper.csv"
    table.to_csv(path, index=False)
    assert main(["diagnose", str(path), "--kind", "damper"]) == 2
    assert f"{path}: column x_m, line 5: '0.0.1' is not a number" in one_error_line(capsys)


def test_a_pandas_parse_error_stays_on_one_line(tmp_path, capsys):
    path = tmp_path / "ragged.csv"
    path.write_text("t_s,alpha,T_Nmm\n0,0,8\n1,0.5,100,7,7\n")
    assert main(["identify", str(path), "--out", str(tmp_path / "t.toml")]) == 2
    assert f"{path}: not a readable CSV duty sweep recording (Error tokenizing data" in one_error_line(capsys)


def test_a_sweep_in_newton_metres_is_named_as_such(tmp_path, capsys, sweep_table):
    path = tmp_path / "sweep_Nm.csv"
    sweep_table.assign(T_Nmm=sweep_table.T_Nmm / 1000.0).to_csv(path, index=False)
    assert main(["identify", str(path), "--out", str(tmp_path / "t.toml")]) == 2
    err = one_error_line(capsys)
    assert f"{path}: column T_Nmm [N mm] spans only" in err and "is the torque in N m?" in err
    assert "rate breakpoints" not in err


def test_tables_in_newton_metres_are_named_as_such(tmp_path, capsys):
    tables = load_knob().tables
    text = tables.to_toml()
    torque = "torque_Nmm = [" + ", ".join(f"{value / 1000:.6g}" for value in tables.backbone_torque_Nmm) + "]"
    start = text.index("torque_Nmm = [")
    path = tmp_path / "tables_Nm.toml"
    path.write_text(text[:start] + torque + text[text.index("]", start) + 1:])
    assert main(["export-c", "--tables", str(path), "--out", str(tmp_path / "c")]) == 2
    err = one_error_line(capsys)
    assert f"{path}: [backbone] torque_Nmm [N mm] spans only 0.00825 to" in err and "in N m?" in err
    assert not (tmp_path / "c").exists()


def test_identified_sweeps_in_newton_metres_from_python(sweep_table):
    from bio2haptic.identify import branches, identify_tables
    sweep = branches(sweep_table.t_s, sweep_table.alpha, sweep_table.T_Nmm / 1000.0)
    with pytest.raises(ParameterError, match=r"my rig: the slowest sweep's backbone spans only .* in N m\?"):
        identify_tables([sweep], torque_min_Nmm=8.25, source="my rig")
