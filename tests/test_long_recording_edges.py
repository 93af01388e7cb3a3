"""Odd windows, blocks and files given to a long recording's read: one clear line each."""

import warnings

import numpy as np
import pandas as pd
import pytest

from bio2haptic.cli import main
from bio2haptic.diagnose import recording as recording_module
from bio2haptic.diagnose.recording import read_recording
from kernel.validation import ParameterError


def write_actuator(path, n: int = 2000) -> pd.DataFrame:
    t = np.arange(n) * 1e-3
    alpha = 0.5 + 0.4 * np.sin(2 * np.pi * 0.5 * t)
    table = pd.DataFrame({"t_s": t, "alpha": alpha, "T_Nmm": 8.25 + 290.0 * alpha})
    table.to_csv(path, index=False)
    return table


@pytest.fixture
def small_pieces(monkeypatch):
    monkeypatch.setattr(recording_module, "CHUNK_ROWS", 333)


def test_a_header_only_file_says_it_has_no_rows_without_numpy_warnings(tmp_path, capsys):
    path = tmp_path / "empty.csv"
    path.write_text("t_s,alpha,T_Nmm\n")
    for options in ({}, {"decimate": 2}, {"window_s": (0.0, 1.0)}):
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # numpy's "Mean of empty slice" went to stderr
            with pytest.raises(ParameterError, match="no data rows"):
                read_recording(path, **options)
    assert main(["diagnose", str(path), "--kind", "actuator"]) == 2
    assert capsys.readouterr().err.strip().count("\n") == 0


def test_too_few_rows_or_blocks_in_a_window_say_how_many(tmp_path, small_pieces):
    path = tmp_path / "r.csv"
    write_actuator(path)
    with pytest.raises(ParameterError, match=r"1 row\(s\) with 1 <= t_s <= 1.0005 s; at least 10 needed"):
        read_recording(path, window_s=(1.0, 1.0005))
    # a block longer than the window: rows are there, the blocks are too few (it said "no row has")
    with pytest.raises(ParameterError, match=r"1001 row\(s\) with 0 <= t_s <= 1 s give 0 block\(s\) of "
                                             r"--decimate 5000; at least 10 needed \(--decimate N <= 100\)"):
        read_recording(path, window_s=(0.0, 1.0), decimate=5000)
    with pytest.raises(ParameterError, match=r"2000 row\(s\) give 2 block\(s\) of --decimate 1000"):
        read_recording(path, decimate=1000)
    assert len(read_recording(path, window_s=(0.0, 1.0), decimate=100).table) == 10


def test_tdms_channels_of_different_lengths_are_named_with_their_lengths(tmp_path, capsys):
    from nptdms import ChannelObject, TdmsWriter

    t = np.arange(500) * 1e-3
    path = tmp_path / "uneven.tdms"
    with TdmsWriter(path) as writer:
        writer.write_segment([ChannelObject("rec", "t_s", t), ChannelObject("rec", "alpha", 0.5 + 0 * t[:-7]),
                              ChannelObject("rec", "T_Nmm", 150 + 0 * t)])
    for options in ([], ["--decimate", "2"], ["--window", "0:0.3"]):
        assert main(["diagnose", str(path), "--kind", "actuator", *options]) == 2
        error = capsys.readouterr().err.strip()
        assert error.count("\n") == 0
        assert "different lengths (t_s 500, alpha 493, T_Nmm 500 samples)" in error  # was pandas' length message


def test_a_tdms_file_cut_short_is_one_line_without_the_readers_log(tmp_path, capfd):
    from nptdms import ChannelObject, TdmsWriter

    t = np.arange(3000) * 1e-3
    path = tmp_path / "cut.tdms"
    with TdmsWriter(path) as writer:
        writer.write_segment([ChannelObject("rec", name, t + 1) for name in ("t_s", "alpha", "T_Nmm")])
    path.write_bytes(path.read_bytes()[:-20000])
    for options in ([], ["--decimate", "2"]):
        assert main(["diagnose", str(path), "--kind", "actuator", *options]) == 2
        error = capfd.readouterr().err.strip()
        assert error.count("\n") == 0 and "a file cut short" in error, error  # npTDMS logged two warnings


