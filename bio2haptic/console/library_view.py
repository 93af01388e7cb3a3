"""Library view: every case of the clinical-demo library, filtered by kind and tag.

Cases carry no tag field; their tags are read off what the case file already says (kind,
family, parameter sets, controller, scaling mode, interactive), so they cannot go stale.
An uploaded case file is checked by the same ``load_case`` as the CLI's and kept in the
console's folder only when it loads. A selected case shows its figure and its family's
(figures.py): drawn in the console's worker thread, "rendering" until then.
"""

from __future__ import annotations

import base64
import shutil
import tempfile
from html import escape
from pathlib import Path

from bokeh.core.property.descriptors import UnsetValueError
from bokeh.layouts import column, row
from bokeh.models import Button, ColumnDataSource, DataTable, Div, FileInput, Select, TableColumn, TextInput

from .. import atomic
from ..cases import KINDS, Case, check_library, load_case
from ..cli import REPORTED_ERRORS, error_message
from .background import error_html
from .case_view import png_html
from .figures import FigureCache, family_members

ALL = "(all)"


def case_tags(case: Case) -> list[str]:
    """The tags a case is filtered by in the Library tab.

    Parameters
    ----------
    case : Case
        A loaded case.

    Returns
    -------
    list of str
        Its kind, ``family:`` (the family its file declares, if any), ``controller:`` and
        ``scaling:`` tags, its parameter sets and ``interactive`` when it has an interactive
        section.
    """
    tags = [case.kind, *([f"family:{case.family}"] if case.family else []), f"controller:{case.controller}",
            f"scaling:{case.scaling.get('mode', 'physical')}"]
    if case.kind != "needle":
        tags.append(case.infusion_parameters)
    if case.kind != "infusion":
        tags.append(case.needle_parameters)
    if case.interactive:
        tags.append("interactive")
    return tags


def load_library() -> list[Case]:
    """Every case of the shipped library, loaded and checked.

    Returns
    -------
    list of Case
        The cases in the library's order.
    """
    return [load_case(name) for name in check_library()]


def load_upload(filename: str, content_base64: str, keep_dir: Path) -> Case:
    """An uploaded case file: checked by ``load_case``, then kept as ``keep_dir/NAME.toml``.

    A file with errors is refused with the CLI's message naming the uploaded file, and
    nothing is kept.
    """
    name = Path(filename or "upload.toml").name
    if not name.endswith(".toml"):
        raise ValueError(f"the case file {name} must be a .toml file (see docs/rendering.md for the case format)")
    with tempfile.TemporaryDirectory() as scratch:
        path = Path(scratch) / name
        path.write_bytes(base64.b64decode(content_base64))
        try:
            load_case(path)
        except REPORTED_ERRORS as error:
            raise ValueError(error_message(error).replace(f"{scratch}/", "")) from None  # the line, as uploaded
        with atomic.outputs() as staging:
            shutil.copyfile(path, staging.file(keep_dir / name))
    return load_case(keep_dir / name)


