"""Progress of long work (counts, elapsed time, ETA) drawn by tqdm on stderr.

Shown only where someone watches: when the stream is a terminal and the command was not
given ``--quiet``, so a pipe, a log file or a captured test output gets none. The
environment variable ``BIO2HAPTIC_PROGRESS`` chooses otherwise: ``auto`` (the default),
``off``, ``bar`` (tqdm's bar even on a pipe) or ``lines`` (one plain line per step with
the counts and the ETA, for logs and for following a running command line by line).
``--quiet`` wins over all of them.
"""

from __future__ import annotations

import os
import sys

from bio2haptic import interrupts
from kernel.validation import ParameterError

MODES = ("auto", "off", "bar", "lines")
_quiet = False


def set_quiet(quiet: bool) -> None:
    """Silence every progress display of this process (the command line's ``--quiet``)."""
    global _quiet
    _quiet = bool(quiet)


def mode(stream=None) -> str:
    """``off``, ``bar`` or ``lines`` for progress written to ``stream`` (default stderr)."""
    chosen = os.environ.get("BIO2HAPTIC_PROGRESS", "auto").strip().lower() or "auto"
    if chosen not in MODES:
        raise ParameterError(f"BIO2HAPTIC_PROGRESS must be one of {', '.join(MODES)}, got {chosen!r}")
    if _quiet or chosen == "off":
        return "off"
    if chosen == "auto":
        stream = sys.stderr if stream is None else stream
        return "bar" if getattr(stream, "isatty", lambda: False)() else "off"
    return chosen


class _Sink:
    """Where tqdm draws in ``lines`` mode: nowhere (the lines are written by :class:`Progress`)."""

    def write(self, text: str) -> None:
        pass

    def flush(self) -> None:
        pass


class Progress:
    """Counts and an ETA over ``total`` steps (``None`` while unknown), as a context manager.

    Parameters
    ----------
    total : int or None
        Steps expected; :meth:`expect` may set or change it later.
    what : str
        What a step is, shown before the counts (e.g. ``"diagnosis"``, ``"render"``).
    stream : file, optional
        Where the progress goes (default stderr); it decides ``auto`` by being a terminal.
    """

    def __init__(self, total: int | None, what: str, stream=None) -> None:
        from tqdm import tqdm  # only when progress is made: the command line starts without it

        self.what = what
        self.stream = sys.stderr if stream is None else stream
        self.mode = mode(self.stream)
        self.counts: dict[str, int] = {}
        self._begun = False
        self.bar = tqdm(total=total, desc=what, file=self.stream if self.mode == "bar" else _Sink(),
                        disable=self.mode == "off", mininterval=0.5, dynamic_ncols=True, leave=False,
                        unit="step")

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, *exc_info) -> None:
        self.close(finished=exc_info[0] is None)

    def expect(self, total: int) -> None:
        """Set the number of steps once it is known (it grows by itself if more come)."""
        self.bar.total = total
        self.bar.refresh()

    def step(self, message: str = "", outcome: str | None = None) -> None:
        """One step finished (``outcome``, e.g. ``"failed"``, is counted beside the total)."""
        interrupts.raise_if_received()  # a signal a library swallowed stops the work here
        if outcome is not None:
            self.counts[outcome] = self.counts.get(outcome, 0) + 1
        if self.bar.total is not None and self.bar.n + 1 > self.bar.total:
            self.bar.total = self.bar.n + 1
        counts = ", ".join(f"{key} {value}" for key, value in sorted(self.counts.items()))
        self.bar.set_postfix_str("; ".join(part for part in (counts, message) if part), refresh=False)
        self.bar.update(1)
        if self.mode == "lines":
            self._line(f"{outcome}: {message}" if outcome else message, counts)

    def advance_to(self, done: int, message: str = "") -> None:
        """Set the count of finished steps (samples of a stream, say) and what is going on."""
        self.bar.set_postfix_str(message, refresh=False)
        self.bar.update(done - self.bar.n)
        if self.mode == "lines":
            self._line(message, "")

    def begin(self, message: str) -> None:
        """A step starts (``message`` says which): the one before it is finished."""
        if self._begun:
            self.step(message)
        else:
            self.bar.set_postfix_str(message)
            if self.mode == "lines":
                self._line(message, "")
        self._begun = True

    def say(self, message: str) -> None:
        """A line of information that stays (above the bar on a terminal); nothing when progress is off."""
        if self.mode == "bar":
            self.bar.write(message, file=self.stream)
        elif self.mode == "lines":
            print(message, file=self.stream, flush=True)

    def close(self, *, finished: bool = True) -> None:
        """End the display; a finished run's last begun step counts as done."""
        if finished and self._begun:
            self.bar.update(1)
            self.bar.total = self.bar.n  # an estimate that was too high ends at 100 %
        self.bar.close()

    def _line(self, message: str, counts: str) -> None:
        data = self.bar.format_dict
        done, total, elapsed = data["n"], data["total"], data["elapsed"]
        rate = done / elapsed if done and elapsed > 0 else None
        if total is None:
            eta = "?"
        elif done >= total:
            eta = "0 s"
        else:
            eta = f"{(total - done) / rate:.0f} s" if rate else "?"
        shown = f"{done}/{total}" if total is not None else f"{done}"
        parts = "; ".join(part for part in (counts, f"elapsed {elapsed:.0f} s, ETA {eta}") if part)
        print(f"{self.what} {shown} {message}  ({parts})", file=self.stream, flush=True)
