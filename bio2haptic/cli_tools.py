"""Commands of the command line beside rendering: cases, example-data, mechanisms, console."""

from __future__ import annotations

import argparse
import importlib.util
import os
from pathlib import Path

from .cases import check_library, families, load_case
from .cli_common import load_key
from .kinds import KINDS

HANDLERS = {}  # command name -> handler, merged into bio2haptic.cli.COMMANDS


# -- cases: the clinical-demo case library, its families, one case in words ------------------------
def add_cases(commands) -> None:
    """Add the ``cases`` command to the command line's subparsers.

    Parameters
    ----------
    commands : argparse._SubParsersAction
        The top-level parser's subcommands.
    """
    listing = commands.add_parser("cases", help="list the clinical-demo case library, its families, or describe one "
                                  "case", description="'cases' (or 'cases list'): every case, its kind and title; "
                                  "'cases show NAME': one case in words, its parameters and file; 'cases families': "
                                  "the families the library declares and the input their members differ in. Names "
                                  "are looked up in ./cases first, then in the installed library.")
    listing.add_argument("action", nargs="?", choices=["list", "show", "families"], default="list",
                         help="list (default), show or families")
    listing.add_argument("name", nargs="?", help="the case to show (with show)")


def _cases(args: argparse.Namespace) -> None:
    if args.action == "list":
        for name in check_library():
            print(load_case(name).one_line())
        return
    if args.action == "families":
        from .family_axis import family_axis, family_cases

        for family in families():
            members = family_cases(family)
            print(f"{family:<28} {', '.join(case.name for case in members)}  ({family_axis(members).reason})")
        return
    if not args.name:
        raise ValueError("'bio2haptic cases show' needs a case name")
    from .tissue import case_scaling

    case = load_case(args.name)
    print(f"{case.name}: {case.title}\n\n{case.context}\n")
    print(f"kind            {case.kind}")
    if case.kind != "needle":
        overrides = ", ".join(f"{key} = {value:g}" for key, value in case.overrides.items()) or "none"
        print(f"infusion        {case.infusion_parameters}, overrides: {overrides}")
        print(f"pump program    {_program_text(case.program)}")
    if case.kind != "infusion":
        motion = ", ".join(f"{key} = {value:g}" for key, value in case.motion.items())
        print(f"needle          {case.needle_parameters}, motion: {motion}")
    print(f"scaling         {case_scaling(case).describe()}")
    print(f"controller      {case.controller}; playback "
          f"{f'in {case.playback_s:g} s' if case.playback_s else 'real time'}")
    if case.family:
        print(f"family          {case.family} (bio2haptic render --family {case.family})")
    print("sources         " + "\n                ".join(case.sources))
    print(f"file            {case.path}")


HANDLERS["cases"] = _cases


def _program_text(program) -> str:
    """A pump program as words: "600 s at 1e-10 m³/s, then 600 s at 0 m³/s"."""
    steps = [f"{duration:g} s at {start:g} m³/s" if start == end else f"{duration:g} s from {start:g} to {end:g} m³/s"
             for duration, start, end in program]
    return ", then ".join(steps)


# -- example-data: recordings made by the models, for the README's commands -----------------------
def add_example_data(commands) -> None:
    """Add the ``example-data`` command to the command line's subparsers.

    Parameters
    ----------
    commands : argparse._SubParsersAction
        The top-level parser's subcommands.
    """
    examples = commands.add_parser(
        "example-data", help="write example recordings made by the models (sweeps, infusion, damper) into a folder",
        description="Small recordings made by the models with sensor noise, two of them with a mechanism the nominal "
        "model leaves out, so identify, diagnose and diagnose-batch can be tried as the README shows. The folder's "
        "README.txt says what each file is.")
    examples.add_argument("folder", type=Path, help="where to write them (created)")
    examples.add_argument("--force", action="store_true", help="overwrite existing files")


def _example_data(args: argparse.Namespace) -> None:
    from .example_data import write_example_data

    files = write_example_data(args.folder, force=args.force)
    print(f"wrote           {len(files)} files in {args.folder}: {', '.join(str(path.relative_to(args.folder)) for path in files)}")
    print(f"see             {args.folder / 'README.txt'}")


HANDLERS["example-data"] = _example_data


