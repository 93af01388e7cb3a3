"""One stream at a time, run by the library's ``stream()`` in a child process.

The console never speaks the protocol itself: ``bio2haptic.rig.client.stream`` does, in a
process of its own (real-time scheduled when the OS grants it), so the page's work never
holds the interpreter lock the 1 kHz stream needs: in one process, a page update that
held it for 50 ms while the browser loaded the CPU tripped the rig's watchdog. The child
sends a decimated copy of the telemetry and the session's status back every 50 ms; the
page's STOP sets an event the child's ``stream()`` checks every turn (within 2 ms).
The runner is shared by every page of one console, so no second stream can start while
one runs.
"""

from __future__ import annotations

import json
import multiprocessing
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from kernel.validation import ParameterError

from .. import atomic
from ..rig import protocol

LIVE_EVERY = 10  # one telemetry sample in 10 goes to the page: 100 points/s, plenty for a 20 Hz plot
REPORT_S = 0.05  # the child reports to the page's process at 20 Hz
# A page that has not answered the server's ping (heartbeat.py) for this long is gone: STOP
# (``bio2haptic console --page-silence-s`` sets it). A live page in headless Chromium on the
# loaded 2-core test machine (load average 13-16) answered with gaps up to 0.6-1.5 s, over
# 3 s when a simulated rig at real-time priority took most of a core; an idle page answered
# every 0.1 s (docs/console.md). The rig's own watchdog (40 ms) covers the host, the
# stream's process; a browser's page cannot promise an answer within 40 ms.
PAGE_SILENCE_S = 3.0
# Until the page's first answer after Stream, three times that: the page has just switched to
# the live tab and draws its plots for the first time, which took over 3 s on that machine.
FIRST_ANSWER_FACTOR = 3.0


@dataclass
class Live:
    """What a page shows of a stream: decimated samples, the host session's state, the outcome."""

    case: str
    record: Path
    owner: str  # the Bokeh session that started it
    reference: object  # the TorqueReference streamed (its tissue signal and phase: the tissue's state); None: interactive
    started: float = field(default_factory=time.time)
    samples: list = field(default_factory=list)  # (sample, T_ref_Nmm, T_Nmm, alpha, flags, knob_state)
    phase: str = "starting"  # the host session's phase (bio2haptic.rig.host)
    received: int = 0
    status: object = None  # the rig's last STATUS (protocol.Status)
    realtime: bool = False  # the stream's process got real-time scheduling (SCHED_FIFO)
    total_samples: int = 0  # the stream's length in periods
    result: object = None
    error: str = ""
    done: bool = False
    answered: float = field(default_factory=time.monotonic)  # the owner page's last answer to a ping
    answers: int = 0  # the page's answers to the server's pings
    longest_silence_s: float = 0.0  # the longest gap between two answers of the page
    silent_stop: str = ""  # why the runner stopped the stream, when the page went silent
    silent_stop_at: float | None = None  # time.monotonic() (system-wide) when that STOP was sent


KNOB_WORDS = ("angle", "theta", "speed", "omega", "depth", "volume", "force", "pressure", "phase")  # shown when sent


def knob_state(record) -> dict:
    """The knob's angle and speed, the needle's depth or the infused volume of a telemetry record, if it has them.

    A prescribed-playback record (protocol.TELEMETRY_RECORD: T_meas, alpha, T_ref, coil
    temperature, flags) holds none; an interactive one (protocol.INTERACTIVE_FIELDS) holds
    θ, ω and the depth or volume; a named tuple shows every field whose name says one of
    these, with the unit its name carries.
    """
    names = getattr(record, "_fields", None) or \
        (protocol.INTERACTIVE_FIELDS if len(record) == len(protocol.INTERACTIVE_FIELDS) else None)
    named = dict(zip(names, record)) if names and len(names) == len(record) else {}
    return {name: float(value) for name, value in named.items() if any(word in name for word in KNOB_WORDS)}


def _flags(record) -> int:
    """The record's flags: by name in a named tuple, else the protocol's fifth field."""
    return int(getattr(record, "flags", record[4]))


def _child(inbox, url: str, key: bytes, record: Path, out, stop_event) -> None:
    """The stream, in the child process: ``stream()`` with a reporter on its callbacks."""
    from ..cli import REPORTED_ERRORS, error_message
    from ..rig.client import stream
    from ..rig.realtime import real_time_priority

    reference_Nmm, configure, mode = inbox.get()  # configure and mode: an interactive session (else None)
    batch, session, last = [], [], [0.0]

    def report():
        state = session[0]
        out.put(("live", batch[:], state.phase, state.received, state.status))
        batch.clear()
        last[0] = time.perf_counter()

    def on_telemetry(first, records):
        for offset in range(-first % LIVE_EVERY, len(records), LIVE_EVERY):
            record = records[offset]
            measured, alpha, reference = record[:3]  # the protocol's first three fields, whatever follows
            batch.append((first + offset, reference, measured, alpha, _flags(record), knob_state(record)))
        if time.perf_counter() - last[0] >= REPORT_S:
            report()

    with real_time_priority() as granted:
        out.put(("realtime", granted))
        try:
            result = stream(reference_Nmm, url, key, record, progress=False, on_telemetry=on_telemetry,
                            on_session=session.append, stop_event=stop_event, configure=configure, mode=mode)
            if session:
                report()
            out.put(("done", result, ""))
        except REPORTED_ERRORS as error:
            out.put(("done", None, error_message(error)))
        except KeyboardInterrupt:  # Ctrl-C in the console's terminal reaches the child too: stream() sent STOP
            out.put(("done", None, "stopped by Ctrl-C"))


