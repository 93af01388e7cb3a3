"""Progress: a bar with counts and an ETA on a terminal, nothing on a pipe or after --quiet."""

import fcntl
import io
import os
import pty
import struct
import subprocess
import sys
import termios
from pathlib import Path

import pytest

from bio2haptic import progress
from bio2haptic.cli import main
from bio2haptic.progress import Progress
from kernel.validation import ParameterError

WORKTREE = Path(__file__).resolve().parents[1]


class Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


@pytest.fixture(autouse=True)
def loud(monkeypatch):
    monkeypatch.delenv("BIO2HAPTIC_PROGRESS", raising=False)
    yield
    progress.set_quiet(False)


def test_the_mode_follows_the_terminal_the_environment_and_quiet(monkeypatch):
    assert progress.mode(io.StringIO()) == "off"
    assert progress.mode(Terminal()) == "bar"
    monkeypatch.setenv("BIO2HAPTIC_PROGRESS", "lines")
    assert progress.mode(io.StringIO()) == "lines"
    progress.set_quiet(True)
    assert progress.mode(Terminal()) == "off"
    monkeypatch.setenv("BIO2HAPTIC_PROGRESS", "loud")
    with pytest.raises(ParameterError, match="BIO2HAPTIC_PROGRESS must be one of auto, off, bar, lines, got 'loud'"):
        progress.mode(Terminal())


def test_lines_count_the_steps_and_outcomes_and_grow_a_low_estimate(monkeypatch):
    monkeypatch.setenv("BIO2HAPTIC_PROGRESS", "lines")
    stream = io.StringIO()
    with Progress(2, "diagnosis", stream) as shown:
        shown.say("3 recordings")
        shown.step("a.csv", "diagnosed")
        shown.step("b.csv", "failed")
        shown.step("c.csv", "diagnosed")  # one more than expected
    lines = stream.getvalue().splitlines()
    assert lines[0] == "3 recordings"
    assert lines[1].startswith("diagnosis 1/2 diagnosed: a.csv  (diagnosed 1; elapsed ")
    assert lines[2].startswith("diagnosis 2/2 failed: b.csv  (diagnosed 1, failed 1; elapsed ")
    assert lines[3].startswith("diagnosis 3/3 diagnosed: c.csv  (diagnosed 2, failed 1; elapsed ")
    assert all("ETA" in line for line in lines[1:]) and lines[3].endswith("ETA 0 s)")


def test_begun_steps_finish_at_the_next_and_an_estimate_too_high_ends_at_the_count(monkeypatch):
    monkeypatch.setenv("BIO2HAPTIC_PROGRESS", "lines")
    stream = io.StringIO()
    with Progress(None, "diagnosis", stream) as shown:
        shown.expect(5)
        shown.begin("refitting the nominal model")
        shown.begin("trying eddy")
    assert shown.bar.n == 2 and shown.bar.total == 2
    lines = stream.getvalue().splitlines()
    assert lines[0].startswith("diagnosis 0/5 refitting the nominal model")
    assert lines[1].startswith("diagnosis 1/5 trying eddy")


def test_a_terminal_gets_a_bar_and_a_pipe_nothing():
    terminal, pipe = Terminal(), io.StringIO()
    for stream in (terminal, pipe):
        with Progress(3, "sweep", stream) as shown:
            for frequency in (0.1, 0.5, 1.0):
                shown.step(f"{frequency:g} Hz")
    assert "sweep" in terminal.getvalue() and "\r" in terminal.getvalue()
    assert pipe.getvalue() == ""


def test_a_command_writes_no_progress_to_captured_output(tmp_path, capsys):
    assert main(["identify", "--model", "--out", str(tmp_path / "t.toml")]) == 0
    captured = capsys.readouterr()
    assert captured.err == ""
    assert "\r" not in captured.out and "ETA" not in captured.out and captured.out.startswith("sweeps ")


def _on_a_terminal(arguments, cwd) -> str:
    """stderr of a command run with a pseudo-terminal as its stderr (stdout to a pipe)."""
    leader, follower = pty.openpty()
    fcntl.ioctl(follower, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 100, 0, 0))  # 24 rows, 100 columns
    process = subprocess.Popen([sys.executable, "-m", "bio2haptic", *arguments], cwd=cwd, stdout=subprocess.PIPE,
                               stderr=follower, env={**os.environ, "PYTHONPATH": str(WORKTREE)})
    os.close(follower)
    seen = b""
    while True:
        try:
            chunk = os.read(leader, 4096)
        except OSError:  # the command closed the terminal
            break
        if not chunk:
            break
        seen += chunk
    process.communicate(timeout=120)
    os.close(leader)
    assert process.returncode == 0
    return seen.decode(errors="replace")


def test_on_a_terminal_a_bar_with_the_count_unless_quiet(tmp_path):
    shown = _on_a_terminal(["identify", "--model", "--out", "a.toml"], tmp_path)
    assert "sweep" in shown and "/3" in shown
    assert _on_a_terminal(["identify", "--model", "--out", "b.toml", "--quiet"], tmp_path) == ""


def test_a_stream_sets_its_count(monkeypatch):
    monkeypatch.setenv("BIO2HAPTIC_PROGRESS", "lines")
    stream = io.StringIO()
    with Progress(12601, "streaming", stream) as shown:
        shown.advance_to(500, "0.50 / 12.60 s")
        shown.advance_to(1010, "1.01 / 12.60 s")
    lines = stream.getvalue().splitlines()
    assert [line.split(" (")[0] for line in lines] == ["streaming 500/12601 0.50 / 12.60 s ",
                                                       "streaming 1010/12601 1.01 / 12.60 s "]
    assert shown.bar.n == 1010
