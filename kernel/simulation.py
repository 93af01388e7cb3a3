"""One simulate interface for every model a pipeline or a diagnosis drives.

A simulator reads a table of inputs with a recording's unit-suffixed column names (``t_s``,
``Q_m3_s``, ``z_m``, ``alpha``, ...), takes parameter values and switched-on mechanisms as
arguments, and returns its prediction of the measured column as a :class:`SimulationResult`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable, Mapping, Protocol

import numpy as np


@dataclass(frozen=True, eq=False)
class SimulationResult:
    """Predicted columns on the inputs' time axis (``t_s`` first)."""

    columns: dict[str, np.ndarray]

    def __getitem__(self, name: str) -> np.ndarray:
        return self.columns[name]

    def to_pandas(self):
        import pandas as pd

        return pd.DataFrame(self.columns)


class Simulator(Protocol):
    """What every model offers a diagnosis: one simulation of recorded inputs.

    Attributes
    ----------
    kind : str
        The recording kind it predicts (``infusion``, ``needle``, ``actuator``, ``damper``).
    """

    kind: str

    def simulate(self, inputs, values: Mapping[str, float] | None = None,
                 mechanisms: Iterable[str] | None = None) -> SimulationResult:
        """The model's prediction for ``inputs`` (a DataFrame) with ``values`` set and ``mechanisms`` on."""
        ...


class SeriesResult:
    """For result dataclasses sampled on ``t_s``: :meth:`to_pandas` gives one column per ``SERIES`` field."""

    SERIES: tuple[str, ...] = ()

    def to_pandas(self):
        import pandas as pd

        return pd.DataFrame({name: getattr(self, name) for name in ("t_s", *self.SERIES)})
