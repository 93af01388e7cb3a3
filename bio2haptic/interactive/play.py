"""``bio2haptic play``: the virtual operator turns the knob; the interactive step renders the tissue.

Each control period (1 ms):

1. the interactive step (rig side) reads θ, ω and the torque sensor and commands the duty α;
2. the actuator model gives the brake's torque capacity T_c at that duty (its Bingham
   torque at the current speed, evaluated at no less than the slip speed 5·ω_ε where the
   yield torque is fully developed);
3. the operator's hand gives its torque τ_h;
4. knob and hand move as one inertia J against the brake, stepped with Karnopp's stick-slip
   rule (Karnopp 1985, J Dyn Syst Meas Control 107:100): if the brake can stop the knob
   within the period (|J·ω + dt·τ_h| ≤ dt·T_c) it sticks and transmits just what holds it,
   else it slips and transmits T_c against the motion. The sensor reads the transmitted
   torque plus the actuator model's sensor error (lag, noise, quantisation).

All four are one step function (:mod:`.world`), rolled over blocks of samples in generated C;
the plain loop it replaced is kept as the reference (``engine="python"``).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from tissue_models.infusion import InfusionModel
from tissue_models.needle import NeedleModel, load_needle_parameters
from kernel.validation import ParameterError

from .. import atomic, io
from ..cases import Case
from ..knob import KNOB_ACTUATOR, knob_files, load_knob
from ..provenance import provenance
from ..tissue import case_files, case_infusion_parameters, case_parameters, case_scaling
from . import checks, world
from .operator import DEFAULT_OPERATOR, DEFAULT_OPERATORS, PROGRAMS, Operator, load_operator
from .operator import PARAMETER_DIR as OPERATOR_DIR
from .step import InteractiveNeedle, NeedleDriver
from .syringe import InteractiveSyringe, SyringeDriver

PLAY_OUTPUTS = ("play.csv", "report.json", "figure.png")
COLUMNS = {"needle": ("t_s", "theta_rad", "omega_rad_s", "z_m", "F_N", "T_ref_Nmm", "T_Nmm", "alpha", "phase",
                      "unrenderable"),
           "syringe": ("t_s", "theta_rad", "omega_rad_s", "V_m3", "p_Pa", "T_ref_Nmm", "T_Nmm", "alpha", "phase",
                       "unrenderable")}
INTENT_OF_MODE = {"needle": "depth", "syringe": "plunger"}  # the program intent each mode takes (or torque)


@dataclass(frozen=True, eq=False)
class Play:
    """The result of :func:`play_case`.

    Attributes
    ----------
    case : Case
    operator : Operator
    table : pandas.DataFrame
        One row per 1 ms control period: knob angle [rad], depth or plunger [m], tissue force
        [N] or pressure [Pa], torques [N mm] and more (``play.csv``).
    report : dict
        Passivity, perceptual checks and timing (``report.json``).
    files : tuple of Path
        The files written.
    """

    case: Case
    operator: Operator
    table: pd.DataFrame  # one row per control period: COLUMNS[mode] and more
    report: dict
    files: tuple[Path, ...] = ()


def interactive_for(case: Case, actuator: str = KNOB_ACTUATOR, mechanisms=None):
    """The interactive step (needle or syringe driver) of a case with an ``[interactive]`` table, on the knob's
    HHC; ``mechanisms`` overrides a syringe case's infusion mechanisms."""
    if case.interactive is None:
        raise ParameterError(f"case {case.name!r} has no [interactive] table (mode, lead_mm_per_turn, z0_m or "
                             "syringe); see docs/interactive.md")
    plant, controller, tables = load_knob(actuator)
    if case.interactive["mode"] == "syringe":
        chosen = mechanisms if mechanisms is not None else case.mechanisms
        parameters = case_infusion_parameters(case)
        model = InfusionModel(parameters) if chosen is None else InfusionModel(parameters, mechanisms=chosen)
        return InteractiveSyringe(model, SyringeDriver.from_case(case.interactive), case_scaling(case), controller,
                                  tables, plant.dt_s)
    parameters = load_needle_parameters(case.needle_parameters).values
    model = NeedleModel(parameters) if case.needle_mechanisms is None else NeedleModel(
        parameters, mechanisms=case.needle_mechanisms)
    return InteractiveNeedle(model, NeedleDriver.from_case(case.interactive), case_scaling(case), controller, tables,
                             plant.dt_s)


