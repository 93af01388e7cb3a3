"""Recordings view: the console's finished streams with their summary; one click diagnoses one.

A rig recording holds t_s, T_ref_Nmm, T_Nmm and alpha, so it is diagnosed as the
``actuator`` kind (the knob's model), by the same ``run_diagnosis`` and ``write_outputs``
as ``bio2haptic diagnose REC --kind actuator --json ... --figure ...``.
"""

from __future__ import annotations

import json
from html import escape
from pathlib import Path

from bokeh.layouts import column, row
from bokeh.models import Button, ColumnDataSource, DataTable, Div, TableColumn

from . import background
from .background import error_html
from .case_view import png_html

KIND = "actuator"


def recordings(folder: Path) -> list[dict]:
    """The recordings of ``folder``, newest first, each with its stream summary when there is one."""
    rows = []
    for path in sorted(Path(folder).glob("*.csv"), key=lambda p: p.stat().st_mtime, reverse=True):
        summary_path = path.with_suffix(".json")
        summary = json.loads(summary_path.read_text()) if summary_path.exists() else {}
        rows.append({"file": path.name, "case": summary.get("case", ""), "started": summary.get("started", ""),
                     "received": summary.get("samples_received", ""),
                     "rmse": f"{summary['rmse_Nmm']:.2f}" if "rmse_Nmm" in summary else "",
                     "stopped": ("page silent" if summary.get("page_silent_stop") else "yes")
                     if summary.get("stopped_by_user") else ("no" if summary else ""),
                     "diagnosed": "yes" if path.with_name(f"diagnose_{path.stem}.json").exists() else ""})
    return rows


def diagnose_recording(path: Path) -> tuple[object, list[Path]]:
    """Diagnose one rig recording as the ``actuator`` kind and write its JSON and figure beside it.

    Parameters
    ----------
    path : Path
        A recording with ``t_s``, ``T_ref_Nmm``, ``T_Nmm`` and ``alpha`` columns.

    Returns
    -------
    tuple
        The ``Diagnosis`` and the written paths (``diagnose_STEM.json``, ``diagnose_STEM.png``).
    """
    from ..diagnose.report import diagnosis_provenance, run_diagnosis, write_outputs

    d = run_diagnosis(path, kind=KIND)
    outputs = (path.with_name(f"diagnose_{path.stem}.json"), path.with_name(f"diagnose_{path.stem}.png"))
    written = write_outputs(d, *outputs, force=True, provenance=diagnosis_provenance(path))
    return d, written


class RecordingsView:
    """The Recordings tab: the finished streams of a folder with their summaries, and a Diagnose button.

    Parameters
    ----------
    doc : bokeh.document.Document
        The page's document.
    folder : Path
        Folder the console's recordings (``*.csv`` with a ``.json`` summary) are written to.
    """
    COLUMNS = ("file", "case", "started", "received", "rmse", "stopped", "diagnosed")

    def __init__(self, doc, folder: Path):
        self.doc, self.folder = doc, folder
        self.source = ColumnDataSource({name: [] for name in self.COLUMNS}, name="recordings")
        titles = {"received": "samples", "rmse": "RMSE [N mm]", "stopped": "stopped by STOP"}
        self.table = DataTable(source=self.source, name="recordings-table", width=1100, height=220, index_position=None,
                               columns=[TableColumn(field=name, title=titles.get(name, name)) for name in self.COLUMNS])
        self.refresh_button = Button(label="Refresh", width=120)
        self.diagnose_button = Button(label="Diagnose", button_type="primary", width=160, disabled=True,
                                      name="diagnose")
        self.report = Div(width=1100, name="diagnosis")
        self.refresh_button.on_click(self.refresh)
        self.diagnose_button.on_click(self.diagnose)
        self.source.selected.on_change("indices", lambda attr, old, new: self._selected())
        self.layout = column(Div(text="<h2>Recordings</h2>"), row(self.refresh_button, self.diagnose_button),
                             self.table, self.report)
        self.refresh()

    def refresh(self) -> None:
        self.rows = recordings(self.folder)
        self.source.data = {name: [r[name] for r in self.rows] for name in self.COLUMNS}
        self.source.selected.indices = [0] if self.rows else []
        self._selected()

    def _selected(self) -> None:
        self.diagnose_button.disabled = not self.source.selected.indices

    def diagnose(self) -> None:
        indices = self.source.selected.indices
        if not indices or indices[0] >= len(self.rows):
            return
        path = self.folder / self.rows[indices[0]]["file"]
        self.diagnose_button.disabled = True
        self.report.text = f"<i>diagnosing {escape(path.name)} as a {KIND} recording ...</i>"
        background.run(self.doc, lambda: diagnose_recording(path), self._diagnosed)

    def _diagnosed(self, result, error) -> None:
        self.diagnose_button.disabled = False
        if error:
            self.report.text = error_html(error)
            return
        d, written = result
        misfit = "".join(f"<li>{escape(reason)}</li>" for reason in d.misfit)
        self.report.text = (f"<h3>Diagnosis: verdict {escape(d.verdict)}</h3>"
                            + "".join(f"<p>warning: {escape(w)}</p>" for w in d.warnings)
                            + f"<p>nominal model RMSE {d.baseline.rmse_fit:.4g} N mm fitted, "
                            f"{d.baseline.rmse_holdout:.4g} N mm held out; took {d.seconds:.1f} s</p>"
                            + (f"<ul>{misfit}</ul>" if misfit else "")
                            + f"<p>{escape(d.explanation)}</p>"
                            + f"<p>wrote {escape(', '.join(map(str, written)))}</p>" + png_html(written[-1]))
        self.refresh()
