"""meshcat's server, bound to one interface and tied to the process that started it.

meshcat's own launcher (``meshcat.Visualizer()``) serves the viewer on every interface
(0.0.0.0:7000) while it prints a 127.0.0.1 URL, and its server outlives a parent that is killed
(SIGTERM skips the parent's ``atexit`` clean-up, and the server runs in a session of its own).
:func:`start_server` runs the same server (meshcat's ``ZMQWebSocketBridge``) with:

* the web server listening on ``host`` only, 127.0.0.1 by default; any other host warns that
  every machine that can reach it can watch and drive the viewer;
* the ZeroMQ command socket always on 127.0.0.1 (only this machine's Python talks to it);
* the server ending with its parent: ``PR_SET_PDEATHSIG`` on Linux, and a watchdog that
  polls the parent elsewhere; the parent also stops it at exit.

Run as ``python -m sulpes.viz.server --host HOST --parent PID`` (what :func:`start_server`
does); it prints ``zmq_url=…`` and ``web_url=…`` and serves until its parent is gone.
"""

from __future__ import annotations

import argparse
import atexit
import contextlib
import ipaddress
import os
import signal
import subprocess
import sys
import threading
import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

__all__ = ["DEFAULT_HOST", "MeshcatServer", "is_loopback", "start_server"]

DEFAULT_HOST = "127.0.0.1"
"""Where the viewer listens unless told otherwise: this machine only."""

_PARENT_POLL_S = 0.5


def is_loopback(host: str) -> bool:
    """Whether ``host`` (an address or ``localhost``) is reachable from this machine only."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


@dataclass
class MeshcatServer:
    """A running server: its process, the ZeroMQ URL for ``meshcat.Visualizer(zmq_url=…)``,
    and the web URL to open."""

    process: subprocess.Popen[bytes]
    zmq_url: str
    web_url: str
    host: str

    def stop(self, timeout: float = 5.0) -> None:
        """End the server (SIGTERM, then SIGKILL after ``timeout`` s)."""
        if self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(timeout=timeout)


def start_server(host: str = DEFAULT_HOST, *, timeout: float = 30.0) -> MeshcatServer:
    """Start meshcat's server listening on ``host`` (127.0.0.1 by default).

    Raises:
        OSError: The server did not start (its error output is in the message).
    """
    if not is_loopback(host):
        warnings.warn(
            f"the meshcat viewer listens on {host}"
            f"{' (every interface)' if host in ('0.0.0.0', '::') else ''}: anyone who can "
            "reach this machine on that address can watch and change the scene; use the "
            "default 127.0.0.1 unless you need a remote browser", UserWarning, stacklevel=3)
    command = [sys.executable, "-u", "-m", "sulpes.viz.server", "--host", host,
               "--parent", str(os.getpid())]
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                               stdin=subprocess.DEVNULL, start_new_session=True)
    atexit.register(_stop_quietly, process)
    urls: dict[str, str] = {}
    deadline = time.monotonic() + timeout
    output = process.stdout
    if output is None:  # pragma: no cover - Popen was given stdout=PIPE
        raise OSError("the meshcat server's output cannot be read")
    while len(urls) < 2:
        line = output.readline().decode("utf-8", "replace").strip()
        if "=" in line:
            key, _, value = line.partition("=")
            if key in ("zmq_url", "web_url"):
                urls[key] = value
        if (not line and process.poll() is not None) or time.monotonic() > deadline:
            process.kill()
            _, errors = process.communicate(timeout=5)
            raise OSError(f"the meshcat server did not start on {host}: "
                          f"{errors.decode('utf-8', 'replace').strip()[-2000:] or 'no output'}")
    return MeshcatServer(process=process, zmq_url=urls["zmq_url"], web_url=urls["web_url"],
                         host=host)


def _stop_quietly(process: subprocess.Popen[bytes]) -> None:
    if process.poll() is None:
        process.terminate()
        with contextlib.suppress(Exception):
            process.wait(timeout=5)
        if process.poll() is None:
            process.kill()


# ============================================================================ the server side


def _die_with_parent(parent: int) -> None:
    """Exit when the process ``parent`` is gone (SIGTERM from the kernel on Linux, and a
    watchdog thread everywhere)."""
    if sys.platform.startswith("linux"):
        with contextlib.suppress(Exception):
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            pr_set_pdeathsig = 1
            libc.prctl(pr_set_pdeathsig, signal.SIGTERM, 0, 0, 0)
    if os.getppid() != parent:  # the parent died before the request took effect
        os._exit(0)

    def watch() -> None:
        while True:
            time.sleep(_PARENT_POLL_S)
            if os.getppid() != parent:
                os._exit(0)

    threading.Thread(target=watch, name="parent-watchdog", daemon=True).start()


def _bridge(host: str) -> Any:
    """meshcat's bridge with its web server on ``host`` and its ZeroMQ socket on loopback."""
    from meshcat.servers.zmqserver import ZMQWebSocketBridge

    class Bridge(ZMQWebSocketBridge):
        def make_app(self) -> Any:
            app = super().make_app()
            listen = app.listen

            def bound(port: int, **kwargs: Any) -> Any:
                return listen(port, address=host, **kwargs)

            app.listen = bound
            return app

    bridge = Bridge(host=DEFAULT_HOST)
    shown = host if host not in ("0.0.0.0", "::") else DEFAULT_HOST
    shown = f"[{shown}]" if ":" in shown else shown
    bridge.web_url = f"http://{shown}:{bridge.fileserver_port}/static/"
    return bridge


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--host", default=DEFAULT_HOST)
    parser.add_argument("--parent", type=int, required=True, help="exit when this pid is gone")
    args = parser.parse_args(argv)
    _die_with_parent(args.parent)
    bridge = _bridge(args.host)
    print(f"zmq_url={bridge.zmq_url}")
    print(f"web_url={bridge.web_url}", flush=True)
    # Nobody reads our output from now on: send it nowhere, so that a full pipe never blocks.
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)
    os.dup2(devnull, 2)
    with contextlib.suppress(KeyboardInterrupt):
        bridge.run()
    return 0


if __name__ == "__main__":
    sys.exit(main())
