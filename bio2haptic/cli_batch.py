"""Commands of the command line that run on Dask: diagnose-batch and sweep."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .cases import load_case
from .cli_common import check_actuator, check_seed
from .control.registry import CONTROLLER_NAMES
from .kinds import KINDS

HANDLERS = {}  # command name -> handler, merged into bio2haptic.cli.COMMANDS


# -- diagnose-batch: every recording of a folder on Dask -------------------------------------
def add_diagnose_batch(commands) -> None:
    """Add the ``diagnose-batch`` command to the command line's subparsers.

    Parameters
    ----------
    commands : argparse._SubParsersAction
        The top-level parser's subcommands.
    """
    batch = commands.add_parser(
        "diagnose-batch", help="diagnose a folder (or glob) of recordings on Dask: one report each and one table",
        description="Diagnoses every recording (of a folder, a glob, or a --manifest that gives each its held-out "
        "recording and subject) on a Dask cluster (a local one sized to the machine, or an existing scheduler) and "
        "writes OUT/reports/NAME.json per recording and OUT/diagnoses.parquet and .csv. A rerun reuses each report "
        "whose recordings (sha256) and subject are unchanged; a bad file is a row with its error. Exit code 1 if "
        "any recording failed.")
    batch.add_argument("recordings", metavar="DIR|GLOB", nargs="?", help="a folder (its *.csv, *.tdms, *.parquet), "
                       "a quoted pattern such as 'runs/*.csv', or one file")
    batch.add_argument("--manifest", type=Path, metavar="FILE.csv", help="instead of DIR|GLOB: a CSV with columns "
                       "recording, holdout, kind, case (one row per recording; empty kind and case: the command's)")
    source = batch.add_mutually_exclusive_group()
    source.add_argument("--case", help="an infusion or needle case (name or TOML): its parameters and mechanisms")
    source.add_argument("--kind", choices=list(KINDS),
                        help="the kind's base model, every library mechanism off")
    batch.add_argument("--out", type=Path, default=Path("diagnose_batch"),
                       help="output folder (default diagnose_batch)")
    batch.add_argument("--scheduler", metavar="ADDRESS", help="a running Dask scheduler, e.g. tcp://10.0.0.5:8786 "
                       "(default: a local cluster)")
    batch.add_argument("--workers", type=int, metavar="N", help="worker processes of the local cluster "
                       "(default: one per core)")
    batch.add_argument("--force", action="store_true", help="diagnose every recording again, even unchanged ones")


def _diagnose_batch(args: argparse.Namespace) -> int:
    from .batch.cluster import check_workers, dask_client, require_dask
    from .batch.diagnose import diagnose_batch
    from .batch.inputs import plan_jobs

    require_dask("diagnose-batch")
    check_workers(args.workers)
    # bad input (subjects, files, the manifest's rows) is refused before a cluster starts
    plan_jobs(args.recordings, manifest=args.manifest, kind=args.kind, case=args.case, exclude=args.out)
    with dask_client(args.scheduler, args.workers) as client:
        result = diagnose_batch(args.recordings, args.out, client=client, kind=args.kind, case=args.case,
                                manifest=args.manifest, force=args.force)
    print(f"recordings      {len(result.table)}: diagnosed {result.diagnosed}, reused {result.reused}, "
          f"failed {result.failed}")
    for row in result.table[result.table["status"] == "failed"].itertuples():
        print(f"  failed        {row.error if row.file in row.error else f'{row.file}: {row.error}'}")
    print(f"wrote           {', '.join(str(path) for path in result.files)} and {args.out / 'reports'}")
    if result.failed:
        print(f"bio2haptic diagnose-batch: error: {result.failed} of {len(result.table)} recordings could not be "
              "diagnosed (see the table's error column)", file=sys.stderr)
        return 1
    return 0


HANDLERS["diagnose-batch"] = _diagnose_batch


# -- sweep: a case over a grid or a Latin hypercube of its parameters, on Dask ------------------
def add_sweep(commands) -> None:
    """Add the ``sweep`` command to the command line's subparsers.

    Parameters
    ----------
    commands : argparse._SubParsersAction
        The top-level parser's subcommands.
    """
    sweep = commands.add_parser(
        "sweep", help="evaluate a case over a grid (or Latin hypercube) of tissue parameters on Dask",
        description="Tissue signal, torque reference and perceptual checks at every point (with --render also the "
        "closed loop on the knob model); writes OUT/sweep.parquet, sweep.csv, sweep.json and sweep.png (a line for "
        "one parameter, a heatmap for two).")
    sweep.add_argument("case", metavar="CASE", help="case name (see 'bio2haptic cases') or .toml file")
    sweep.add_argument("--vary", action="append", required=True, metavar="NAME=START:STOP:N[:log]",
                       help="a parameter and its range, e.g. Q=5e-11:1.5e-10:3 or kappa=1e-18:1e-16:5:log "
                       "(repeatable; with --samples leave N out)")
    sweep.add_argument("--samples", type=int, metavar="N", help="a Latin hypercube of N points instead of the grid")
    sweep.add_argument("--seed", type=int, default=0, help="seed of the Latin hypercube and the sensor noise "
                       "(default 0)")
    sweep.add_argument("--render", action="store_true", help="also run the closed loop on the knob model "
                       "(fidelity check, tracking RMSE)")
    sweep.add_argument("--controller", choices=CONTROLLER_NAMES, default=None,
                       help="controller for --render and the feasibility check (default: the case's)")
    sweep.add_argument("--actuator", default="mrf_knob", metavar="NAME|FILE.toml",
                       help="the knob's actuator parameter set (default mrf_knob)")
    sweep.add_argument("--out", type=Path, default=None, help="output folder (default sweep_<case>)")
    sweep.add_argument("--scheduler", metavar="ADDRESS", help="a running Dask scheduler (default: a local cluster)")
    sweep.add_argument("--workers", type=int, metavar="N", help="worker processes of the local cluster "
                       "(default: one per core)")
    sweep.add_argument("--force", action="store_true", help="overwrite existing outputs")


def _sweep(args: argparse.Namespace) -> None:
    from .batch.cluster import check_workers, dask_client, require_dask
    from .batch.sweep import check_axes, check_ends, parse_vary, run_sweep

    require_dask("sweep")
    check_seed(args.seed)
    case = load_case(args.case)
    axes = [parse_vary(text, case, samples=args.samples) for text in args.vary]
    total = check_axes(axes, args.samples)
    check_ends(case, axes)
    check_actuator(args.actuator)
    check_workers(args.workers)
    out = args.out or Path(f"sweep_{case.name}")
    with dask_client(args.scheduler, args.workers) as client:
        table, files = run_sweep(case, axes, out, client=client, samples=args.samples, seed=args.seed,
                                 render=args.render, controller=args.controller, actuator=args.actuator,
                                 force=args.force)
    failed = int(table["error"].notna().sum())
    verdicts = table["verdict"].value_counts().to_dict() if "verdict" in table else {}
    print(f"points          {total}: " + ", ".join(f"{key} {value}" for key, value in sorted(verdicts.items()))
          + (f", failed {failed}" if failed else ""))
    print(f"plateau         {table['plateau_Nmm'].min():.1f}-{table['plateau_Nmm'].max():.1f} N mm")
    print(f"wrote           {', '.join(str(path) for path in files)}")


HANDLERS["sweep"] = _sweep
