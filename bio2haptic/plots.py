"""Figures, drawn on standalone matplotlib figures; callers make the writes atomic.

No pyplot: a figure here never touches the caller's backend or pyplot's global state, so the
package can be used inside a notebook or a GUI without switching their backend.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from matplotlib import colormaps
from matplotlib.figure import Figure

from kernel.validation import ParameterError

FIGURE_SUFFIXES = (".png", ".pdf", ".svg", ".jpg", ".jpeg")  # a figure's format follows its file name


PHASE_COLOURS = {"contact": "tab:orange", "puncture": "tab:red", "insertion": "tab:green", "hold": "tab:purple",
                 "retraction": "tab:brown", "infusion": "tab:blue", "relaxation": "tab:cyan"}


def check_figure_path(path: str | Path) -> Path:
    """``path`` if its suffix names a figure format this package writes, else a ParameterError.

    Parameters
    ----------
    path : str or Path
        Where a figure is wanted; the suffix chooses the format (PNG, PDF, SVG or JPEG).
    """
    path = Path(path)
    if path.suffix.lower() not in FIGURE_SUFFIXES:
        raise ParameterError(f"figure {path}: unknown format {path.suffix or '(no suffix)'!r}; "
                             f"use one of {', '.join(FIGURE_SUFFIXES)}")
    return path


def new_figure(rows: int = 1, columns: int = 1, *, figsize, **subplots):
    """A standalone figure (constrained layout) and its axes, as ``pyplot.subplots`` returns them."""
    figure = Figure(figsize=figsize, layout="constrained")
    return figure, figure.subplots(rows, columns, **subplots)


def line_colours(count: int):
    """``count`` colours along viridis (its yellow end left out: too pale on white)."""
    return colormaps["viridis"](np.linspace(0.0, 0.85, count))


def _shade_phases(axis, t, phase) -> list:
    """Shade the phases of a case along its time axis; returns legend handles."""
    handles, seen = [], set()
    phase = np.asarray(phase)
    changes = np.flatnonzero(phase[1:] != phase[:-1]) + 1
    starts, ends = np.concatenate([[0], changes]), np.concatenate([changes, [phase.size - 1]])
    for start, end in zip(starts, ends):
        colour = PHASE_COLOURS.get(phase[start])
        if colour is None:
            continue
        patch = axis.axvspan(t[start], t[end], color=colour, alpha=0.10, lw=0)
        if phase[start] not in seen:
            seen.add(phase[start])
            patch.set_label(phase[start])
            handles.append(patch)
    return handles


def _limit_to_bulk(axis, values: np.ndarray, floor: float, unit: str) -> None:
    """Scale the axis to the bulk of ``values`` (99.5th percentile of |v|, at least ``floor``) and say
    how far the few samples beyond go, so one spike (a puncture) does not flatten the rest."""
    bulk = max(float(np.percentile(np.abs(values), 99.5)), floor) * 1.15
    peak = float(np.max(np.abs(values)))
    axis.set_ylim(-bulk, bulk)
    if peak > bulk:
        axis.text(0.01, 0.95, f"{np.count_nonzero(np.abs(values) > bulk)} samples beyond the axis, up to "
                  f"{peak:.0f} {unit}", transform=axis.transAxes, fontsize=7, va="top", color="tab:red")


def render_figure(path: Path, case, tissue, reference, run, checks) -> None:
    """Tissue signal; torque reference vs rendered torque with the JND band; error; phases shaded."""
    jnd = next((c.values.get("jnd") for c in checks if "jnd" in c.values), None) or 0.127
    figure, (top, middle, bottom) = new_figure(3, 1, figsize=(8.0, 7.6), sharex=True,
                                               gridspec_kw={"height_ratios": [1.0, 1.4, 0.8]})
    t = reference.t_s
    force_axis = top
    if tissue.pressure_Pa is not None:
        top.plot(t, np.interp(reference.model_t_s, tissue.t_s, tissue.pressure_Pa) / 1e3, color="tab:red", lw=1.4)
        top.set_ylabel("tip pressure [kPa]", color="tab:red")
        if tissue.force_N is not None:
            force_axis = top.twinx()
    if tissue.force_N is not None:
        force_axis.plot(t, np.interp(reference.model_t_s, tissue.t_s, tissue.force_N) * 1e3, color="tab:gray", lw=1.2)
        force_axis.set_ylabel("needle force [mN]", color="tab:gray")
    handles = _shade_phases(top, t, reference.phase)
    top.legend(handles=handles, fontsize=7, loc="upper right", ncol=2)
    speed = "" if reference.time_scale == 1.0 else f" — played {reference.time_scale:.3g}x faster than the procedure"
    top.set_title(f"{case.title}{speed}", fontsize=10)
    top.grid(alpha=0.3)

    band = jnd * run.T_ref_Nmm
    middle.fill_between(t, run.T_ref_Nmm - band, run.T_ref_Nmm + band, color="0.85", lw=0, label="± 1 JND (12.7 %)")
    middle.plot(t, run.T_ref_Nmm, color="k", lw=1.2, label="reference")
    middle.plot(t, run.T_Nmm, color="tab:blue", lw=0.9, alpha=0.85, label="rendered (sensor)")
    middle.set_ylabel("torque [N·mm]")
    middle.legend(fontsize=8, loc="upper right")
    middle.grid(alpha=0.3)
    _shade_phases(middle, t, reference.phase)

    error = (run.T_Nmm - run.T_ref_Nmm).to_numpy()
    bottom.plot(t, error, color="tab:blue", lw=0.8)
    bottom.plot(t, band, color="0.5", lw=0.8, ls="--", label="± 1 JND")
    bottom.plot(t, -band, color="0.5", lw=0.8, ls="--")
    _limit_to_bulk(bottom, error, 2.0 * float(np.max(band)), "N·mm")
    bottom.set_ylabel("error [N·mm]")
    bottom.set_xlabel("playback time [s]")
    bottom.grid(alpha=0.3)
    verdict = ", ".join(f"{c.name.replace('feature: ', '')}: {c.status}" for c in checks)
    bottom.set_title(verdict, fontsize=7)
    figure.savefig(path, dpi=120, format="png")


def family_figure(path: Path, renderings, check) -> None:
    """References and rendered torques of several cases, and their plateaus against one JND."""
    figure, (left, right) = new_figure(1, 2, figsize=(10.0, 4.0), gridspec_kw={"width_ratios": [2.2, 1.0]})
    for rendering, colour in zip(renderings, line_colours(len(renderings))):
        run = rendering.closed_loop
        left.plot(run.t_s, run.T_ref_Nmm, color=colour, lw=1.2, label=f"{rendering.case.name} reference")
        left.plot(run.t_s, run.T_Nmm, color=colour, lw=0.7, alpha=0.6)
    left.set_xlabel("playback time [s]")
    left.set_ylabel("torque [N·mm]")
    left.legend(fontsize=7)
    left.grid(alpha=0.3)
    levels = check.values["plateaus_Nmm"]
    names = check.values["cases"]
    jnd = check.values["jnd"]
    right.errorbar(range(len(levels)), levels, yerr=[jnd * level for level in levels], fmt="o", capsize=4)
    right.set_xticks(range(len(levels)), names, rotation=30, ha="right", fontsize=7)
    right.set_ylabel("plateau torque [N·mm] ± 1 JND")
    right.set_title(f"discriminability: {check.status}", fontsize=9)
    right.grid(alpha=0.3)
    figure.savefig(path, dpi=120, format="png")


def identification_figure(path: Path, sweeps, tables) -> None:
    """Branches of each sweep with the backbone, and the compensation curves h_j(α)."""
    figure, (left, right) = new_figure(1, 2, figsize=(9.0, 3.8))
    for sweep, color in zip(sweeps, line_colours(len(sweeps))):
        left.plot(sweep.alpha, sweep.rising_Nmm, color=color, lw=1.2, label=f"{sweep.frequency_Hz:g} Hz rising")
        left.plot(sweep.alpha, sweep.falling_Nmm, color=color, lw=1.2, ls="--", label=f"{sweep.frequency_Hz:g} Hz falling")
    left.plot(tables.backbone_alpha, tables.backbone_torque_Nmm, color="k", lw=2.0, label="backbone")
    left.set_xlabel("duty α [-]")
    left.set_ylabel("torque [N·mm]")
    left.set_title("open-loop sweeps and backbone", fontsize=10)
    left.legend(fontsize=7)
    left.grid(alpha=0.3)
    for rate, curve in zip(tables.rates_Nmm_s, tables.compensation_h):
        right.plot(tables.compensation_alpha, curve, lw=1.4, label=f"h_j at r = {rate:.1f} N·mm/s")
    right.set_xlabel("feedforward duty α_ff [-]")
    right.set_ylabel("compensation h_j [duty]")
    right.set_title("branch/rate compensation curves", fontsize=10)
    right.legend(fontsize=7)
    right.grid(alpha=0.3)
    figure.savefig(path, dpi=130, format=check_figure_path(path).suffix.lower().lstrip("."))


def pwm_study_figure(path: Path, loops) -> None:
    """Loops per carrier frequency (as the seed paper's Fig. 4(a)) and their metrics."""
    columns = math.ceil((len(loops) + 1) / 2)  # two rows: a readable page, not one long strip
    figure, grid = new_figure(2, columns, figsize=(3.2 * columns, 6.4), squeeze=False, sharey=False)
    axes = [axis for row in grid for axis in row]
    for axis, loop in zip(axes, loops):
        axis.plot(loop.alpha, loop.torque_Nmm, lw=0.6, color="tab:blue")
        axis.set_title(f"{loop.pwm_frequency_Hz:g} Hz carrier", fontsize=9)
        axis.set_xlabel("duty α [-]")
        axis.grid(alpha=0.3)
    for row in grid:
        row[0].set_ylabel("measured torque [N·mm]")
    for axis in axes[len(loops) + 1:]:
        axis.set_visible(False)
    axes = axes[:len(loops) + 1]
    carriers = [loop.pwm_frequency_Hz for loop in loops]
    metrics_axis = axes[-1]
    metrics_axis.semilogx(carriers, [loop.branch_gap_Nmm for loop in loops], "o-", label="branch gap [N·mm]")
    metrics_axis.semilogx(carriers, [loop.area_Nmm for loop in loops], "s-", label="loop area [N·mm]")
    metrics_axis.set_xlabel("PWM carrier [Hz]")
    metrics_axis.set_title("loop metrics", fontsize=9)
    metrics_axis.legend(fontsize=7)
    metrics_axis.grid(alpha=0.3, which="both")
    figure.savefig(path, dpi=110, format="png")
