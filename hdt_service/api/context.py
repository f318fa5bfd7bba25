"""What every router reaches through ``Depends(context)``: settings, store, tasks, the live twin, streams."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

from fastapi import HTTPException, Request, WebSocket

from hdt_service.api.config import ApiConfig
from hdt_service.api.live import LiveTwin
from hdt_service.api.prometheus import Counter, Registry
from hdt_service.api.store import Store
from hdt_service.api.streams import LiveStreams
from hdt_service.api.tasks import TaskManager
from hdt_service.config import Settings


class AdaptationBusyError(Exception):
    """An adaptation is already running (the API answers 409)."""


class AdaptationRequestError(Exception):
    """A request ``hdt adapt`` cannot run (no recording covers the interval, its file is missing): the API answers
    ``status`` (404 or 422) with the message, and nothing starts."""

    def __init__(self, status: int, message: str) -> None:
        super().__init__(message)
        self.status = status


class AdaptationRunner(Protocol):
    """What starts ``hdt adapt`` for the API (:class:`~hdt_service.api.adaptation_runner.SubprocessAdaptation`,
    handed to the app by ``hdt serve api``).

    ``start(ident, request, store)`` starts the run of the stored request ``ident`` (its state and result
    are written to ``store`` as it goes) or raises :class:`AdaptationBusyError` or
    :class:`AdaptationRequestError`.
    """

    def start(self, ident: int, request: dict[str, Any], store: Store) -> None: ...


@dataclass
class ApiContext:
    settings: Settings
    config: ApiConfig
    store: Store
    tasks: TaskManager
    registry: Registry
    ws_dropped: Counter
    adaptation: AdaptationRunner | None
    live: LiveTwin | None = None
    streams: LiveStreams | None = None

    def require_live(self) -> LiveTwin:
        if self.live is None:
            raise HTTPException(503, "the API is not connected to the bus yet")
        return self.live


async def context(request: Request) -> ApiContext:
    return request.app.state.ctx


def ws_context(ws: WebSocket) -> ApiContext:
    return ws.app.state.ctx
