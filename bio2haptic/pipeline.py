"""Render: case → tissue model → torque reference → perceptual checks → HHC on the knob → files.

The CLI is a thin shell over :func:`render_case` and :func:`render_family`.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from tissue_models.infusion import InfusionModel, InfusionParameters
from tissue_models.needle import NeedleModel, NeedleMotion, load_needle_parameters
from tissue_models.parameter_sets import load_parameter_set, resolve
from tissue_models.schedules import FlowSchedule
from kernel.validation import ParameterError

from . import atomic, io, metrics, perception, plots
from .actuator import parameters as actuator_parameters
from .actuator.plant import load_actuator_model
from .cases import Case
from .control import hhc
from .control.hhc import load_hhc_parameters
from .identify import identify_tables, model_sweeps
from .loop import CONTROLLERS, ClosedLoop, Controller, make_controller
from .provenance import provenance
from .reference import Scaling, TorqueReference, make_reference
from .tuning import tune

RENDER_OUTPUTS = ("reference.csv", "closed_loop.csv", "report.json", "figure.png")
CLOSED_LOOP_COLUMNS = ("t_s", "T_ref_Nmm", "T_Nmm", "T_true_Nmm", "alpha", "current_A", "coil_C", "housing_C")
INFUSION_SAMPLE_S = 0.5  # the infusion model is smooth: solved at 2 Hz, then resampled to 1 kHz
DEFAULT_PRESSURE_GAIN = 56.0  # N·mm per kPa: 5 kPa fills 20-300 N·mm; the paper's three cases keep their ratios
DEFAULT_FORCE_GAIN = 100.0  # x (F·50 mm): 0.05 N of brain needle force -> 250 N·mm above T_lo
KNOB_ACTUATOR = "mrf_knob"  # the knob's built-in actuator parameter set
KNOB_CONTROLLER = "hhc_table2"  # the controllers' parameters (seed paper, Table II)


@dataclass(frozen=True, eq=False)
class TissueSignal:
    t_s: np.ndarray
    pressure_Pa: np.ndarray | None
    force_N: np.ndarray | None
    phase: np.ndarray
    events: dict  # name -> model time [s]


@dataclass(frozen=True, eq=False)
class Rendering:
    case: Case
    tissue: TissueSignal
    reference: TorqueReference
    closed_loop: pd.DataFrame
    checks: list
    report: dict
    files: tuple[Path, ...]


def _say(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


# -- tissue ----------------------------------------------------------------------------------
def case_infusion_parameters(case: Case) -> InfusionParameters:
    """The case's infusion parameter set with its overrides applied."""
    loaded = load_parameter_set(case.infusion_parameters, InfusionParameters).values
    try:
        return dataclasses.replace(loaded, **case.overrides)
    except TypeError as error:
        names = [f.name for f in dataclasses.fields(InfusionParameters)]
        raise ParameterError(f"case {case.name!r}: unknown parameter override ({error}); known: {names}") from None


def case_parameters(case: Case) -> dict:
    """The case's resolved tissue parameter values (overrides applied), by model.

    Returns
    -------
    dict
        ``{"infusion": InfusionParameters}`` and/or ``{"needle": NeedleParameters}``,
        as the case's kind uses them.
    """
    values = {}
    if case.kind != "needle":
        values["infusion"] = case_infusion_parameters(case)
    if case.kind != "infusion":
        values["needle"] = load_needle_parameters(case.needle_parameters).values
    return values


def case_inputs(case: Case, actuator: str = KNOB_ACTUATOR) -> dict[str, Path | None]:
    """The files a rendering of the case reads: the case, its parameter sets, the knob's."""
    inputs = {"case": case.path}
    if case.kind != "needle":
        inputs["infusion_parameters"] = resolve(case.infusion_parameters)
    if case.kind != "infusion":
        inputs["needle_parameters"] = resolve(case.needle_parameters)
    inputs["actuator_parameters"] = actuator_parameters.resolve(actuator)
    inputs["controller_parameters"] = hhc.CONTROLLER_SETS.resolve(KNOB_CONTROLLER)
    return inputs


