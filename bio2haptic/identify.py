"""Open-loop identification: sinusoidal duty sweeps → backbone, inverse LUT, compensation curves.

The seed paper's procedure (Sec. III-C, Fig. 4): full-range sinusoidal duty commands at
the nominal carrier and several input frequencies (0.1, 0.5, 1 Hz). The slowest sweep's
branch mean is the backbone, inverted into the look-up table {(T_i, α_i)}; each sweep's
branches give a compensation curve h_j(α) — half the duty gap between the branches at the
same torque — at the rate breakpoint r_j = π·f_j·span. The same code reads recordings of
the lab's rig (CSV with ``t_s``, ``alpha``, ``T_Nmm``) and runs of the actuator model.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from kernel.validation import ParameterError

from . import atomic, io, plots
from .actuator.plant import ActuatorModel
from .control.tables import HHCTables, breakpoint_rate_Nmm_s
from .diagnose.uncertainty import covariance
from .progress import Progress

BINS = 20  # duty bins over [0, 1] for the branch means (5 % of duty each)
PAPER_SWEEP_FREQUENCIES_HZ = (0.1, 0.5, 1.0)
MIN_SWEEP_SPAN_NMM = 5.0  # a full-range sweep of the knob spans ~290 N·mm; 0.3 would be N·m


@dataclass(frozen=True, eq=False)
class SweepBranches:
    """One sinusoidal sweep reduced to its rising and falling branch means per duty bin."""

    frequency_Hz: float
    alpha: np.ndarray  # bin centres
    rising_Nmm: np.ndarray
    falling_Nmm: np.ndarray
    rising_se_Nmm: np.ndarray | None = None  # standard errors of the branch means (bin_mean_errors)
    falling_se_Nmm: np.ndarray | None = None

    @property
    def backbone_Nmm(self) -> np.ndarray:
        return 0.5 * (self.rising_Nmm + self.falling_Nmm)

    @property
    def backbone_se_Nmm(self) -> np.ndarray | None:
        """Standard error of the backbone per bin (the two branch means' errors, independent)."""
        if self.rising_se_Nmm is None or self.falling_se_Nmm is None:
            return None
        return 0.5 * np.hypot(self.rising_se_Nmm, self.falling_se_Nmm)

    @property
    def span_Nmm(self) -> float:
        return float(np.nanmax(self.backbone_Nmm) - np.nanmin(self.backbone_Nmm))


def sweep_frequency_Hz(t_s: np.ndarray, alpha: np.ndarray) -> float:
    """Input frequency of a duty sweep from its mean crossings."""
    centred = alpha - 0.5 * (alpha.max() + alpha.min())
    crossings = np.flatnonzero(np.diff(np.signbit(centred)))
    if crossings.size < 3:
        raise ParameterError("a duty sweep needs at least one and a half periods (found too few crossings)")
    return float((crossings.size - 1) / (2.0 * (t_s[crossings[-1]] - t_s[crossings[0]])))


def read_sweep(path: str | Path) -> pd.DataFrame:
    """A sweep recording (CSV, TDMS or Parquet) with columns ``t_s``, ``alpha``, ``T_Nmm`` (others are kept)."""
    table = io.read_table(path, "duty sweep recording")
    missing = [column for column in ("t_s", "alpha", "T_Nmm") if column not in table.columns]
    if missing:
        raise ParameterError(f"{path}: missing column(s) {missing}; have {list(table.columns)}")
    values = io.numeric_columns(table, ("t_s", "alpha", "T_Nmm"), str(path))
    for index, (name, unit) in enumerate((("t_s", "s"), ("alpha", "-"), ("T_Nmm", "N mm"))):
        bad = np.flatnonzero(~np.isfinite(values[:, index]))
        if bad.size:
            raise ParameterError(f"{path}: column {name} [{unit}], line {bad[0] + 2}: empty or not finite "
                                 f"({bad.size} of {len(values)} rows)")
    if np.any(np.diff(values[:, 0]) <= 0):
        line = int(np.flatnonzero(np.diff(values[:, 0]) <= 0)[0]) + 3
        raise ParameterError(f"{path}: column t_s [s] must be strictly increasing (line {line} is not)")
    if values[:, 1].min() < 0 or values[:, 1].max() > 1:
        raise ParameterError(f"{path}: column alpha [-] must lie in [0, 1], got {values[:, 1].min():.4g} to "
                             f"{values[:, 1].max():.4g}")
    low, high = values[:, 2].min(), values[:, 2].max()
    if high - low < MIN_SWEEP_SPAN_NMM:
        raise ParameterError(f"{path}: column T_Nmm [N mm] spans only {low:.4g} to {high:.4g} N mm; a full-range "
                             f"duty sweep spans at least {MIN_SWEEP_SPAN_NMM:g} N mm (the knob: about 8-300) - "
                             "is the torque in N m? Multiply by 1000")
    return table


def branches(t_s, alpha, torque_Nmm, *, skip_periods: float = 1.0) -> SweepBranches:
    """Branch means of a sinusoidal sweep, after dropping the first ``skip_periods``."""
    t, a, T = (np.asarray(x, dtype=float) for x in (t_s, alpha, torque_Nmm))
    frequency = sweep_frequency_Hz(t, a)
    keep = t >= t[0] + skip_periods / frequency
    t, a, T = t[keep], a[keep], T[keep]
    rising = np.gradient(a, t) > 0
    edges = np.linspace(0.0, 1.0, BINS + 1)
    index = np.clip(np.digitize(a, edges) - 1, 0, BINS - 1)

    def mean_per_bin(mask):
        sums = np.bincount(index[mask], weights=T[mask], minlength=BINS)
        counts = np.bincount(index[mask], minlength=BINS)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(counts > 0, sums / counts, np.nan)

    return SweepBranches(frequency, 0.5 * (edges[1:] + edges[:-1]), mean_per_bin(rising), mean_per_bin(~rising),
                         bin_mean_errors(index, a, T, rising), bin_mean_errors(index, a, T, ~rising))


def bin_mean_errors(index, alpha, torque_Nmm, mask) -> np.ndarray:
    """Standard error [N mm] of each duty bin's mean torque, NaN where a bin has under 3 samples.

    Per bin, the least-squares line T = m + s·(α − ᾱ) about the bin's mean duty ᾱ: its
    intercept m is the bin's mean torque, and its covariance σ²(JᵀJ)⁻¹ (σ² from the
    residual about the line, so the torque's own rise across a bin is not counted as noise)
    gives the error of m. Samples are taken as independent: with correlated sensor noise
    the error is too small.
    """
    errors = np.full(BINS, np.nan)
    for k in range(BINS):
        inside = mask & (index == k)
        if inside.sum() < 3:
            continue
        a = alpha[inside]
        design = np.column_stack([np.ones(a.size), a - a.mean()])
        coefficients, *_ = np.linalg.lstsq(design, torque_Nmm[inside], rcond=None)
        cov, _, _ = covariance(design, torque_Nmm[inside] - design @ coefficients)
        errors[k] = float(np.sqrt(cov[0, 0]))
    return errors


def identify_tables(sweeps: list[SweepBranches], *, torque_min_Nmm: float | None = None,
                    source: str = "") -> HHCTables:
    """Backbone from the slowest sweep, one compensation curve per sweep, as HHC tables."""
    if not sweeps:
        raise ParameterError("identification needs at least one sweep")
    sweeps = sorted(sweeps, key=lambda sweep: sweep.frequency_Hz)
    slowest = sweeps[0]
    valid = np.isfinite(slowest.backbone_Nmm)
    if valid.sum() < 4:
        raise ParameterError("the slowest sweep covers too few duty bins for a backbone")
    alpha = np.concatenate([[0.0], slowest.alpha[valid], [1.0]])
    backbone = slowest.backbone_Nmm[valid]
    if backbone.max() - backbone.min() < MIN_SWEEP_SPAN_NMM or (torque_min_Nmm is not None
                                                                 and backbone.max() <= torque_min_Nmm):
        raise ParameterError(f"{source or 'sweeps'}: the slowest sweep's backbone spans only {backbone.min():.4g} to "
                             f"{backbone.max():.4g} N mm; a full-range sweep of the knob spans about 8-300 N mm - "
                             "is the torque in N m? Multiply by 1000")
    # end points by linear extrapolation of the outermost bins, then a monotone envelope
    low = backbone[0] - (backbone[1] - backbone[0]) * (slowest.alpha[valid][0] / np.diff(slowest.alpha[valid])[0])
    high = backbone[-1] + (backbone[-1] - backbone[-2]) * ((1.0 - slowest.alpha[valid][-1])
                                                            / np.diff(slowest.alpha[valid])[-1])
    torque = np.maximum.accumulate(np.concatenate([[low], backbone, [high]]))
    if torque_min_Nmm is not None:
        torque[0] = torque_min_Nmm
    strictly = np.concatenate([[True], np.diff(torque) > 1e-9])
    torque, alpha = torque[strictly], alpha[strictly]

    grid = slowest.alpha[valid]
    curves, rates = [], []
    for sweep in sweeps:
        curves.append(_half_duty_gap(sweep, torque, alpha, grid))
        rates.append(breakpoint_rate_Nmm_s(sweep.frequency_Hz, torque[-1] - torque[0]))
    return HHCTables(torque, alpha, np.array(rates), grid, np.array(curves), source)


def _half_duty_gap(sweep: SweepBranches, backbone_torque, backbone_alpha, grid) -> np.ndarray:
    """h(α) = (α_rising(T) − α_falling(T))/2 at the backbone torque T of each grid duty."""
    target = np.interp(grid, backbone_alpha, backbone_torque)

    def duty_on(branch):
        ok = np.isfinite(branch)
        torque = np.maximum.accumulate(branch[ok])
        return np.interp(target, torque, sweep.alpha[ok])

    return 0.5 * (duty_on(sweep.rising_Nmm) - duty_on(sweep.falling_Nmm))


def model_sweeps(model: ActuatorModel, frequencies_Hz=PAPER_SWEEP_FREQUENCIES_HZ, *, periods: float = 3.0,
                 omega_rad_s: float = 1.0, seed: int = 0) -> list[SweepBranches]:
    """Run the paper's full-range sinusoidal sweeps on the actuator model."""
    result, frequencies_Hz = [], tuple(frequencies_Hz)
    with Progress(len(frequencies_Hz), "sweep") as progress:
        for frequency in frequencies_Hz:
            t = np.arange(0.0, periods / frequency, model.dt_s)
            alpha = 0.5 - 0.5 * np.cos(2.0 * np.pi * frequency * t)
            run = model.simulate(alpha, omega_rad_s, seed=seed)
            result.append(branches(t, alpha, run.T_Nmm))
            progress.step(f"{frequency:g} Hz")
    return result


@dataclass(frozen=True)
class IdentifyResult:
    """What :func:`identify_to_file` identified and wrote.

    Attributes
    ----------
    tables : HHCTables
        Backbone, inverse look-up table and compensation curves.
    frequencies_Hz : tuple of float
        The sweeps' input frequencies [Hz].
    origin : str
        Where the sweeps came from (the model or the files).
    files : tuple of Path
        The tables' TOML and the figure, if asked for.
    backbone_se_Nmm : numpy.ndarray or None
        Standard error [N mm] of each bin mean of the slowest sweep's backbone.
    """

    tables: HHCTables
    frequencies_Hz: tuple[float, ...]
    origin: str
    files: tuple[Path, ...]
    backbone_se_Nmm: np.ndarray | None = None  # per bin of the slowest sweep (SweepBranches.backbone_se_Nmm)


SAME_FREQUENCY = 0.02  # sweeps whose frequencies differ by less than this (relative) give one compensation curve


def _refuse_same_frequency(recordings, sweeps) -> None:
    """Two sweeps at one frequency give the tables two compensation curves at one rate: say so, by file."""
    order = np.argsort([sweep.frequency_Hz for sweep in sweeps])
    for first, second in zip(order[:-1], order[1:]):
        low, high = sweeps[first].frequency_Hz, sweeps[second].frequency_Hz
        if high - low <= SAME_FREQUENCY * high:
            raise ParameterError(f"{recordings[first]} and {recordings[second]} are sweeps at the same frequency "
                                 f"({low:.3g} and {high:.3g} Hz); give sweeps at different frequencies (e.g. 0.1, "
                                 "0.5 and 1 Hz)")


def identify_to_file(recordings, out: Path, *, model: ActuatorModel | None = None, figure: Path | None = None,
                     torque_min_Nmm: float | None = None, force: bool = False) -> IdentifyResult:
    """Identify HHC tables from sweep recordings (or sweeps of ``model``) and write them as TOML.

    The TOML and the figure (if asked for) appear together or, if anything fails or the run
    is interrupted, neither does.
    """
    if (model is None) == (not recordings):
        raise ParameterError("give either sweep recordings or --model, not both or neither")
    out = Path(out)
    figure = plots.check_figure_path(figure) if figure else None
    io.refuse_overwrite([out] + ([figure] if figure else []), force)  # before the work, not after it
    if model is not None:
        sweeps = model_sweeps(model)
        origin = f"actuator model at {model.pwm_frequency_Hz:g} Hz carrier"
    else:
        sweeps = []
        for path in recordings:
            table = read_sweep(path)
            sweeps.append(branches(table["t_s"].to_numpy(), table["alpha"].to_numpy(), table["T_Nmm"].to_numpy()))
        _refuse_same_frequency(recordings, sweeps)
        origin = "recordings " + ", ".join(str(path) for path in recordings)
    tables = identify_tables(sweeps, torque_min_Nmm=torque_min_Nmm, source=origin)
    with atomic.outputs() as staging:
        staging.file(out).write_text(tables.to_toml())
        if figure:
            plots.identification_figure(staging.file(figure), sweeps, tables)
    files = (out, figure) if figure else (out,)
    slowest = min(sweeps, key=lambda sweep: sweep.frequency_Hz)
    return IdentifyResult(tables, tuple(sweep.frequency_Hz for sweep in sweeps), origin, files,
                          slowest.backbone_se_Nmm)
