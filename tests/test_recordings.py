"""Recordings are checked and cleaned before a diagnosis sees them."""

import numpy as np
import pandas as pd
import pytest

from bio2haptic.diagnose.recording import check_recording, infer_kind, read_recording
from kernel.validation import ParameterError


def infusion_table(n=200):
    t = np.arange(n) * 1.0
    return pd.DataFrame({"t_s": t, "Q_m3_s": 1e-10, "p_Pa": 2000.0 * (1 - np.exp(-t / 20.0)) + 10 * np.sin(t)})


def test_kind_is_inferred_from_the_columns():
    assert infer_kind(["t_s", "Q_m3_s", "p_Pa"]) == "infusion"
    assert infer_kind(["t_s", "z_m", "F_N"]) == "needle"
    assert infer_kind(["t_s", "alpha", "T_Nmm", "omega_rad_s"]) == "actuator"
    assert infer_kind(["t_s", "u_V", "v_m_s", "F_N"]) == "damper"
    with pytest.raises(ParameterError, match="cannot tell"):
        infer_kind(["time", "pressure"])


def test_csv_tdms_parquet_round_trip(tmp_path):
    from nptdms import ChannelObject, TdmsWriter

    table = infusion_table()
    table.to_csv(tmp_path / "r.csv", index=False)
    table.to_parquet(tmp_path / "r.parquet")
    with TdmsWriter(tmp_path / "r.tdms") as writer:
        writer.write_segment([ChannelObject("rec", name, table[name].to_numpy()) for name in table.columns])
    for name in ("r.csv", "r.tdms", "r.parquet"):
        recording = read_recording(tmp_path / name)
        assert recording.kind == "infusion" and len(recording.table) == 200 and recording.usable.all()
        np.testing.assert_allclose(recording.table["p_Pa"].to_numpy(), table["p_Pa"].to_numpy())
    (tmp_path / "bad.parquet").write_text("not parquet")
    with pytest.raises(ParameterError, match="not a readable parquet file"):
        read_recording(tmp_path / "bad.parquet")


def test_missing_columns_and_time_order_are_errors(tmp_path):
    with pytest.raises(ParameterError, match=r"needs column\(s\) \['p_Pa'\]"):
        check_recording(infusion_table().drop(columns="p_Pa"), "infusion")
    table = infusion_table()
    table.loc[50, "t_s"] = 10.0
    with pytest.raises(ParameterError, match="strictly increasing; row 50"):
        check_recording(table)
    table.loc[50, "t_s"] = 50.0
    table.loc[3, "p_Pa"] = np.nan
    assert "row 3 has missing or infinite values: dropped" in check_recording(table).warnings  # the table's own index
    table.to_csv(tmp_path / "r.csv", index=False)
    assert "line 5 has missing or infinite values: dropped" in read_recording(tmp_path / "r.csv").warnings  # the header is line 1
    with pytest.raises(ParameterError, match="u_V or i_A"):
        check_recording(pd.DataFrame({"t_s": np.arange(20.0), "F_N": 1.0, "x_m": 0.0}), "damper")


def test_missing_values_are_dropped_and_reported_or_refused():
    table = infusion_table()
    table.loc[40:44, "p_Pa"] = np.nan
    recording = check_recording(table)
    assert len(recording.table) == 195 and recording.excluded and "missing" in recording.warnings[0]
    table.loc[0:60, "p_Pa"] = np.nan
    with pytest.raises(ParameterError, match="missing values"):
        check_recording(table)


def test_a_saturated_sensor_is_excluded_not_modelled():
    table = infusion_table()
    table.loc[100:130, "p_Pa"] = table.p_Pa.max() + 50.0  # clipped at the top of the range
    recording = check_recording(table)
    assert not recording.usable[100:131].any() and recording.usable[:100].all()
    assert any("saturated" in reason for _, _, reason in recording.excluded)
    rest = pd.DataFrame({"t_s": np.arange(100.0), "z_m": np.linspace(-1e-3, 5e-3, 100),
                         "F_N": np.concatenate([np.zeros(30), np.linspace(0.0, 0.05, 70)])})
    assert check_recording(rest).usable.all()  # a force of zero before contact is rest, not clipping
    flat = infusion_table().assign(p_Pa=1000.0)  # pinned all along: nothing left to diagnose
    with pytest.raises(ParameterError, match="only 0 of 200 rows are usable"):
        check_recording(flat)


def test_unit_slips_are_warned():
    table = infusion_table()
    table["p_Pa"] = table.p_Pa / 1000.0  # given in kPa
    assert any("kPa" in warning for warning in check_recording(table).warnings)


@pytest.mark.parametrize("kind, change, doubt", [
    ("infusion", lambda t: t.assign(p_Pa=-t.p_Pa), "is its sign flipped?"),
    ("infusion", lambda t: t.assign(t_s=t.t_s * 1000.0 * 1000.0), "t_s spans more than two days: is it in ms?"),
    ("damper", lambda t: t.assign(x_m=t.x_m * 1000.0), "x_m exceeds 0.5 m: is it in mm?"),
    ("damper", lambda t: t.assign(i_A=t.i_A * 1000.0), "i_A exceeds 10 A: is it in mA?"),
    ("damper", lambda t: t.assign(v_m_s=t.v_m_s * 1000.0), "v_m_s exceeds 10 m/s: is it in mm/s?"),
])
def test_magnitudes_of_another_unit_or_sign_put_the_unit_in_doubt(kind, change, doubt):
    from bio2haptic.diagnose.recording import UNIT_DOUBTS
    t = np.arange(400) * 0.01
    tables = {"infusion": infusion_table(),
              "damper": pd.DataFrame({"t_s": t, "i_A": 1.0, "x_m": 0.01 * np.sin(t), "v_m_s": 0.05 * np.cos(t),
                                      "F_N": 500.0 * np.cos(t)})}
    assert not [w for w in check_recording(tables[kind], kind).warnings if w in UNIT_DOUBTS]  # as recorded: no doubt
    doubts = [w for w in check_recording(change(tables[kind]), kind).warnings if w in UNIT_DOUBTS]
    assert len(doubts) == 1 and doubt in doubts[0]