class LibraryView:
    """The Library tab: the case table with kind, tag and text filters, each case's figure, and uploads.

    Parameters
    ----------
    doc : bokeh.document.Document
        The page's document.
    open_case : callable
        Called with the chosen ``Case`` to show it in the Case tab.
    upload_dir : Path
        Folder an uploaded case file is kept in once it loads.
    figures : FigureCache
        The library's figures, shared by every page.
    """
    def __init__(self, doc, open_case, upload_dir: Path, figures: FigureCache):
        self.doc, self.open_case, self.upload_dir, self.figures = doc, open_case, upload_dir, figures
        self.cases = load_library()
        tags = sorted({tag for case in self.cases for tag in case_tags(case)})
        self.kind = Select(title="kind", value=ALL, options=[ALL, *KINDS], width=160)
        self.tag = Select(title="tag", value=ALL, options=[ALL, *tags], width=220)
        self.search = TextInput(title="search title and context", width=260)
        self.source = ColumnDataSource(dict(name=[], kind=[], title=[], tags=[]))
        columns = [TableColumn(field="name", title="case", width=170), TableColumn(field="kind", title="kind", width=80),
                   TableColumn(field="title", title="title", width=470),
                   TableColumn(field="tags", title="tags", width=380)]
        self.table = DataTable(source=self.source, name="library-table", width=1100, height=280, index_position=None,
                               columns=columns)
        self.details = Div(width=1100, name="library-details",
                           text="<i>select a case to see its context and sources</i>")
        self.open_button = Button(label="Open case", name="open-case", button_type="primary", width=160, disabled=True)
        self.upload = FileInput(name="upload", accept=".toml", title="or upload a case file (.toml)")
        self.message = Div(width=1100, text="", name="library-message")
        self.case_figure = Div(width=440, name="library-figure")
        self.family_figure = Div(width=700, name="library-family")
        for widget in (self.kind, self.tag, self.search):
            widget.on_change("value", lambda attr, old, new: self.refresh())
        self.source.selected.on_change("indices", lambda attr, old, new: self.show_selected())
        self.open_button.on_click(self.open_selected)
        self.last_upload = None
        for name in ("value", "filename"):
            self.upload.on_change(name, lambda attr, old, new: self.uploaded())
        self.refresh()
        self.layout = column(Div(text="<h2>Case library</h2>"), row(self.kind, self.tag, self.search), self.table,
                             self.details, row(self.open_button, self.upload), self.message,
                             row(self.case_figure, self.family_figure))

    def visible(self) -> list[Case]:
        words = self.search.value.strip().lower()
        return [case for case in self.cases
                if (self.kind.value == ALL or case.kind == self.kind.value)
                and (self.tag.value == ALL or self.tag.value in case_tags(case))
                and (not words or words in f"{case.name} {case.title} {case.context}".lower())]

    def refresh(self) -> None:
        self.shown = self.visible()
        self.source.data = dict(name=[c.name for c in self.shown], kind=[c.kind for c in self.shown],
                                title=[c.title for c in self.shown],
                                tags=[", ".join(case_tags(c)) for c in self.shown])
        self.source.selected.indices = []
        self.show_selected()

    def selected(self) -> Case | None:
        indices = self.source.selected.indices
        return self.shown[indices[0]] if indices and indices[0] < len(self.shown) else None

    def show_selected(self) -> None:
        case = self.selected()
        self.open_button.disabled = case is None
        if case is None:
            self.details.text = f"<i>{len(self.shown)} of {len(self.cases)} cases shown; select one</i>"
            self.case_figure.text = self.family_figure.text = ""
            return
        self.show_figures(case)
        sources = "".join(f"<li>{escape(source)}</li>" for source in case.sources)
        self.details.text = (f"<h3>{escape(case.title)}</h3><p>{escape(case.context)}</p>"
                             f"<b>sources</b><ul>{sources}</ul><b>tags</b> {escape(', '.join(case_tags(case)))}")

    def show_figures(self, case: Case) -> None:
        """The case's figure and its family's beside it, each "rendering" until drawn."""
        members = family_members(case, self.cases)
        self.case_figure.text = f"<i>rendering the figure of {escape(case.name)} ...</i>"
        self.family_figure.text = (f"<i>rendering the family {escape(str(case.family))} "
                                   f"({len(members)} cases) ...</i>" if len(members) > 1 else "")
        self.figures.case_figure(case, self.doc, lambda path, error: self._drawn(self.case_figure, case, path, error))
        if len(members) > 1:
            self.figures.family_figure(members, self.doc,
                                       lambda path, error: self._drawn(self.family_figure, case, path, error))

    def _drawn(self, div, case: Case, path, error: str) -> None:
        if self.selected() is not case:
            return  # another case was selected meanwhile: its figures are on their way
        div.text = error_html(error) if error else png_html(path, width=div.width - 8)

    def open_selected(self) -> None:
        case = self.selected()
        if case is not None:
            self.open_case(case)

    def uploaded(self) -> None:
        try:  # the browser sets value, then filename: act once both are there, once per upload
            upload = (self.upload.filename, self.upload.value)
        except UnsetValueError:
            return
        if upload == self.last_upload:
            return
        self.last_upload = upload
        try:
            case = load_upload(*upload, self.upload_dir)
        except REPORTED_ERRORS as error:
            self.message.text = error_html(error_message(error))
            return
        self.message.text = f"uploaded case {escape(case.name)}: {escape(case.title)}"
        self.open_case(case)
