"""Command line: argument parsing and printing only; the work is in the library.

Each command imports the library it needs when it runs, so ``bio2haptic --version`` and
``bio2haptic cases`` answer without loading the numerical stack.

The module is long (about 480 lines) because it declares every rendering and diagnosis
command's arguments and help texts; the rig, batch and tool commands are in their own modules.
"""

from __future__ import annotations

import argparse
import difflib
import dataclasses
import os
import re
import select
import signal
import sys
import textwrap
from pathlib import Path

from . import cli_batch, cli_rig, cli_tools, interrupts, progress
from .cli_common import check_actuator, check_seed, joined_negative_windows, time_window
from .cases import Case, load_case
from .control.registry import CONTROLLER_NAMES
from .kinds import KINDS
from .provenance import package_version


DESCRIPTION = ("Tissue models of brain surgery (needle insertion, intracerebral infusion) rendered as torque on an "
               "MR-fluid haptic knob: torque references with perceptual checks, the knob's controllers and model, the "
               "live rig, and the diagnosis of recordings.")
EPILOG = """start here:
  bio2haptic cases                         the clinical-demo case library
  bio2haptic render infusion_medium        a case through the whole chain: files, report, figure
  bio2haptic example-data examples         recordings to try identify and diagnose on
  bio2haptic COMMAND --help                a command's options

docs: README.md and docs/ in the source distribution"""


