"""CSV tables written by pandas: text quoted where needed, numbers in the agreed formats, whole or not at all."""

import numpy as np
import pandas as pd
import pytest

from bio2haptic import atomic
from bio2haptic.io import read_csv, write_csv


def test_text_with_a_comma_and_a_quote_round_trips_through_pandas(tmp_path):
    text = ['puncture, then "insertion"', "hold", 'say "stop",\nthen retract']
    table = pd.DataFrame({"t_s": [0.0, 0.001, 0.002], "phase": text, "T_ref_Nmm": [20.0, 150.5, 299.25]})
    write_csv(tmp_path / "mixed.csv", table)
    written = (tmp_path / "mixed.csv").read_text(encoding="utf-8")
    assert written.splitlines()[1] == '0,"puncture, then ""insertion""",20'  # quoted, quotes doubled
    assert "\nhold" not in written and ",hold," in written  # plain text stays unquoted
    back = pd.read_csv(tmp_path / "mixed.csv")
    assert list(back.columns) == ["t_s", "phase", "T_ref_Nmm"]
    assert back["phase"].tolist() == text
    np.testing.assert_array_equal(back["T_ref_Nmm"].to_numpy(), table["T_ref_Nmm"].to_numpy())
    pd.testing.assert_frame_equal(read_csv(tmp_path / "mixed.csv", "test table"), back)


def test_numbers_keep_their_formats(tmp_path):
    table = pd.DataFrame({"t_s": [0.0, 1234.5678901], "sample": [0, 123456789], "saturated": [True, False],
                          "p_Pa": [np.nan, -1.0e-10 / 3.0]})
    write_csv(tmp_path / "numbers.csv", table)
    lines = (tmp_path / "numbers.csv").read_text().splitlines()
    assert lines == ["t_s,sample,saturated,p_Pa", "0,0,1,nan", "1234.568,123456789,0,-3.333333e-11"]
    write_csv(tmp_path / "three.csv", table[["t_s"]], digits=3)
    assert (tmp_path / "three.csv").read_text().splitlines() == ["t_s", "0", "1.23e+03"]


def test_a_failed_write_leaves_no_file(tmp_path):
    target = tmp_path / "out.csv"
    with pytest.raises(RuntimeError, match="after the table"):
        with atomic.outputs() as staging:
            write_csv(staging.file(target), pd.DataFrame({"t_s": [0.0, 1.0]}))
            raise RuntimeError("after the table")
    assert list(tmp_path.iterdir()) == []


def test_a_table_of_floats_is_written_as_pandas_writes_it(tmp_path):
    rng = np.random.default_rng(3)
    table = pd.DataFrame({"t_s": np.arange(500) * 1e-3, 'torque, "measured" [N mm]': rng.normal(150.0, 40.0, 500),
                          "p_Pa": rng.lognormal(7.0, 2.0, 500) * rng.choice([-1.0, 1.0], 500)})
    table.loc[7, "p_Pa"] = np.nan
    write_csv(tmp_path / "fast.csv", table)
    table.to_csv(tmp_path / "pandas.csv", index=False, float_format="%.7g", na_rep="nan", lineterminator="\n")
    assert (tmp_path / "fast.csv").read_bytes() == (tmp_path / "pandas.csv").read_bytes()
    back = pd.read_csv(tmp_path / "fast.csv")
    assert list(back.columns) == list(table.columns)
    np.testing.assert_allclose(back.to_numpy(), table.to_numpy(), rtol=5e-7)
