"""The knob as one object: its actuator model, the controllers' parameters, the HHC tables and controllers.

A :class:`Knob` is built from an actuator parameter set (a built-in name such as
``mrf_knob`` or ``mrf_knob_calibrated``, or a lab's own TOML file) and passed to whatever
renders, streams or plays on it. :func:`load_knob` caches one per parameter set, keyed by the
file's content, so an edited file is never served from the cache.
"""

from __future__ import annotations

import functools
import hashlib
import math
from pathlib import Path

import numpy as np

from kernel.validation import ParameterError

from . import metrics
from .actuator import parameters as actuator_parameters
from .actuator.plant import ActuatorModel, load_actuator_model
from .control import hhc
from .control.hhc import HHCParameters, load_hhc_parameters
from .control.tables import HHCTables
from .identify import identify_tables, model_sweeps
from .loop import CONTROLLERS, ClosedLoop, Controller, make_controller
from .tuning import tune

KNOB_ACTUATOR = "mrf_knob"  # the knob's built-in actuator parameter set
KNOB_CONTROLLER = "hhc_table2"  # the controllers' parameters (seed paper, Table II)


class Knob:
    """The actuator model, Table II and the HHC tables identified from the model's own sweeps.

    Unpacks as ``plant, parameters, tables``. Controllers and closed loops are built on first
    use and kept (the baselines' gains are tuned once per knob).
    """

    def __init__(self, actuator: str | Path, plant: ActuatorModel, parameters: HHCParameters, tables: HHCTables):
        self.actuator, self.plant, self.parameters, self.tables = actuator, plant, parameters, tables
        self._controllers: dict[str, Controller] = {}
        self._loops: dict[str, tuple[ClosedLoop, float]] = {}

    def __iter__(self):
        return iter((self.plant, self.parameters, self.tables))

    @property
    def actuator_file(self) -> Path:
        return actuator_file(self.actuator)

    def controller(self, name: str) -> Controller:
        """``hhc``, ``ffpi`` or ``pid`` on this knob."""
        check_controller(name)
        if name not in self._controllers:
            gains = None if name == "hhc" else tune(name, self.plant, self.parameters, self.tables).gains
            self._controllers[name] = make_controller(name, self.parameters, self.tables, gains)
        return self._controllers[name]

    def closed_loop(self, name: str) -> tuple[ClosedLoop, float]:
        """The controller on the knob model, and the loop's bandwidth [Hz] from a 60→240 N·mm step."""
        if name not in self._loops:
            loop = ClosedLoop(self.controller(name), self.plant)
            step = np.concatenate([np.full(500, 60.0), np.full(1000, 240.0)])
            run = loop.simulate(step, seed=None, engine="compiled")
            t90 = metrics.step_metrics(run.t_s, run.T_ref_Nmm, run.T_Nmm).response_time_s
            self._loops[name] = (loop, math.log(10.0) / (2.0 * math.pi * t90))
        return self._loops[name]


def actuator_file(actuator: str | Path) -> Path:
    """The file of an actuator parameter set (built-in name or path)."""
    return actuator_parameters.resolve(actuator)


def controller_file() -> Path:
    """The controllers' parameter file (Table II)."""
    return hhc.CONTROLLER_SETS.resolve(KNOB_CONTROLLER)


def knob_files(actuator: str | Path = KNOB_ACTUATOR) -> dict[str, Path]:
    """The files a knob is built from: its actuator parameter set and the controllers' parameters."""
    return {"actuator_parameters": actuator_file(actuator), "controller_parameters": controller_file()}


def check_controller(name) -> str:
    """``name`` if it is one of the knob's controllers (``hhc``, ``ffpi``, ``pid``), else a ParameterError."""
    if name not in CONTROLLERS:
        raise ParameterError(f"controller must be one of {', '.join(CONTROLLERS)}, got {name!r}")
    return name


def load_knob(actuator: str | Path = KNOB_ACTUATOR) -> Knob:
    """The knob of an actuator parameter set (built-in name or TOML file), built once per file content.

    The mechanisms the file's ``[mechanisms]`` table names are switched on.
    """
    path = actuator_file(actuator)
    try:
        digest = hashlib.sha256(path.read_bytes()).hexdigest()
    except OSError as error:
        raise ParameterError(f"actuator parameter file {path}: {error.strerror or error}") from None
    return _knob(str(actuator), digest)


@functools.lru_cache(maxsize=4)
def _knob(actuator: str, digest: str) -> Knob:
    plant = load_actuator_model(actuator)
    parameters = load_hhc_parameters(KNOB_CONTROLLER).values
    tables = identify_tables(model_sweeps(plant), torque_min_Nmm=parameters.torque_min_Nmm, source="model sweeps")
    return Knob(actuator, plant, parameters, tables)
