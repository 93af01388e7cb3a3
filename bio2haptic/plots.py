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
                 "retraction": "tab:brown", "infusion": "tab:blue", "relaxation": "tab:cyan",
                 "backflow": "tab:olive", "withdrawal": "tab:pink"}  # the last two: an interactive syringe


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


def new_figure(rows: int = 1, columns: int = 1, *, figsize, mosaic=None, **subplots):
    """A standalone figure (constrained layout) and its axes, as ``pyplot.subplots`` returns them.

    With ``mosaic`` (a layout as ``Figure.subplot_mosaic`` takes it) the axes are a dict by label.
    """
    figure = Figure(figsize=figsize, layout="constrained")
    if mosaic is not None:
        return figure, figure.subplot_mosaic(mosaic, **subplots)
    return figure, figure.subplots(rows, columns, **subplots)


def line_colours(count: int):
    """``count`` colours along viridis (its yellow end left out: too pale on white)."""
    return colormaps["viridis"](np.linspace(0.0, 0.85, count))


def _shade_phases(axis, t, phase, *, legend: bool = True) -> list:
    """Shade the phases of a case along its time axis; returns legend handles (none without ``legend``)."""
    handles, seen = [], set()
    phase = np.asarray(phase)
    changes = np.flatnonzero(phase[1:] != phase[:-1]) + 1
    starts, ends = np.concatenate([[0], changes]), np.concatenate([changes, [phase.size - 1]])
    for start, end in zip(starts, ends):
        colour = PHASE_COLOURS.get(phase[start])
        if colour is None:
            continue
        patch = axis.axvspan(t[start], t[end], color=colour, alpha=0.10, lw=0)
        if legend and phase[start] not in seen:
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


ZOOM_SHORT_PHASE = 0.05  # a phase under 5 % of the playback is short ...
ZOOM_SQUEEZED = 0.15  # ... and a run of short phases under 15 % of it is squeezed: it gets a zoom panel
ZOOM_PAD = 0.10  # a zoom window reaches 10 % of its length into the phases on either side


def zoom_windows(t, phase) -> list[tuple[float, float]]:
    """Time windows [s] of the runs of short phases squeezed into a sliver of the time axis.

    A procedure's needle insertion (seconds) beside its infusion (minutes) takes a few percent of
    the width; each run of two or more neighbouring short phases in such a sliver gets its own
    zoomed panel. A lone short phase (a needle's puncture) reads as the spike it is and gets none.
    """
    t, phase = np.asarray(t, dtype=float), np.asarray(phase)
    total = float(t[-1] - t[0])
    if total <= 0.0:
        return []
    changes = np.flatnonzero(phase[1:] != phase[:-1]) + 1
    starts, ends = np.concatenate([[0], changes]), np.concatenate([changes, [phase.size - 1]])
    runs, current = [], []  # runs of neighbouring short phases, as [(begin, end), ...]
    for start, end in zip(starts, ends):
        if t[end] - t[start] < ZOOM_SHORT_PHASE * total:
            current.append((t[start], t[end]))
            continue
        runs.append(current)
        current = []
    runs.append(current)
    windows = []
    for run in runs:
        begin, end = (run[0][0], run[-1][1]) if run else (0.0, 0.0)
        if len(run) >= 2 and end - begin < ZOOM_SQUEEZED * total:
            pad = ZOOM_PAD * (end - begin)
            windows.append((float(max(t[0], begin - pad)), float(min(t[-1], end + pad))))
    return windows


def _torque_panel(axis, t, run, band, phase) -> None:
    """Reference, rendered torque and the JND band over ``t``; phases shaded."""
    axis.fill_between(t, run.T_ref_Nmm - band, run.T_ref_Nmm + band, color="0.85", lw=0, label="± 1 JND (12.7 %)")
    axis.plot(t, run.T_ref_Nmm, color="k", lw=1.2, label="reference")
    axis.plot(t, run.T_Nmm, color="tab:blue", lw=0.9, alpha=0.85, label="rendered (sensor)")
    axis.set_ylabel("torque [N·mm]")
    axis.grid(alpha=0.3)
    _shade_phases(axis, t, phase, legend=False)  # the tissue panel's legend names the phases


def _zoom_panel(axis, t, run, band, phase, window) -> None:
    """The torque panel limited to ``window``, each phase named where it begins."""
    inside = (t >= window[0]) & (t <= window[1])
    _torque_panel(axis, t[inside], run[inside], band[inside], phase[inside])
    labels = phase[inside]
    changes = np.concatenate([[0], np.flatnonzero(labels[1:] != labels[:-1]) + 1])
    for index in changes:
        axis.text(t[inside][index], 0.97, f" {labels[index]}", transform=axis.get_xaxis_transform(), rotation=90,
                  fontsize=6, va="top", ha="left", color="0.3")
    axis.set_xlim(*window)
    axis.set_xlabel("playback time [s]")
    axis.set_title(f"zoom {window[0]:.1f}-{window[1]:.1f} s", fontsize=8)


