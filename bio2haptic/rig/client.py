"""Streaming client and recorder: play a torque reference into the rig and record what it measured.

The reference goes out in blocks a lead time ahead of the rig's clock, so the rig's 1 kHz
loop never waits for the network. The lead (30 ms) is shorter than the rig's 50 ms
watchdog: if the client dies, the rig runs out of reference and reaches zero duty within
the watchdog time, and a normal stream ends before the watchdog can trip. Telemetry is
written to CSV (or TDMS) by a writer thread and flushed to disk at least every 100 ms, so
a crash of the client loses at most the last 100 ms. Ctrl-C sends STOP and closes the file.
"""

from __future__ import annotations

import os
import queue
import socket
import threading
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from kernel.validation import ParameterError

from ..progress import Progress
from . import protocol as p
from .host import HostSession, StreamResult

__all__ = ["Recorder", "StreamResult", "stream"]

FLUSH_S = 0.1
HEARTBEAT_S = 0.01  # interactive mode: a STATUS_REQUEST every 10 ms keeps the rig's 40 ms watchdog fed
COLUMNS = ("t_s", "sample", "T_ref_Nmm", "T_Nmm", "alpha", "coil_C", "flags")
UNITS = ("s", "", "N·mm", "N·mm", "", "°C", "")  # TDMS unit_string of each channel (LabVIEW shows it)
# interactive mode: the knob's motion and the tissue's answer first (docs/rig-protocol.md, "The recording")
INTERACTIVE_COLUMNS = {"needle": ("theta_rad", "omega_rad_s", "z_m", "F_N", "phase"),
                       "syringe": ("theta_rad", "omega_rad_s", "V_m3", "p_Pa", "phase")}
INTERACTIVE_UNITS = {"needle": ("rad", "rad/s", "m", "N", ""), "syringe": ("rad", "rad/s", "m³", "Pa", "")}


RECORD_SUFFIXES = (".csv", ".tdms")


def check_record_path(path: Path) -> None:
    """Refuse a recording path whose suffix names a format the recorder does not write."""
    if Path(path).suffix.lower() not in RECORD_SUFFIXES:
        raise ParameterError(f"the recording {path} must end in {' or '.join(RECORD_SUFFIXES)} "
                             f"(CSV, or TDMS for LabVIEW), got {Path(path).suffix or 'no suffix'!r}")


