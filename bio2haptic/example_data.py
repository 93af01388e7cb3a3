"""Example recordings made by the models, so every command of the README runs as written.

Each file is a model's output with seeded sensor noise; two carry one mechanism that the
nominal model leaves out, so ``diagnose`` has something to find (README.txt in the folder
says which):

- ``sweep_0.1Hz.csv``, ``sweep_0.5Hz.csv``, ``sweep_1Hz.csv``: full-range sinusoidal duty
  sweeps of the knob model, the seed paper's identification procedure (for ``identify``);
- ``infusion_creep.csv``: the medium infusion case's pump program into white matter whose
  tissue creeps around the cavity (mechanism ``tissue_viscoelasticity`` with fraction 3 and
  retardation time 60 s, ``INFUSION_CREEP``), the pressure sensor's noise 10 Pa (for
  ``diagnose --case infusion_medium``);
- ``damper_runs/damper_0.5A.csv``, ``damper_1A.csv``: a linear MR damper stroked ±10 mm at
  1 Hz with pre-yield hysteresis (mechanism ``hysteresis``, Dahl, x_y = 0.5 mm), load-cell
  noise 5 N (for ``diagnose --kind damper`` and ``diagnose-batch``).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pandas as pd

from kernel.validation import ParameterError
from tissue_models.infusion import DEFAULT_MECHANISMS as INFUSION_NOMINAL
from tissue_models.infusion import InfusionModel, InfusionParameters
from tissue_models.parameter_sets import load_parameter_set
from tissue_models.schedules import FlowSchedule

from . import atomic, io
from .actuator import damper
from .actuator.plant import load_actuator_model
from .identify import PAPER_SWEEP_FREQUENCIES_HZ

INFUSION_NOISE_PA = 10.0  # a CED line's pressure transducer, about 0.1 % of a 10 kPa span (estimate)
DAMPER_NOISE_N = 5.0  # a 2 kN load cell at about 0.25 % of its range (estimate)
DAMPER_COMMANDS_A = (0.5, 1.0)
SEED = 2026
# The creep infusion_creep.csv carries. At the white-matter set's own fraction (1) the nominal model's
# refit absorbs it (stiffer tissue, a larger cavity) and diagnose names nothing; at 3 it names
# tissue_viscoelasticity, its estimates 1.7 and 0.9 standard errors from these values.
INFUSION_CREEP = {"viscoelastic_fraction": 3.0, "viscoelastic_time_s": 60.0}


def _sweeps() -> dict[str, pd.DataFrame]:
    """The knob model's sweeps at the paper's frequencies, three periods each, with its sensor noise."""
    model = load_actuator_model("mrf_knob")
    tables = {}
    for index, frequency in enumerate(PAPER_SWEEP_FREQUENCIES_HZ):
        t = np.arange(0.0, 3.0 / frequency, model.dt_s)
        alpha = 0.5 - 0.5 * np.cos(2.0 * np.pi * frequency * t)
        run = model.simulate(alpha, 1.0, seed=SEED + index)
        tables[f"sweep_{frequency:g}Hz.csv"] = pd.DataFrame({"t_s": t, "alpha": alpha, "T_Nmm": run.T_Nmm})
    return tables


def _infusion(rng) -> pd.DataFrame:
    tissue = dataclasses.replace(load_parameter_set("brain_white_matter", InfusionParameters).values, **INFUSION_CREEP)
    schedule = FlowSchedule.from_program([(600.0, 1e-10, 1e-10), (600.0, 0.0, 0.0)])  # cases/infusion_medium.toml
    t = np.arange(0.0, 1200.0 + 1e-9, 2.0)
    model = InfusionModel(tissue, mechanisms=INFUSION_NOMINAL | {"tissue_viscoelasticity"})
    pressure = model.solve(schedule, t).measured_pressure_Pa + rng.normal(0.0, INFUSION_NOISE_PA, t.size)
    return pd.DataFrame({"t_s": t, "Q_m3_s": schedule.flow_at(t), "p_Pa": pressure})


def _damper(rng, command_A: float) -> pd.DataFrame:
    p = damper.load_damper_parameters().values
    t = np.arange(0.0, 4.0, 1e-3)
    x = 0.01 * np.sin(2.0 * np.pi * t)
    v = 0.02 * np.pi * np.cos(2.0 * np.pi * t)
    force = damper.damper_force(p, {"hysteresis"}, t, np.full_like(t, command_A), x, v)
    return pd.DataFrame({"t_s": t, "i_A": command_A, "x_m": x, "F_N": force + rng.normal(0.0, DAMPER_NOISE_N, t.size)})


README = """Example recordings made by bio2haptic's models (bio2haptic example-data); units in the column names.

sweep_0.1Hz.csv, sweep_0.5Hz.csv, sweep_1Hz.csv
    Open-loop duty sweeps of the knob model (t_s, alpha, T_Nmm), the seed paper's identification:
    bio2haptic identify sweep_0.1Hz.csv sweep_0.5Hz.csv sweep_1Hz.csv
infusion_creep.csv
    The medium infusion case (Q = 1e-10 m^3/s for 10 min, then 10 min relaxation) into white matter that
    creeps around the cavity (a Kelvin-Voigt element, fraction 3, 60 s), which the case's model leaves out
    (t_s, Q_m3_s, p_Pa):
    bio2haptic diagnose infusion_creep.csv --case infusion_medium
damper_runs/damper_0.5A.csv, damper_runs/damper_1A.csv
    A linear MR damper stroked +-10 mm at 1 Hz with pre-yield (Dahl) hysteresis, which the Bingham model
    leaves out (t_s, i_A, x_m, F_N):
    bio2haptic diagnose damper_runs/damper_0.5A.csv --kind damper
    bio2haptic diagnose-batch damper_runs --kind damper
"""


def example_files() -> list[str]:
    """The files :func:`write_example_data` writes, relative to its folder."""
    return ["README.txt", *(f"sweep_{f:g}Hz.csv" for f in PAPER_SWEEP_FREQUENCIES_HZ), "infusion_creep.csv",
            *(f"damper_runs/damper_{command:g}A.csv" for command in DAMPER_COMMANDS_A)]


def write_example_data(folder: str | Path, *, force: bool = False) -> list[Path]:
    """Write the example recordings into ``folder``: all of them, or (on any failure) none."""
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise ParameterError(f"{folder} is a file; example-data writes a folder")
    files = [folder / name for name in example_files()]
    io.refuse_overwrite(files, force)
    rng = np.random.default_rng(SEED)
    tables = {**_sweeps(), "infusion_creep.csv": _infusion(rng)}
    for command in DAMPER_COMMANDS_A:
        tables[f"damper_runs/damper_{command:g}A.csv"] = _damper(rng, command)
    with atomic.outputs() as staging:
        (staging.file(folder / "README.txt")).write_text(README, encoding="utf-8")
        for name, table in tables.items():
            io.write_csv(staging.file(folder / name), table)
    return files