def _infusion(case: Case) -> tuple[np.ndarray, np.ndarray, float]:
    parameters = case_infusion_parameters(case)
    schedule = FlowSchedule.from_program(case.program)
    model = InfusionModel(parameters) if case.mechanisms is None else InfusionModel(parameters,
                                                                                      mechanisms=case.mechanisms)
    pumping = np.flatnonzero(schedule.flow_m3_s > 0)
    if not pumping.size:
        raise ParameterError(f"case {case.name!r}: the pump program never infuses (every flow rate is 0 m^3/s)")
    samples = int(min(schedule.duration_s / INFUSION_SAMPLE_S, 20_000)) + 1
    result = model.solve(schedule, np.linspace(0.0, schedule.duration_s, samples))
    stop = float(schedule.times_s[pumping[-1]])
    return result.t_s, result.tip_pressure_Pa, stop


def _needle(case: Case, hold_extra_s: float = 0.0):
    parameters = load_needle_parameters(case.needle_parameters).values
    model = NeedleModel(parameters) if case.needle_mechanisms is None else NeedleModel(
        parameters, mechanisms=case.needle_mechanisms)
    motion_arguments = dict(case.motion)
    motion_arguments["hold_s"] = motion_arguments.get("hold_s", 10.0) + hold_extra_s
    try:
        motion = NeedleMotion.standard(**motion_arguments)
    except TypeError as error:
        raise ParameterError(f"case {case.name!r} [motion]: {error}") from None
    return model.simulate(motion)


def tissue_signal(case: Case) -> TissueSignal:
    """The case's tissue signal on the model's time axis, with phases and event times."""
    if case.kind == "infusion":
        t, pressure, stop = _infusion(case)
        phase = np.where(t <= stop, "infusion", "relaxation").astype(object)
        return TissueSignal(t, pressure, None, phase, {"pump_stop": stop})
    if case.kind == "needle":
        needle = _needle(case)
        return TissueSignal(needle.t_s, None, needle.force_N, needle.phase, _needle_events(needle))
    # procedure: insertion, hold with the pump program, retraction
    infusion_t, pressure, stop = _infusion(case)
    needle = _needle(case, hold_extra_s=float(infusion_t[-1]))
    events = _needle_events(needle)
    begin = events["hold_start"]
    local = needle.t_s - begin
    during = (local >= 0.0) & (local <= infusion_t[-1])
    tip_pressure = np.where(during, np.interp(local, infusion_t, pressure), 0.0)
    phase = needle.phase.copy()
    phase[during] = np.where(local[during] <= stop, "infusion", "relaxation")
    events.update(pump_start=begin, pump_stop=begin + stop)
    return TissueSignal(needle.t_s, tip_pressure, needle.force_N, phase, events)


def _needle_events(needle) -> dict:
    events = {}
    for kind in ("puncture", "hold_start", "hold_end", "retraction_start"):
        found = needle.events_of(kind)
        if found:
            events[kind] = found[0].t_s
    return events


# -- reference and features --------------------------------------------------------------------
def case_scaling(case: Case) -> Scaling:
    mode = case.scaling.get("mode", "physical")
    if case.kind == "procedure" and mode != "physical":
        raise ParameterError(f"case {case.name!r}: a procedure renders force and pressure together, so its "
                             "scaling mode must be 'physical'")
    signal = "force" if case.kind == "needle" else "pressure"
    default = DEFAULT_FORCE_GAIN if signal == "force" else DEFAULT_PRESSURE_GAIN
    return Scaling(mode=mode, signal=signal, gain=float(case.scaling.get("gain", default)))