class _Parser(argparse.ArgumentParser):
    """One-line usage errors, and ``--Q -1e-10`` read as a (bad) value, not as an option."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = re.compile(r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$")

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _build_parser() -> argparse.ArgumentParser:
    from kernel.validation import bounds_of
    from tissue_models.infusion_parameters import InfusionParameters
    from tissue_models.schedules import MAX_FLOW_M3_S

    parser = _Parser(prog="bio2haptic", description=textwrap.fill(DESCRIPTION, 79), epilog=EPILOG,
                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=f"%(prog)s {package_version()}")
    commands = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    render = commands.add_parser(
        "render",
        help="render cases (or an infusion given by --Q and --kappa) on the simulated knob",
        description="Tissue model -> torque reference in 20-300 N mm -> perceptual checks -> HHC on the actuator "
        "model. Writes reference.csv, closed_loop.csv, report.json and figure.png per case; several cases (or "
        "several --Q values) also give family.csv and family.png with the discriminability check.",
    )
    render.add_argument("cases", nargs="*", metavar="CASE", help="case names (see 'bio2haptic cases') or .toml files")
    render.add_argument("--family", metavar="NAME", help="the members of a family the case library declares, in "
                        "the order of the input they differ in (see 'bio2haptic cases families')")
    render.add_argument("--Q", type=float, nargs="+", metavar="M3_S",
                        help=f"pump flow rate(s) [m^3/s] of an infusion case, in (0, {MAX_FLOW_M3_S:g}], e.g. "
                        "1e-10 (6 uL/min; 1 uL/min = 1.667e-11 m^3/s)")
    render.add_argument("--kappa", type=float, nargs="+", metavar="M2",
                        help="tissue permeability(ies) at zero strain [m^2], in "
                        f"{bounds_of(InfusionParameters)['permeability_m2'].interval()}, e.g. 1e-17 (white matter)")
    render.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override one infusion parameter for --Q, e.g. --set youngs_modulus_Pa=1400 (repeatable)")
    render.add_argument("--params", default="brain_white_matter", metavar="NAME|FILE.toml",
                        help="infusion parameter set for --Q (default: brain_white_matter)")
    render.add_argument("--infuse-s", type=float, default=600.0, help="pump-on time for --Q [s] (default 600)")
    render.add_argument("--relax-s", type=float, default=600.0, help="time after the pump stops for --Q [s] (default 600)")
    render.add_argument("--playback-s", type=float, default=None,
                        help="render the whole procedure in this many seconds (default: 60 s for --Q, the case's own "
                        "setting otherwise)")
    render.add_argument("--controller", choices=CONTROLLER_NAMES, default=None,
                        help="controller on the knob (default: the case's, hhc)")
    render.add_argument("--seed", type=int, default=0, help="seed of the knob model's sensor noise (default 0)")
    render.add_argument("--family-scaling", choices=["log", "power", "normalized"], default=None,
                        help="a family: map every member with this perceptual scaling over the signal range they "
                        "share, so members a hand can tell apart stay apart (default: each case's own scaling)")
    render.add_argument("--actuator", default="mrf_knob", metavar="NAME|FILE.toml",
                      help="the knob's actuator parameter set: mrf_knob (default), mrf_knob_calibrated, or a file")
    render.add_argument("--out", type=Path, default=None, help="output folder (default: render_<case>; for several "
                        "cases render_<case>_<case>..., for --family render_<family>)")
    render.add_argument("--force", action="store_true", help="overwrite existing outputs")
    render.add_argument("--strict", action="store_true", help="exit code 1 when a case's verdict or the family's "
                        "discriminability check is 'fail' (the outputs are written all the same)")

    play = commands.add_parser(
        "play",
        help="simulate a virtual operator turning the knob through an interactive needle or syringe case",
        description="The knob's angle drives the needle depth or a syringe's plunger (the case's [interactive] "
        "table); the tissue force or tip pressure is rendered as brake torque by the HHC on the actuator model "
        "while a virtual hand (impedance, reaction time) follows its intent. Writes play.csv, report.json "
        "(passivity share, perceptual checks) and figure.png.",
    )
    play.add_argument("case", metavar="CASE", help="an interactive case name (e.g. needle_interactive) or .toml file")
    play.add_argument("--operator", default=None, metavar="NAME|FILE.toml",
                      help="the virtual operator: hand impedance and intent (default: hand_default for a needle "
                           "case, hand_syringe for a syringe case)")
    play.add_argument("--seed", type=int, default=0, help="seed of the knob model's sensor noise (default 0)")
    play.add_argument("--out", type=Path, default=None, help="output folder (default: play_<case>)")
    play.add_argument("--force", action="store_true", help="overwrite existing outputs")

    export = commands.add_parser(
        "export-c",
        help="write the HHC step (or a case's interactive step) as self-contained C99 for the real-time target",
        description="Generate hhc_core.c, hhc.h, hhc.c and example_main.c from the same definition as the Python "
        "controller, with the look-up tables and Table II parameters baked in. With --interactive CASE: the "
        "case's interactive step (tissue model, mapping, scaling, passivity, HHC) as interactive_core.c, "
        "interactive.h, interactive.c and example_main.c, the session's mapping and scaling a run-time vector.",
    )
    export.add_argument("--out", type=Path, default=None,
                        help="output folder (default hhc_c, or interactive_<case>_c with --interactive)")
    export.add_argument("--interactive", metavar="CASE", default=None,
                        help="export this interactive case's step instead of the HHC alone")
    export.add_argument("--tables", type=Path, default=None,
                        help="HHC tables from 'bio2haptic identify' (default: identified from the actuator model)")
    export.add_argument("--force", action="store_true", help="overwrite existing outputs")

    cli_rig.add_parsers(commands)

    cli_tools.add_cases(commands)

    identify = commands.add_parser(
        "identify",
        help="identify the HHC look-up tables from open-loop duty sweeps",
        description="Backbone, inverse look-up table and branch/rate compensation curves from full-range "
        "sinusoidal duty sweeps (CSV with t_s, alpha, T_Nmm), or from the actuator model with --model.",
    )
    identify.add_argument("recordings", nargs="*", type=Path, metavar="SWEEP.csv",
                          help="one recording per input frequency (e.g. 0.1, 0.5 and 1 Hz)")
    identify.add_argument("--model", action="store_true", help="sweep the actuator model instead of recordings")
    identify.add_argument("--actuator", default="mrf_knob", metavar="NAME|FILE.toml",
                          help="actuator parameter set for --model (default: mrf_knob)")
    identify.add_argument("--pwm-hz", type=float, default=10_000.0, help="carrier for --model [Hz] (default 10000)")
    identify.add_argument("--out", type=Path, default=Path("hhc_tables.toml"), help="output TOML (default hhc_tables.toml)")
    identify.add_argument("--figure", type=Path, default=None,
                          help="also write a figure of sweeps and curves (.png, .pdf, .svg, .jpg)")
    identify.add_argument("--force", action="store_true", help="overwrite existing outputs")

    diagnosis = commands.add_parser(
        "diagnose", help="where a recording departs from its model, which physics is missing, and the refit with it",
        description="Refits the model's parameters to the recording, locates where it departs from the model "
        "(time windows, phases, regimes), names the mechanism the model left out from its library, refits with it "
        "and scores the gain on held-out data (docs/diagnosis.md). Try it on 'bio2haptic example-data examples'.")
    diagnosis.add_argument("recording", type=Path, help="CSV, TDMS or Parquet with unit-suffixed columns")
    source = diagnosis.add_mutually_exclusive_group(required=True)
    source.add_argument("--case", help="an infusion or needle case (name or TOML): its parameters and mechanisms")
    source.add_argument("--kind", choices=list(KINDS),
                        help="the kind's base model, every library mechanism off")
    diagnosis.add_argument("--holdout", type=Path, help="a second recording (another input) to score candidates on")
    diagnosis.add_argument("--window", metavar="START:END", type=time_window,
                           help="diagnose only the rows with START <= t_s <= END [s] (a long recording's part)")
    diagnosis.add_argument("--decimate", metavar="N", type=int, default=1,
                           help="average the recording in blocks of N samples first (recordings over "
                           "1 000 000 rows need it or --window)")
    diagnosis.add_argument("--json", type=Path, help="write the report as JSON here")
    diagnosis.add_argument("--figure", type=Path, help="write the figure here (.png, .pdf, .svg, .jpg)")
    diagnosis.add_argument("--force", action="store_true", help="overwrite existing outputs")
    cli_batch.add_diagnose_batch(commands)
    cli_batch.add_sweep(commands)
    cli_tools.add_mechanisms(commands)
    cli_tools.add_example_data(commands)
    cli_tools.add_console(commands)

    study = commands.add_parser(
        "pwm-study",
        help="loops and hysteresis metrics of the actuator model from 16 Hz to 20 kHz carrier",
        description="The seed paper's PWM-frequency study (Fig. 4(a)) on the actuator model.",
    )
    study.add_argument("--actuator", default="mrf_knob", metavar="NAME|FILE.toml",
                       help="the knob's actuator parameter set: mrf_knob (default), mrf_knob_calibrated, or a file")
    study.add_argument("--out", type=Path, default=Path("pwm_study"), help="output folder (default pwm_study)")
    study.add_argument("--force", action="store_true", help="overwrite existing outputs")
    for name in PROGRESS_COMMANDS:
        commands.choices[name].add_argument("--quiet", action="store_true",
                                            help="no progress display (it is shown only on a terminal anyway)")
    return parser


def _overrides(settings: list[str]) -> dict[str, float]:
    overrides = {}
    for setting in settings:
        key, _, value = setting.partition("=")
        try:
            overrides[key.strip()] = float(value)
        except ValueError:
            raise ValueError(f"--set needs KEY=NUMBER, got {setting!r}") from None
    return overrides


def _infusion_cases(args: argparse.Namespace) -> list[Case]:
    from tissue_models.schedules import check_infusion_flow

    if args.kappa is None:
        raise ValueError("--Q needs --kappa (tissue permeability [m^2], e.g. 1e-17)")
    for flow in args.Q:
        check_infusion_flow("flow rate Q", flow)
    playback = 60.0 if args.playback_s is None else args.playback_s
    overrides = _overrides(args.set)
    return [Case(name=f"Q{flow:g}_kappa{kappa:g}", title=f"Infusion, Q = {flow:.3g} m³/s, κ0 = {kappa:.3g} m²",
                 context="Constant-rate intracerebral infusion, then relaxation after the pump stops.",
                 sources=("Qiang et al. (seed paper), infusion validation cases",), kind="infusion",
                 infusion_parameters=args.params, overrides={**overrides, "permeability_m2": kappa},
                 program=((args.infuse_s, flow, flow), (args.relax_s, 0.0, 0.0)),
                 scaling={"mode": "physical"}, playback_s=playback)
            for kappa in args.kappa for flow in args.Q]


def _render(args: argparse.Namespace) -> int:
    check_seed(args.seed)
    if sum(map(bool, (args.Q, args.cases, args.family))) > 1:
        raise ValueError("give case names, --family or --Q/--kappa, not two of them")
    if args.family:
        from .family_axis import family_cases

        cases = family_cases(args.family)
    elif args.Q:
        cases = _infusion_cases(args)
    elif args.cases:
        cases = [load_case(name) for name in args.cases]
    else:
        raise ValueError("name a case (see 'bio2haptic cases') or give --Q and --kappa")
    if not args.Q and args.playback_s is not None:
        cases = [dataclasses.replace(case, playback_s=args.playback_s) for case in cases]
    if args.family_scaling and len(cases) < 2:
        raise ValueError("--family-scaling maps the members of a family: name at least two cases")
    check_actuator(args.actuator)
    from . import io, pipeline  # after the arguments were checked: bad input is refused at once
    from .knob import load_knob

    if len(cases) == 1:
        out = args.out or Path(f"render_{cases[0].name}")
        io.refuse_overwrite([out / name for name in pipeline.RENDER_OUTPUTS], args.force)
        rendering = pipeline.render(cases[0], load_knob(args.actuator), controller=args.controller, seed=args.seed)
        _print_rendering(pipeline.write(rendering, out, force=args.force))
        return _strict_status(args, [rendering.report["verdict"]])
    out = args.out or (Path(f"render_{args.family}") if args.family else _family_folder([case.name for case in cases]))
    io.refuse_overwrite(pipeline.family_outputs([case.name for case in cases], out), args.force)
    family = pipeline.render_family(cases, load_knob(args.actuator), controller=args.controller, seed=args.seed,
                                    scaling=args.family_scaling)
    family = pipeline.write_family(family, out, force=args.force)
    for rendering in family.renderings:
        _print_rendering(rendering)
        print()
    print(f"family          {family.check.status}: {family.check.message}")
    print(f"wrote           {', '.join(str(path) for path in family.files)}")
    verdicts = [rendering.report["verdict"] for rendering in family.renderings]
    return _strict_status(args, [*verdicts, family.check.status])


def _strict_status(args: argparse.Namespace, statuses: list[str]) -> int:
    """1 under --strict when any status is 'fail' (said on stderr), else 0."""
    if args.strict and "fail" in statuses:
        print("bio2haptic render: --strict: a check failed (see 'fail' above)", file=sys.stderr)
        return 1
    return 0


def _family_folder(names: list[str]) -> Path:
    """A family's default folder, named after its cases, so two families never share one."""
    joined = "_".join(names)
    return Path(f"render_{joined}" if len(joined) <= 60 else f"render_{names[0]}_and_{len(names) - 1}_more")


