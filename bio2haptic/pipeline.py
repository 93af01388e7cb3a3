"""Render: case → tissue model → torque reference → perceptual checks → controller on the knob → files.

:func:`render` computes a :class:`Rendering` on a :class:`~bio2haptic.knob.Knob`; :func:`write`
writes its four files. :func:`render_family` and :func:`write_family` do the same for several
cases compared in one figure and table. The CLI is a thin shell over these.
"""

from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from kernel.validation import ParameterError

from . import atomic, io, perception, plots
from .cases import Case
from .family_axis import FamilyAxis, family_axis
from .knob import KNOB_ACTUATOR, Knob, check_controller, knob_files, load_knob
from .progress import Progress
from .provenance import provenance
from .reference import MODES, TorqueReference
from .tissue import TissueSignal, case_files, case_parameters, features, plateau_Nmm, tissue_signal, torque_reference

__all__ = ["Rendering", "Family", "render", "write", "render_family", "write_family", "family_outputs",
           "prepare_reference", "case_inputs", "RENDER_OUTPUTS"]

RENDER_OUTPUTS = ("reference.csv", "closed_loop.csv", "report.json", "figure.png")
RENDER_STEPS = 2  # progress steps of one rendering: reference and checks, closed loop
CLOSED_LOOP_COLUMNS = ("t_s", "T_ref_Nmm", "T_Nmm", "T_true_Nmm", "alpha", "current_A", "coil_C", "housing_C")


@dataclass(frozen=True, eq=False)
class Rendering:
    """One case rendered on the knob: tissue signal, torque reference, closed loop, checks, report.

    Made by :func:`render` (nothing written); :meth:`write` writes its four files,
    :meth:`to_pandas` gives one table per 1 kHz sample, :meth:`plot` the figure.

    Attributes
    ----------
    case : Case
    tissue : TissueSignal
        The model's pressure [Pa] or force [N] on model time.
    reference : TorqueReference
        The torque reference [N mm] at 1 kHz and its scaling.
    closed_loop : pandas.DataFrame
        The run on the actuator model (torques [N mm], duty, current [A], temperatures [°C]).
    checks : list of Check
    report : dict
        What ``report.json`` holds, provenance included.
    files : tuple of Path
        The files written (empty until :meth:`write`).
    """

    case: Case
    tissue: TissueSignal
    reference: TorqueReference
    closed_loop: pd.DataFrame
    checks: list
    report: dict
    loop_columns: tuple[str, ...]  # the closed_loop.csv columns: the plant's and the controller's
    files: tuple[Path, ...]

    def to_pandas(self) -> pd.DataFrame:
        """Per 1 kHz sample: the reference (tissue signal, torque reference, phase) beside the closed loop."""
        return _reference_table(self).join(self.closed_loop[list(self.loop_columns)].drop(columns=["t_s", "T_ref_Nmm"]))

    def plot(self, path: str | Path) -> Path:
        """The rendering's figure (tissue signal, reference and rendered torque, error) written to ``path``."""
        path = plots.check_figure_path(path)
        with atomic.outputs() as staging:
            plots.render_figure(staging.file(path), self.case, self.tissue, self.reference, self.closed_loop,
                                self.checks)
        return path

    def write(self, out_dir: str | Path, *, force: bool = False) -> "Rendering":
        """:func:`write`: the four files into ``out_dir``."""
        return write(self, out_dir, force=force)


def case_inputs(case: Case, actuator: str | Path = KNOB_ACTUATOR) -> dict[str, Path | None]:
    """The files a rendering of the case reads: the case, its parameter sets, the knob's."""
    return {**case_files(case), **knob_files(actuator)}


def prepare_reference(case: Case, controller: str = "hhc", knob: Knob | None = None,
                      thresholds: perception.Thresholds = perception.Thresholds()):
    """Tissue signal, torque reference and the checks that need no closed loop (range, features, feasibility)."""
    knob = knob or load_knob()
    tissue = tissue_signal(case)
    reference = torque_reference(case, tissue)
    _, bandwidth = knob.closed_loop(controller)
    slew_limited_rate = knob.parameters.slew_rate_per_s * (reference.scaling.torque_high_Nmm
                                                                 - reference.scaling.torque_low_Nmm)
    checks = [perception.range_check(reference.torque_Nmm, reference.clipped_samples,
                                     reference.scaling.torque_low_Nmm, reference.scaling.torque_high_Nmm,
                                     reference.clipped_max_Nmm)]
    checks += [perception.feature_check(feature, thresholds) for feature in features(tissue, reference)]
    checks.append(perception.feasibility_check(reference.t_s, reference.torque_Nmm, bandwidth, slew_limited_rate))
    return tissue, reference, checks


