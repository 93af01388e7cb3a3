"""``bio2haptic stream CASE --interactive``: configure the rig's tissue step, record the session, report it.

The host checks the case's parameter vector (each value in its range, the tissue it
describes valid), sends it in CONFIGURE, lets the rig run for the session's length with the
watchdog's heartbeat, and records the interactive telemetry (θ, ω, z or V, F or p, phase,
T_ref, T, α). Then it reports the session as ``play`` reports a simulation: the interactive
step is replayed offline on the recorded knob motion and torque readings, which gives the
quantities telemetry does not carry (the passivity split, the commanded torque), and the
same passivity summary, perceptual checks and figure follow. ``replay_agreement`` says how
closely the replay reproduces the rig's own duty (the recording holds float32 values).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd

from kernel.validation import ParameterError

from .. import atomic, io
from ..cases import Case
from ..knob import KNOB_ACTUATOR, knob_files
from ..provenance import provenance
from ..tissue import case_files, case_parameters
from . import protocol as p
from .client import INTERACTIVE_COLUMNS, stream

REPORT_FILES = ("report.json", "figure.png")
MAX_SECONDS = 600.0


def check_seconds(seconds: float) -> float:
    """The interactive session's length, checked.

    Parameters
    ----------
    seconds : float
        Session length [s], in (0, ``MAX_SECONDS``].

    Returns
    -------
    float
        ``seconds`` as a float.

    Raises
    ------
    ParameterError
        If it is not a finite number in that range.
    """
    if not (isinstance(seconds, (int, float)) and math.isfinite(seconds) and 0.0 < seconds <= MAX_SECONDS):
        raise ParameterError(f"--seconds must be a session length in (0, {MAX_SECONDS:g}] s, got {seconds}")
    return float(seconds)


def configure_message(interactive) -> bytes:
    """The CONFIGURE payload of the case: its vector checked here first (ranges, and the tissue built from it)."""
    values = interactive.check_parameters(interactive.parameter_vector())
    return p.configure_payload(p.MODES[interactive.mode], p.layout_id(interactive.parameters), values)


def stream_interactive(case: Case, url: str, key: bytes, record: Path, out_dir: Path, *, seconds: float,
                       actuator: str = KNOB_ACTUATOR, force: bool = False, **stream_options):
    """Configure, run and record an interactive session; write report.json and figure.png (all or none).

    Returns (the stream's result, the report)."""
    from ..interactive import play

    interactive = play.interactive_for(case, actuator)  # a case without [interactive] is refused here
    samples = int(round(check_seconds(seconds) / interactive.dt_s))
    io.refuse_overwrite([Path(out_dir) / name for name in REPORT_FILES], force)
    result = stream(np.zeros(samples), url, key, record, configure=configure_message(interactive),
                    mode=interactive.mode, **stream_options)
    table = session_table(interactive, pd.read_csv(record) if Path(record).suffix.lower() == ".csv"
                          else _read_tdms(record))
    report = {"case": play.case_summary(case), "mapping": play.mapping(interactive),
              "rig": {"url": url, "samples_sent": result.samples_sent, "samples_received": result.samples_received,
                      "reason": p.REASONS.get(result.rig_reason, result.rig_reason),
                      "dropped": dict(zip(("auth", "replay", "malformed", "other"), result.dropped_by_rig)),
                      "recording": str(record)},
              "replay_agreement": _agreement(table),
              **play.rendering_summary(case, interactive, table, actuator),
              "provenance": provenance(inputs={**case_files(case), **knob_files(actuator)},
                                       parameters=case_parameters(case), seed=0)}
    with atomic.outputs() as staging:
        folder = staging.folder(Path(out_dir))
        (folder / "report.json").write_text(json.dumps(report, indent=2))
        play.figure(folder / "figure.png", play.Play(case, None, table, report))
    report["files"] = [str(record), *(str(Path(out_dir) / name) for name in REPORT_FILES)]
    return result, report


def _read_tdms(path: Path) -> pd.DataFrame:
    from nptdms import TdmsFile

    group = TdmsFile.read(path)["telemetry"]
    return pd.DataFrame({channel.name: channel[:] for channel in group.channels()})


def session_table(interactive, recording: pd.DataFrame) -> pd.DataFrame:
    """The recording with the step's other outputs, replayed on its θ, ω and torque readings (play's columns).

    The step at sample k read the sensor at the start of its period: the torque recorded for
    sample k − 1 (0 before the first).
    """
    if recording.empty:
        raise ParameterError("the rig sent no telemetry: nothing to report")
    theta, omega = recording["theta_rad"].to_numpy(float), recording["omega_rad_s"].to_numpy(float)
    measured = recording["T_Nmm"].to_numpy(float)
    read = np.concatenate([[0.0], np.nan_to_num(measured[:-1])])
    replayed = interactive.replay(theta, omega, read)
    table = pd.DataFrame(replayed)
    table.insert(0, "t_s", recording["t_s"].to_numpy(float))
    table["theta_rad"], table["omega_rad_s"] = theta, omega
    table["T_Nmm"] = table["T_shaft_Nmm"] = measured  # the sensor: what the hand felt at the shaft
    table["alpha_rig"], table["T_ref_rig_Nmm"] = recording["alpha"].to_numpy(float), recording["T_ref_Nmm"].to_numpy()
    table["hand_eq_rad"] = table["hand_Nmm"] = np.nan  # the hand is the operator's own: not known to the host
    table["phase"] = interactive.phase_names(np.clip(replayed["phase"], 0, None))
    for name in INTERACTIVE_COLUMNS[interactive.mode][2:4]:
        table[f"{name}_rig"] = recording[name].to_numpy(float)
    return table


def _agreement(table: pd.DataFrame) -> dict:
    difference = np.abs(table["alpha"].to_numpy() - table["alpha_rig"].to_numpy())
    return {"max_duty_difference": float(np.nanmax(difference)), "median_duty_difference": float(np.nanmedian(
        difference)), "note": "the step replayed on the recorded (float32) knob motion and torque readings, "
            "against the duty the rig applied"}