def _print_rendering(rendering) -> None:
    report = rendering.report
    scaling = report["scaling"]
    timing = ("real time" if scaling["time_scale"] == 1.0 else
              f"{scaling['model_duration_s']:g} s of procedure in {scaling['playback_s']:g} s "
              f"({scaling['time_scale']:.3g}x faster)")
    print(f"case            {rendering.case.name}: {rendering.case.title}")
    print(f"reference       {scaling['description']}; {timing}")
    print(f"controller      {report['controller']['name']} on the knob model "
          f"({report['actuator']['parameter_set']}), tracking RMSE "
          f"{report['tracking']['rmse_Nmm']:.2f} N mm")
    for check in rendering.checks:
        print(f"  {check.status:<5} {check.name}: {check.message}")
    print(f"verdict         {report['verdict']} ({report['runtime_s']:.1f} s)")
    print(f"wrote           {', '.join(str(path) for path in rendering.files)}")


def _play(args: argparse.Namespace) -> None:
    check_seed(args.seed)
    case = load_case(args.case)
    from .interactive import play, operator  # after the case was checked: bad input is refused at once

    if args.operator is not None:
        operator.load_operator(args.operator)
    played = play.play_case(case, args.out or Path(f"play_{case.name}"), operator=args.operator, force=args.force,
                            seed=args.seed)
    report = played.report
    print(f"case            {case.name}: {case.title}")
    mapping = report["mapping"]
    syringe = f", {mapping['syringe_bore_mm']:g} mm bore" if mapping["mode"] == "syringe" else ""
    print(f"mapping         {mapping['description']}, lead {mapping['lead_mm_per_turn']:g} mm/turn{syringe}; "
          f"{mapping['scaling']}")
    print(f"operator        {report['operator']['file']} ({report['operator']['intent']} intent)")
    by_phase = ", ".join(f"{phase} {amount:.1f}" for phase, amount in report["passivity"]["by_phase_Nmm_s"].items())
    print(f"passivity       {100 * report['passivity']['unrenderable_share']:.1f} % of the tissue torque could not "
          f"be rendered by a brake (N mm s by phase: {by_phase or 'none'})")
    for check in report["checks"]:
        print(f"  {check['status']:<5} {check['name']}: {check['message']}")
    print(f"simulated       {report['simulated_s']:.1f} s in {report['runtime_s']:.1f} s "
          f"({report['real_time_factor']:.1f}x real time)")
    print(f"wrote           {', '.join(str(path) for path in played.files)}")