class StreamRunner:
    """Runs at most one stream at a time in a child process and collects its decimated telemetry.

    Parameters
    ----------
    key : bytes or None
        The rig's pre-shared key; None refuses every stream with ``key_problem``.
    key_problem : str
        Why there is no key, told when a stream is asked for.
    page_silence_s : float or None
        A stream whose page has not answered for this long [s] is stopped; None: no page watches
        (a stream started from code).
    """
    def __init__(self, key: bytes | None, key_problem: str = "", page_silence_s: float | None = PAGE_SILENCE_S):
        self.key, self.key_problem = key, key_problem
        self.page_silence_s = page_silence_s  # None: no page watches (a stream started from code)
        self.lock = threading.Lock()
        self.live: Live | None = None
        self.context = multiprocessing.get_context("spawn")  # no fork of a process running an event loop
        self.stop_event = self.inbox = None
        self.thread: threading.Thread | None = None

    @property
    def busy(self) -> bool:
        return self.live is not None and not self.live.done

    def start(self, reference, url: str, record: Path, case: str, owner: str, interactive=None) -> Live:
        """Start streaming; refuses a second stream and a console started without a key.

        ``interactive``: (CONFIGURE payload, mode, samples) to run the case's tissue step on
        the rig for that many periods instead of playing ``reference``.
        """
        from ..rig.client import check_record_path
        from ..rig.protocol import parse_url

        if self.key is None:
            raise ParameterError(self.key_problem or "no rig key: start the console with --key-file KEY or set "
                                 "BIO2HAPTIC_RIG_KEY")
        parse_url(url)
        check_record_path(record)
        with self.lock:
            if self.busy:
                raise ParameterError(f"a stream of {self.live.case} is already running; press STOP first")
            live = self.live = Live(case, Path(record), owner, reference,
                                    total_samples=reference.t_s.size if interactive is None else interactive[2])
            # kept by the runner: a queue the parent drops before the child has unpickled it is gone
            self.stop_event, out, self.inbox = self.context.Event(), self.context.Queue(), self.context.Queue()
            process = self.context.Process(target=_child, name="console-stream", daemon=True,
                                           args=(self.inbox, url, self.key, live.record, out, self.stop_event))
            # the reference goes through a queue (its own thread writes it): as an argument it
            # fills the spawn pipe and start() waits seconds, on a loaded machine, for the
            # child's interpreter to read it, holding up the page's server
            if interactive is None:
                self.inbox.put((reference.torque_Nmm, None, None))
            else:
                configure, mode, samples = interactive
                self.inbox.put((np.zeros(samples), configure, mode))  # the reference sets the length only
            process.start()
            live.answered = time.monotonic()  # the page's silence counts from here
            self.thread = threading.Thread(target=self._follow, args=(live, process, out), daemon=True)
            self.thread.start()
        return live

    def stop(self) -> None:
        """STOP now: the child's ``stream()`` sends the protocol's STOP on its next turn."""
        if self.stop_event is not None:
            self.stop_event.set()

    def stop_if_owned_by(self, owner: str) -> None:
        if self.live is not None and self.live.owner == owner:
            self.stop()

    def page_answered(self, owner: str) -> None:
        """The owner page answered a ping: it is still there."""
        live, now = self.live, time.monotonic()
        if live is not None and live.owner == owner and not live.done:
            live.longest_silence_s = max(live.longest_silence_s, now - live.answered)
            live.answered, live.answers = now, live.answers + 1

    def _check_page(self, live: Live) -> None:
        """STOP when the page that started the stream has not answered for ``page_silence_s``."""
        if self.page_silence_s is None or live.silent_stop:
            return
        silence = time.monotonic() - live.answered
        if silence > self.page_silence_s * (1.0 if live.answers else FIRST_ANSWER_FACTOR):
            live.silent_stop = f"the page stopped answering: STOP sent after {silence * 1e3:.0f} ms without an answer"
            live.silent_stop_at = time.monotonic()
            self.stop()

    def _follow(self, live: Live, process, out) -> None:
        """Take the child's reports into ``live`` until it is done."""
        import queue

        while not live.done:
            self._check_page(live)
            try:
                message = out.get(timeout=REPORT_S)
            except queue.Empty:
                if not process.is_alive():
                    live.error, live.done = f"the stream's process ended unexpectedly (exit code {process.exitcode})", True
                continue
            if message[0] == "realtime":
                live.realtime = message[1]
            elif message[0] == "live":
                _, samples, live.phase, live.received, live.status = message
                live.samples.extend(samples)
            else:
                _, live.result, live.error = message
                if live.result is not None:
                    _write_summary(live)
                live.done = True
        process.join(timeout=5.0)


def _write_summary(live: Live) -> None:
    """``RUN.json`` beside ``RUN.csv``: the case and the stream's result, for the recordings list."""
    summary = {"case": live.case, "started": time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(live.started)),
               **asdict(live.result), "page_answers": live.answers,
               "page_longest_silence_s": round(live.longest_silence_s, 3),
               "page_silent_stop": live.silent_stop, "page_silent_stop_monotonic_s": live.silent_stop_at}
    with atomic.outputs() as staging:
        staging.file(live.record.with_suffix(".json")).write_text(json.dumps(summary, indent=2) + "\n")