def render_figure(path: Path, case, tissue, reference, run, checks) -> None:
    """Tissue signal; torque reference vs rendered torque with the JND band; error; phases shaded.

    Runs of short phases squeezed beside long ones (:func:`zoom_windows`) get a row of zoomed
    torque panels under the error, one per run.
    """
    jnd = next((c.values.get("jnd") for c in checks if "jnd" in c.values), None) or 0.127
    t = reference.t_s
    windows = zoom_windows(t, reference.phase)
    rows = [["tissue"] * max(1, len(windows)), ["torque"] * max(1, len(windows)), ["error"] * max(1, len(windows))]
    heights = [1.0, 1.4, 0.8]
    if windows:
        rows.append([f"zoom{i}" for i in range(len(windows))])
        heights.append(1.1)
    figure, axes = new_figure(figsize=(8.0, 7.6 + 2.4 * bool(windows)), mosaic=rows,
                              gridspec_kw={"height_ratios": heights})
    top, middle, bottom = axes["tissue"], axes["torque"], axes["error"]
    top.sharex(bottom)
    middle.sharex(bottom)
    top.tick_params(labelbottom=False)
    middle.tick_params(labelbottom=False)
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

    band = jnd * run.T_ref_Nmm.to_numpy()
    _torque_panel(middle, t, run, band, reference.phase)
    middle.legend(fontsize=8, loc="upper right")
    phase = np.asarray(reference.phase)
    for index, window in enumerate(windows):
        middle.axvspan(*window, fill=False, ec="0.4", ls="--", lw=0.8)  # where the zoom panels look
        _zoom_panel(axes[f"zoom{index}"], t, run, band, phase, window)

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


def family_figure(path: Path, renderings, check, axis=None) -> None:
    """Write :func:`draw_family` as a PNG to ``path``."""
    draw_family(renderings, check, axis).savefig(path, dpi=120, format="png")


def draw_family(renderings, check, axis=None):
    """References and rendered torques of several cases; their plateaus and peaks against one JND.

    ``axis`` (a :class:`~bio2haptic.family_axis.FamilyAxis`) places the members along the input
    they differ in; without one, or when it has no values, they are placed by name.
    """
    figure, (left, right) = new_figure(1, 2, figsize=(10.5, 4.2), gridspec_kw={"width_ratios": [2.0, 1.2]})
    colours = line_colours(len(renderings))
    for rendering, colour in zip(renderings, colours):
        run = rendering.closed_loop
        left.plot(run.t_s, run.T_ref_Nmm, color=colour, lw=1.2, label=f"{rendering.case.name} reference")
        left.plot(run.t_s, run.T_Nmm, color=colour, lw=0.7, alpha=0.6)
    left.plot([], [], color="0.4", lw=0.7, alpha=0.6, label="rendered torque (knob model), thin")
    left.set_xlabel("playback time [s]")
    left.set_ylabel("torque [N·mm]")
    left.legend(fontsize=7)
    left.grid(alpha=0.3)

    names = [rendering.case.name for rendering in renderings]
    plateaus = np.array([rendering.report["plateau_Nmm"] for rendering in renderings])
    peaks = np.array([float(np.max(rendering.closed_loop.T_ref_Nmm)) for rendering in renderings])
    jnd = check.values["jnd"]
    by_value = axis is not None and axis.values is not None
    x = np.asarray(axis.values if by_value else range(len(renderings)), dtype=float)
    if by_value:  # a trend only along a number; names have no order to draw a line through
        order = np.argsort(x)
        right.plot(x[order], plateaus[order], color="0.6", lw=0.8)
    right.errorbar(x, plateaus, yerr=jnd * plateaus, fmt="none", ecolor="0.4", capsize=4, lw=1.0,
                   label="plateau ± 1 JND")
    right.scatter(x, plateaus, c=colours, zorder=3, s=28, label="plateau")
    # black, above the plateau's dot: an infusion's peak is its plateau, and a coloured cross hid in the dot
    right.scatter(x, peaks, c="k", marker="x", zorder=4, s=24, lw=1.0, label="peak of the reference")
    levels = np.argsort(plateaus)
    for k, step in enumerate(check.values["relative_steps"]):  # each step between neighbouring levels, in JNDs
        low, high = levels[k], levels[k + 1]
        right.annotate(f"{step / jnd:.2f} JND", ((x[low] + x[high]) / 2, (plateaus[low] + plateaus[high]) / 2),
                       fontsize=7, ha="center", va="bottom", color="tab:green" if step > jnd else "tab:red",
                       textcoords="offset points", xytext=(0, 6))
    if by_value:
        if axis.log:
            right.set_xscale("log")
            right.minorticks_off()
        right.set_xticks(x, [f"{value:.3g}" for value in x])  # the members' values, not an offset (1e-10)
        for xi, yi, name in zip(x, plateaus, names):
            right.annotate(name, (xi, yi), fontsize=6, textcoords="offset points", xytext=(0, -12), ha="center",
                           color="0.3")  # centred below its point: the last member's name stays inside
        right.set_xlabel(axis.label)
        right.margins(x=0.15)
    else:
        right.set_xticks(x, names, rotation=30, ha="right", fontsize=7)
    right.set_ylabel("torque [N·mm]")
    reason = f"\n{axis.reason}" if axis is not None else ""
    right.set_title(f"discriminability: {check.status}{reason}", fontsize=8)
    right.legend(fontsize=7, loc="best")
    right.grid(alpha=0.3, which="both")
    return figure


def identification_figure(path: Path, sweeps, tables) -> None:
    """Branches of each sweep with the backbone, and the compensation curves h_j(α)."""
    figure, (left, right) = new_figure(1, 2, figsize=(9.0, 3.8))
    for sweep, color in zip(sweeps, line_colours(len(sweeps))):
        left.plot(sweep.alpha, sweep.rising_Nmm, color=color, lw=1.2, label=f"{sweep.frequency_Hz:.3g} Hz rising")
        left.plot(sweep.alpha, sweep.falling_Nmm, color=color, lw=1.2, ls="--",
                  label=f"{sweep.frequency_Hz:.3g} Hz falling")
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
