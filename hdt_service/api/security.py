"""Cross-cutting guards of the API: the bearer token of mutating endpoints, the body limit, request metrics.

* :func:`require_token` (a FastAPI dependency): no ``Authorization: Bearer ...`` header -> 401 (with
  ``WWW-Authenticate: Bearer``), a wrong token -> 403; compared in constant time.
* :class:`BodyLimit` (ASGI middleware): a request body over the limit -> 413, from its
  ``Content-Length`` or, without one, from the bytes as they arrive; the app never sees it.
* :class:`RequestMetrics` (ASGI middleware): requests and their durations by method, route template
  and status, for ``/metrics``.
"""

from __future__ import annotations

import json
import secrets
import time
from typing import Any

from fastapi import Depends, HTTPException, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from hdt_service.api.prometheus import Registry

bearer = HTTPBearer(auto_error=False, description="the API token: hdt serve api --token, HDT_API_TOKEN, or the "
                    "one it generated and printed at start")  # fmt: skip


async def require_token(request: Request, credentials: HTTPAuthorizationCredentials | None = Depends(bearer)) -> None:
    """401 without a bearer token, 403 with a wrong one."""
    if credentials is None:
        raise HTTPException(401, "this endpoint needs 'Authorization: Bearer TOKEN' (the API token)",
                            headers={"WWW-Authenticate": "Bearer"})  # fmt: skip
    expected: str = request.app.state.token
    if not secrets.compare_digest(credentials.credentials.encode("utf-8"), expected.encode("utf-8")):
        raise HTTPException(403, "wrong API token")


Scope = dict[str, Any]


async def _send_json(send: Any, status: int, body: dict[str, Any]) -> None:
    data = json.dumps(body).encode()
    await send({"type": "http.response.start", "status": status,
                "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(data)).encode())]})
    await send({"type": "http.response.body", "body": data})


class BodyLimit:
    """Refuse request bodies over ``max_bytes`` with 413 before the app reads them."""

    def __init__(self, app: Any, max_bytes: int) -> None:
        self.app = app
        self.max_bytes = max_bytes

    async def __call__(self, scope: Scope, receive: Any, send: Any) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        too_big = {"detail": f"request body over {self.max_bytes} bytes"}
        length = dict(scope["headers"]).get(b"content-length")
        if length is not None:
            try:
                n = int(length)
            except ValueError:
                await _send_json(send, 400, {"detail": "Content-Length is not a number"})
                return
            if n > self.max_bytes:
                await _send_json(send, 413, too_big)
                return
        chunks, total = [], 0
        while True:
            message = await receive()
            if message["type"] != "http.request":  # the client went away
                return
            chunk = message.get("body", b"")
            total += len(chunk)
            if total > self.max_bytes:
                await _send_json(send, 413, too_big)
                return
            chunks.append(chunk)
            if not message.get("more_body", False):
                break
        body = b"".join(chunks)
        sent = False

        async def replay() -> dict[str, Any]:
            nonlocal sent
            if not sent:
                sent = True
                return {"type": "http.request", "body": body, "more_body": False}
            return await receive()

        await self.app(scope, replay, send)


class RequestMetrics:
    """Count requests and time them, by method, route template (``/api/v1/tasks/{task_id}``) and status."""

    def __init__(self, app: Any, registry: Registry) -> None:
        self.app = app
        self.requests = registry.counter("hdt_api_requests_total", "HTTP requests", ("method", "route", "status"))
        self.duration = registry.histogram("hdt_api_request_duration_seconds", "time to answer, seconds",
                                           ("method", "route"))  # fmt: skip

    async def __call__(self, scope: Scope, receive: Any, send: Any) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        t0 = time.perf_counter()
        status = [500]

        async def send_status(message: dict[str, Any]) -> None:
            if message["type"] == "http.response.start":
                status[0] = message["status"]
            await send(message)

        try:
            await self.app(scope, receive, send_status)
        finally:
            route = getattr(scope.get("route"), "path", None) or "unmatched"
            self.requests.inc(method=scope["method"], route=route, status=str(status[0]))
            self.duration.observe(time.perf_counter() - t0, method=scope["method"], route=route)
