"""Tissue signals mapped into the knob's torque range, resampled to the controller rate.

Scaling modes (``Scaling.mode``):

- ``physical`` — a fixed physical gain, so cases keep their relative amplitudes (the seed
  paper renders its low/medium/high infusion cases this way): T = T_lo + g·s, with g in
  N·mm per kPa for pressure, or for force the 50 mm moment arm of the seed paper's
  Suppl. S1 times a scale factor, T = T_lo + F·(50 mm)·k.
- ``normalized`` — per case: the signal's own range fills [T_lo, T_hi].
- ``log`` — perceptual, Fechner: equal signal steps give equal torque *ratios*, i.e. equal
  numbers of Weber-fraction JNDs (Jandura & Srinivasan 1994 for the constant torque
  Weber fraction): T = T_lo·(T_hi/T_lo)^u, u the normalised signal.
- ``power`` — perceptual, Stevens: equal steps of perceived force, perceived ∝ T^a with
  a = 1.7 (handgrip force, Stevens 1957, Psychol Rev 64:153): T = (T_lo^a + (T_hi^a − T_lo^a)·u)^(1/a).

The perceptual and normalized modes map the signal's own range by default; with
``signal_range`` they map a range shared by several cases (a family), so the members keep
their order and their differences are rendered on one perceptual scale.

The knob is a brake: it renders resistance, so the signal's magnitude is used (a needle
force that changes sign on retraction is rendered as |F|). Values outside [T_lo, T_hi]
are clipped and counted, never silently.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from kernel.validation import ParameterError, check_positive, check_range

# Qiang et al. (seed paper), Sec. "Open-loop": adjustable range about 20-300 N·mm.
TORQUE_LOW_NMM = 20.0
TORQUE_HIGH_NMM = 300.0
MOMENT_ARM_MM = 50.0  # seed paper, Suppl. S1: force -> torque through a 50 mm arm
STEVENS_EXPONENT = 1.7  # Stevens 1957, handgrip force
MODES = ("physical", "normalized", "log", "power")
CONTROL_RATE_HZ = 1000.0


@dataclass(frozen=True)
class Scaling:
    """How a tissue signal becomes a torque reference.

    Parameters
    ----------
    mode : {"physical", "normalized", "log", "power"}
    signal : {"pressure", "force"}
    gain : float
        Physical mode only: N·mm per kPa (pressure) or the scale factor k on F·50 mm (force).
    torque_low_Nmm, torque_high_Nmm : float
        The range the reference must stay in.
    """

    mode: str = "physical"
    signal: str = "pressure"
    gain: float = 56.0
    torque_low_Nmm: float = TORQUE_LOW_NMM
    torque_high_Nmm: float = TORQUE_HIGH_NMM
    pressure_gain: float = 0.0  # N·mm per kPa added on top of a force (a full procedure)
    signal_range: tuple[float, float] | None = None  # [Pa or N] mapped onto the torque range (None: the signal's own)

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ParameterError(f"scaling mode must be one of {list(MODES)}, got {self.mode!r}")
        if self.signal not in ("pressure", "force"):
            raise ParameterError(f"scaled signal must be 'pressure' or 'force', got {self.signal!r}")
        check_positive("scaling gain", self.gain, "N mm per kPa, or per N mm of arm torque", 1e6)
        check_range("torque range low end", self.torque_low_Nmm, "N mm", 0.0, 1e4)
        check_range("torque range high end", self.torque_high_Nmm, "N mm", self.torque_low_Nmm, 1e4)
        if self.signal_range is not None:
            if self.mode == "physical":
                raise ParameterError("a signal range applies to the normalized, log and power modes, not 'physical'")
            low, high = self.signal_range
            low = check_range("signal range low end", low, self.unit, 0.0, math.inf, low_inclusive=True)
            high = check_range("signal range high end", high, self.unit, low, math.inf)
            object.__setattr__(self, "signal_range", (low, high))

    @property
    def unit(self) -> str:
        return "Pa" if self.signal == "pressure" else "N"

    def describe(self) -> str:
        if self.mode == "physical":
            if self.signal == "pressure":
                return f"physical: T = {self.torque_low_Nmm:g} + {self.gain:g} N mm/kPa * p"
            pressure = f" + {self.pressure_gain:g} N mm/kPa * p" if self.pressure_gain else ""
            return f"physical: T = {self.torque_low_Nmm:g} + |F| * {MOMENT_ARM_MM:g} mm * {self.gain:g}{pressure}"
        over = (f" of {self.signal_range[0]:.4g}-{self.signal_range[1]:.4g} {self.unit} (shared by a family)"
                if self.signal_range else "")
        return {"normalized": "normalized", "log": "logarithmic (Fechner, equal JND steps)",
                "power": f"power law (Stevens, exponent {STEVENS_EXPONENT})"}[self.mode] + \
            f"{over or ' per case'} into [{self.torque_low_Nmm:g}, {self.torque_high_Nmm:g}] N mm"


@dataclass(frozen=True, eq=False)
class TorqueReference:
    """A torque reference at the control rate, with what the scaling did."""

    t_s: np.ndarray  # playback time
    model_t_s: np.ndarray  # the tissue model's time for each sample
    signal: np.ndarray  # the tissue signal [Pa or N], resampled
    torque_Nmm: np.ndarray
    phase: np.ndarray
    scaling: Scaling
    time_scale: float  # model seconds per playback second
    clipped_samples: int
    clipped_max_Nmm: float  # largest amount clipped off

    @property
    def clipped_share(self) -> float:
        return self.clipped_samples / self.torque_Nmm.size


def scale(signal, scaling: Scaling) -> tuple[np.ndarray, int, float]:
    """Torque [N·mm], the number of clipped samples and the largest excess clipped [N·mm]."""
    magnitude = np.abs(np.asarray(signal, dtype=float))
    low, high = scaling.torque_low_Nmm, scaling.torque_high_Nmm
    if scaling.mode == "physical":
        per_unit = scaling.gain / 1000.0 if scaling.signal == "pressure" else MOMENT_ARM_MM * scaling.gain
        torque = low + per_unit * magnitude
    else:
        bottom, top = scaling.signal_range or (magnitude.min(), magnitude.max())
        u = np.clip((magnitude - bottom) / (top - bottom), 0.0, 1.0) if top > bottom else np.zeros_like(magnitude)
        if scaling.mode == "normalized":
            torque = low + (high - low) * u
        elif scaling.mode == "log":
            if low <= 0:
                raise ParameterError("logarithmic scaling needs a positive low end of the torque range [N mm]")
            torque = low * (high / low) ** u
        else:
            a = STEVENS_EXPONENT
            torque = (low**a + (high**a - low**a) * u) ** (1.0 / a)
    excess = np.maximum(torque - high, low - torque)
    clipped = int(np.count_nonzero(excess > 1e-9))
    return np.clip(torque, low, high), clipped, float(max(excess.max(), 0.0))


def make_reference(model_t_s, signal, phase, scaling: Scaling, *, playback_s: float | None = None,
                   rate_Hz: float = CONTROL_RATE_HZ) -> TorqueReference:
    """Scale a tissue signal and resample it to ``rate_Hz``; optionally compress time.

    ``playback_s`` renders the whole procedure in that many seconds (a 20-min infusion in
    60 s, say): every model time is divided by duration/playback_s, stated in the result.
    """
    t = np.asarray(model_t_s, dtype=float)
    values = np.asarray(signal, dtype=float)
    if t.ndim != 1 or t.size < 2 or values.shape != t.shape:
        raise ParameterError(f"the tissue signal needs one value per model time, at least two; got {values.shape} "
                             f"values for {t.shape} times")
    unit = scaling.unit
    for name, array, what in (("model time", t, "s"), (f"tissue {scaling.signal}", values, unit)):
        bad = np.flatnonzero(~np.isfinite(array))
        if bad.size:
            raise ParameterError(f"{name} [{what}] must be finite: {bad.size} of {array.size} samples are not "
                                 f"(first at sample {bad[0]}, value {array[bad[0]]})")
    duration = float(t[-1] - t[0])
    if duration <= 0:
        raise ParameterError("the tissue signal must span a positive time [s]")
    if playback_s is None:
        time_scale = 1.0
    else:
        check_range("playback duration", playback_s, "s", 0.1, duration)
        time_scale = duration / playback_s
    samples = int(math.floor(duration / time_scale * rate_Hz)) + 1
    playback = np.arange(samples) / rate_Hz
    model_time = t[0] + playback * time_scale
    resampled = np.interp(model_time, t, values)
    phase = np.asarray(phase, dtype=object)
    labels = phase[np.clip(np.searchsorted(t, model_time, side="right") - 1, 0, t.size - 1)]
    torque, clipped, excess = scale(resampled, scaling)
    return TorqueReference(playback, model_time, resampled, torque, labels, scaling, time_scale, clipped, excess)
