"""Ctrl-C and SIGTERM stop a command with one line, exit 130 / 143, no traceback and no output."""

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from bio2haptic import atomic
from bio2haptic.cli import main

WORKTREE = Path(__file__).resolve().parents[1]
# A render whose closed loop runs 1.2 million samples: busy for a long while once it has started.
LONG_RENDER = ["render", "--Q", "1e-10", "--kappa", "1e-17", "--playback-s", "1200"]


def start(arguments, tmp_path):
    return subprocess.Popen([sys.executable, "-m", "bio2haptic", *arguments], cwd=tmp_path, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True,
                            env={**os.environ, "PYTHONPATH": str(WORKTREE), "BIO2HAPTIC_PROGRESS": "lines"})


def wait_for_progress(process) -> list[str]:
    """Read stderr until the render reports its reference: from then on the closed loop runs."""
    lines = []
    for line in process.stderr:
        lines.append(line)
        if "tissue model, reference and checks" in line:
            return lines
    raise AssertionError(f"the render ended before its closed loop (exit {process.wait()}): {''.join(lines)}")


def wait_until_loading(process) -> None:
    """Poll until the interpreter has loaded CasADi: the command line has started, its handlers are in."""
    maps = Path(f"/proc/{process.pid}/maps")
    while process.poll() is None:
        try:
            if "casadi" in maps.read_text():
                return
        except OSError:
            pass
        try:
            process.wait(timeout=0.05)
        except subprocess.TimeoutExpired:
            pass
    raise AssertionError(f"the command ended before it was busy (exit {process.returncode})")


def nothing_written(folder: Path) -> list[str]:
    return sorted(path.name for path in folder.iterdir())


def finish(process) -> tuple[int, list[str]]:
    _, rest = process.communicate(timeout=600)
    return process.returncode, rest.splitlines()


def test_ctrl_c_during_the_closed_loop(tmp_path):
    process = start([*LONG_RENDER, "--out", "rendered"], tmp_path)
    wait_for_progress(process)
    os.killpg(process.pid, signal.SIGINT)  # as a terminal's Ctrl-C: the whole process group
    code, rest = finish(process)
    assert code == 130
    assert rest == ["bio2haptic render: interrupted by SIGINT before writing any output"]
    assert nothing_written(tmp_path) == []


def test_sigterm_during_the_closed_loop(tmp_path):
    process = start([*LONG_RENDER, "--out", "rendered"], tmp_path)
    wait_for_progress(process)
    process.terminate()
    code, rest = finish(process)
    assert code == 143
    assert rest == ["bio2haptic render: interrupted by SIGTERM before writing any output"]
    assert nothing_written(tmp_path) == []


@pytest.mark.parametrize("signal_number, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_signal_while_starting_or_identifying_the_knob(tmp_path, signal_number, code):
    """Wherever the signal lands (libraries loading, the knob's sweeps, the tissue model): one line."""
    process = start([*LONG_RENDER, "--out", "rendered"], tmp_path)
    wait_until_loading(process)
    os.killpg(process.pid, signal_number)
    returned, lines = finish(process)
    assert returned == code
    assert not any("Traceback" in line for line in lines)
    stops = [line for line in lines if not line.startswith("render ")]  # progress lines begin with the work
    assert len(stops) == 1 and f"interrupted by {signal.Signals(signal_number).name}" in stops[0]
    assert nothing_written(tmp_path) == []


def test_sigterm_while_writing_export_c_leaves_nothing(tmp_path, monkeypatch, capsys):
    """The same path for every command: a signal in the middle of the writes, in-process."""
    real_write_text = Path.write_text
    written = []

    def write_then_signal(self, text, *args, **kwargs):
        written.append(self.name)
        result = real_write_text(self, text, *args, **kwargs)
        if len(written) == 2:
            os.kill(os.getpid(), signal.SIGTERM)
        return result

    monkeypatch.setattr(Path, "write_text", write_then_signal)
    assert main(["export-c", "--out", str(tmp_path / "c")]) == 143
    assert len(written) == 2
    assert capsys.readouterr().err == "bio2haptic export-c: interrupted by SIGTERM before writing any output\n"
    assert nothing_written(tmp_path) == []
    assert not any(atomic.STAGING_SUFFIX in path.name for path in tmp_path.rglob("*"))


def test_a_signal_inside_a_finaliser_prints_no_traceback_and_stops_at_the_next_step(capsys):
    """Python runs handlers inside ``__del__`` too, where the exception cannot propagate."""
    from bio2haptic import interrupts
    from bio2haptic.progress import Progress

    class SignalledWhileCollected:
        def __del__(self):
            os.kill(os.getpid(), signal.SIGTERM)

    with interrupts.handled():
        with pytest.raises(interrupts.Interrupted) as stopped:
            with Progress(3, "work") as progress:
                item = SignalledWhileCollected()
                del item  # the handler raises inside __del__: swallowed, but recorded
                assert interrupts.received() is not None
                progress.step("first")
    assert stopped.value.exit_code == 143
    assert "Traceback" not in capsys.readouterr().err
