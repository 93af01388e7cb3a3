"""Commands of the command line that talk to the rig: rig-sim (a simulated rig) and stream."""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import math
import signal
import sys
from pathlib import Path

from .cases import load_case
from .cli_common import check_actuator, check_seed, load_key
from .control.registry import CONTROLLER_NAMES


def add_parsers(commands) -> None:
    """The parsers of rig-sim and stream."""
    rig = commands.add_parser(
        "rig-sim",
        help="stand in for the lab's rig: the knob model and the controller at 1 kHz behind the UDP protocol",
        description="Simulated rig (docs/rig-protocol.md). Binds to loopback unless told otherwise. Ctrl-C stops it.",
    )
    rig.add_argument("--listen", default="127.0.0.1:9870", metavar="HOST:PORT", help="default 127.0.0.1:9870")
    rig.add_argument("--key-file", type=Path, default=None, help="pre-shared key (default: $BIO2HAPTIC_RIG_KEY)")
    rig.add_argument("--controller", choices=CONTROLLER_NAMES, default="hhc",
                     help="the controller the rig runs on the knob model (default hhc)")
    rig.add_argument("--seed", type=int, default=0, help="sensor noise seed of each stream")
    rig.add_argument("--actuator", default="mrf_knob", metavar="NAME|FILE.toml",
                      help="the knob's actuator parameter set: mrf_knob (default), mrf_knob_calibrated, or a file")
    rig.add_argument("--duration-s", type=float, default=None, help="stop after this many seconds")
    rig.add_argument("--engine", choices=["python", "c"], default="python",
                     help="the rig's protocol logic: python (default) or c, the C library of rig_c/ for the "
                     "real-time target (built on first use; needs a C compiler and libssl-dev)")
    rig.add_argument("--interactive", metavar="CASE", default=None,
                     help="run this interactive case's tissue step in the rig's loop (CONFIGURE selects it) and "
                     "let a virtual operator turn the simulated knob while a session runs")
    rig.add_argument("--operator", metavar="hand.toml", default=None,
                     help="the virtual operator with --interactive (default: the mode's, e.g. hand_default)")

    streamer = commands.add_parser(
        "stream",
        help="play a case into the rig in real time and record what it measured",
        description="Arms the rig, streams the case's torque reference ahead of time, records the telemetry to CSV "
        "(flushed every 100 ms) and stops the rig at the end or on Ctrl-C.",
    )
    streamer.add_argument("case", metavar="CASE", help="case name or .toml file")
    streamer.add_argument("--rig", required=True, metavar="udp://HOST:PORT", help="the rig (or bio2haptic rig-sim)")
    streamer.add_argument("--record", type=Path, required=True, metavar="run.csv|run.tdms",
                          help="recording to write: CSV, or TDMS (LabVIEW) for a .tdms name")
    streamer.add_argument("--key-file", type=Path, default=None, help="pre-shared key (default: $BIO2HAPTIC_RIG_KEY)")
    streamer.add_argument("--actuator", default="mrf_knob", metavar="NAME|FILE.toml",
                      help="the knob's actuator parameter set: mrf_knob (default), mrf_knob_calibrated, or a file")
    streamer.add_argument("--playback-s", type=float, default=None, help="play the procedure in this many seconds")
    streamer.add_argument("--force", action="store_true",
                          help="stream even if the case fails its perceptual checks; overwrite the recording")
    streamer.add_argument("--interactive", action="store_true",
                          help="interactive mode: send the case's tissue parameters in CONFIGURE, let the rig's own "
                          "step answer the knob, record and report the session as play does")
    streamer.add_argument("--seconds", type=float, default=10.0,
                          help="with --interactive: the session's length [s] (default 10)")
    streamer.add_argument("--out", type=Path, default=None,
                          help="with --interactive: folder for report.json and figure.png (default stream_CASE)")



def _rig_sim(args: argparse.Namespace) -> None:
    from .knob import load_knob
    from .rig import protocol
    from .rig.simulator import UdpRig, timing_summary

    host, port = protocol.parse_url(f"udp://{args.listen}")
    if args.duration_s is not None and not 0.0 < args.duration_s < math.inf:
        raise ValueError(f"--duration-s must be a positive number of seconds, got {args.duration_s}")
    check_seed(args.seed)  # before listening: a bad seed failed on the first ARM
    key = load_key(args)
    check_actuator(args.actuator)
    knob = load_knob(args.actuator)
    interactive, operator = _rig_interactive(args)
    rig = UdpRig(key, knob.controller(args.controller), knob.plant, host=host, port=port, seed=args.seed,
                 engine=args.engine, interactive=interactive, operator=operator)
    mode = "" if interactive is None else f", interactive {interactive.mode} step of {args.interactive}"
    print(f"rig-sim listening on udp://{rig.address[0]}:{rig.address[1]} ({args.controller} on {args.actuator}, "
          f"1 kHz, {args.engine} engine{mode}); Ctrl-C stops",
          flush=True)
    try:
        counters = rig.run(args.duration_s, realtime=True)
    except KeyboardInterrupt:
        counters = rig.counters
    finally:
        rig.close()
    summary = timing_summary(counters.periods_s) if counters.periods_s else {}
    print(f"real-time scheduling {'granted' if rig.realtime else 'not granted (run as root for SCHED_FIFO)'}")
    print(f"ticks {counters.ticks}, deadline misses {counters.deadline_misses}, dropped packets: auth "
          f"{counters.dropped_auth}, replay {counters.dropped_replay}, malformed {counters.dropped_malformed}, "
          f"other session or sender {counters.dropped_other}; "
          f"period jitter p99 {summary.get('jitter_p99_ms', float('nan')):.3f} ms")