ENGINES = ("compiled", "casadi", "python")


def simulate(case: Case, operator: Operator, *, actuator: str = KNOB_ACTUATOR, seed: int = 0,
             engine: str = "compiled") -> Play:
    """The operator turning the knob through the case's tissue, without writing anything.

    ``engine``: ``compiled`` (the whole period as one step, rolled in generated C; CasADi's
    virtual machine without a C compiler), ``casadi`` (the same on the virtual machine) or
    ``python`` (the reference loop, :func:`world.reference_loop`).
    """
    if engine not in ENGINES:
        raise ParameterError(f"engine must be one of {list(ENGINES)}, got {engine!r}")
    started = time.perf_counter()
    interactive = interactive_for(case, actuator)
    if operator.intent.kind in PROGRAMS and operator.intent.kind != INTENT_OF_MODE[interactive.mode]:
        raise ParameterError(f"the {interactive.mode} driver takes an operator with a "
                             f"{INTENT_OF_MODE[interactive.mode]!r} or 'torque' intent, got {operator.intent.kind!r} "
                             f"({operator.path})")
    plant = load_knob(actuator).plant
    dt = plant.dt_s
    samples = int(round(operator.duration_s() / dt)) + 1
    if samples > 600_001:
        raise ParameterError(f"the operator's program lasts {operator.duration_s():g} s; play simulates at most 600 s")
    t = np.arange(samples) * dt
    noise = np.random.default_rng(seed).standard_normal(samples)
    if engine == "python":
        rows = world.reference_loop(interactive, plant, operator, t, noise)
    else:
        rows = world.World(interactive, plant, operator, compiled=engine == "compiled").run(t, noise)
    seconds = time.perf_counter() - started
    outputs = interactive.outputs
    table = pd.DataFrame(rows[:, :len(outputs)], columns=list(outputs))
    table.insert(0, "t_s", t)
    for index, name in enumerate(world.MOTION):
        table[name] = rows[:, len(outputs) + index]
    table["phase"] = interactive.phase_names(table["phase"])
    table["operator"] = world.mode_names(rows[:, -1])
    report = _report(case, operator, interactive, table, actuator, seed, seconds)
    report["engine"] = engine
    return Play(case, operator, table, report)


def _intervals(t, flag) -> list[list[float]]:
    edges = np.flatnonzero(np.diff(np.concatenate([[0], flag.astype(int), [0]])))
    return [[float(t[begin]), float(t[end - 1])] for begin, end in zip(edges[::2], edges[1::2])]


def passivity(interactive, table) -> dict:
    """How much of the tissue's torque a brake could not render, and where (docs/interactive.md)."""
    t = table["t_s"].to_numpy()
    dt = float(t[1] - t[0])
    reference_part = table["T_ref_Nmm"].to_numpy() - interactive.scaling.torque_low_Nmm
    unrenderable = table["unrenderable_Nmm"].to_numpy()
    flag = table["unrenderable"].to_numpy() > 0.5
    phases = table["phase"].to_numpy()
    by_phase = {str(name): float(unrenderable[phases == name].sum() * dt) for name in np.unique(phases[flag])}
    total = float(reference_part.sum() * dt)
    intervals = _intervals(t, flag)
    return {
        "unrenderable_share": (float(unrenderable.sum() * dt) / total) if total > 0 else 0.0,
        "unrenderable_Nmm_s": float(unrenderable.sum() * dt), "reference_tissue_Nmm_s": total,
        "unrenderable_samples": int(flag.sum()), "samples": int(flag.size),
        "by_phase_Nmm_s": by_phase, "intervals_s": intervals[:50], "intervals_total": len(intervals),
        "definition": "share of the tissue part of the reference (T_ref - T_lo, integrated over time) that a "
                      "brake cannot render: all of it where the force or pressure would aid the motion, and at "
                      "rest the "
                      "part the hand does not push against (docs/interactive.md)",
    }


