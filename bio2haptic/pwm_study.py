"""The PWM-frequency study of the seed paper's Fig. 4(a): loops and their metrics vs carrier.

Each carrier gets a 1 Hz full-range sinusoidal duty sweep on the actuator model. From the
last cycle of the sensor signal:

- **branch gap**: max over duty of |T_falling(α) − T_rising(α)|, each branch taken as
  recorded (raw samples, linear in α between them), as a loop plot shows it;
- **loop area**: |∮ T dα| of the raw last cycle [N·mm];
- **binned gap**: the same gap on branch means per 5 % duty bin (ripple partly averaged out).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from . import atomic, io, plots
from .actuator.plant import ActuatorModel
from .identify import branches
from .progress import Progress

PAPER_CARRIERS_HZ = (16.0, 100.0, 1_000.0, 10_000.0, 20_000.0)


@dataclass(frozen=True, eq=False)
class Loop:
    """The last cycle of a duty sweep at one PWM carrier, and its hysteresis metrics.

    Attributes
    ----------
    pwm_frequency_Hz : float
    alpha, torque_Nmm : numpy.ndarray
        Duty [-] and torque [N mm] over the last cycle.
    branch_gap_Nmm : float
        Largest gap between the rising and falling branches [N mm].
    area_Nmm : float
        The loop's area in the duty-torque plane [N mm].
    binned_gap_Nmm : float
        The same gap from the binned branch means used by ``identify`` [N mm].
    """

    pwm_frequency_Hz: float
    alpha: np.ndarray  # last cycle
    torque_Nmm: np.ndarray
    branch_gap_Nmm: float
    area_Nmm: float
    binned_gap_Nmm: float


def loop_metrics(alpha: np.ndarray, torque: np.ndarray) -> tuple[float, float]:
    """Raw branch gap and loop area of one cycle that starts at its minimum duty."""
    rising = np.gradient(alpha) > 0
    grid = np.linspace(0.05, 0.95, 91)

    def branch(mask):
        order = np.argsort(alpha[mask])
        return np.interp(grid, alpha[mask][order], torque[mask][order])

    gap = float(np.max(np.abs(branch(~rising) - branch(rising))))
    area = float(abs(np.sum(0.5 * (torque[1:] + torque[:-1]) * np.diff(alpha))))
    return gap, area


def pwm_study(model: ActuatorModel, carriers_Hz=PAPER_CARRIERS_HZ, *, frequency_Hz: float = 1.0,
              cycles: int = 3, seed: int = 0) -> list[Loop]:
    """The seed paper's PWM-frequency study (Fig. 4(a)) on the actuator model.

    Parameters
    ----------
    model : ActuatorModel
        Its parameters and mechanisms; the carrier is replaced by each of ``carriers_Hz``.
    carriers_Hz : iterable of float
        PWM carriers [Hz] (default the paper's, 16 Hz to 20 kHz).
    frequency_Hz : float
        The duty sweep's frequency [Hz].
    cycles : int
        Sweep cycles; the last one is measured.
    seed : int
        Seed of the sensor noise.

    Returns
    -------
    list of Loop
    """
    loops, carriers_Hz = [], tuple(carriers_Hz)
    with Progress(len(carriers_Hz), "carrier") as progress:
        for carrier in carriers_Hz:
            plant = ActuatorModel(model.parameters, pwm_frequency_Hz=carrier, dt_s=model.dt_s,
                                  mechanisms=model.mechanisms)
            t = np.arange(0.0, cycles / frequency_Hz, plant.dt_s)
            alpha = 0.5 - 0.5 * np.cos(2 * np.pi * frequency_Hz * t)
            torque = plant.simulate(alpha, seed=seed).T_Nmm
            last = t >= (cycles - 1) / frequency_Hz
            gap, area = loop_metrics(alpha[last], torque[last])
            binned = branches(t, alpha, torque)
            binned_gap = float(np.nanmax(np.abs(binned.falling_Nmm - binned.rising_Nmm)))
            loops.append(Loop(carrier, alpha[last], torque[last], gap, area, binned_gap))
            progress.step(f"{carrier:g} Hz")
    return loops


def write_pwm_study(model: ActuatorModel, out_dir: Path, *, force: bool = False) -> tuple[list[Loop], list[Path]]:
    """Run the study and write ``pwm_study.csv`` and ``pwm_study.png`` into ``out_dir``, both or neither."""
    out_dir = Path(out_dir)
    io.refuse_overwrite([out_dir / "pwm_study.csv", out_dir / "pwm_study.png"], force)
    loops = pwm_study(model)
    table = pd.DataFrame({
        "pwm_frequency_Hz": [loop.pwm_frequency_Hz for loop in loops],
        "branch_gap_Nmm": [loop.branch_gap_Nmm for loop in loops],
        "loop_area_Nmm": [loop.area_Nmm for loop in loops],
        "binned_gap_Nmm": [loop.binned_gap_Nmm for loop in loops],
    })
    with atomic.outputs() as staging:
        folder = staging.folder(out_dir)
        io.write_csv(folder / "pwm_study.csv", table)
        plots.pwm_study_figure(folder / "pwm_study.png", loops)
    return loops, [out_dir / "pwm_study.csv", out_dir / "pwm_study.png"]