class Recorder:
    """Telemetry to CSV, or to TDMS (LabVIEW's format, via npTDMS) for a ``.tdms`` path.

    Rows are handed to a writer thread at least every :data:`FLUSH_S` seconds, which writes
    them (CSV lines with an fsync, or one appended TDMS segment), so a crash keeps what was
    received. The disk is never touched by the caller's thread: an fsync can take longer
    than the rig's 40 ms watchdog on a busy disk, and the stream's loop must keep sending.
    """

    def __init__(self, path: Path, period_s: float, mode: str | None = None):
        check_record_path(path)
        self.path = Path(path)
        self.period_s = period_s
        self.mode = mode  # "needle" or "syringe": interactive records
        extra = INTERACTIVE_COLUMNS[mode] if mode else ()
        self.columns = (*COLUMNS[:2], *extra, *COLUMNS[2:])
        self.units = (*UNITS[:2], *(INTERACTIVE_UNITS[mode] if mode else ()), *UNITS[2:])
        self.tdms = self.path.suffix.lower() == ".tdms"
        self.rows: list[tuple] = []
        self.started = False  # the first TDMS segment (with the properties) is written
        self.start_utc = datetime.now(timezone.utc).replace(tzinfo=None)
        if self.tdms:
            self.path.write_bytes(b"")
        else:
            self.file = open(self.path, "w", encoding="utf-8")
            self.file.write(",".join(self.columns) + "\n")
        self.last_flush = time.perf_counter()
        self.batches: queue.Queue = queue.Queue()
        self.error: OSError | None = None  # the writer thread's first failure, raised by close()
        self.writer = threading.Thread(target=self._write_batches, name="recorder", daemon=True)
        self.writer.start()

    def write(self, first_sample: int, records) -> None:
        for offset, record in enumerate(records):
            measured, alpha, reference, coil, flags, *motion = record
            sample = first_sample + offset
            self.rows.append((sample * self.period_s, sample, *motion, reference, measured, alpha, coil, flags))
        if time.perf_counter() - self.last_flush >= FLUSH_S:
            self._hand_over()

    def flush(self) -> None:
        """Write every row received so far, and return once it is on disk."""
        self._hand_over()
        self.batches.join()

    def close(self) -> None:
        """Write what is left, stop the writer thread and close the file."""
        self._hand_over()
        self.batches.put(None)
        self.writer.join()
        if not self.tdms:
            self.file.close()
        if self.error is not None:
            raise self.error

    def _hand_over(self) -> None:
        # The rows are forgotten as soon as they are queued: SIGTERM raises wherever it lands,
        # and close() hands over again, which must not write them twice.
        rows, self.rows = self.rows, []
        if rows:
            self.batches.put(rows)
        self.last_flush = time.perf_counter()

    def _write_batches(self) -> None:
        while (rows := self.batches.get()) is not None:
            try:
                self._write(rows)
            except OSError as error:  # a full or vanished disk: told by close(), the stream goes on
                self.error = self.error or error
            finally:
                self.batches.task_done()
        self.batches.task_done()

    def _write(self, rows: list[tuple]) -> None:
        if self.tdms:
            from nptdms import ChannelObject, TdmsWriter

            columns = list(zip(*rows))
            channels = [ChannelObject("telemetry", name, np.asarray(values), properties=properties)
                        for name, values, properties in zip(self.columns, columns, self._channel_properties())]
            with TdmsWriter(self.path, mode="a") as writer:
                writer.write_segment([*self._tdms_header(), *channels])
            self.started = True
            return
        self.file.write("".join(f"{row[0]:.6f},{row[1]}," + "".join(f"{value:.7g}," for value in row[2:-5])
                                + f"{row[-5]:.7g},{row[-4]:.7g},{row[-3]:.7g},{row[-2]:.5g},{row[-1]}\n"
                                for row in rows))
        self.file.flush()
        os.fsync(self.file.fileno())

    def _tdms_header(self) -> list:
        """The file's and the group's properties, with the first segment only."""
        if self.started:
            return []
        from nptdms import GroupObject, RootObject

        from ..provenance import package_version

        return [RootObject({"name": "bio2haptic rig telemetry", "bio2haptic_version": package_version(),
                            "sample_period_s": self.period_s}),
                GroupObject("telemetry", {"description": "one row per 1 kHz control period of the rig"})]

    def _channel_properties(self) -> list[dict]:
        """LabVIEW's waveform properties (start, increment, unit), with the first segment only."""
        if self.started:
            return [{} for _ in self.columns]
        start = np.datetime64(self.start_utc, "us")
        return [{"wf_start_time": start, "wf_increment": self.period_s, "wf_start_offset": 0.0, "unit_string": unit}
                for unit in self.units]


def _last_status(session: HostSession, link: socket.socket, started: float, wait_s: float = 0.2) -> None:
    """After STOP, take the rig's answers for up to ``wait_s`` until its STATUS says it disarmed."""
    deadline = time.perf_counter() + wait_s
    while time.perf_counter() < deadline and (session.status is None or session.status.armed):
        try:
            datagram, _ = link.recvfrom(p.MAX_DATAGRAM + 1)
        except (socket.timeout, ConnectionRefusedError):
            continue
        session.receive(datagram, time.perf_counter() - started)


def _heartbeat(session: HostSession, send, finished: threading.Event, period_s: float = HEARTBEAT_S) -> None:
    while not finished.wait(period_s):
        try:
            send(session.heartbeat())
        except OSError:
            return