def test_messages_name_the_files_rows_inside_a_window_or_a_block_average(tmp_path, small_pieces):
    t = 1000.0 + np.arange(2000) * 1e-3
    table = pd.DataFrame({"t_s": t, "alpha": 0.5, "T_Nmm": 150.0 + 50.0 * np.sin(t)})
    table.loc[1500:1503, "T_Nmm"] = np.nan
    path = tmp_path / "r.csv"
    table.to_csv(path, index=False)
    assert "lines 1502-1505 have missing or infinite values: dropped" in read_recording(path, window_s=(1001.2, 1002)).warnings
    assert "lines 1502-1507 have missing or infinite values: dropped" in read_recording(path, decimate=3).warnings  # its blocks
    assert "lines 1502-1505 have missing or infinite values: dropped" in read_recording(path).warnings
    table.loc[1700, "t_s"] = table.loc[1698, "t_s"]  # in a later piece; was "row 500 has 1001.7 after 1001.7"
    table.to_csv(path, index=False)
    for options in ({}, {"window_s": (1001.2, 1002.0)}, {"decimate": 4}):
        with pytest.raises(ParameterError, match=r"strictly increasing; line 1702 has 1001.698 after 1001.699$"):
            read_recording(path, **options)
    table.loc[1700, "t_s"], table.loc[1701, "t_s"] = 1001.7, 1001.6995  # inside one block: its mean increases
    table.to_csv(path, index=False)
    with pytest.raises(ParameterError, match="line 1703 has 1001.6995 after 1001.7$"):
        read_recording(path, decimate=4)


def test_a_batch_refuses_a_too_long_recording_before_sending_it_and_says_how_to_diagnose_it(tmp_path, monkeypatch):
    from bio2haptic.batch.diagnose import _too_long
    from bio2haptic.batch.inputs import Job

    monkeypatch.setattr(recording_module, "MAX_ROWS", 1000)
    long, short = tmp_path / "long.csv", tmp_path / "short.csv"
    write_actuator(long, 2500)
    write_actuator(short, 500)
    subject = {"kind": "actuator", "case": None}
    refusal = _too_long(Job(long, None, subject, None))
    assert refusal == (f"{long}: 2500 rows are more than a diagnosis reads (at most 1000); diagnose it alone with "
                       f"bio2haptic diagnose {long} --window START:END [s] or --decimate N (N >= 3)")
    assert _too_long(Job(short, long, subject, None)).startswith(f"{long}: 2500 rows")  # a long held-out one
    assert _too_long(Job(short, None, subject, None)) is None


def test_a_window_may_start_before_zero(tmp_path, capsys):
    from bio2haptic.cli import _build_parser
    from bio2haptic.cli_common import joined_negative_windows

    argv = ["diagnose", "r.csv", "--kind", "actuator", "--window", "-5:10", "--decimate", "2"]
    assert _build_parser().parse_args(joined_negative_windows(argv)).window == (-5.0, 10.0)  # was "expected one argument"
    assert joined_negative_windows(["--window", "--force"]) == ["--window", "--force"]  # an option stays one
    path = tmp_path / "r.csv"
    write_actuator(path, 50)
    assert main(["diagnose", str(path), "--kind", "actuator", "--window", "-5:-1"]) == 2
    assert capsys.readouterr().err.strip() == f"bio2haptic diagnose: error: {path}: no row has -5 <= t_s <= -1 s"