def _rig_interactive(args: argparse.Namespace):
    """(interactive step, virtual operator) of --interactive CASE [--operator], or (None, None)."""
    if args.interactive is None:
        if args.operator is not None:
            raise ValueError("--operator needs --interactive CASE (the operator turns the knob of an interactive case)")
        return None, None
    from .interactive import operator, play

    interactive = play.interactive_for(load_case(args.interactive), args.actuator)
    return interactive, operator.load_operator(args.operator or operator.DEFAULT_OPERATORS[interactive.mode])


@contextlib.contextmanager
def _real_time(what: str):
    """Real-time scheduling for the block where the OS grants it, and a line on stderr where it does not."""
    from .rig.realtime import real_time_priority

    with real_time_priority() as granted:
        if not granted:
            print(f"stream: real-time scheduling not granted (run as root for SCHED_FIFO); a busy machine may starve "
                  f"{what}", file=sys.stderr)
        yield


def _stream_interactive(args: argparse.Namespace, key: bytes) -> int:
    from .rig.interactive_session import stream_interactive

    case = load_case(args.case)
    out = args.out or Path(f"stream_{case.name}")
    with _real_time("the heartbeat"):  # it must reach the rig every 10 ms, inside its 40 ms watchdog
        result, report = stream_interactive(case, args.rig, key, args.record, out, seconds=args.seconds,
                                            actuator=args.actuator, force=args.force)
    print(f"case            {case.name}: {case.title}")
    print(f"mapping         {report['mapping']['description']}; {report['mapping']['scaling']}")
    print(f"session         {result.samples_received} of {result.samples_sent} samples recorded; rig: "
          f"{report['rig']['reason']}")
    print(f"passivity       {100 * report['passivity']['unrenderable_share']:.1f} % of the tissue torque could not "
          "be rendered by a brake")
    for check in report["checks"]:
        print(f"  {check['status']:<5} {check['name']}: {check['message']}")
    print(f"replay          duty within {report['replay_agreement']['max_duty_difference']:.2g} of the rig's")
    print(f"wrote           {', '.join(report['files'])}")
    if result.stopped_by_user:
        return 130
    return 0 if result.samples_received >= result.samples_sent else 1


def _stream(args: argparse.Namespace) -> int:
    from . import io, perception, pipeline
    from .knob import load_knob
    from .rig import protocol
    from .rig.client import check_record_path, stream

    key = load_key(args)
    protocol.parse_url(args.rig)
    check_record_path(args.record)
    if args.interactive:
        io.refuse_overwrite([args.record], args.force)
        check_actuator(args.actuator)
        return _stream_interactive(args, key)
    if args.out is not None:
        raise ValueError("--out applies to --interactive (the report's folder)")
    case = load_case(args.case)
    if args.playback_s is not None:
        case = dataclasses.replace(case, playback_s=args.playback_s)
    io.refuse_overwrite([args.record], args.force)
    check_actuator(args.actuator)
    _, reference, checks = pipeline.prepare_reference(case, knob=load_knob(args.actuator))
    perception.refuse_failed(case.name, checks, args.force)

    def terminate(signum, frame):  # SIGTERM ends the stream as Ctrl-C does: STOP sent, recording closed
        print("bio2haptic stream: terminated (SIGTERM); the rig was sent STOP and the recording holds what arrived",
              file=sys.stderr)
        raise SystemExit(143)

    previous = signal.signal(signal.SIGTERM, terminate)
    # the host must keep the rig's 30 ms lead at 1 kHz: real-time scheduling where the OS grants it
    try:
        with _real_time("the stream"):
            result = stream(reference.torque_Nmm, args.rig, key, args.record)
    finally:
        signal.signal(signal.SIGTERM, previous)
    print(f"streamed        {result.samples_sent} samples, received {result.samples_received}, "
          f"RMSE {result.rmse_Nmm:.2f} N mm")
    auth, replay, malformed, other = result.dropped_by_rig
    print(f"rig dropped     auth {auth}, replay {replay}, malformed {malformed}, other session or sender {other}")
    names = [name for bit, name in protocol.FLAG_NAMES.items() if result.flags_seen & bit]
    print(f"rig flags       {', '.join(names) or 'none'}")
    print(f"wrote           {args.record}")
    if result.stopped_by_user:
        return 130
    if result.samples_received < result.samples_sent:
        print(f"bio2haptic stream: error: the rig stopped sending telemetry after "
              f"{result.samples_received / 1000:.2f} s of {result.samples_sent / 1000:.2f} s "
              f"({protocol.REASONS.get(result.rig_reason, result.rig_reason)}); the recording holds what arrived",
              file=sys.stderr)
        return 1
    return 0


HANDLERS = {"rig-sim": _rig_sim, "stream": _stream}