def torque_reference(case: Case, tissue: TissueSignal) -> TorqueReference:
    scaling = case_scaling(case)
    if case.kind == "procedure":
        # physical gains for both signals: T = T_lo + g_p·p + |F|·50 mm·g_F
        force_gain = float(case.scaling.get("force_gain", DEFAULT_FORCE_GAIN))
        force_scaling = Scaling(mode="physical", signal="force", gain=force_gain, pressure_gain=scaling.gain)
        pressure_as_force = tissue.pressure_Pa / 1000.0 * scaling.gain / (50.0 * force_gain)
        combined = np.abs(tissue.force_N) + pressure_as_force
        return make_reference(tissue.t_s, combined, tissue.phase, force_scaling, playback_s=case.playback_s)
    signal = tissue.pressure_Pa if case.kind == "infusion" else tissue.force_N
    return make_reference(tissue.t_s, signal, tissue.phase, scaling, playback_s=case.playback_s)


def features(tissue: TissueSignal, reference: TorqueReference) -> list[perception.Feature]:
    """The salient changes of the case, read off the reference at the tissue's event times."""
    t, torque, scale = reference.model_t_s, reference.torque_Nmm, reference.time_scale

    def at(model_time):
        return float(np.interp(model_time, t, torque))

    found = []
    events = tissue.events
    if "puncture" in events:
        peak_time = events["puncture"]
        after = (t > peak_time) & (t <= peak_time + 0.3)
        low = float(torque[after].min()) if after.any() else at(peak_time)
        recovered = t[(t > peak_time) & (torque >= at(peak_time - 1e-3) * 0.95)]
        lasting = (recovered[0] - peak_time) if recovered.size else t[-1] - peak_time
        found.append(perception.Feature("puncture drop", peak_time / scale, at(peak_time - 1e-3), low,
                                        max(lasting, 0.3) / scale))
    if "hold_start" in events and "hold_end" in events and "pump_start" not in events:
        found.append(perception.Feature("hold relaxation", events["hold_start"] / scale, at(events["hold_start"]),
                                        at(events["hold_end"] - 1e-3),
                                        (events["hold_end"] - events["hold_start"]) / scale))
    if "pump_stop" in events:
        begin = events.get("pump_start", float(t[0]))
        pumping = (t >= begin) & (t <= events["pump_stop"])
        rise_level = at(begin)
        peak = float(torque[pumping].max())
        onset = float(t[pumping][np.argmax(torque[pumping] >= rise_level + 0.9 * (peak - rise_level))])
        found.append(perception.Feature("plateau onset", onset / scale, rise_level, at(onset),
                                        (events["pump_stop"] - onset) / scale))
        end = events.get("hold_end", float(t[-1]))
        found.append(perception.Feature("relaxation after the pump stops", events["pump_stop"] / scale,
                                        at(events["pump_stop"]), at(end - 1e-3),
                                        (end - events["pump_stop"]) / scale))
    return found


def plateau_Nmm(tissue: TissueSignal, reference: TorqueReference) -> float:
    """The level a family comparison uses: late infusion, or the start of the needle's hold."""
    t, torque, events = reference.model_t_s, reference.torque_Nmm, tissue.events
    if "pump_stop" in events:
        begin = events.get("pump_start", float(t[0]))
        late = (t >= begin + 0.75 * (events["pump_stop"] - begin)) & (t <= events["pump_stop"])
        return float(np.mean(torque[late]))
    if "hold_start" in events:
        return float(np.interp(events["hold_start"], t, torque))
    return float(np.median(torque))


# -- the knob ------------------------------------------------------------------------------------
@functools.lru_cache(maxsize=4)
def knob(actuator: str = KNOB_ACTUATOR):
    """The knob model, Table II and HHC tables identified from the model's own sweeps (once per actuator set).

    ``actuator``: a built-in actuator parameter set's name (``mrf_knob``, ``mrf_knob_calibrated``) or a
    TOML file's path; the mechanisms its ``[mechanisms]`` table names are switched on.
    """
    plant = load_actuator_model(actuator)
    parameters = load_hhc_parameters(KNOB_CONTROLLER).values
    tables = identify_tables(model_sweeps(plant), torque_min_Nmm=parameters.torque_min_Nmm, source="model sweeps")
    return plant, parameters, tables


def check_controller(name) -> str:
    """``name`` if it is one of the knob's controllers (``hhc``, ``ffpi``, ``pid``), else a ParameterError."""
    if name not in CONTROLLERS:
        raise ParameterError(f"controller must be one of {', '.join(CONTROLLERS)}, got {name!r}")
    return name


