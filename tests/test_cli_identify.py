"""`bio2haptic identify` and `bio2haptic pwm-study` as a user runs them."""

import numpy as np
import pandas as pd
import pytest

from bio2haptic.actuator.parameters import load_actuator_parameters
from bio2haptic.actuator.plant import ActuatorModel
from bio2haptic.cli import main
from bio2haptic.control.tables import HHCTables


def write_sweep(path, frequency_Hz, model):
    t = np.arange(0.0, 3.0 / frequency_Hz, 1e-3)
    alpha = 0.5 - 0.5 * np.cos(2 * np.pi * frequency_Hz * t)
    run = model.simulate(alpha, seed=4)
    pd.DataFrame({"t_s": t, "alpha": alpha, "T_Nmm": run.T_Nmm, "omega_rad_s": 1.0}).to_csv(path, index=False)


def test_identify_from_recordings_matches_identify_from_the_model(tmp_path, capsys):
    model = ActuatorModel(load_actuator_parameters().values)
    paths = []
    for frequency in (0.1, 0.5, 1.0):
        paths.append(tmp_path / f"sweep_{frequency:g}Hz.csv")
        write_sweep(paths[-1], frequency, model)
    assert main(["identify", *map(str, paths), "--out", str(tmp_path / "rec.toml"), "--figure",
                 str(tmp_path / "rec.png")]) == 0
    assert main(["identify", "--model", "--out", str(tmp_path / "model.toml")]) == 0
    recorded, modelled = HHCTables.from_toml(tmp_path / "rec.toml"), HHCTables.from_toml(tmp_path / "model.toml")
    np.testing.assert_allclose(recorded.rates_Nmm_s, modelled.rates_Nmm_s, rtol=0.01)
    np.testing.assert_allclose(recorded.compensation_h, modelled.compensation_h, atol=0.01)
    assert (tmp_path / "rec.png").read_bytes()[:4] == b"\x89PNG"
    assert "N mm/s" in capsys.readouterr().out
    # the same sweep twice: the cause named, by file, not 'rates_Nmm_s must be strictly increasing'
    assert main(["identify", str(paths[2]), str(paths[2]), "--out", str(tmp_path / "twice.toml")]) == 2
    assert "are sweeps at the same frequency (1 and 1 Hz)" in capsys.readouterr().err
    assert not (tmp_path / "twice.toml").exists()


@pytest.mark.parametrize("content, words", [
    ("t_s,alpha\n0,0\n1,1\n", "missing column"),
    ("t_s,alpha,T_Nmm\n0,0,8\n0,0.5,100\n", "strictly increasing"),
    ("t_s,alpha,T_Nmm\n0,0,8\n1,1.5,100\n", "alpha [-] must lie in [0, 1]"),
])
def test_bad_recordings_are_refused(tmp_path, capsys, content, words):
    path = tmp_path / "bad.csv"
    path.write_text(content)
    assert main(["identify", str(path), "--out", str(tmp_path / "t.toml")]) == 2
    assert words in capsys.readouterr().err
    assert not (tmp_path / "t.toml").exists()


def test_pwm_study_shows_the_branch_gap_falling_with_carrier(tmp_path):
    assert main(["pwm-study", "--out", str(tmp_path)]) == 0
    table = pd.read_csv(tmp_path / "pwm_study.csv")
    gap = table.set_index("pwm_frequency_Hz")["branch_gap_Nmm"]
    assert gap[16] > gap[100] > gap[1000]  # the seed paper's trend from 16 Hz to 1 kHz
    assert abs(gap[20000] - gap[1000]) < 0.15 * gap[1000]  # and little change in the kHz range
    assert main(["pwm-study", "--out", str(tmp_path)]) == 2  # no overwrite without --force
