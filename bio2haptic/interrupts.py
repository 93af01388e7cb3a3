"""Ctrl-C (SIGINT) and SIGTERM as one exception, so a command stops cleanly wherever it is.

While :func:`handled` is active both signals raise :class:`Interrupted` in the main thread,
and the signal is remembered: a library that swallows the exception (some C extensions
turn it into a failed call) cannot make the command carry on and write its outputs, because
:mod:`bio2haptic.atomic` asks :func:`received` before it moves anything into place. Moving
outputs into place is a short critical section (:func:`deferred`) in which a signal is held
back until the section ends, so files are never left half-moved.

Exit codes follow the shell's convention, 128 + signal number: 130 for SIGINT, 143 for SIGTERM.
"""

from __future__ import annotations

import signal
import sys
from contextlib import contextmanager

_NAMES = {signal.SIGINT: "SIGINT", signal.SIGTERM: "SIGTERM"}
_received: list[int] = []  # signals received while handled() was active
_deferring = [0]  # depth of deferred() sections
_held: list[int] = []  # signals that arrived during a deferred() section


class Interrupted(KeyboardInterrupt):
    """A command was stopped by SIGINT or SIGTERM.

    A subclass of ``KeyboardInterrupt``, so code that cleans up on Ctrl-C (``subprocess.run``
    killing its child, ``finally`` blocks) does the same for SIGTERM.

    Parameters
    ----------
    signal_number : int
        The signal that stopped the command.
    """

    def __init__(self, signal_number: int):
        super().__init__(_NAMES.get(signal_number, f"signal {signal_number}"))
        self.signal_number = signal_number
        self.outputs_written = False  # set when the signal arrived while outputs were moved into place

    @property
    def name(self) -> str:
        """``"SIGINT"`` or ``"SIGTERM"``."""
        return _NAMES.get(self.signal_number, f"signal {self.signal_number}")

    @property
    def exit_code(self) -> int:
        """128 + the signal number: 130 for SIGINT, 143 for SIGTERM."""
        return 128 + self.signal_number


def _handler(signal_number: int, frame) -> None:
    _received.append(signal_number)
    if _deferring[0]:
        _held.append(signal_number)
        return
    raise Interrupted(signal_number)


@contextmanager
def handled():
    """Install the SIGINT and SIGTERM handlers for the duration of a command, then restore the old ones.

    Only the main thread can install signal handlers; elsewhere this does nothing.
    """
    try:
        previous = {number: signal.signal(number, _handler) for number in _NAMES}
    except ValueError:  # not the main thread
        yield
        return
    previous_hook = sys.unraisablehook
    sys.unraisablehook = _quiet_about_interruptions(previous_hook)
    _received.clear()
    _held.clear()
    try:
        yield
    finally:
        for number, handler in previous.items():
            signal.signal(number, handler)
        sys.unraisablehook = previous_hook
        _received.clear()
        _held.clear()


def _quiet_about_interruptions(previous_hook):
    """An unraisable hook that keeps a signal raised inside a finaliser from printing a traceback.

    Python runs signal handlers between any two bytecodes, also inside ``__del__`` methods
    and weakref callbacks, where an exception cannot propagate and is printed as "Exception
    ignored in ...". The signal is already recorded; :func:`raise_if_received` at the next
    progress step or before any output is written stops the command.
    """
    def hook(unraisable):
        if unraisable.exc_type is not None and issubclass(unraisable.exc_type, Interrupted):
            return
        previous_hook(unraisable)
    return hook


def received() -> Interrupted | None:
    """The interruption received since :func:`handled` began (the first one), or None."""
    return Interrupted(_received[0]) if _received else None


def raise_if_received() -> None:
    """Raise :class:`Interrupted` if a signal arrived, even one whose exception was swallowed."""
    interruption = received()
    if interruption is not None:
        raise interruption


@contextmanager
def deferred():
    """A critical section: a signal arriving inside is raised only when the section ends."""
    _deferring[0] += 1
    try:
        yield
    finally:
        _deferring[0] -= 1
    if not _deferring[0] and _held:
        number = _held[0]
        _held.clear()
        raise Interrupted(number)