@functools.lru_cache(maxsize=12)
def knob_controller(name: str, actuator: str = KNOB_ACTUATOR) -> Controller:
    """``hhc``, ``ffpi`` or ``pid`` for the knob model; baseline gains tuned once per actuator set."""
    check_controller(name)
    plant, parameters, tables = knob(actuator)
    gains = None if name == "hhc" else tune(name, plant, parameters, tables).gains
    return make_controller(name, parameters, tables, gains)


@functools.lru_cache(maxsize=12)
def closed_loop(controller: str, actuator: str = KNOB_ACTUATOR) -> tuple[ClosedLoop, float]:
    """The controller on the knob model, and the loop's bandwidth [Hz] from a 60→240 N·mm step."""
    loop = ClosedLoop(knob_controller(controller, actuator), knob(actuator)[0])
    step = np.concatenate([np.full(500, 60.0), np.full(1000, 240.0)])
    run = loop.simulate(step, seed=None, engine="compiled")
    t90 = metrics.step_metrics(run.t_s, run.T_ref_Nmm, run.T_Nmm).response_time_s
    return loop, math.log(10.0) / (2.0 * math.pi * t90)


# -- render ------------------------------------------------------------------------------------
def prepare_reference(case: Case, controller: str = "hhc",
                      thresholds: perception.Thresholds = perception.Thresholds(), actuator: str = KNOB_ACTUATOR):
    """Tissue signal, torque reference and the checks that need no closed loop (range, features, feasibility)."""
    tissue = tissue_signal(case)
    reference = torque_reference(case, tissue)
    _, parameters, _ = knob(actuator)
    _, bandwidth = closed_loop(controller, actuator)
    slew_limited_rate = parameters.slew_rate_per_s * (reference.scaling.torque_high_Nmm
                                                      - reference.scaling.torque_low_Nmm)
    checks = [perception.range_check(reference.torque_Nmm, reference.clipped_samples,
                                     reference.scaling.torque_low_Nmm, reference.scaling.torque_high_Nmm,
                                     reference.clipped_max_Nmm)]
    checks += [perception.feature_check(feature, thresholds) for feature in features(tissue, reference)]
    checks.append(perception.feasibility_check(reference.t_s, reference.torque_Nmm, bandwidth, slew_limited_rate))
    return tissue, reference, checks


def render_case(case: Case, out_dir: Path, *, controller: str | None = None, force: bool = False,
                seed: int = 0, thresholds: perception.Thresholds = perception.Thresholds(),
                actuator: str = KNOB_ACTUATOR) -> Rendering:
    """Render one case and write reference.csv, closed_loop.csv, report.json and figure.png.

    All four files appear together or, if anything fails or the run is interrupted, none.
    """
    out_dir = Path(out_dir)
    io.refuse_overwrite([out_dir / name for name in RENDER_OUTPUTS], force)
    rendering = compute_case(case, controller=controller, seed=seed, thresholds=thresholds, actuator=actuator)
    with atomic.outputs() as staging:
        _write(staging.folder(out_dir), rendering)
    return _written(rendering, out_dir)


def compute_case(case: Case, *, controller: str | None = None, seed: int = 0,
                 thresholds: perception.Thresholds = perception.Thresholds(),
                 actuator: str = KNOB_ACTUATOR) -> Rendering:
    """Render one case on the knob model without writing anything (``files`` is empty)."""
    started = time.perf_counter()
    controller = check_controller(controller or case.controller)
    tissue, reference, checks = prepare_reference(case, controller, thresholds, actuator)
    _say(f"[{case.name}] tissue model, reference and checks: {reference.t_s.size} samples at 1 kHz "
         f"({time.perf_counter() - started:.1f} s)")
    loop, bandwidth = closed_loop(controller, actuator)
    run = loop.simulate(reference.torque_Nmm, seed=seed, engine="compiled")
    _say(f"[{case.name}] closed loop ({controller}) done ({time.perf_counter() - started:.1f} s)")
    checks.append(perception.fidelity_check(run.T_ref_Nmm, run.T_Nmm, thresholds))
    report = _report(case, controller, tissue, reference, run, checks, bandwidth, time.perf_counter() - started)
    report["actuator"] = {"parameter_set": str(actuator), "file": str(actuator_parameters.resolve(actuator)),
                          "mechanisms": sorted(loop.plant.mechanisms)}
    report["provenance"] = provenance(inputs=case_inputs(case, actuator), parameters=case_parameters(case), seed=seed)
    return Rendering(case, tissue, reference, run, checks, report, ())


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


