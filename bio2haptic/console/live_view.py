"""Live view while streaming: torque reference and measured torque, duty, tissue state, rig status, STOP.

The page is refreshed every 50 ms (20 Hz) from the runner's decimated telemetry, less often
when the page is slower than that (a refresh waits while the page's heartbeat is behind);
the 1 kHz stream runs in its own process and never waits for the page. The tissue's state at a
sample is the reference's tissue signal and phase at that sample (the reference was made
from them), since the rig sends torque, duty, coil temperature and flags; knob angle and
speed, depth or volume are shown too when its telemetry names them (runner.knob_state).
"""

from __future__ import annotations

from html import escape

from bokeh.layouts import column, row
from bokeh.models import Button, ColumnDataSource, Div
from bokeh.plotting import figure

from ..rig import protocol as p

REFRESH_MS = 50  # 20 Hz for the plots
TEXT_EVERY = 5  # the status text at 4 Hz: a changed Div costs the browser a layout pass
WINDOW_POINTS = 1000  # 10 s of the decimated telemetry (100 points/s) on screen
PERIOD_S = 1e-3


class LiveView:
    """The Live tab: torque reference and measured torque [N mm], duty, tissue signal, rig status and STOP.

    Parameters
    ----------
    doc : bokeh.document.Document
        The page's document; it refreshes the plots every ``REFRESH_MS`` ms.
    runner : StreamRunner
        The console's stream runner (STOP goes to it).
    stream_finished : callable
        Called with no arguments when the shown stream ends (the Recordings tab refreshes).
    heartbeat : Heartbeat
        The page's heartbeat; a refresh waits while the page is behind.
    """
    def __init__(self, doc, runner, stream_finished, heartbeat):
        self.doc, self.runner, self.stream_finished, self.heartbeat = doc, runner, stream_finished, heartbeat
        self.live = None
        self.cursor = 0
        self.source = ColumnDataSource(dict(t_s=[], T_ref_Nmm=[], T_Nmm=[], alpha=[], tissue=[]), name="live-telemetry")
        self.torque = figure(height=260, width=1100, title="torque", x_axis_label="t [s]", y_axis_label="torque [N mm]",
                             tools="save", name="live-torque")
        self.torque.line("t_s", "T_ref_Nmm", source=self.source, color="#1f77b4", line_width=2, legend_label="reference")
        self.torque.line("t_s", "T_Nmm", source=self.source, color="#d62728", legend_label="measured")
        self.torque.legend.location = "top_left"
        self.duty = figure(height=160, width=545, title="duty", x_axis_label="t [s]", y_axis_label="alpha",
                           tools="save", x_range=self.torque.x_range)
        self.duty.line("t_s", "alpha", source=self.source, color="#2ca02c")
        self.tissue = figure(height=160, width=545, title="tissue signal", x_axis_label="t [s]", tools="save",
                             x_range=self.torque.x_range)
        self.tissue.line("t_s", "tissue", source=self.source, color="#7f7f7f")
        self.stop_button = Button(label="STOP", button_type="danger", width=320, height=90, disabled=True,
                                  name="stop", stylesheets=[":host { --font-size: 28px; } .bk-btn { font-size: 28px; "
                                                            "font-weight: bold; }"])
        self.stop_button.on_click(self.stop)
        self.status = Div(width=760, height=110, name="live-status",  # fixed size: no re-layout on each change
                          text="<i>no stream yet: open a case and press Stream</i>")
        self.state = Div(width=760, height=24, name="live-tissue")
        self.ticks = 0
        self.layout = column(Div(text="<h2>Live</h2>"), row(self.stop_button, column(self.status, self.state)),
                             self.torque, row(self.duty, self.tissue))
        doc.add_periodic_callback(self.refresh, REFRESH_MS)

    def attach(self, live) -> None:
        """Show this stream (the one the page just started)."""
        self.live, self.cursor = live, 0
        self.source.data = dict(t_s=[], T_ref_Nmm=[], T_Nmm=[], alpha=[], tissue=[])
        self.tissue.title.text = ("tissue force [N] or pressure [Pa], from the rig" if live.reference is None
                                  else f"tissue signal [{live.reference.scaling.unit}]")
        self.stop_button.disabled = False

    def stop(self) -> None:
        self.runner.stop()
        self.status.text = "<b>STOP sent</b>"

    def refresh(self) -> None:
        live = self.live
        if live is None and self.runner.live is not None:
            self.attach(self.runner.live)  # a stream another page started: watch it too
            live = self.live
        if live is None or (self.heartbeat.behind and not live.done):
            return  # the page is still busy with the last update: the next one carries both
        new = live.samples[self.cursor:]
        self.cursor += len(new)
        if new:
            self.source.stream(dict(t_s=[s[0] * PERIOD_S for s in new], T_ref_Nmm=[s[1] for s in new],
                                    T_Nmm=[s[2] for s in new], alpha=[s[3] for s in new],
                                    tissue=[_tissue_value(live, s) for s in new]),
                               rollover=WINDOW_POINTS)
        self.ticks += 1
        if self.ticks % TEXT_EVERY and not live.done:
            return
        status = self._status_html(live)
        if status != self.status.text:
            self.status.text = status
        if live.samples and live.reference is None:  # an interactive session: the tissue's state is the rig's
            self.state.text = "tissue and knob, from the rig" + _knob_html(live.samples[-1][5])
        elif live.samples:
            sample = min(live.samples[-1][0], live.reference.phase.size - 1)
            self.state.text = (f"tissue: <b>{escape(str(live.reference.phase[sample]))}</b>, "
                               f"{live.reference.signal[sample]:.4g} {live.reference.scaling.unit} at model time "
                               f"{live.reference.model_t_s[sample]:.2f} s" + _knob_html(live.samples[-1][5]))
        if live.done and not self.stop_button.disabled:
            self.stop_button.disabled = True
            self.stream_finished()

    def _status_html(self, live) -> str:
        status = live.status
        lines = [f"<b>{escape(live.case)}</b> to {escape(str(live.record))} (stream process "
                 f"{'real-time' if live.realtime else 'at normal priority'})",
                 f"host phase <b>{escape(live.phase)}</b>; "
                 f"received {live.received * PERIOD_S:.2f} of {live.total_samples * PERIOD_S:.2f} s"]
        if status is not None:
            auth, replay, malformed, other = status.dropped
            lines.append(f"rig: armed <b>{'yes' if status.armed else 'no'}</b>, running "
                         f"<b>{'yes' if status.running else 'no'}</b>, reason {escape(p.REASONS.get(status.reason, str(status.reason)))}; "
                         f"dropped packets auth {auth}, replay {replay}, malformed {malformed}, other {other}")
        if live.samples:
            flags = live.samples[-1][4]
            names = [name for bit, name in p.FLAG_NAMES.items() if flags & bit]
            lines.append(f"flags {escape(', '.join(names) or 'none')}; watchdog "
                         f"<b>{'TRIPPED' if flags & p.FLAG_WATCHDOG else 'ok'}</b>")
        if live.silent_stop:
            lines.append(f"<span style='color:#b00020;font-weight:bold'>{escape(live.silent_stop)}</span>")
        if live.done:
            result = live.result
            lines.append(f"<span style='color:#b00020;font-weight:bold'>error: {escape(live.error)}</span>" if live.error
                         else f"<b>stream ended</b>{' (stopped)' if result.stopped_by_user else ''}: "
                         f"{result.samples_received} samples received, RMSE {result.rmse_Nmm:.2f} N mm")
        return "<br>".join(lines)


def _tissue_value(live, sample) -> float:
    """The tissue's signal at a live sample: the rig's (interactive) or the streamed reference's."""
    if live.reference is None:
        return float(sample[5].get("force_N_or_pressure_Pa", float("nan")))
    signal = live.reference.signal
    return float(signal[min(sample[0], signal.size - 1)])


def _knob_html(state: dict) -> str:
    """The knob's angle and speed, the needle's depth, the volume, as the rig's telemetry names them (if it does)."""
    return "".join(f"; {escape(name)} <b>{value:.4g}</b>" for name, value in state.items())