def render(case: Case, knob: Knob | None = None, *, controller: str | None = None, seed: int = 0,
           thresholds: perception.Thresholds = perception.Thresholds(), progress: Progress | None = None) -> Rendering:
    """Render one case on a knob (default: the built-in ``mrf_knob``) without writing anything.

    ``progress`` (a :class:`~bio2haptic.progress.Progress`) is advanced by the two steps of
    the rendering; without one, the rendering shows its own.
    """
    if progress is None:
        with Progress(RENDER_STEPS, "render") as own:
            return render(case, knob, controller=controller, seed=seed, thresholds=thresholds, progress=own)
    knob = knob or load_knob()
    started = time.perf_counter()
    controller = check_controller(controller or case.controller)
    tissue, reference, checks = prepare_reference(case, controller, knob, thresholds)
    progress.step(f"[{case.name}] tissue model, reference and checks: {reference.t_s.size} samples at 1 kHz "
                  f"({time.perf_counter() - started:.1f} s)")
    loop, bandwidth = knob.closed_loop(controller)
    run = loop.simulate(reference.torque_Nmm, seed=seed, engine="compiled")
    progress.step(f"[{case.name}] closed loop ({controller}) done ({time.perf_counter() - started:.1f} s)")
    checks.append(perception.fidelity_check(run.T_ref_Nmm, run.T_Nmm, thresholds))
    report = _report(case, controller, tissue, reference, run, checks, bandwidth, time.perf_counter() - started)
    report["actuator"] = {"parameter_set": str(knob.actuator), "file": str(knob.actuator_file),
                          "mechanisms": sorted(loop.plant.mechanisms)}
    report["provenance"] = provenance(inputs=case_inputs(case, knob.actuator),
                                      parameters=case_parameters(case), seed=seed)
    columns = (*CLOSED_LOOP_COLUMNS, *[c for c in loop.controller.outputs if c != "alpha"])
    return Rendering(case, tissue, reference, run, checks, report, columns, ())


def write(rendering: Rendering, out_dir: Path, *, force: bool = False) -> Rendering:
    """Write reference.csv, closed_loop.csv, report.json and figure.png; the rendering with its files.

    All four files appear together or, if anything fails or the run is interrupted, none.
    """
    out_dir = Path(out_dir)
    io.refuse_overwrite([out_dir / name for name in RENDER_OUTPUTS], force)
    with atomic.outputs() as staging:
        _write(staging.folder(out_dir), rendering)
    return _written(rendering, out_dir)


def _written(rendering: Rendering, out_dir: Path) -> Rendering:
    files = tuple(out_dir / name for name in RENDER_OUTPUTS)
    rendering.report["files"] = [str(path) for path in files]
    return dataclasses.replace(rendering, files=files)


def _report(case, controller, tissue, reference, run, checks, bandwidth, seconds) -> dict:
    error = run.T_Nmm - run.T_ref_Nmm
    return {
        "case": {"name": case.name, "title": case.title, "context": case.context, "sources": list(case.sources),
                 "kind": case.kind, "file": str(case.path) if case.path else None},
        "model": {"infusion_parameters": case.infusion_parameters if case.kind != "needle" else None,
                  "needle_parameters": case.needle_parameters if case.kind != "infusion" else None,
                  "mechanisms": list(case.mechanisms) if case.mechanisms else "default",
                  "overrides": case.overrides, "program": [list(step) for step in case.program],
                  "motion": case.motion},
        "scaling": {"description": reference.scaling.describe(), "mode": reference.scaling.mode,
                    "gain": reference.scaling.gain, "time_scale": reference.time_scale,
                    "playback_s": float(reference.t_s[-1]),
                    "model_duration_s": float(reference.model_t_s[-1] - reference.model_t_s[0]),
                    "clipped_samples": reference.clipped_samples},
        "controller": {"name": controller, "loop_bandwidth_Hz": bandwidth},
        "checks": [check.as_dict() for check in checks],
        "verdict": perception.overall(checks),
        "tracking": {"rmse_Nmm": float(np.sqrt(np.mean(error**2))), "max_abs_error_Nmm": float(np.max(np.abs(error))),
                     "mean_reference_Nmm": float(np.mean(run.T_ref_Nmm))},
        "plateau_Nmm": plateau_Nmm(tissue, reference),
        "runtime_s": seconds,
    }


def _reference_table(rendering: Rendering) -> pd.DataFrame:
    """reference.csv: playback and model time, the tissue signal resampled to 1 kHz, the torque reference."""
    tissue, reference = rendering.tissue, rendering.reference
    columns = {"t_s": reference.t_s, "model_t_s": reference.model_t_s}
    if rendering.case.kind == "needle":
        columns["F_N"] = np.interp(reference.model_t_s, tissue.t_s, tissue.force_N)
    else:
        columns["p_Pa"] = np.interp(reference.model_t_s, tissue.t_s, tissue.pressure_Pa)
        if tissue.force_N is not None:
            columns["F_N"] = np.interp(reference.model_t_s, tissue.t_s, tissue.force_N)
    columns.update(T_ref_Nmm=reference.torque_Nmm, phase=reference.phase)
    return pd.DataFrame(columns)


