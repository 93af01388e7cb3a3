"""A diagnosis as the user meets it: subject from a case or a kind, JSON report, figure.

The JSON schema is documented in ``docs/diagnosis.md``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd

from bio2haptic.cases import load_case
from bio2haptic import atomic
from bio2haptic.io import refuse_overwrite
from bio2haptic.tissue import case_infusion_parameters, case_parameters
from bio2haptic.plots import check_figure_path
from bio2haptic.progress import Progress
from bio2haptic.provenance import provenance
from tissue_models.infusion import DEFAULT_MECHANISMS as INFUSION_NOMINAL
from tissue_models.needle import DEFAULT_MECHANISMS as NEEDLE_NOMINAL
from tissue_models.needle import load_needle_parameters
from kernel.validation import ParameterError

from .engine import Diagnosis, diagnose
from .recording import MAX_ROWS, TooLong, check_recording, read_recording
from .subjects import InfusionSubject, NeedleSubject, subject_for


def subject_from_case(name_or_path):
    """Subject and nominal mechanisms of an infusion or needle case (its parameters and overrides)."""
    case = load_case(name_or_path)
    if case.kind == "infusion":
        return InfusionSubject(case_infusion_parameters(case)), frozenset(case.mechanisms or INFUSION_NOMINAL)
    if case.kind == "needle":
        parameters = load_needle_parameters(case.needle_parameters).values
        return NeedleSubject(parameters), frozenset(case.needle_mechanisms or NEEDLE_NOMINAL)
    raise ParameterError(f"case {case.name!r} is a {case.kind} case; a diagnosis takes an infusion or needle case, "
                         "or --kind")


def run_diagnosis(recording, *, case=None, kind=None, holdout=None, progress=None, window_s=None,
                  decimate: int = 1) -> Diagnosis:
    """Diagnose a recording against a case's model or a kind's base model.

    Parameters
    ----------
    recording : path or pandas.DataFrame
        A CSV, TDMS or Parquet file, or a table, with unit-suffixed columns (docs/diagnosis.md).
    case : str or path, optional
        An infusion or needle case (name or TOML): its parameters and nominal mechanisms.
    kind : str, optional
        ``infusion``, ``needle``, ``actuator`` or ``damper``: the kind's base model.
    holdout : path or pandas.DataFrame, optional
        A second recording (another input) to score the candidates on.
    progress : Progress or callable, optional
        A :class:`~bio2haptic.progress.Progress` (told how many steps to expect), or a
        function called with one line of text as each step starts.
    window_s : (float, float), optional
        Diagnose only the rows of the recording file with start <= t_s <= end [s].
    decimate : int
        Average the recording file in blocks of this many samples while reading it.

    Returns
    -------
    Diagnosis
        The verdict, the mismatch windows, the candidates and the refitted models.
    """
    if case is not None:
        subject, nominal = subject_from_case(case)
    elif kind is not None:
        subject, nominal = subject_for(kind), None
    else:
        raise ParameterError("give --case CASE or --kind infusion|needle|actuator|damper")
    recorded = _recording(recording, subject.kind, window_s=window_s, decimate=decimate)
    try:
        held_out = _recording(holdout, subject.kind) if holdout is not None else None
    except TooLong as error:  # its advice (--window, --decimate) is for the recording, not the held-out one
        raise ParameterError(f"{holdout}: the held-out recording's {error.rows} rows are more than a diagnosis reads "
                             f"(at most {MAX_ROWS}); it is read whole (--window and --decimate apply to RECORDING "
                             "only): give a shorter one") from None
    if isinstance(progress, Progress):  # the nominal refit, then one fit per candidate (more if some win)
        tried = subject.base if nominal is None else nominal
        progress.expect(1 + sum(mechanism not in tried for mechanism in subject.library))
        progress = progress.begin
    return diagnose(subject, recorded, nominal_mechanisms=nominal, holdout=held_out, progress=progress)


def _recording(source, kind: str, **part):
    """A recording from a file (``part``: its window and block average) or a table."""
    if isinstance(source, pd.DataFrame):
        return check_recording(source, kind)
    return read_recording(source, kind, **part)


def diagnosis_provenance(recording_path, *, case=None, holdout_path=None) -> dict:
    """Provenance of a diagnosis: the recordings and the case file (sha256), the case's parameters.

    Parameters
    ----------
    recording_path, holdout_path : path-like
        The recording diagnosed and the optional held-out one.
    case : str or path-like, optional
        The case (name or TOML) whose parameters started the fit; None for ``--kind``.

    Returns
    -------
    dict
        See :func:`bio2haptic.provenance.provenance`; the diagnosis draws nothing at
        random, so the seed is None.
    """
    inputs = {"recording": Path(recording_path), "holdout": None if holdout_path is None else Path(holdout_path)}
    parameters = None
    if case is not None:
        loaded = load_case(case)
        inputs["case"] = loaded.path
        parameters = case_parameters(loaded)
    return provenance(inputs=inputs, parameters=parameters, seed=None)


def _rounded(values: dict) -> dict:
    return {name: float(f"{value:.6g}") for name, value in values.items()}


def _model_entry(model, nominal) -> dict:
    return {"mechanisms": sorted(model.mechanisms - nominal), "params": _rounded(model.values),
            "rmse_fit": model.rmse_fit, "rmse_holdout": model.rmse_holdout}


def report_dict(d: Diagnosis, provenance: dict | None = None) -> dict:
    """The JSON report of a diagnosis (with its provenance, when given)."""
    nominal = d.baseline.mechanisms
    candidates = []
    for c in d.candidates:
        entry = _model_entry(c.model, nominal)
        candidates.append({"mechanism": "+".join(entry["mechanisms"]), "params": entry["params"],
                           "rmse_fit": entry["rmse_fit"], "rmse_holdout": entry["rmse_holdout"],
                           "evidence": c.evidence_nats if np.isfinite(c.evidence_nats) else None,
                           "accepted": c.accepted, "reason": c.reason})
    return {
        "kind": d.kind,
        "verdict": d.verdict,
        "nominal_mechanisms": sorted(nominal),
        "mismatch": [window.as_dict() for window in d.mismatch],
        "effect_window": None if d.effect is None else d.effect.as_dict(),  # where the named mechanism acts
        "baseline": {"params": _rounded(d.baseline.values), "offset": d.baseline.offset, "gain": d.baseline.gain,
                     "rmse_fit": d.baseline.rmse_fit, "rmse_holdout": d.baseline.rmse_holdout},
        "fit_quality": d.quality,
        "misfit": {"reasons": d.misfit, "suggestion": d.suggestion} if d.misfit else None,
        "candidates": candidates,
        "improved": None if d.improved is None else _model_entry(d.improved, nominal),
        "every_sample": d.every_sample,  # improved fitted and judged on every sample: its held-out RMSE is no check
        "standard_errors": d.uncertainty,  # per fit: sigma, dof and each parameter's error (uncertainty.py)
        "explanation": d.explanation,
        "warnings": d.warnings,
        "seconds": round(d.seconds, 2),
        **({} if provenance is None else {"provenance": provenance}),
    }


def write_outputs(d: Diagnosis, json_path: Path | None, figure_path: Path | None, force: bool,
                  provenance: dict | None = None) -> list[Path]:
    """The JSON report (with ``provenance``, when given) and the figure, both or (if either fails) neither.

    Existing files are replaced only with ``force``.
    """
    targets = [Path(p) for p in (json_path, figure_path) if p is not None]
    if figure_path is not None:
        check_figure_path(figure_path)
    refuse_overwrite(targets, force)
    with atomic.outputs() as staging:
        if json_path is not None:
            staging.file(json_path).write_text(json.dumps(report_dict(d, provenance), indent=2) + "\n")
        if figure_path is not None:
            diagnosis_figure(staging.file(figure_path), d)
    return targets


DOMAIN_VIEWS = {  # the plot each field draws of its own recordings: (x column, label, measured label)
    "needle": ("z_m", "depth z [m]", "F [N]"),
    "actuator": ("alpha", "duty α [-]", "T [N mm]"),
    "damper": ("v_m_s", "velocity v [m/s]", "F [N]"),
    "infusion": ("infused_uL", "infused volume [µL]", "p [Pa]"),
}


def _domain_x(d: Diagnosis) -> tuple[np.ndarray, str] | None:
    """The x of the kind's own view (F-z, T-α, F-v, p-V), from the recording's columns."""
    column, label, _ = DOMAIN_VIEWS[d.kind]
    table = d.recording
    if table is None:
        return None
    if d.kind == "infusion":
        flow, t = table["Q_m3_s"].to_numpy(), table["t_s"].to_numpy()
        return 1e9 * np.concatenate([[0.0], np.cumsum(0.5 * (flow[1:] + flow[:-1]) * np.diff(t))]), label
    if d.kind == "damper" and column not in table:
        return np.gradient(table["x_m"].to_numpy(), table["t_s"].to_numpy()), label
    if d.kind == "actuator" and column not in table:
        return table["i_A"].to_numpy(), "coil current i [A]"
    return table[column].to_numpy(), label


# tab10 without its blue and red (the nominal and improved models) and its grey (held-out samples)
PHASE_PALETTE = (1, 2, 4, 5, 6, 8, 9)
MAX_PHASES = len(PHASE_PALETTE)  # phase labels drawn in their own colours (a strip over the time plot, the view's points)
PHASE_STRIP = (0.94, 1.0)  # the strip's place in axis height


def _phase_colours(phase) -> dict:
    """Each phase label of the recording (in order of appearance) with its colour, or {} if too many."""
    from matplotlib import colormaps

    names = list(dict.fromkeys(np.asarray(phase, dtype=object).tolist())) if phase is not None else []
    if not names or len(names) > MAX_PHASES:
        return {}
    return {name: colormaps["tab10"](PHASE_PALETTE[index]) for index, name in enumerate(names)}


def _shade_held_out(axis, d: Diagnosis, label) -> None:
    if d.held_out is not None and d.held_out.any():
        axis.fill_between(d.t_s, 0, 1, where=d.held_out, color="0.5", alpha=0.12, lw=0,
                          transform=axis.get_xaxis_transform(), label=label)


def _phase_strip(axis, d: Diagnosis, colours: dict) -> None:
    """The phase of every sample as a coloured strip along the top of a time plot."""
    phase = np.asarray(d.phase, dtype=object)
    for name, colour in colours.items():
        axis.fill_between(d.t_s, *PHASE_STRIP, where=phase == name, color=colour, lw=0,
                          transform=axis.get_xaxis_transform(), label=f"phase: {name}")


def _recording_by_phase(axis, x, d: Diagnosis, colours: dict) -> None:
    """The recording against ``x``: fitted samples in their phase's colour, held-out samples grey.

    Drawn over the models and translucent, as in the time plot: during a hold x stands still,
    and the hold's samples would otherwise hide under the model lines.
    """
    held_out = d.held_out if d.held_out is not None else np.zeros(d.t_s.size, dtype=bool)
    phase = np.asarray(d.phase, dtype=object)
    groups = [(phase == name) & ~held_out for name in colours] or [~held_out]
    for (name, colour), group in zip(colours.items() or [("", "0.25")], groups):
        axis.plot(x[group], d.measured[group], ".", color=colour, ms=1.5, alpha=0.6, zorder=3,
                  label=f"recording, {name}" if name else "recording")
    if held_out.any():
        axis.plot(x[held_out], d.measured[held_out], ".", color="0.6", ms=1.5, alpha=0.6, zorder=3,
                  label="recording, held out")


def diagnosis_figure(path: Path, d: Diagnosis) -> None:
    """Write :func:`draw_diagnosis` as a PNG to ``path``."""
    draw_diagnosis(d).savefig(path, dpi=120)


def draw_diagnosis(d: Diagnosis):
    """The recording (on top), the refitted nominal and improved models, residuals with the mismatch
    windows and the held-out blocks shaded, and the kind's own view (F-z, T-α, F-v or p-V).

    The time plot carries the phases as a coloured strip and the held-out blocks; in the
    kind's view the recording's fitted samples are coloured by phase and the held-out ones grey.
    """
    from bio2haptic.plots import new_figure

    unit = DOMAIN_VIEWS[d.kind][2]
    figure, (top, bottom, view) = new_figure(3, 1, figsize=(9.0, 9.0), gridspec_kw={"height_ratios": [2, 1, 1.6]})
    bottom.sharex(top)
    label = "with " + " + ".join(sorted(d.improved.mechanisms - d.baseline.mechanisms)) if d.improved else ""
    top.plot(d.t_s, d.baseline.prediction, color="tab:blue", lw=1.2, label="refitted nominal model")
    bottom.plot(d.t_s, d.measured - d.baseline.prediction, color="tab:blue", lw=0.8, label="nominal residual")
    if d.improved is not None:
        top.plot(d.t_s, d.improved.prediction, color="tab:red", lw=1.2, label=label)
        bottom.plot(d.t_s, d.measured - d.improved.prediction, color="tab:red", lw=0.8, alpha=0.8,
                    label="residual " + label)
    # drawn last, as the "recording on top", but translucent: dense dots must not hide the models
    top.plot(d.t_s, d.measured, ".", color="0.25", ms=1.5, alpha=0.45, zorder=3, label="recording")
    for index, window in enumerate(d.mismatch):
        for axis in (top, bottom):
            axis.axvspan(window.t_start_s, window.t_end_s, color="gold", alpha=0.3, lw=0,
                         label="mismatch window" if index == 0 and axis is bottom else None)
    if d.effect is not None:  # the span of the named mechanism's fitted contribution
        for edge, name in ((d.effect.t_start_s, f"where it acts ({label})"), (d.effect.t_end_s, None)):
            bottom.axvline(edge, color="tab:red", ls="--", lw=1.0, label=name)
    colours = _phase_colours(d.phase)
    _shade_held_out(top, d, None)
    _phase_strip(top, d, colours)  # after the held-out shading, so the strip keeps its colours
    if colours:  # headroom: the strip sits above the data, not over a plateau
        low, high = top.get_ylim()
        top.set_ylim(low, low + (high - low) / (PHASE_STRIP[0] - 0.02))
    _shade_held_out(bottom, d, "held out of the fits")
    top.set_ylabel(unit)
    bottom.set_ylabel("residual " + unit)
    bottom.set_xlabel("t [s]")
    top.set_title(f"{d.kind} diagnosis: verdict {d.verdict}")
    top.legend(loc="best", fontsize=7, ncol=2)
    bottom.legend(loc="best", fontsize=7)
    domain = _domain_x(d)
    if domain is not None:
        x, x_label = domain
        _recording_by_phase(view, x, d, colours)
        view.plot(x, d.baseline.prediction, color="tab:blue", lw=0.9, label="refitted nominal model")
        if d.improved is not None:
            view.plot(x, d.improved.prediction, color="tab:red", lw=0.9, label=label)
        view.set_xlabel(x_label)
        view.set_ylabel(unit)
        view.legend(loc="best", fontsize=7)
        view.grid(alpha=0.3)
    else:
        view.set_visible(False)
    return figure
