"""Real-time scheduling for a thread that must keep a 1 kHz beat (the rig's loop, a stream)."""

from __future__ import annotations

import os


def real_time_priority() -> bool:
    """SCHED_FIFO at a middle priority for the calling thread, if the OS grants it.

    The loop sleeps most of each period, and Linux keeps 5 % of the CPU for other work
    whatever a real-time thread does, so this cannot lock the machine up.
    """
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(50))
    except (AttributeError, OSError):  # not Linux, or not permitted
        return False
    return True