def _export_c(args: argparse.Namespace) -> None:
    from .control.export_c import export_c
    from .control.tables import HHCTables
    from .knob import load_knob

    if args.interactive is not None:
        _export_interactive(args)
        return
    out = args.out or Path("hhc_c")
    _, parameters, tables = load_knob()
    if args.tables is not None:
        tables = HHCTables.from_toml(args.tables)
    files = export_c(parameters, tables, out, force=args.force)
    print(f"tables          {tables.source}")
    print(f"wrote           {', '.join(str(path) for path in files)}")
    print(f"build           cc -std=c99 -O2 {out}/example_main.c {out}/hhc.c {out}/hhc_core.c -lm")


def _export_interactive(args: argparse.Namespace) -> None:
    if args.tables is not None:
        raise ValueError("--tables applies to the HHC export; --interactive uses the knob model's identified tables")
    case = load_case(args.interactive)
    from .interactive.export_c import export_interactive_c
    from .interactive.play import interactive_for

    interactive = interactive_for(case)
    out = args.out or Path(f"interactive_{case.name}_c")
    files = export_interactive_c(case.name, interactive, out, force=args.force)
    values = ", ".join(f"{name} = {value:g}" for name, value in zip(interactive.parameters,
                                                                    interactive.parameter_vector()))
    print(f"case            {case.name} ({interactive.mode} driver); parameters {values}")
    print(f"wrote           {', '.join(str(path) for path in files)}")
    print(f"build           cc -std=c99 -O2 {out}/example_main.c {out}/interactive.c {out}/interactive_core.c -lm")