def _write(out_dir: Path, rendering: Rendering) -> None:
    """The four files of a rendering into ``out_dir`` (a staging folder)."""
    case, tissue, reference, run = rendering.case, rendering.tissue, rendering.reference, rendering.closed_loop
    columns = {"t_s": reference.t_s, "model_t_s": reference.model_t_s}
    if case.kind == "needle":
        columns["F_N"] = np.interp(reference.model_t_s, tissue.t_s, tissue.force_N)
    else:
        columns["p_Pa"] = np.interp(reference.model_t_s, tissue.t_s, tissue.pressure_Pa)
        if tissue.force_N is not None:
            columns["F_N"] = np.interp(reference.model_t_s, tissue.t_s, tissue.force_N)
    columns.update(T_ref_Nmm=reference.torque_Nmm, phase=reference.phase)
    loop, _ = closed_loop(rendering.report["controller"]["name"], rendering.report["actuator"]["parameter_set"])
    loop_columns = [*CLOSED_LOOP_COLUMNS, *[c for c in loop.controller.outputs if c != "alpha"]]
    io.write_csv(out_dir / "reference.csv", pd.DataFrame(columns))
    io.write_csv(out_dir / "closed_loop.csv", run[loop_columns])
    (out_dir / "report.json").write_text(json.dumps(rendering.report, indent=2))
    plots.render_figure(out_dir / "figure.png", case, tissue, reference, run, rendering.checks)


def render_family(cases: list[Case], out_dir: Path, *, controller: str | None = None, force: bool = False,
                  seed: int = 0, thresholds: perception.Thresholds = perception.Thresholds(),
                  actuator: str = KNOB_ACTUATOR):
    """Render several cases into out_dir/NAME/ and compare them in one figure and table.

    Every file of the family (each case's four, family.csv and family.png) appears together
    or, if anything fails or the run is interrupted, none.
    """
    out_dir = Path(out_dir)
    if len(cases) < 2:
        raise ParameterError(f"a family compares at least two cases, got {len(cases)}")
    names = [case.name for case in cases]
    repeated = sorted({name for name in names if names.count(name) > 1})
    if repeated:
        raise ParameterError(f"case(s) {repeated} named more than once in one family")
    io.refuse_overwrite([out_dir / "family.csv", out_dir / "family.png"]
                        + [out_dir / name / output for name in names for output in RENDER_OUTPUTS], force)
    renderings = [compute_case(case, controller=controller, seed=seed, thresholds=thresholds, actuator=actuator)
                  for case in cases]
    plateaus = [rendering.report["plateau_Nmm"] for rendering in renderings]
    check = perception.discriminability_check(names, plateaus, thresholds)
    table = pd.DataFrame({
        "case": names, "plateau_Nmm": plateaus,
        "rmse_Nmm": [rendering.report["tracking"]["rmse_Nmm"] for rendering in renderings],
        "verdict": [rendering.report["verdict"] for rendering in renderings],
    })
    with atomic.outputs() as staging:
        folder = staging.folder(out_dir)
        for rendering in renderings:
            (folder / rendering.case.name).mkdir()
            _write(folder / rendering.case.name, rendering)
        io.write_csv(folder / "family.csv", table)
        plots.family_figure(folder / "family.png", renderings, check)
    renderings = [_written(rendering, out_dir / rendering.case.name) for rendering in renderings]
    return renderings, check, [out_dir / "family.csv", out_dir / "family.png"]
