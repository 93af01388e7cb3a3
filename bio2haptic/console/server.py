"""Serve the console with a Bokeh server: loopback by default, a token for any other address.

Page-close detection is tuned short: a session whose page went away (its websocket
closed) is dropped after 0.1 s without a connection, checked every 0.1 s, and dropping
the session stops its stream (``app.build``). Bokeh rebuilds a session whose page
connects after that window.
"""

from __future__ import annotations

import secrets
import signal
from functools import partial
from pathlib import Path

from kernel.validation import ParameterError

from . import security
from .app import Settings, build
from .figures import FigureCache
from .runner import PAGE_SILENCE_S, StreamRunner

UNUSED_SESSION_MS = 100


def make_server(listen: str, rig_url: str, key: bytes | None, out_dir: Path, key_problem: str = "",
                page_silence_s: float | None = None):
    """The (not yet started) Bokeh server and the URL to open."""
    from bokeh.application import Application
    from bokeh.application.handlers.function import FunctionHandler
    from bokeh.server.server import Server

    host, port = security.parse_listen(listen)
    loopback = security.is_loopback(host)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    settings = Settings(out_dir, rig_url or "", StreamRunner(key, key_problem, page_silence_s or PAGE_SILENCE_S),
                        FigureCache(out_dir / "figures"))
    options = dict(port=port, address=host, sign_sessions=True, secret_key=secrets.token_urlsafe(32),
                   check_unused_sessions_milliseconds=UNUSED_SESSION_MS,
                   unused_session_lifetime_milliseconds=UNUSED_SESSION_MS)
    shown_host = f"[{host}]" if ":" in host else host
    if loopback:
        options["allow_websocket_origin"] = [f"{shown_host}:{port}", f"localhost:{port}", f"127.0.0.1:{port}"]
        url, notice = f"http://{shown_host}:{port}/", "loopback only"
    else:
        token = security.new_token()
        # any origin may try the websocket: without the token's same-site cookie it is refused
        options.update(allow_websocket_origin=["*"], auth_provider=security.TokenAuth(token))
        url = f"http://{shown_host}:{port}{security.LOGIN_PATH}?token={token}"
        notice = (f"bound to {host}, beyond loopback: other machines can reach it, so the page needs the access "
                  "token in this URL")
    try:
        server = Server({"/": Application(FunctionHandler(partial(build, settings=settings)))}, **options)
    except OSError as error:
        raise ParameterError(f"--listen: cannot listen on {host}:{port}: {error.strerror}") from None
    return server, url, notice, settings


def serve(listen: str, rig_url: str, key: bytes | None, out_dir: Path, key_problem: str = "",
          page_silence_s: float | None = None) -> None:
    """Run the console until Ctrl-C; a running stream is stopped on the way out."""
    server, url, notice, settings = make_server(listen, rig_url, key, out_dir, key_problem, page_silence_s)
    server.start()
    print(f"bio2haptic console on {url} ({notice}); recordings in {out_dir}; Ctrl-C stops", flush=True)

    loop = server.io_loop.asyncio_loop
    for number in (signal.SIGINT, signal.SIGTERM):  # handled by the event loop: it then ends cleanly
        loop.add_signal_handler(number, server.io_loop.stop)
    try:
        server.io_loop.start()
    finally:
        for number in (signal.SIGINT, signal.SIGTERM):
            loop.remove_signal_handler(number)
        settings.runner.stop()
        if settings.runner.thread is not None:
            settings.runner.thread.join(timeout=2.0)
        settings.figures.close()
        server.stop()
