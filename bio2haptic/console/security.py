"""Who may open the console: loopback by default, an access token for any other address.

As Jupyter does: a console bound beyond loopback prints one URL with a generated token;
opening it sets a cookie (HTTP-only, same-site) and every later page load and the
websocket are checked against it. Bokeh signs its session ids with a fresh secret per
run, so a made-up session id cannot attach to a document either.
"""

from __future__ import annotations

import ipaddress
import secrets
import socket

from tornado.web import RequestHandler

from bokeh.server.auth_provider import AuthProvider
from kernel.validation import ParameterError

COOKIE = "bio2haptic_console_token"
LOGIN_PATH = "/login"


def parse_listen(text: str) -> tuple[str, int]:
    """``HOST:PORT`` of the console's --listen, checked."""
    host, _, port = str(text).rpartition(":")
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ParameterError(f"--listen must be HOST:PORT with a port in 1-65535, e.g. 127.0.0.1:8050, got {text!r}")
    return host.strip("[]"), int(port)


def is_loopback(host: str) -> bool:
    """True when ``host`` resolves to a loopback address (only this machine can connect)."""
    try:
        address = socket.getaddrinfo(host, None, socket.AF_UNSPEC, socket.SOCK_STREAM)[0][4][0]
    except socket.gaierror as error:
        raise ParameterError(f"--listen: cannot resolve host {host!r}: {error.strerror}") from None
    return ipaddress.ip_address(address).is_loopback


def new_token() -> str:
    """A fresh login token for the console's page.

    Returns
    -------
    str
        24 random bytes, URL-safe base64 (32 characters).
    """
    return secrets.token_urlsafe(24)


class TokenAuth(AuthProvider):
    """Bokeh's auth hook: the page needs the token's cookie, set by ``/login?token=...``."""

    def __init__(self, token: str):
        self.token = token
        super().__init__()

    def _valid(self, value) -> bool:
        return isinstance(value, str) and secrets.compare_digest(value.encode(), self.token.encode())

    @property
    def get_user(self):
        def user(handler):
            return "console" if self._valid(handler.get_cookie(COOKIE)) else None
        return user

    @property
    def login_url(self):
        return LOGIN_PATH

    @property
    def login_handler(self):
        auth = self

        class Login(RequestHandler):
            def get(self):
                if auth._valid(self.get_argument("token", None)):
                    self.set_cookie(COOKIE, auth.token, httponly=True, samesite="Strict")
                    self.redirect(self.get_argument("next", "/"))
                    return
                self.set_status(403)
                self.finish("bio2haptic console: an access token is required; open the URL with ?token=... that "
                            "the console printed when it started\n")
        return Login
