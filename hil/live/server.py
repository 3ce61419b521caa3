"""Serve the console page with a Bokeh server in a background thread.

On ``127.0.0.1`` (the default) only this machine can connect. Any other ``host`` (``--host``
opt-in, e.g. ``0.0.0.0`` for the lab network) requires a one-time token, printed with the URL:
a session whose ``?token=`` query argument differs gets a page saying so and no data or
buttons (compared with :func:`secrets.compare_digest`).
"""

from __future__ import annotations

import asyncio
import secrets
import socket
import threading
from typing import Callable

from hil.live.snapshot import LiveError
from hil.loopback import free_port

__all__ = ["LiveServer", "LOOPBACK", "free_port"]

LOOPBACK = ("127.0.0.1", "localhost", "::1")




class LiveServer:
    """A Bokeh server for one page, running in its own thread and event loop.

    Parameters
    ----------
    page_factory : callable
        ``() -> LivePage``; called once per browser session.
    host : str
        Address to listen on; default loopback only.
    port : int
        TCP port (0: any free one).
    token : str, optional
        Required for a non-loopback host (generated when None); ignored on loopback.
    """

    def __init__(self, page_factory: Callable[[], "object"], host: str = "127.0.0.1", port: int = 8050,
                 token: str | None = None):
        if not isinstance(port, int) or isinstance(port, bool) or not 0 <= port <= 65535:
            raise LiveError(f"--port: expected an integer 0..65535, found {port!r}")
        self.host = host
        self.port = port or free_port("127.0.0.1" if host in LOOPBACK else host)
        self.loopback = host in LOOPBACK
        self.token = None if self.loopback else (token or secrets.token_urlsafe(16))
        self.page_factory = page_factory
        self._thread: threading.Thread | None = None
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._loop = None
        self._server = None

    @property
    def url(self) -> str:
        host = "127.0.0.1" if self.loopback else (socket.gethostname() if self.host in ("0.0.0.0", "::") else self.host)
        return f"http://{host}:{self.port}/" + (f"?token={self.token}" if self.token else "")

    def _handler(self, doc) -> None:
        from bokeh.models import Div

        if self.token is not None:
            args = doc.session_context.request.arguments if doc.session_context else {}
            given = (args.get("token") or [b""])[0]
            given = given.decode() if isinstance(given, bytes) else str(given)
            if not secrets.compare_digest(given, self.token):
                doc.add_root(Div(text="<h2>hil console: token required</h2><p>Open the URL printed by "
                                      "<code>hil</code>, with its <code>?token=</code>.</p>", name="denied"))
                return
        self.page_factory().build(doc)

    def _run(self) -> None:
        try:
            asyncio.set_event_loop(asyncio.new_event_loop())
            from bokeh.application import Application
            from bokeh.application.handlers.function import FunctionHandler
            from bokeh.server.server import Server
            from tornado.ioloop import IOLoop

            self._loop = IOLoop.current()
            origins = ([f"127.0.0.1:{self.port}", f"localhost:{self.port}"] if self.loopback else ["*"])
            self._server = Server({"/": Application(FunctionHandler(self._handler))}, io_loop=self._loop,
                                  address=self.host, port=self.port, allow_websocket_origin=origins,
                                  num_procs=1)
            self._server.start()
        except BaseException as exc:  # reported to start()
            self._error = exc
            self._ready.set()
            return
        self._ready.set()
        self._loop.start()

    def start(self, timeout_s: float = 30.0) -> "LiveServer":
        """Start serving (returns when the port listens); raises :class:`LiveError` if it cannot."""
        self._thread = threading.Thread(target=self._run, name="hil-live", daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout_s):
            raise LiveError(f"live console: the server did not start within {timeout_s} s")
        if self._error is not None:
            raise LiveError(f"live console: cannot serve on {self.host}:{self.port}: {self._error}")
        return self

    def stop(self) -> None:
        """Stop the server and its thread (idempotent)."""
        if self._loop is not None and self._server is not None:
            server, loop = self._server, self._loop

            def _stop():
                server.stop()
                loop.stop()
            loop.add_callback(_stop)
            self._server = None
        if self._thread is not None:
            self._thread.join(10.0)
            self._thread = None

    def __enter__(self) -> "LiveServer":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
