"""The console's document: four tabs (library, case, live, recordings) wired together.

One document per browser page; the stream runner is shared by all of them (one stream at
a time). A page that is closed, or that stops answering the server's pings (heartbeat.py),
stops the stream it started.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from bokeh.models import TabPanel, Tabs

from . import heartbeat
from .case_view import CaseView
from .figures import FigureCache
from .library_view import LibraryView
from .live_view import LiveView
from .recordings_view import RecordingsView
from .runner import StreamRunner


@dataclass
class Settings:
    """What every page of one console shares.

    Attributes
    ----------
    out_dir : Path
        Folder for recordings, renderings, diagnoses and uploaded cases.
    rig_url : str
        The rig address the page offers first, ``udp://HOST:PORT`` (editable on the page).
    runner : StreamRunner
        The one stream runner of the console (one stream at a time).
    figures : FigureCache
        The library's figures, drawn once in one worker thread for every page.
    """
    out_dir: Path  # recordings, renderings, diagnoses and uploaded cases go here
    rig_url: str  # the rig the page offers (it can be edited there)
    runner: StreamRunner
    figures: FigureCache  # the library's figures, drawn once in one worker thread for every page


def build(doc, settings: Settings) -> None:
    """Fill one browser page's Bokeh document with the four tabs.

    Parameters
    ----------
    doc : bokeh.document.Document
        The page's document (one per browser session).
    settings : Settings
        What the console's pages share.

    Notes
    -----
    A page that closes, or goes silent, stops the stream it started.
    """
    runner = settings.runner
    tabs = Tabs(name="tabs")

    def open_case(case) -> None:
        case_view.show(case)
        tabs.active = 1

    def streaming_started() -> None:
        live_view.attach(runner.live)
        tabs.active = 2

    library = LibraryView(doc, open_case, settings.out_dir / "cases", settings.figures)
    case_view = CaseView(doc, settings.out_dir, runner, settings.rig_url, streaming_started)
    recordings_view = RecordingsView(doc, settings.out_dir)
    session_id = doc.session_context.id if doc.session_context else ""
    # a page that goes silent without closing stops its stream too; its pings pace the live plots
    beat = heartbeat.Heartbeat(doc, runner, session_id)
    live_view = LiveView(doc, runner, recordings_view.refresh, beat)
    tabs.tabs = [TabPanel(child=library.layout, title="Library"), TabPanel(child=case_view.layout, title="Case"),
                 TabPanel(child=live_view.layout, title="Live"),
                 TabPanel(child=recordings_view.layout, title="Recordings")]
    doc.add_root(tabs)
    doc.title = "bio2haptic console"
    doc.on_session_destroyed(lambda context: runner.stop_if_owned_by(session_id))
