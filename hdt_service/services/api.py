"""``hdt serve api``: the REST / websocket API and the dashboard, on the bus like every service.

The service builds :func:`hdt_service.api.app.create_app` on its injected bus, binds the HTTP socket
when it is built (a taken port fails before anything runs, and port 0 picks a free one: ``self.port``),
and runs uvicorn in ``run(stop)`` until the event is set (SIGINT / SIGTERM through :func:`serve`).
Adaptation requests run ``hdt data from-recording`` and ``hdt adapt`` as child processes
(:class:`~hdt_service.api.adaptation_runner.SubprocessAdaptation`), in ``adaptation/<id>/`` beside the store.
"""

from __future__ import annotations

import contextlib
import logging
import socket
import threading
from collections.abc import Callable
from pathlib import Path
from typing import ClassVar

from hdt_service.api.adaptation_runner import SubprocessAdaptation
from hdt_service.api.app import create_app
from hdt_service.api.config import ApiConfig, ApiSettings
from hdt_service.config import Settings
from hdt_service.services.base import serve
from hdt_service.twin.bus import Bus

SERVICE = "api"
log = logging.getLogger(f"hdt.{SERVICE}")


def bind(host: str, port: int) -> socket.socket:
    """A listening TCP socket on ``host:port`` (IPv4 or IPv6); :class:`OSError` names the address when taken."""
    family = socket.AF_INET6 if ":" in host.strip("[]") else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)  # inherited by accepted connections
    try:
        sock.bind((host.strip("[]"), port))
        sock.listen(1024)
    except OSError as e:
        sock.close()
        raise OSError(f"cannot listen on {host}:{port}: {e.strerror or e}") from None
    sock.set_inheritable(True)
    return sock


class ApiService:
    """The API on an injected bus (see the module docstring).

    Args:
        settings: bus settings, the ``api`` section and the token (:class:`~hdt_service.api.config.ApiSettings`).
        bus: an open bus; the app declares its subscriptions on it when the server starts.
    """

    name: ClassVar[str] = SERVICE
    hub: ClassVar[bool] = False

    def __init__(self, settings: Settings, bus: Bus) -> None:
        self.settings = settings
        self.config = settings.api if isinstance(settings, ApiSettings) else ApiConfig()
        self.adaptation = SubprocessAdaptation(Path(self.config.db).parent / "adaptation")
        self.app = create_app(settings, bus, adaptation_runner=self.adaptation)
        self.adaptation.recover(self.app.state.ctx.store)  # runs a killed server left "running" are failed
        self.sock = bind(self.config.host, self.config.port)
        self.port = int(self.sock.getsockname()[1])
        host = self.config.host if ":" not in self.config.host else f"[{self.config.host.strip('[]')}]"
        self.url = f"http://{host}:{self.port}"
        self.server = None

    def run(self, stop: threading.Event) -> None:
        """Serve HTTP and websockets until ``stop`` is set."""
        import uvicorn

        class _Server(uvicorn.Server):
            def capture_signals(self):  # the service's stop event owns the signals
                return contextlib.nullcontext()

        # No per-message deflate: the same frame goes to every client, compressing it once per client costs more
        # CPU than loopback or a LAN saves.
        config = uvicorn.Config(self.app, log_config=None, access_log=False, lifespan="on", ws_max_size=1 << 16,
                                ws_per_message_deflate=False, timeout_graceful_shutdown=2,
                                server_header=False)  # fmt: skip
        server = self.server = _Server(config)
        watcher = threading.Thread(target=lambda: (stop.wait(), setattr(server, "should_exit", True)),
                                   name="hdt-api-stop", daemon=True)  # fmt: skip
        watcher.start()
        log.info("api: %s (dashboard /, OpenAPI /docs), store %s", self.url, self.config.db)
        try:
            server.run(sockets=[self.sock])
        except SystemExit:  # uvicorn exits when the app's lifespan fails to start
            raise RuntimeError("the API did not start (see the log above)") from None
        finally:
            stop.set()

    def close(self) -> None:
        self.adaptation.close()  # a running adaptation's processes stop with the API (the app's lifespan does it too)
        with contextlib.suppress(OSError):
            self.sock.close()


def run(settings: Settings, stop: threading.Event | None = None,
        on_ready: Callable[[ApiService], None] | None = None) -> None:
    """Run the API until ``stop`` is set (SIGINT / SIGTERM set it when ``stop`` is None)."""
    serve(ApiService, settings, name=SERVICE, stop=stop, on_ready=on_ready)
