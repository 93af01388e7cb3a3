"""Worker warm-up: every worker imports what a batch needs, and builds the knob a sweep uses, before it takes work.

A fresh worker process spends about 4 s importing the diagnosis (pandas, scipy.optimize,
scipy.stats, matplotlib) before its first 0.4 s damper recording, and a sweep's first point
on a worker builds the knob model and its HHC tables (about 3 s; measured on this project's
2-core machine, docs/batch.md). Paid inside the first item, that cost delays whichever
worker starts last and distorts the ETA; paid here, it is paid by all workers at once.

:class:`WarmUp` is a Dask worker plugin: the scheduler runs it on every worker it has and
on every worker that joins later (``dask worker`` processes on other hosts), and
``Client.register_plugin`` returns when the present workers have run it. A warm-up that
fails is silent: the items then fail with the same error, each in its own row.

Not warmed: the actuator diagnosis compiles its plant per recording period and mechanism
set (through the compile cache, :mod:`kernel.compile_cache`), which a warm-up cannot know.
"""

from __future__ import annotations

import importlib
import time

from distributed import WorkerPlugin

DIAGNOSIS_MODULES = ("bio2haptic.diagnose.report", "bio2haptic.tissue", "bio2haptic.provenance")
SWEEP_MODULES = ("bio2haptic.pipeline", "bio2haptic.perception", "bio2haptic.knob", "bio2haptic.tissue")


def warm(task: str, actuator: str | None = None, controller: str | None = None) -> float:
    """Import the modules of ``task`` (``diagnosis`` or ``sweep``) and build a sweep's knob; seconds it took.

    Parameters
    ----------
    task : str
        ``diagnosis`` or ``sweep``.
    actuator : str, optional
        A sweep's actuator parameter set: its knob is built (and kept by ``load_knob``).
    controller : str, optional
        A rendering sweep's controller: its closed loop on the knob is built and compiled.
    """
    started = time.perf_counter()
    for name in DIAGNOSIS_MODULES if task == "diagnosis" else SWEEP_MODULES:
        importlib.import_module(name)
    if task == "sweep" and actuator is not None:
        from bio2haptic.knob import load_knob

        knob = load_knob(actuator)
        if controller is not None:
            knob.closed_loop(controller)
    return time.perf_counter() - started


class WarmUp(WorkerPlugin):
    """Runs :func:`warm` once on each worker, as the plugin is registered or the worker joins."""

    def __init__(self, task: str, actuator: str | None = None, controller: str | None = None) -> None:
        self.name = f"bio2haptic-warm-up-{task}"  # a later batch's warm-up replaces this one
        self.task, self.actuator, self.controller = task, actuator, controller

    def setup(self, worker) -> None:
        try:
            warm(self.task, self.actuator, self.controller)
        except Exception:  # noqa: BLE001 - the items report it, one row each
            pass


def warm_up(client, task: str, *, actuator: str | None = None, controller: str | None = None) -> float:
    """Register :class:`WarmUp` on the client's cluster; seconds until its present workers were warm."""
    started = time.perf_counter()
    client.register_plugin(WarmUp(task, actuator, controller))
    return time.perf_counter() - started