def _identify(args: argparse.Namespace) -> None:
    from .actuator.parameters import load_actuator_parameters
    from .actuator.plant import ActuatorModel
    from .control.hhc import load_hhc_parameters
    from .identify import identify_to_file
    import numpy as np

    model = (ActuatorModel(load_actuator_parameters(args.actuator).values, pwm_frequency_Hz=args.pwm_hz)
             if args.model else None)
    summary = identify_to_file(args.recordings, args.out, model=model, figure=args.figure, force=args.force,
                               torque_min_Nmm=load_hhc_parameters().values.torque_min_Nmm)
    tables = summary.tables
    print(f"sweeps          {', '.join(f'{f:g} Hz' for f in summary.frequencies_Hz)} ({summary.origin})")
    print(f"backbone        {tables.torque_min_Nmm:.2f}-{tables.torque_max_Nmm:.2f} N mm, "
          f"{tables.backbone_torque_Nmm.size} breakpoints")
    if summary.backbone_se_Nmm is not None and np.isfinite(summary.backbone_se_Nmm).any():
        errors = summary.backbone_se_Nmm[np.isfinite(summary.backbone_se_Nmm)]
        print(f"backbone error  standard error of the bin means {np.median(errors):.3g} N mm median, "
              f"{errors.max():.3g} N mm largest (sensor noise about a line in each bin)")
    for rate, curve in zip(tables.rates_Nmm_s, tables.compensation_h):
        print(f"h_j at {rate:7.2f} N mm/s  max {curve.max():.4f}, mean {curve.mean():.4f} duty")
    print(f"wrote           {', '.join(str(path) for path in summary.files)}")