# -- mechanisms: every model's switchable physics, as its module declares it ---------------------
def add_mechanisms(commands) -> None:
    """Add the ``mechanisms`` command to the command line's subparsers.

    Parameters
    ----------
    commands : argparse._SubParsersAction
        The top-level parser's subcommands.
    """
    listing = commands.add_parser(
        "mechanisms", help="the switchable mechanisms of each model: nominal or optional, diagnosable, parameters",
        description="Read from the mechanisms each model module declares: what a case's mechanisms list, a "
        "diagnosis and an actuator file's [mechanisms] table may name.")
    listing.add_argument("kind", nargs="?", choices=list(KINDS), help="one model (default: all)")
    listing.add_argument("--markdown", action="store_true", help="print Markdown tables (as in the docs)")


def _mechanisms(args: argparse.Namespace) -> None:
    for index, kind in enumerate([KINDS[args.kind]] if args.kind else KINDS.values()):
        catalogue = kind.catalogue()
        if index:
            print()
        print(f"## {kind.name} ({kind.model})" if args.markdown else f"{kind.name} ({kind.model})")
        if args.markdown:
            print()
            print(catalogue.markdown())
            continue
        for mechanism in catalogue:
            role = "nominal" if mechanism.nominal else "option"
            role += ", diagnosable" if mechanism.diagnosable else ""
            print(f"  {mechanism.name:<30} {role:<22} {mechanism.doc}")
            for p in mechanism.parameters:
                print(f"  {'':<30} {'':<22}   {p.name} [{p.unit}], fit {p.low:g} .. {p.high:g}"
                      f"{' (log)' if p.log else ''}")


HANDLERS["mechanisms"] = _mechanisms


# -- console: the case library and the live rig in a browser page -------------------------------
PAGE_SILENCE_RANGE_S = (0.2, 60.0)  # below 0.2 s a live page's ordinary pauses would stop streams


def add_console(commands) -> None:
    """Add the ``console`` command to the command line's subparsers.

    Parameters
    ----------
    commands : argparse._SubParsersAction
        The top-level parser's subcommands.
    """
    console = commands.add_parser(
        "console", help="a web page for demos: the case library, a case, the live rig with STOP, recordings",
        description="Serves the console (Bokeh server) on loopback unless told otherwise; binding elsewhere prints "
        "a URL with a generated access token. The rig key is read here and never sent to the page. Ctrl-C stops.")
    console.add_argument("--rig", default=None, metavar="udp://HOST:PORT", help="the rig the page streams to "
                         "(editable in the page)")
    console.add_argument("--key-file", type=Path, default=None, help="pre-shared rig key (default: "
                         "$BIO2HAPTIC_RIG_KEY; without either the page cannot stream)")
    console.add_argument("--listen", default="127.0.0.1:8050", metavar="HOST:PORT", help="default 127.0.0.1:8050")
    console.add_argument("--out", type=Path, default=Path("console_runs"), help="folder of recordings, renderings "
                         "and diagnoses (default console_runs)")
    console.add_argument("--page-silence-s", type=float, default=None, metavar="S",
                         help="STOP a stream when the page that started it has not answered the server's pings for S "
                         f"seconds ({PAGE_SILENCE_RANGE_S[0]:g}-{PAGE_SILENCE_RANGE_S[1]:g}; default 3)")


def _console(args: argparse.Namespace) -> None:
    from .rig import protocol

    if importlib.util.find_spec("bokeh") is None:  # an optional dependency
        raise ValueError("the console needs Bokeh: pip install 'bio2haptic[console]'")
    from .console.security import parse_listen

    parse_listen(args.listen)
    low, high = PAGE_SILENCE_RANGE_S
    if args.page_silence_s is not None and not low <= args.page_silence_s <= high:
        raise ValueError(f"--page-silence-s must be {low:g} to {high:g} s, got {args.page_silence_s:g} s")
    if args.rig is not None:
        protocol.parse_url(args.rig)
    key, problem = None, "no rig key: start the console with --key-file KEY or set BIO2HAPTIC_RIG_KEY"
    if args.key_file is not None or os.environ.get("BIO2HAPTIC_RIG_KEY"):
        key = load_key(args)
    from .console.server import serve

    serve(args.listen, args.rig, key, args.out, key_problem=problem, page_silence_s=args.page_silence_s)


HANDLERS["console"] = _console