def stream(reference_Nmm, url: str, key: bytes, record: Path, *, lead_s: float = 0.03, period_s: float = 1e-3,
           progress=True, answer_timeout_s: float = 1.0, on_telemetry=None, on_session=None,
           stop_event=None, configure: bytes | None = None, mode: str | None = None) -> StreamResult:
    """Open a session with the rig, stream the reference, record the telemetry, stop.

    A caller that watches the stream (the console) passes ``on_telemetry(first_sample,
    records)``, called after each block is recorded; ``on_session(session)``, called once
    with the :class:`HostSession` so its status can be read; and ``stop_event`` (a
    ``threading.Event``): setting it ends the stream as Ctrl-C does, STOP sent at once.

    Interactive mode: ``configure`` (a CONFIGURE payload) and ``mode`` ("needle" or
    "syringe", the recording's columns); ``reference_Nmm`` then only sets the length.

    The recording is opened before the rig is touched (a path that cannot be written stops
    here, not with the rig armed) and removed again if the rig never answered. STOP is sent
    however the stream ends: at the end, on Ctrl-C, on a signal turned into an exception.
    """
    host, port = p.parse_url(url)
    try:
        address = socket.getaddrinfo(host, port, socket.AF_INET, socket.SOCK_DGRAM)[0][4]
    except socket.gaierror as error:
        raise ParameterError(f"cannot resolve rig host {host!r}: {error.strerror}") from None
    session = HostSession(key, reference_Nmm, period_s=period_s, lead_s=lead_s, answer_timeout_s=answer_timeout_s,
                          configure=configure)
    recorder = Recorder(record, period_s, mode)
    if on_telemetry is None:
        session.on_telemetry = recorder.write
    else:
        def watched(first, records):
            recorder.write(first, records)
            on_telemetry(first, records)
        session.on_telemetry = watched
    if on_session is not None:
        on_session(session)
    link = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    link.settimeout(0.002)

    def send(datagrams) -> None:
        for datagram in datagrams:  # once armed, to the session's own port if the rig gave one
            link.sendto(datagram, (address[0], session.session_port or address[1]))

    stopped_by_user = False
    started = last_report = time.perf_counter()
    finished = threading.Event()
    if configure is not None:  # the watchdog's heartbeat apart from the loop, which may wait on a disk's fsync
        threading.Thread(target=_heartbeat, args=(session, send, finished), daemon=True).start()
    shown = Progress(session.total, "streaming") if progress else None
    try:
        while not session.done:
            if stop_event is not None and stop_event.is_set():
                stopped_by_user = True
                send(session.stop())
                _last_status(session, link, started)  # so the caller can show the rig's state after STOP
                break
            send(session.poll(time.perf_counter() - started))
            try:
                datagram, _ = link.recvfrom(p.MAX_DATAGRAM + 1)
            except (socket.timeout, ConnectionRefusedError):
                continue
            send(session.receive(datagram, time.perf_counter() - started))
            if shown is not None and time.perf_counter() - last_report > 0.5:
                last_report = time.perf_counter()
                dropped = sum(session.status.dropped) if session.status else 0
                shown.advance_to(session.received, f"{session.received * period_s:.2f} / "
                                 f"{session.total * period_s:.2f} s, RMSE {session.result().rmse_Nmm:.2f} N mm, "
                                 f"rig dropped {dropped} packets")
    except KeyboardInterrupt:
        stopped_by_user = True
    finally:
        finished.set()
        try:
            send(session.stop())
        except OSError:
            pass
        link.close()
        if shown is not None:
            shown.close(finished=False)
        recorder.close()  # last: a disk that refused the recording raises here
    if session.phase == "failed":
        if not session.received:
            Path(record).unlink(missing_ok=True)
        raise ParameterError(f"rig at {url}: {session.error}")
    return session.result(stopped_by_user)