def _pwm_study(args: argparse.Namespace) -> None:
    from .actuator.parameters import load_actuator_parameters
    from .actuator.plant import ActuatorModel
    from .pwm_study import write_pwm_study

    model = ActuatorModel(load_actuator_parameters(args.actuator).values)
    loops, files = write_pwm_study(model, args.out, force=args.force)
    print(f"{'carrier [Hz]':>12} {'branch gap [N mm]':>18} {'loop area [N mm]':>17} {'binned gap [N mm]':>18}")
    for loop in loops:
        print(f"{loop.pwm_frequency_Hz:12g} {loop.branch_gap_Nmm:18.1f} {loop.area_Nmm:17.1f} {loop.binned_gap_Nmm:18.1f}")
    print(f"wrote {', '.join(str(path) for path in files)}")


def _diagnose(args: argparse.Namespace) -> None:
    from . import io
    from .diagnose.engine import significant
    from .diagnose.report import diagnosis_provenance, run_diagnosis, write_outputs
    from .diagnose.uncertainty import summary_line
    from .plots import check_figure_path
    from .progress import Progress

    outputs = [path for path in (args.json, args.figure) if path is not None]
    if args.figure is not None:
        check_figure_path(args.figure)
    io.refuse_overwrite(outputs, args.force)  # before the work, not after it
    with Progress(None, "diagnosis") as progress:
        d = run_diagnosis(args.recording, case=args.case, kind=args.kind, holdout=args.holdout, progress=progress,
                          window_s=args.window, decimate=args.decimate)
    for warning in d.warnings:
        print(f"warning         {warning}")
    print(f"verdict         {d.verdict}")
    unit = {"infusion": "Pa", "needle": "N", "actuator": "N mm", "damper": "N"}[d.kind]
    print(f"nominal model   RMSE {d.baseline.rmse_fit:.4g} {unit} fitted, {d.baseline.rmse_holdout:.4g} {unit} held out")
    if "explained_variance" in d.quality:
        print(f"fit quality     {100 * d.quality['explained_variance']:.1f} % of the variance explained while the "
              "input acts")
    for reason in d.misfit:
        print(f"misfit          {reason}")
    for fit in ("baseline", "improved"):
        for name, entry in d.uncertainty.get(fit, {}).get("params", {}).items():
            print(f"{'nominal fit' if fit == 'baseline' else 'improved fit':<15} {summary_line(name, entry)}")
    if d.suggestion:
        print(f"suggestion      {d.suggestion}")
    for window in significant(d.mismatch)[:5]:
        print(f"mismatch        {window.span_text()}  {window.phase or '':<26} "
              f"{window.regime:<40} {100 * window.share_of_error:4.0f} % of the error")
    if d.effect is not None:
        named = "(the named mechanisms)" if "+" in d.verdict else "(the named mechanism)"
        print(f"acts over       {d.effect.span_text()}  {d.effect.phase or '':<26} {named:<40} "
              f"{100 * d.effect.share_of_error:4.0f} % of the error")
    names = ["+".join(sorted(c.model.mechanisms - d.baseline.mechanisms))
             + (" (every sample)" if d.every_sample and c.model is d.improved else "") for c in d.candidates]
    width = max([40, *(len(name) + 1 for name in names)])  # a pair of long names stays in its column
    # the fitted RMSE beside the held-out one: a candidate must fit no worse than the model it extends
    print(f"{'candidate':<{width}} {'fit RMSE':>10} {'held-out RMSE':>14} {'evidence [nats]':>16}  accepted  why")
    print(f"{'(nominal model)':<{width}} {d.baseline.rmse_fit:10.4g} {d.baseline.rmse_holdout:14.4g}")
    for name, c in zip(names, d.candidates):
        print(f"{name:<{width}} {c.model.rmse_fit:10.4g} {c.model.rmse_holdout:14.4g} {c.evidence_nats:16.1f}  "
              f"{'yes' if c.accepted else 'no':<8}  {c.reason}")
    print()
    print(textwrap.fill(d.explanation, 100))
    record = (diagnosis_provenance(args.recording, case=args.case, holdout_path=args.holdout)
              if args.json is not None else None)
    written = write_outputs(d, args.json, args.figure, args.force, provenance=record)
    print(f"took            {d.seconds:.1f} s")
    if written:
        print(f"wrote           {', '.join(str(path) for path in written)}")


