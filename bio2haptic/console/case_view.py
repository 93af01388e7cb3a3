"""Case view: one case's parameters with units and sources, its reference, its checks; render, play, stream.

Everything shown comes from the library the CLI uses: ``pipeline.prepare_reference`` for
the reference and the checks that need no closed loop, ``pipeline.render``/``write`` and
``interactive.play.play_case`` for the buttons, ``runner.StreamRunner`` (``stream()``)
for the rig.
"""

from __future__ import annotations

import base64
import dataclasses
import time
from html import escape
from pathlib import Path

import numpy as np
from bokeh.layouts import column, row
from bokeh.models import Button, Checkbox, Div, LinearAxis, Range1d, TextInput
from bokeh.plotting import figure

from ..cases import Case
from ..cli import REPORTED_ERRORS, error_message
from . import background
from .background import error_html

STATUS_COLOURS = {"pass": "#1b7f3b", "warn": "#b26a00", "fail": "#b00020"}
UNIT_WORDS = {"m", "m2", "m3", "s", "Pa", "N", "Nmm", "mm", "kg", "Hz", "C", "K", "rad", "V", "A"}
PLOT_POINTS = 4000  # the reference is drawn from at most this many samples
INTERACTIVE_SESSION_S = 120.0  # an interactive case on the rig runs until STOP, or this long


def unit_of(key: str) -> str:
    """The SI unit a parameter's name carries as its suffix (docs/parameter-files.md); '1' if none."""
    words = key.split("_")
    tail = 0
    while tail < len(words) - 1 and words[len(words) - 1 - tail] in UNIT_WORDS:
        tail += 1
    return " ".join(words[len(words) - tail:]) or "1"


def parameter_rows(case: Case) -> list[tuple[str, str, str, str]]:
    """(name, value, unit, source) of the case's tissue parameters, its overrides marked as such."""
    from tissue_models.infusion import InfusionParameters
    from tissue_models.needle import load_needle_parameters
    from tissue_models.parameter_sets import load_parameter_set

    rows = []
    if case.kind != "needle":
        loaded = load_parameter_set(case.infusion_parameters, InfusionParameters)
        for key, value in dataclasses.asdict(loaded.values).items():
            source = loaded.sources.get(key, "")
            if key in case.overrides:
                value, source = case.overrides[key], f"case override (was {value:g}: {source})"
            rows.append((f"{case.infusion_parameters}.{key}", f"{value:g}", unit_of(key), source))
    if case.kind != "infusion":
        loaded = load_needle_parameters(case.needle_parameters)
        for key, value in dataclasses.asdict(loaded.values).items():
            if key != "layers":
                rows.append((f"{case.needle_parameters}.{key}", f"{value:g}", unit_of(key), loaded.sources.get(key, "")))
        for layer in loaded.values.layers:
            for key, value in dataclasses.asdict(layer).items():
                if key != "name":
                    rows.append((f"layer {layer.name}.{key}", f"{value:g}", unit_of(key),
                                 loaded.sources.get(f"layers.{layer.name}.{key}", "")))
    for key, value in case.motion.items():
        rows.append((f"motion.{key}", f"{value:g}", unit_of(key), f"case file {case.path.name if case.path else ''}"))
    for index, (duration, start, end) in enumerate(case.program):
        rows.append((f"program step {index + 1}", f"{duration:g} s, Q {start:g} to {end:g}", "s, m3/s",
                     f"case file {case.path.name if case.path else ''}"))
    return rows


