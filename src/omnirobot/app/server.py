"""The server of ``omnirobot serve`` (docs/app.md §1).

:func:`serve` starts a Panel (Bokeh) server with one :class:`~omnirobot.app.page.Explorer`
per browser session and two simulation workers shared by the sessions
(:class:`~omnirobot.app.runner.Runner`), prints its address, and serves until it is
stopped (Ctrl+C, SIGTERM).  It listens on 127.0.0.1 by default; ``port=0`` picks a free
port (the printed address tells which).
"""

from __future__ import annotations

import ipaddress
import signal
import sys
from collections.abc import Callable
from typing import Any

__all__ = ["DEFAULT_HOST", "DEFAULT_PORT", "is_loopback", "serve"]

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 5006


def is_loopback(host: str) -> bool:
    """Whether ``host`` names this machine only (``localhost``, 127.0.0.0/8, ``::1``)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def serve(
    port: int = DEFAULT_PORT,
    host: str = DEFAULT_HOST,
    open_browser: bool = True,
    study: str | None = None,
    echo: Callable[[str], Any] = print,
) -> None:
    """Serve the app until stopped.

    Parameters
    ----------
    port : int
        TCP port, 0 for a free one.
    host : str
        Address to listen on (default 127.0.0.1: this machine only).  Another address
        (e.g. ``0.0.0.0``) lets other machines connect: the page accepts connections
        from any origin then (docs/app.md §1).
    open_browser : bool
        Open the page in the default web browser.
    study : str, optional
        A study folder the Study tab opens.
    echo : callable
        Prints the address line (``omnirobot serve: http://HOST:PORT/ ...``).

    Raises
    ------
    OSError
        The address cannot be listened on (in use, not this machine's).
    """
    import panel as pn

    from omnirobot.app.page import Explorer
    from omnirobot.app.runner import Runner

    runner = Runner(2)

    def page() -> Any:
        explorer = Explorer(runner, study)
        pn.state.on_session_destroyed(lambda _ctx: runner.cancel(explorer))
        return explorer.view()

    origin = None if is_loopback(host) else "*"
    try:
        server = pn.serve(
            {"/": page},
            port=port,
            address=host,
            show=False,
            start=False,
            verbose=False,
            title="omnirobot explorer",
            websocket_origin=origin,
        )
    except BaseException:
        runner.close()
        raise
    url = f"http://{host if ':' not in host else f'[{host}]'}:{server.port}/"
    echo(f"omnirobot serve: {url} (listening on {host}:{server.port}; Ctrl+C stops)")
    sys.stdout.flush()
    if open_browser:
        import webbrowser

        server.io_loop.add_callback(lambda: webbrowser.open(url))

    def stop(*_args: Any) -> None:
        server.io_loop.add_callback_from_signal(server.io_loop.stop)

    previous = signal.signal(signal.SIGTERM, stop)
    try:
        server.start()
        server.io_loop.start()
    except KeyboardInterrupt:
        pass
    finally:
        signal.signal(signal.SIGTERM, previous)
        runner.close()
        server.stop()