def rendering_summary(case, interactive, table, actuator) -> dict:
    """The report's parts that depend on the session's table only: passivity, checks, motion, tracking."""
    t = table["t_s"].to_numpy()
    dt = float(t[1] - t[0])
    phases = table["phase"].to_numpy()
    moving = table["feedback_gated"].to_numpy() < 0.5
    error = np.abs(table["T_Nmm"].to_numpy()) - table["T_cmd_Nmm"].to_numpy()
    return {
        "passivity": passivity(interactive, table),
        "checks": [*_mode_checks(case, interactive, table, actuator), checks.rendering_fidelity(table)],
        "motion": {**_motion(interactive, table),
                   "phases_s": {str(name): float(np.sum(phases == name) * dt) for name in np.unique(phases)}},
        "tracking_while_moving": {"rmse_Nmm": float(np.sqrt(np.mean(error[moving] ** 2))) if moving.any() else None},
    }


def case_summary(case) -> dict:
    """The case's name, title, file and sources, for a report."""
    return {"name": case.name, "title": case.title, "file": str(case.path) if case.path else None,
            "sources": list(case.sources)}


def _report(case, operator, interactive, table, actuator, seed, seconds) -> dict:
    t = table["t_s"].to_numpy()
    dt = float(t[1] - t[0])
    return {
        "case": case_summary(case),
        "mapping": mapping(interactive),
        "operator": {"file": str(operator.path), "intent": operator.intent.kind,
                     "hand": {name: getattr(operator.hand, name) for name in operator.hand.__dataclass_fields__}},
        **rendering_summary(case, interactive, table, actuator),
        "simulated_s": float(t[-1] + dt), "runtime_s": seconds, "real_time_factor": float((t[-1] + dt) / seconds),
        "actuator": str(actuator),
        "provenance": provenance(inputs={**case_files(case), **knob_files(actuator),
                                         "operator": operator.path or OPERATOR_DIR / f"{DEFAULT_OPERATOR}.toml"},
                                 parameters=case_parameters(case), seed=seed),
    }


def mapping(interactive) -> dict:
    """How the knob drives the tissue (mode, lead, syringe bore or needle z0, scaling), for a report."""
    driver, lead_mm = interactive.driver, interactive.driver.lead_m_per_turn * 1e3
    if interactive.mode == "syringe":
        return {"mode": "syringe", "lead_mm_per_turn": lead_mm, "syringe_bore_mm": driver.bore_m * 1e3,
                "plunger_area_mm2": driver.plunger_area_m2 * 1e6, "uL_per_turn": driver.m3_per_rad * 2e9 * np.pi,
                "description": "V = A*lead*theta/(2 pi), Q = A*lead*omega/(2 pi)",
                "mechanisms": sorted(interactive.model.mechanisms), "scaling": interactive.scaling.describe()}
    return {"mode": "needle", "lead_mm_per_turn": lead_mm, "z0_m": driver.z0_m,
            "description": "z = z0 + lead*theta/(2 pi), v = lead*omega/(2 pi)",
            "scaling": interactive.scaling.describe()}


def _motion(interactive, table) -> dict:
    if interactive.mode == "syringe":
        return {"infused_m3": float(table["V_m3"].iloc[-1]), "max_flow_m3_s": float(table["Q_m3_s"].max()),
                "max_pressure_Pa": float(table["p_Pa"].max()), "backflow_m3": float(table["backflow_m3"].iloc[-1])}
    return {"max_depth_m": float(table["z_m"].max()), "max_force_N": float(table["F_N"].max()),
            "max_speed_m_s": float(table["v_m_s"].abs().max())}


def _mode_checks(case, interactive, table, actuator) -> list[dict]:
    if interactive.mode == "needle":
        return [checks.puncture_check(table)]
    sealed = None
    if "backflow" in interactive.model.mechanisms:  # the same knob motion against a sealed track
        without = interactive_for(case, actuator, sorted(interactive.model.mechanisms - {"backflow"}))
        sealed = without.replay(table["theta_rad"], table["omega_rad_s"], table["T_Nmm"])["T_ref_Nmm"]
    return [checks.pressure_rise_check(table), checks.give_way_check(table, sealed)]