def html_table(header: tuple[str, ...], rows, colour_column: int | None = None) -> str:
    """An HTML table of ``rows`` under ``header``, every cell escaped.

    Parameters
    ----------
    header : tuple of str
        The column titles.
    rows : iterable of sequences
        One sequence of cell values per row (shown with ``str``).
    colour_column : int or None
        Index of a column whose ``pass``/``warn``/``fail`` cells are coloured; None colours none.

    Returns
    -------
    str
        The ``<table>`` element.
    """
    def cell(index, text):
        colour = STATUS_COLOURS.get(text) if index == colour_column else None
        style = f' style="color:{colour};font-weight:bold"' if colour else ""
        return f"<td{style}>{escape(str(text))}</td>"

    head = "".join(f"<th style='text-align:left'>{escape(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(cell(i, v) for i, v in enumerate(r)) + "</tr>" for r in rows)
    return f"<table style='border-collapse:collapse;font-size:12px' cellpadding='3'><tr>{head}</tr>{body}</table>"


def checks_html(checks) -> str:
    """The checks of a rendering as a table of status, name and message.

    Parameters
    ----------
    checks : iterable of Check or dict
        Check objects, or their dicts as read back from ``report.json``.

    Returns
    -------
    str
        The ``<table>`` element, statuses coloured.
    """
    rows = [(c["status"], c["name"], c["message"]) if isinstance(c, dict) else (c.status, c.name, c.message)
            for c in checks]
    return html_table(("status", "check", "message"), rows, colour_column=0)


def png_html(path: Path, width: int = 900) -> str:
    """A PNG file embedded in an ``<img>`` element as base64 data.

    Parameters
    ----------
    path : Path
        The PNG file.
    width : int
        Display width [px].

    Returns
    -------
    str
        The ``<img>`` element.
    """
    data = base64.b64encode(Path(path).read_bytes()).decode()
    return f'<img src="data:image/png;base64,{data}" width="{width}">'


def reference_figure(reference):
    """The torque reference [N mm] and the tissue signal (second axis, its own unit) against playback time.

    Parameters
    ----------
    reference : Reference
        A prepared reference (``pipeline.prepare_reference``): ``t_s``, ``torque_Nmm``, ``signal``
        and its scaling's unit.

    Returns
    -------
    bokeh.plotting.figure
        The plot, drawn from at most ``PLOT_POINTS`` samples.
    """
    every = max(1, reference.t_s.size // PLOT_POINTS)
    t = reference.t_s[::every]
    plot = figure(height=300, width=1100, title="torque reference and tissue signal", x_axis_label="playback t [s]",
                  y_axis_label="torque reference [N mm]", tools="pan,box_zoom,reset,save")
    plot.line(t, reference.torque_Nmm[::every], color="#1f77b4", line_width=2, legend_label="T_ref [N mm]")
    signal = reference.signal[::every]
    low, high = float(np.min(signal)), float(np.max(signal))
    plot.extra_y_ranges = {"tissue": Range1d(low - 0.05 * (high - low or 1.0), high + 0.05 * (high - low or 1.0))}
    plot.add_layout(LinearAxis(y_range_name="tissue", axis_label=f"tissue signal [{reference.scaling.unit}]"), "right")
    plot.line(t, signal, color="#7f7f7f", y_range_name="tissue", legend_label=f"tissue [{reference.scaling.unit}]")
    plot.legend.location = "top_left"
    return plot


class CaseView:
    """The Case tab: one case's parameters, reference and checks, and the render, play and stream buttons.

    Parameters
    ----------
    doc : bokeh.document.Document
        The page's document.
    out_dir : Path
        Folder the renderings, plays and recordings are written to.
    runner : StreamRunner
        The console's stream runner.
    rig_url : str
        The rig address shown first, ``udp://HOST:PORT``.
    streaming_started : callable
        Called with no arguments once a stream has started (the page switches to the Live tab).
    """
    def __init__(self, doc, out_dir: Path, runner, rig_url: str, streaming_started):
        self.doc, self.out_dir, self.runner, self.streaming_started = doc, out_dir, runner, streaming_started
        self.case: Case | None = None
        self.reference = None
        self.checks = []
        self.header = Div(width=1100, name="case-header", text="<h2>Case</h2><i>open a case from the library</i>")
        self.plot_holder = column(Div())
        self.report = Div(width=1100, name="case-report")
        self.parameters = Div(width=1100, name="case-parameters")
        self.render_button = Button(label="Render on the knob model", width=220, disabled=True)
        self.play_button = Button(label="Play (virtual operator)", width=220, disabled=True)
        self.rig = TextInput(title="rig", name="rig-address", value=rig_url, placeholder="udp://HOST:PORT", width=260)
        self.force = Checkbox(label="stream even if a check fails")
        self.stream_button = Button(label="Stream to the rig", name="stream", button_type="success", width=220,
                                    disabled=True)
        self.message = Div(width=1100)
        self.output = Div(width=1100)
        self.render_button.on_click(self.render)
        self.play_button.on_click(self.play)
        self.stream_button.on_click(self.stream)
        self.layout = column(self.header, self.plot_holder, self.report,
                             row(self.render_button, self.play_button, self.rig, self.force, self.stream_button),
                             self.message, self.output, Div(text="<h3>Parameters</h3>"), self.parameters)

    def _stamp(self) -> str:
        return time.strftime("%Y%m%d-%H%M%S")

    def show(self, case: Case) -> None:
        """Open a case: its text at once, its reference and checks when computed."""
        self.case, self.reference = case, None
        for button in (self.render_button, self.play_button, self.stream_button):
            button.disabled = True
        sources = "; ".join(case.sources)
        self.header.text = (f"<h2>{escape(case.name)}: {escape(case.title)}</h2><p>{escape(case.context)}</p>"
                            f"<p><b>sources</b> {escape(sources)}</p>")
        self.report.text, self.message.text, self.output.text = "<i>computing the reference ...</i>", "", ""
        self.plot_holder.children = [Div()]
        try:
            self.parameters.text = html_table(("parameter", "value", "unit", "source"), parameter_rows(case))
        except REPORTED_ERRORS as error:
            self.parameters.text = error_html(error_message(error))
        from .. import pipeline

        background.run(self.doc, lambda: pipeline.prepare_reference(case), lambda result, error: self._shown(case, result, error))

    def _shown(self, case, result, error) -> None:
        if case is not self.case:
            return  # another case was opened meanwhile
        if error:
            self.report.text = error_html(error)
            return
        _, self.reference, self.checks = result
        self.plot_holder.children = [reference_figure(self.reference)]
        scaling = self.reference.scaling
        self.report.text = (f"<h3>Perceptual report</h3><p>{escape(scaling.describe())}; "
                            f"{self.reference.t_s[-1]:.1f} s of playback</p>" + checks_html(self.checks))
        self.render_button.disabled = self.stream_button.disabled = False
        self.play_button.disabled = not case.interactive

    def _finished(self, what: str, result, error) -> None:
        self.render_button.disabled = False
        self.play_button.disabled = not (self.case and self.case.interactive)
        if error:
            self.output.text = error_html(error)
            return
        report, files = result.report, result.files
        verdict = f": verdict {report['verdict']}" if "verdict" in report else ""
        self.output.text = (f"<h3>{what}{escape(verdict)}</h3>" + checks_html(report["checks"])
                            + f"<p>wrote {escape(', '.join(map(str, files)))}</p>"
                            + png_html(next(path for path in files if path.suffix == ".png")))

    def render(self) -> None:
        from .. import pipeline

        case, out = self.case, self.out_dir / f"render_{self.case.name}_{self._stamp()}"
        self.render_button.disabled = True
        self.output.text = "<i>rendering on the knob model ...</i>"
        background.run(self.doc, lambda: pipeline.write(pipeline.render(case), out),
                       lambda result, error: self._finished("Rendering", result, error))

    def play(self) -> None:
        from ..interactive import play

        case, out = self.case, self.out_dir / f"play_{self.case.name}_{self._stamp()}"
        self.play_button.disabled = True
        self.output.text = "<i>playing with the virtual operator ...</i>"
        background.run(self.doc, lambda: play.play_case(case, out),
                       lambda result, error: self._finished("Play", result, error))

    def _interactive_session(self):
        """A case with [interactive] runs its tissue step on the rig: (CONFIGURE, mode, samples); else None."""
        if not self.case.interactive:
            return None
        from ..interactive import play
        from ..knob import KNOB_ACTUATOR
        from ..rig.interactive_session import configure_message

        session = play.interactive_for(self.case, KNOB_ACTUATOR)
        return configure_message(session), session.mode, int(round(INTERACTIVE_SESSION_S / session.dt_s))

    def stream(self) -> None:
        from ..perception import refuse_failed

        try:
            refuse_failed(self.case.name, self.checks, self.force.active)
            record = self.out_dir / f"{self.case.name}_{self._stamp()}.csv"
            for count in range(2, 100):  # two streams started within one second
                if not record.exists():
                    break
                record = self.out_dir / f"{self.case.name}_{self._stamp()}-{count}.csv"
            interactive = self._interactive_session()
            self.runner.start(None if interactive else self.reference, self.rig.value.strip(), record, self.case.name,
                              self.doc.session_context.id, interactive=interactive)
        except REPORTED_ERRORS as error:
            self.message.text = error_html(error_message(error))
            return
        self.message.text = f"streaming {escape(self.case.name)} to {escape(self.rig.value)}"
        self.streaming_started()
