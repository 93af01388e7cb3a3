"""A page that stops answering stops the stream it started, even when its connection never closes.

A closed page closes its websocket and Bokeh drops the session (server.py). A page whose
network went, whose laptop lid shut or whose browser hung closes nothing: TCP keeps the
connection open for minutes. So while a stream runs, the server pings each page every
:data:`PING_MS` by changing a number in its document; a line of the page's own script
(Bokeh's ``js_on_change``) copies it back. When the page that started the stream has not
answered for ``runner.PAGE_SILENCE_S`` the runner sends STOP (``StreamRunner`` checks with
every report of the stream's process, 20 times a second).

The answer comes from the page's script, not from the browser's network stack (as a
websocket pong would): a page whose script is stuck cannot take a STOP press either.
A ping waits for the answer to the one before, and the live plots skip a refresh while a
ping is unanswered (``behind``): a page slower than the updates gets them merged instead
of queued, so its answers, and its STOP button, stay prompt.
"""

from __future__ import annotations

from bokeh.core.properties import Int
from bokeh.model import DataModel
from bokeh.models import CustomJS

PING_MS = 100  # ten pings a second: an answer gap is measured to 0.1 s


class ConsoleHeartbeat(DataModel):
    """The server's ping number and the page's copy of it."""

    ping = Int(0)
    pong = Int(0)


class Heartbeat:
    """Pings one page while any stream runs; the answers of the page that started it go to the runner."""

    def __init__(self, doc, runner, session_id: str):
        self.runner, self.session_id = runner, session_id
        self.model = ConsoleHeartbeat(name="heartbeat")
        self.model.js_on_change("ping", CustomJS(code="cb_obj.pong = cb_obj.ping"))
        self.model.on_change("pong", lambda attr, old, new: runner.page_answered(session_id))
        doc.add_root(self.model)
        doc.add_periodic_callback(self.ping, PING_MS)

    @property
    def behind(self) -> bool:
        """The page has not answered the last ping yet: it is still busy with what it was sent."""
        return self.model.pong != self.model.ping

    def ping(self) -> None:
        if self.runner.busy and not self.behind:
            self.model.ping += 1