# Commands whose Ctrl-C handling is their own (the rig is stopped, the recording closed).
OWN_INTERRUPT_HANDLING = ("stream", "rig-sim", "console")


COMMANDS = {"render": _render, "identify": _identify, "pwm-study": _pwm_study,
            "export-c": _export_c, "diagnose": _diagnose,
            "play": _play, **cli_rig.HANDLERS, **cli_batch.HANDLERS, **cli_tools.HANDLERS}


# Commands whose long work shows progress on a terminal; --quiet turns it off.
PROGRESS_COMMANDS = ("render", "identify", "diagnose", "diagnose-batch", "sweep", "pwm-study")


def _run(args: argparse.Namespace) -> int:
    """Run the command's function; its exit code (0 unless it returns one)."""
    progress.set_quiet(getattr(args, "quiet", False))
    return COMMANDS[args.command](args) or 0


def _interrupted(command: str, interruption: interrupts.Interrupted) -> int:
    outcome = "after its outputs were written" if interruption.outputs_written else "before writing any output"
    print(f"bio2haptic {command}: interrupted by {interruption.name} {outcome}", file=sys.stderr)
    return interruption.exit_code


def _parse(argv: list[str]) -> argparse.Namespace:
    """The arguments; an unknown option is refused by its command, naming the closest one it has."""
    parser = _build_parser()
    args, unknown = parser.parse_known_args(argv)
    if unknown:
        command = next(action for action in parser._actions if isinstance(action, argparse._SubParsersAction))
        sub = command.choices[args.command]
        names = {option.lstrip("-"): option for action in sub._actions for option in action.option_strings}
        given = unknown[0].split("=")[0]
        near = difflib.get_close_matches(given.lstrip("-"), names, n=1) if given.startswith("-") else []
        hint = f" (did you mean {names[near[0]]}?)" if near else ""
        sub.error(f"unrecognized arguments: {' '.join(unknown)}{hint}")
    return args


def main(argv: list[str] | None = None) -> int:
    """Run one command; exit code 0, 2 for bad input or a file error, 130/143 when stopped by SIGINT/SIGTERM."""
    args = _parse(joined_negative_windows(sys.argv[1:] if argv is None else argv))
    if args.command in OWN_INTERRUPT_HANDLING:
        return _main(args)
    with interrupts.handled():
        try:
            code = _main(args)
            interrupts.raise_if_received()  # a signal whose exception a library swallowed
            return code
        except interrupts.Interrupted as interruption:
            return _interrupted(args.command, interruption)
        except KeyboardInterrupt:  # raised by a library on our SIGINT
            return _interrupted(args.command, interrupts.received() or interrupts.Interrupted(signal.SIGINT))


REPORTED_ERRORS = (ValueError, OSError, RuntimeError)  # bad input (ParameterError), a file, a solver


def error_message(error: Exception) -> str:
    """The one line said for a bad-input, file or solver error (the console shows the same)."""
    message = f"file error: {error}" if isinstance(error, OSError) else str(error)
    return "; ".join(line.strip() for line in message.splitlines() if line.strip())


STDOUT_CLOSED = 128 + signal.SIGPIPE  # the shell's code for a program whose reader went away


def _stdout_closed() -> bool:
    """Whether our standard output is a pipe whose reader went away (``bio2haptic cases | head``)."""
    try:
        poller = select.poll()
        poller.register(sys.stdout.fileno(), select.POLLOUT)
        return any(events & select.POLLERR for _, events in poller.poll(0))  # Linux: a pipe without readers
    except (OSError, ValueError, AttributeError):  # no file descriptor, or no poll on this system
        return False


def _main(args: argparse.Namespace) -> int:
    try:
        return _run(args)
    except BrokenPipeError as error:
        if not _stdout_closed():  # a pipe of the command's own (not its reader): an error
            message = error_message(error)
        else:  # as other programs do: stop quietly; Python's flush at exit must not fail again
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
            return STDOUT_CLOSED
    except REPORTED_ERRORS as error:
        message = error_message(error)
    interrupts.raise_if_received()  # an error caused by the interruption is reported as one
    print(f"bio2haptic {args.command}: error: {message}", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
