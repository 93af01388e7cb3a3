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

from kernel.validation import ParameterError

from .. import atomic

LIVE_EVERY = 10  # one telemetry sample in 10 goes to the page: 100 points/s, plenty for a 20 Hz plot
REPORT_S = 0.05  # the child reports to the page's process at 20 Hz


@dataclass
class Live:
    """What a page shows of a stream: decimated samples, the host session's state, the outcome."""

    case: str
    record: Path
    owner: str  # the Bokeh session that started it
    reference: object  # the TorqueReference streamed: its tissue signal and phase give the tissue's state
    started: float = field(default_factory=time.time)
    samples: list = field(default_factory=list)  # (sample, T_ref_Nmm, T_Nmm, alpha, flags)
    phase: str = "starting"  # the host session's phase (bio2haptic.rig.host)
    received: int = 0
    status: object = None  # the rig's last STATUS (protocol.Status)
    realtime: bool = False  # the stream's process got real-time scheduling (SCHED_FIFO)
    result: object = None
    error: str = ""
    done: bool = False


def _child(reference_Nmm, url: str, key: bytes, record: Path, out, stop_event) -> None:
    """The stream, in the child process: ``stream()`` with a reporter on its callbacks."""
    from ..cli import REPORTED_ERRORS, error_message
    from ..rig.client import stream
    from ..rig.realtime import real_time_priority

    out.put(("realtime", real_time_priority()))
    batch, session, last = [], [], [0.0]

    def report():
        state = session[0]
        out.put(("live", batch[:], state.phase, state.received, state.status))
        batch.clear()
        last[0] = time.perf_counter()

    def on_telemetry(first, records):
        for offset in range(-first % LIVE_EVERY, len(records), LIVE_EVERY):
            measured, alpha, reference, _, flags = records[offset]
            batch.append((first + offset, reference, measured, alpha, flags))
        if time.perf_counter() - last[0] >= REPORT_S:
            report()

    try:
        result = stream(reference_Nmm, url, key, record, progress=False, on_telemetry=on_telemetry,
                        on_session=session.append, stop_event=stop_event)
        if session:
            report()
        out.put(("done", result, ""))
    except REPORTED_ERRORS as error:
        out.put(("done", None, error_message(error)))
    except KeyboardInterrupt:  # Ctrl-C in the console's terminal reaches the child too: stream() sent STOP
        out.put(("done", None, "stopped by Ctrl-C"))


class StreamRunner:
    def __init__(self, key: bytes | None, key_problem: str = ""):
        self.key, self.key_problem = key, key_problem
        self.lock = threading.Lock()
        self.live: Live | None = None
        self.context = multiprocessing.get_context("spawn")  # no fork of a process running an event loop
        self.stop_event = None
        self.thread: threading.Thread | None = None

    @property
    def busy(self) -> bool:
        return self.live is not None and not self.live.done

    def start(self, reference, url: str, record: Path, case: str, owner: str) -> Live:
        """Start streaming; refuses a second stream and a console started without a key."""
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
            live = self.live = Live(case, Path(record), owner, reference)
            self.stop_event, out = self.context.Event(), self.context.Queue()
            process = self.context.Process(target=_child, name="console-stream", daemon=True,
                                           args=(reference.torque_Nmm, url, self.key, live.record, out,
                                                 self.stop_event))
            process.start()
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

    def _follow(self, live: Live, process, out) -> None:
        """Take the child's reports into ``live`` until it is done."""
        import queue

        while not live.done:
            try:
                message = out.get(timeout=0.5)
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
               **asdict(live.result)}
    with atomic.outputs() as staging:
        staging.file(live.record.with_suffix(".json")).write_text(json.dumps(summary, indent=2) + "\n")
