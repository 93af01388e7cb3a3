"""The tissue side of a case: its parameter sets, its tissue signal by kind, its torque reference.

An infusion case gives the tip pressure p(t) of the infusion model, a needle case the
axial force F(t) of the needle model, a procedure both (insertion, a hold with the pump
program, retraction). The torque reference scales the signal into the knob's range; the
features are the salient changes a surgeon should feel, read at the model's event times.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from kernel.validation import ParameterError, check_known_keys
from tissue_models.infusion import InfusionModel, InfusionParameters
from tissue_models.needle import NeedleModel, NeedleMotion, load_needle_parameters
from tissue_models.parameter_sets import load_parameter_set, resolve
from tissue_models.schedules import FlowSchedule

from . import perception
from .cases import Case
from .reference import Scaling, TorqueReference, make_reference

INFUSION_SAMPLE_S = 0.5  # the infusion model is smooth: solved at 2 Hz, then resampled to 1 kHz
DEFAULT_PRESSURE_GAIN = 56.0  # N·mm per kPa: 5 kPa fills 20-300 N·mm; the paper's three cases keep their ratios
DEFAULT_FORCE_GAIN = 100.0  # x (F·50 mm): 0.05 N of brain needle force -> 250 N·mm above T_lo


@dataclass(frozen=True, eq=False)
class TissueSignal:
    """A tissue model's output for a case, on model time.

    Attributes
    ----------
    t_s : numpy.ndarray
        Model time [s].
    pressure_Pa, force_N : numpy.ndarray or None
        Cannula-tip pressure [Pa] (infusion) and needle force [N] (needle); None when the
        kind has no such signal.
    phase : numpy.ndarray of str
        Phase labels per sample.
    events : dict
        Event name -> model time [s].
    """

    t_s: np.ndarray
    pressure_Pa: np.ndarray | None
    force_N: np.ndarray | None
    phase: np.ndarray
    events: dict  # name -> model time [s]


# -- tissue ----------------------------------------------------------------------------------
def case_infusion_parameters(case: Case) -> InfusionParameters:
    """The case's infusion parameter set with its overrides applied."""
    loaded = load_parameter_set(case.infusion_parameters, InfusionParameters).values
    check_known_keys(f"case {case.name!r}: parameter override", case.overrides,
                     {f.name for f in dataclasses.fields(InfusionParameters)})
    return dataclasses.replace(loaded, **case.overrides)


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


def case_files(case: Case) -> dict:
    """The files a case's tissue signal reads: the case and its parameter sets."""
    files = {"case": case.path}
    if case.kind != "needle":
        files["infusion_parameters"] = resolve(case.infusion_parameters)
    if case.kind != "infusion":
        files["needle_parameters"] = resolve(case.needle_parameters)
    return files


def _infusion(case: Case, after_s: float = 0.0) -> tuple[np.ndarray, np.ndarray, float]:
    """(t [s], tip pressure [Pa], pump stop [s]) of the case's program, followed by ``after_s`` of the pump off."""
    parameters = case_infusion_parameters(case)
    schedule = FlowSchedule.from_program(case.program + (((after_s, 0.0, 0.0),) if after_s > 0.0 else ()))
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
    program_s = float(sum(duration for duration, _, _ in case.program))
    needle = _needle(case, hold_extra_s=program_s)
    events = _needle_events(needle)
    begin = events["hold_start"]
    # the cavity relaxes on, pump off, while the tip is in the tissue (the hold's rest, the retraction);
    # once the tip is out (z <= 0 below the surface) it reads 0. It read 0 from the program's end, a
    # 1.4 kPa step with the needle still in the tissue.
    infusion_t, pressure, stop = _infusion(case, after_s=float(needle.t_s[-1]) - begin - program_s)
    local = needle.t_s - begin
    during = (local >= 0.0) & (local <= program_s)
    tip_pressure = np.where((local >= 0.0) & (needle.z_m > 0.0), np.interp(local, infusion_t, pressure), 0.0)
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
    """The scaling from a case's tissue signal to torque, from its ``[scaling]`` table.

    Parameters
    ----------
    case : Case

    Returns
    -------
    Scaling
        Mode, signal (``force`` or ``pressure``), gain [N mm per kPa or per N] and the shared
        signal range, if the case gives one.

    Raises
    ------
    ParameterError
        A procedure case with a mode other than ``physical``, or a malformed ``range``.
    """
    mode = case.scaling.get("mode", "physical")
    if case.kind == "procedure" and mode != "physical":
        raise ParameterError(f"case {case.name!r}: a procedure renders force and pressure together, so its "
                             "scaling mode must be 'physical'")
    signal = "force" if case.kind == "needle" else "pressure"
    default = DEFAULT_FORCE_GAIN if signal == "force" else DEFAULT_PRESSURE_GAIN
    shared = case.scaling.get("range")
    if shared is not None and (not isinstance(shared, (list, tuple)) or len(shared) != 2):
        raise ParameterError(f"case {case.name!r} [scaling]: range must be [low, high] of the {signal} "
                             f"[{'N' if signal == 'force' else 'Pa'}], got {shared!r}")
    return Scaling(mode=mode, signal=signal, gain=float(case.scaling.get("gain", default)),
                   signal_range=tuple(shared) if shared is not None else None)


def torque_reference(case: Case, tissue: TissueSignal) -> TorqueReference:
    """The torque reference [N mm] of a case's tissue signal, with the case's scaling and playback.

    Parameters
    ----------
    case : Case
    tissue : TissueSignal

    Returns
    -------
    TorqueReference
        A procedure case maps force and pressure together, both with physical gains.
    """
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
        lasts = ("until the torque regains 95 % of its level before the drop" if recovered.size else
                 "to the end: the torque never regains 95 % of its level before the drop")
        found.append(perception.Feature("puncture drop", peak_time / scale, at(peak_time - 1e-3), low,
                                        max(lasting, 0.3) / scale, lasts))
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
