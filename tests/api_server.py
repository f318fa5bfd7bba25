"""A real API server for tests: ``hdt serve api``'s service in a thread, on a free port, on a temporary store.

The test process holds the hub bus (``hub``) and publishes the cell's messages on it, as the
perception, simulation twin and planner would; the API connects to it like any service. A test
module that says ``pytest_plugins = ("api_fixtures",)`` gets the fixtures ``api`` (one server per
module) and ``http`` (an httpx client of it).
"""

from __future__ import annotations

import asyncio
import threading
import time
from collections.abc import Awaitable, Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import httpx
from pydantic import SecretStr

from hdt_service.api.config import ApiConfig, ApiSettings
from hdt_service.services.api import ApiService
from hdt_service.services.base import serve
from hdt_service.twin.bus import Bus
from hdt_service.twin.testing import free_tcp_port, hub_settings, node_settings, wait_for

TOKEN = "test-token-0123456789"
T = TypeVar("T")


@dataclass
class RunningApi:
    url: str
    token: str
    hub: Bus
    service: ApiService
    db: Path

    @property
    def auth(self) -> dict[str, str]:
        return {"Authorization": f"Bearer {self.token}"}

    @property
    def ws_url(self) -> str:
        return self.url.replace("http://", "ws://")

    def client(self, **kw: Any) -> httpx.Client:
        return httpx.Client(base_url=self.url, timeout=10.0, **kw)


@contextmanager
def running_api(db: Path, token: str | None = TOKEN, **config: Any) -> Iterator[RunningApi]:
    """Start the API (port 0) beside a hub bus; yield once ``/healthz`` answers and the bus is connected."""
    port = free_tcp_port()
    stop, ready = threading.Event(), threading.Event()
    got: list[ApiService] = []
    with Bus(hub_settings(port), service="test-hub", hub=True) as hub:
        settings = node_settings(port).extend(ApiSettings, api=ApiConfig(db=db, port=0, **config))
        if token is not None:
            settings = settings.model_copy(update={"api_token": SecretStr(token)})
        runner = threading.Thread(target=serve, args=(ApiService, settings), daemon=True,
                                  kwargs={"name": "api", "stop": stop,
                                          "on_ready": lambda svc: (got.append(svc), ready.set())})  # fmt: skip
        runner.start()
        try:
            assert ready.wait(20), "the API service was never built"
            svc = got[0]
            url = svc.url

            def up() -> bool:
                try:
                    return httpx.get(f"{url}/readyz", timeout=1.0).status_code == 200
                except httpx.HTTPError:
                    return False

            assert wait_for(up, 20, 0.05), "the API never became ready"
            yield RunningApi(url=url, token=svc.app.state.token, hub=hub, service=svc, db=db)
        finally:
            stop.set()
            runner.join(timeout=15)
    assert not runner.is_alive(), "the API did not stop"


def in_process(app, requests: Callable[[httpx.AsyncClient], Awaitable[T]]) -> T:
    """Run ``requests(client)`` against ``app`` in this process (its lifespan included), without a server."""

    async def run() -> T:
        async with app.router.lifespan_context(app):
            transport = httpx.ASGITransport(app=app)
            async with httpx.AsyncClient(transport=transport, base_url="http://api") as client:
                return await requests(client)

    return asyncio.run(run())


def wait_until(predicate, timeout: float = 10.0) -> bool:
    return wait_for(predicate, timeout, 0.02)


def now_ns() -> int:
    return time.time_ns()

