"""All-or-nothing outputs (bio2haptic.atomic) and the interruption they honour (bio2haptic.interrupts)."""

import os
import signal

import pytest

from bio2haptic import atomic, interrupts
from kernel.validation import ParameterError


def leftovers(folder):
    return sorted(path.name for path in folder.rglob("*") if atomic.STAGING_SUFFIX in path.name)


def test_files_and_folders_appear_together(tmp_path):
    with atomic.outputs() as staging:
        table = staging.file(tmp_path / "deep" / "er" / "table.csv")
        folder = staging.folder(tmp_path / "render")
        table.write_text("a,b\n")
        (folder / "report.json").write_text("{}")
        (folder / "case").mkdir()
        (folder / "case" / "figure.png").write_bytes(b"png")
        assert not (tmp_path / "deep").exists() and not (tmp_path / "render").exists()  # nothing before the end
    assert (tmp_path / "deep" / "er" / "table.csv").read_text() == "a,b\n"
    assert (tmp_path / "render" / "case" / "figure.png").read_bytes() == b"png"
    umask = os.umask(0o022)
    os.umask(umask)
    assert (tmp_path / "render").stat().st_mode & 0o777 == 0o777 & ~umask  # an ordinary folder, not a 0700 temp
    assert leftovers(tmp_path) == []


def test_a_failing_writer_leaves_nothing(tmp_path):
    with pytest.raises(RuntimeError, match="figure failed"):
        with atomic.outputs() as staging:
            staging.file(tmp_path / "tables.toml").write_text("x = 1\n")
            folder = staging.folder(tmp_path / "out")
            (folder / "reference.csv").write_text("t_s\n0\n")
            raise RuntimeError("figure failed")
    assert sorted(os.listdir(tmp_path)) == []


def test_files_are_merged_into_an_existing_folder_and_others_kept(tmp_path):
    (tmp_path / "keep.txt").write_text("mine")
    (tmp_path / "report.json").write_text("old")
    with atomic.outputs() as staging:
        folder = staging.folder(tmp_path)
        (folder / "report.json").write_text("new")
    assert (tmp_path / "report.json").read_text() == "new"
    assert (tmp_path / "keep.txt").read_text() == "mine"
    assert leftovers(tmp_path) == []


def test_a_file_where_a_folder_must_go_is_refused_before_anything_moves(tmp_path):
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "case").write_text("a file")
    with pytest.raises(ParameterError, match="exists as a file"):
        with atomic.outputs() as staging:
            staging.file(tmp_path / "first.csv").write_text("1")
            folder = staging.folder(tmp_path / "out")
            (folder / "case").mkdir()
            (folder / "case" / "figure.png").write_bytes(b"png")
    assert not (tmp_path / "first.csv").exists()
    assert leftovers(tmp_path) == []


def test_an_unwritten_output_is_an_error_and_nothing_moves(tmp_path):
    with pytest.raises(RuntimeError, match="was not written"):
        with atomic.outputs() as staging:
            staging.file(tmp_path / "a.csv").write_text("1")
            staging.file(tmp_path / "b.csv")
    assert sorted(os.listdir(tmp_path)) == []


def test_a_swallowed_interrupt_still_stops_the_write(tmp_path):
    """A library that catches the KeyboardInterrupt cannot make the outputs appear."""
    with interrupts.handled():
        with pytest.raises(interrupts.Interrupted) as stopped:
            with atomic.outputs() as staging:
                staging.file(tmp_path / "a.csv").write_text("1")
                try:
                    os.kill(os.getpid(), signal.SIGINT)
                    for _ in range(1000):  # the handler runs between bytecodes
                        pass
                except KeyboardInterrupt:
                    pass  # swallowed
        assert stopped.value.exit_code == 130 and not stopped.value.outputs_written
    assert sorted(os.listdir(tmp_path)) == []


def test_a_signal_while_moving_takes_effect_after_the_last_move(tmp_path, monkeypatch):
    real_replace = os.replace
    calls = []

    def replace_and_signal(source, target):
        calls.append(target)
        if len(calls) == 1:
            os.kill(os.getpid(), signal.SIGTERM)
        real_replace(source, target)

    monkeypatch.setattr(atomic.os, "replace", replace_and_signal)
    with interrupts.handled():
        with pytest.raises(interrupts.Interrupted) as stopped:
            with atomic.outputs() as staging:
                for name in ("a.csv", "b.csv", "c.csv"):
                    staging.file(tmp_path / name).write_text(name)
    assert stopped.value.exit_code == 143 and stopped.value.outputs_written
    assert sorted(os.listdir(tmp_path)) == ["a.csv", "b.csv", "c.csv"]
    assert len(calls) == 3


def test_handlers_are_restored(tmp_path):
    before = signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)
    with interrupts.handled():
        assert signal.getsignal(signal.SIGTERM) is not before[0]
    assert (signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)) == before
    assert interrupts.received() is None
