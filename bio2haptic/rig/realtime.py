"""Real-time scheduling for a thread that must keep a 1 kHz beat (the rig's loop, a stream)."""

from __future__ import annotations

import contextlib
import os


@contextlib.contextmanager
def real_time_priority():
    """SCHED_FIFO at a middle priority for the calling thread while the block runs, if the OS grants it.

    Yields whether it was granted. The loop sleeps most of each period, and Linux keeps 5 %
    of the CPU for other work whatever a real-time thread does, so this cannot lock the
    machine up. The thread's own scheduling comes back after the block: every thread and
    process it starts inherits the policy, and a process that streamed once from its main
    thread would hand SCHED_FIFO on to all it starts later (seen in the test suite: a browser
    whose threads spun at real-time priority, at a load of about 100).
    """
    try:
        previous = os.sched_getscheduler(0), os.sched_getparam(0)
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(50))
    except (AttributeError, OSError):  # not Linux, or not permitted
        yield False
        return
    try:
        yield True
    finally:
        os.sched_setscheduler(0, *previous)