def _write(out_dir: Path, rendering: Rendering) -> None:
    """The four files of a rendering into ``out_dir`` (a staging folder)."""
    case, tissue, reference, run = rendering.case, rendering.tissue, rendering.reference, rendering.closed_loop
    io.write_csv(out_dir / "reference.csv", _reference_table(rendering))
    io.write_csv(out_dir / "closed_loop.csv", run[list(rendering.loop_columns)])
    (out_dir / "report.json").write_text(json.dumps(rendering.report, indent=2))
    plots.render_figure(out_dir / "figure.png", case, tissue, reference, run, rendering.checks)


# -- families -------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Family:
    """Several renderings compared: their plateaus, the discriminability check and the table.

    ``axis`` is the input the members differ in (:func:`~bio2haptic.family_axis.family_axis`),
    along which the figure places them; the table has a column of its values when it is one number.
    """

    renderings: list
    check: perception.Check
    table: pd.DataFrame
    axis: FamilyAxis | None = None
    files: tuple[Path, ...] = ()


def render_family(cases: list[Case], knob: Knob | None = None, *, controller: str | None = None, seed: int = 0,
                  thresholds: perception.Thresholds = perception.Thresholds(), scaling: str | None = None) -> Family:
    """Render several cases on one knob and check that their plateaus feel different (nothing written).

    ``scaling`` (``log``, ``power`` or ``normalized``) maps every member with that mode over the
    range of the tissue signal the members share (:func:`shared_scaling`) instead of each
    case's own scaling; the reports say which was used.
    """
    if len(cases) < 2:
        raise ParameterError(f"a family compares at least two cases, got {len(cases)}")
    names = [case.name for case in cases]
    repeated = sorted({name for name in names if names.count(name) > 1})
    if repeated:
        raise ParameterError(f"case(s) {repeated} named more than once in one family")
    knob = knob or load_knob()
    if scaling is not None:
        cases = shared_scaling(cases, scaling)
    with Progress(RENDER_STEPS * len(cases), "render") as progress:
        renderings = [render(case, knob, controller=controller, seed=seed, thresholds=thresholds, progress=progress)
                      for case in cases]
    plateaus = [rendering.report["plateau_Nmm"] for rendering in renderings]
    check = perception.discriminability_check(names, plateaus, thresholds)
    table = pd.DataFrame({
        "case": names, "plateau_Nmm": plateaus,
        "rmse_Nmm": [rendering.report["tracking"]["rmse_Nmm"] for rendering in renderings],
        "verdict": [rendering.report["verdict"] for rendering in renderings],
    })
    axis = family_axis(cases)
    if axis.values is not None:
        table.insert(1, axis.key, axis.values)
    return Family(renderings, check, table, axis)


def shared_scaling(cases: list[Case], mode: str) -> list[Case]:
    """The cases with scaling ``mode`` over the range of tissue signal magnitudes they span together."""
    if mode not in MODES or mode == "physical":
        raise ParameterError(f"a family's shared scaling must be one of {[m for m in MODES if m != 'physical']}, "
                             f"got {mode!r}")
    kinds = sorted({case.kind for case in cases})
    if kinds not in (["infusion"], ["needle"]):
        raise ParameterError(f"a shared scaling maps one signal: the family's cases must all be infusion or all "
                             f"needle cases, got {kinds}")
    signals = [tissue_signal(case) for case in cases]
    magnitudes = [np.abs(s.pressure_Pa if kinds == ["infusion"] else s.force_N) for s in signals]
    shared = [float(min(m.min() for m in magnitudes)), float(max(m.max() for m in magnitudes))]
    return [dataclasses.replace(case, scaling={**case.scaling, "mode": mode, "range": shared}) for case in cases]


def family_outputs(names: list[str], out_dir: Path) -> list[Path]:
    """Every file :func:`write_family` writes for the cases ``names``."""
    out_dir = Path(out_dir)
    return [out_dir / "family.csv", out_dir / "family.png"] + [
        out_dir / name / output for name in names for output in RENDER_OUTPUTS]


def write_family(family: Family, out_dir: Path, *, force: bool = False) -> Family:
    """Each case's four files in out_dir/NAME/, family.csv and family.png: all of them together, or none."""
    out_dir = Path(out_dir)
    io.refuse_overwrite(family_outputs([rendering.case.name for rendering in family.renderings], out_dir), force)
    with atomic.outputs() as staging:
        folder = staging.folder(out_dir)
        for rendering in family.renderings:
            (folder / rendering.case.name).mkdir()
            _write(folder / rendering.case.name, rendering)
        io.write_csv(folder / "family.csv", family.table)
        plots.family_figure(folder / "family.png", family.renderings, family.check, family.axis)
    renderings = [_written(rendering, out_dir / rendering.case.name) for rendering in family.renderings]
    return dataclasses.replace(family, renderings=renderings, files=(out_dir / "family.csv", out_dir / "family.png"))