def play_case(case: Case, out_dir: Path, *, operator: str | Path | None = None, force: bool = False,
              seed: int = 0, actuator: str = KNOB_ACTUATOR) -> Play:
    """Simulate the interaction and write play.csv, report.json and figure.png, all or none.

    ``operator`` defaults to the mode's operator (:data:`DEFAULT_OPERATORS`)."""
    out_dir = Path(out_dir)
    if operator is None:
        operator = DEFAULT_OPERATORS[case.interactive["mode"] if case.interactive else "needle"]
    io.refuse_overwrite([out_dir / name for name in PLAY_OUTPUTS], force)
    played = simulate(case, load_operator(operator), actuator=actuator, seed=seed)
    with atomic.outputs() as staging:
        folder = staging.folder(out_dir)
        io.write_csv(folder / "play.csv", played.table[list(COLUMNS[played.report["mapping"]["mode"]])])
        (folder / "report.json").write_text(json.dumps(played.report, indent=2))
        figure(folder / "figure.png", played)
    files = tuple(out_dir / name for name in PLAY_OUTPUTS)
    played.report["files"] = [str(path) for path in files]
    return Play(played.case, played.operator, played.table, played.report, files)


def figure(path: Path, played: Play) -> None:
    """Write :func:`draw_play` as a PNG to ``path``."""
    draw_play(played).savefig(path, dpi=110)


def draw_play(played: Play):
    """Operator motion, depth (or infused volume) and phases, force (or pressure), torque (rendered,
    reference, unrenderable)."""
    from ..plots import PHASE_COLOURS, new_figure

    table = played.table
    t = table["t_s"].to_numpy()
    fig, axes = new_figure(4, 1, figsize=(9, 10), sharex=True)
    axes[0].plot(t, table["theta_rad"], label="knob angle θ")
    axes[0].plot(t, table["hand_eq_rad"], "--", label="hand equilibrium")
    axes[0].set_ylabel("angle [rad]")
    twin = axes[0].twinx()
    twin.plot(t, table["hand_Nmm"], color="tab:gray", lw=0.8, label="hand torque")
    twin.set_ylabel("hand torque [N mm]")
    lines = axes[0].get_lines() + twin.get_lines()  # one legend for both scales
    axes[0].legend(lines, [line.get_label() for line in lines], loc="upper left", fontsize=8)
    syringe = played.report["mapping"]["mode"] == "syringe"
    axes[1].plot(t, 1e9 * table["V_m3"] if syringe else 1e3 * table["z_m"], color="k")
    phases = table["phase"].to_numpy()
    for name, colour in PHASE_COLOURS.items():
        inside = phases == name
        if inside.any():
            axes[1].fill_between(t, 0, 1, where=inside, color=colour, alpha=0.2, transform=axes[1].get_xaxis_transform(),
                                 label=name)
    axes[1].set_ylabel("infused volume V [uL]" if syringe else "depth z [mm]")
    axes[1].legend(loc="upper right", fontsize=8)
    axes[2].plot(t, 1e-3 * table["p_Pa"] if syringe else table["F_N"], color="tab:blue")
    axes[2].set_ylabel("tip pressure p [kPa]" if syringe else "needle force F [N]")
    if syringe and (table["phase"] == "backflow").any():
        axes[2].fill_between(t, 0, 1, where=(table["phase"] == "backflow").to_numpy(), color="tab:olive", alpha=0.2,
                             transform=axes[2].get_xaxis_transform(), label="track open (backflow)")
        axes[2].legend(loc="upper right", fontsize=8)
    axes[3].plot(t, table["T_ref_Nmm"], label="reference (tissue)", color="tab:orange")
    axes[3].plot(t, np.abs(table["T_Nmm"]), label="rendered |T| (sensor)", color="tab:blue", lw=0.8)
    flag = table["unrenderable"].to_numpy() > 0.5
    axes[3].fill_between(t, 0, 1, where=flag, color="tab:red", alpha=0.15, transform=axes[3].get_xaxis_transform(),
                         label="unrenderable (active)")
    axes[3].set_ylabel("torque [N mm]")
    axes[3].set_xlabel("time [s]")
    axes[3].legend(loc="upper right", fontsize=8)
    share = played.report["passivity"]["unrenderable_share"]
    summary = ", ".join(f"{check['name']} {check['status']}" for check in played.report["checks"])
    fig.suptitle(f"{played.case.name}: interactive {'syringe' if syringe else 'needle'} driver — unrenderable "
                 f"share {100 * share:.1f} %\n{summary}", fontsize=9)
    return fig