def test_lines_ended_by_cr_alone_are_counted_so_a_long_old_mac_file_is_refused(tmp_path, monkeypatch):
    from kernel import validation

    monkeypatch.setattr(validation, "TEXT_CHUNK_BYTES", 3)  # CRLFs split across chunks too
    for ending in ("\n", "\r\n", "\r"):
        path = tmp_path / "lines.csv"
        path.write_bytes(ending.join(["t_s,x", "1,2", "3,4", "5,6"]).encode())
        assert validation.scan_text(path, "a table") == 4
        path.write_bytes((ending.join(["t_s,x", "1,2", "3,4", "5,6"]) + ending).encode())
        assert validation.scan_text(path, "a table") == 4
    monkeypatch.setattr(recording_module, "MAX_ROWS", 1000)
    path = tmp_path / "mac.csv"
    path.write_bytes(open_text(write_actuator(tmp_path / "r.csv", 2500)).replace("\n", "\r").encode())
    with pytest.raises(ParameterError, match="2500 rows are more than a diagnosis reads"):  # was read whole
        read_recording(path)


def open_text(table: pd.DataFrame) -> str:
    return table.to_csv(index=False, lineterminator="\n")


def test_a_too_long_held_out_recording_is_not_told_to_use_window(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(recording_module, "MAX_ROWS", 1000)
    write_actuator(tmp_path / "r.csv", 500)
    write_actuator(tmp_path / "held.csv", 2500)
    assert main(["diagnose", str(tmp_path / "r.csv"), "--kind", "actuator", "--holdout", str(tmp_path / "held.csv"),
                 "--window", "0:0.4"]) == 2
    error = capsys.readouterr().err.strip()
    assert "held-out recording's 2500 rows" in error and "apply to RECORDING only" in error  # it said "use --window"


def test_timestamps_in_t_s_are_refused_not_read_as_nanoseconds_of_seconds(tmp_path, capsys):
    from nptdms import ChannelObject, TdmsWriter

    t = np.arange(300) * 1e-3
    stamps = np.datetime64("2026-01-01T00:00:00") + (t * 1e6).astype("timedelta64[us]")
    pd.DataFrame({"t_s": stamps, "alpha": 0.5 + 0.4 * np.sin(t), "T_Nmm": 100 + 50 * np.sin(t)}).to_parquet(
        tmp_path / "r.parquet")
    with TdmsWriter(tmp_path / "r.tdms") as writer:  # LabVIEW writes its time channel as timestamps
        writer.write_segment([ChannelObject("rec", "t_s", stamps), ChannelObject("rec", "alpha", 0.5 + 0 * t),
                              ChannelObject("rec", "T_Nmm", 100 + 50 * np.sin(t))])
    for name in ("r.parquet", "r.tdms"):
        for options in ({}, {"window_s": (0.0, 0.2)}):  # read as the stamps' integer us or ns, in "s"
            with pytest.raises(ParameterError, match=r"column t_s holds timestamps \(datetime64\[.s\]\)"):
                read_recording(tmp_path / name, **options)


def test_a_row_without_its_time_inside_a_window_is_reported_not_dropped_unsaid(tmp_path, small_pieces):
    table = write_actuator(tmp_path / "r.csv")
    table.loc[1500, "t_s"] = np.nan
    table.loc[:332, "t_s"] = np.nan  # a whole piece without times: no numpy warning either
    table.to_csv(tmp_path / "r.csv", index=False)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        read = read_recording(tmp_path / "r.csv", window_s=(1.2, 1.8))
    assert "line 1502 has missing or infinite values: dropped" in read.warnings  # it was left out without a word
    assert len(read.table) == 600


def test_a_mismatch_window_late_in_a_long_recording_keeps_its_length_in_print():
    from bio2haptic.diagnose.results import Window

    assert Window(2195.24, 2195.82, None, 0.5).span_text() == "2195.2-2195.8 s"  # was 2195-2195 s
    assert Window(17.071, 19.024, None, 0.5).span_text() == "17.07-19.02 s"  # shorter times: 4 digits as before
