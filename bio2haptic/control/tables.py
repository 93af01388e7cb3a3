"""Look-up tables of the HHC: the inverse backbone and the branch/rate compensation curves.

Identified from open-loop sinusoidal duty sweeps (``bio2haptic.identify``) and stored as
TOML; the seed paper's Algorithm 1 interpolates them linearly (eqs. for α_ff and G_h).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import tomli_w

from kernel.validation import ParameterError, read_text


MIN_BACKBONE_SPAN_NMM = 5.0  # the knob's backbone spans ~290 N·mm; 0.3 would be N·m


def _series(name: str, values, unit: str) -> np.ndarray:
    array = np.asarray(values, dtype=float)
    if array.ndim != 1 or array.size < 2:
        raise ParameterError(f"{name} [{unit}] must be a list of at least 2 numbers")
    if not np.all(np.isfinite(array)):
        raise ParameterError(f"{name} [{unit}] must be finite")
    return array


@dataclass(frozen=True, eq=False)
class HHCTables:
    """Inverse backbone {(T_i, α_i)} and compensation curves h_j(α) at rates r_j.

    Parameters
    ----------
    backbone_torque_Nmm, backbone_alpha : array
        Inverse look-up table: strictly increasing torques and non-decreasing duties in [0, 1].
    rates_Nmm_s : array
        Rate breakpoints r_j, strictly increasing.
    compensation_alpha : array
        Duty grid of the compensation curves, strictly increasing in [0, 1].
    compensation_h : array, shape (len(rates), len(compensation_alpha))
        h_j(α) [duty]: half the duty gap between the branches at rate r_j.
    source : str
        Where the tables came from.
    """

    backbone_torque_Nmm: np.ndarray
    backbone_alpha: np.ndarray
    rates_Nmm_s: np.ndarray
    compensation_alpha: np.ndarray
    compensation_h: np.ndarray
    source: str = ""

    def __post_init__(self) -> None:
        torque = _series("[backbone] torque_Nmm", self.backbone_torque_Nmm, "N mm")
        alpha = _series("[backbone] alpha", self.backbone_alpha, "-")
        if torque.size != alpha.size:
            raise ParameterError(f"[backbone] has {torque.size} torques but {alpha.size} duties (torque_Nmm, alpha)")
        if torque[-1] - torque[0] < MIN_BACKBONE_SPAN_NMM:
            raise ParameterError(f"[backbone] torque_Nmm [N mm] spans only {torque[0]:.4g} to {torque[-1]:.4g} N mm; "
                                 f"the knob's backbone spans at least {MIN_BACKBONE_SPAN_NMM:g} N mm (about 8-300) - "
                                 "is the torque in N m? Multiply by 1000")
        if np.any(np.diff(torque) <= 0):
            raise ParameterError("[backbone] torque_Nmm [N mm] must be strictly increasing (a monotone inverse map)")
        if np.any(np.diff(alpha) < 0) or alpha.min() < 0 or alpha.max() > 1:
            raise ParameterError("[backbone] alpha [-] must be non-decreasing within [0, 1]")
        rates = np.atleast_1d(np.asarray(self.rates_Nmm_s, dtype=float))
        if rates.size < 1 or not np.all(np.isfinite(rates)) or np.any(np.diff(rates) <= 0) or rates.min() < 0:
            raise ParameterError("[compensation] rates_Nmm_s (rate breakpoints) [N mm/s] must be finite, non-negative "
                                 "and strictly increasing")
        grid = _series("[compensation] alpha", self.compensation_alpha, "-")
        if np.any(np.diff(grid) <= 0) or grid.min() < 0 or grid.max() > 1:
            raise ParameterError("[compensation] alpha (duty grid) [-] must be strictly increasing within [0, 1]")
        try:
            h = np.asarray(self.compensation_h, dtype=float)
        except (ValueError, TypeError):
            raise ParameterError("[compensation] h must be rows of equal length (one per rate breakpoint)") from None
        if h.shape != (rates.size, grid.size) or not np.all(np.isfinite(h)) or np.max(np.abs(h)) > 0.5:
            raise ParameterError(
                f"[compensation] h must be a finite {rates.size} x {grid.size} table of duties within +-0.5"
            )
        for name, value in [("backbone_torque_Nmm", torque), ("backbone_alpha", alpha), ("rates_Nmm_s", rates),
                            ("compensation_alpha", grid), ("compensation_h", h)]:
            object.__setattr__(self, name, value)

    @property
    def torque_min_Nmm(self) -> float:
        return float(self.backbone_torque_Nmm[0])

    @property
    def torque_max_Nmm(self) -> float:
        return float(self.backbone_torque_Nmm[-1])

    def to_toml(self) -> str:
        """The tables as TOML (by ``tomli-w``) that :meth:`from_toml` reads back to equal arrays.

        Returns
        -------
        str
            ``[meta]`` source, ``[backbone]`` torque_Nmm [N mm] and alpha [-], ``[compensation]``
            rates_Nmm_s [N mm/s], alpha [-] and h [duty] (one row per rate); floats in full
            precision, so a round trip changes nothing.
        """
        document = {
            "meta": {"source": self.source},
            "backbone": {"torque_Nmm": self.backbone_torque_Nmm.tolist(), "alpha": self.backbone_alpha.tolist()},
            "compensation": {"rates_Nmm_s": self.rates_Nmm_s.tolist(), "alpha": self.compensation_alpha.tolist(),
                             "h": self.compensation_h.tolist()},
        }
        return "# HHC look-up tables (seed paper, Algorithm 1): inverse backbone and compensation curves.\n" + \
            tomli_w.dumps(document)

    @classmethod
    def from_toml(cls, path: str | Path) -> HHCTables:
        try:
            data = tomllib.loads(read_text(path, "HHC tables (TOML from 'bio2haptic identify')"))
        except FileNotFoundError:
            raise ParameterError(f"HHC table file not found: {path}") from None
        except tomllib.TOMLDecodeError as error:
            raise ParameterError(f"{path}: not valid TOML ({error})") from None
        try:
            backbone, compensation = data["backbone"], data["compensation"]
            return cls(backbone["torque_Nmm"], backbone["alpha"], compensation["rates_Nmm_s"], compensation["alpha"],
                       compensation["h"], str(data.get("meta", {}).get("source", path)))
        except (KeyError, TypeError) as error:
            raise ParameterError(f"{path}: missing or malformed HHC table entry {error}") from None
        except ParameterError as error:
            raise ParameterError(f"{path}: {error}") from None


def breakpoint_rate_Nmm_s(frequency_Hz: float, span_Nmm: float) -> float:
    """Peak rate of a full-range sinusoid, π·f·span [N·mm/s] (the seed paper's r_j)."""
    return math.pi * frequency_Hz * span_Nmm
