"""Slow library calls (render, play, diagnose) off the server's event loop.

A Bokeh document may only be changed from its own loop, so the work runs in a thread
and its result (or the CLI's one-line error) comes back through a next-tick callback.
"""

from __future__ import annotations

import threading
from functools import partial

from ..cli import REPORTED_ERRORS, error_message


def run(doc, work, done) -> None:
    """``work()`` in a thread, then ``done(result, error_line)`` on the document's loop."""

    def target():
        try:
            result, error = work(), ""
        except REPORTED_ERRORS as problem:
            result, error = None, error_message(problem)
        try:
            doc.add_next_tick_callback(partial(done, result, error))
        except Exception:  # the page was closed meanwhile: nobody to tell
            pass

    threading.Thread(target=target, daemon=True).start()


def error_html(line: str) -> str:
    """The error as the page shows it: the CLI's line, in red."""
    from html import escape

    return f'<div class="console-error" style="color:#b00020;font-weight:bold">error: {escape(line)}</div>'
