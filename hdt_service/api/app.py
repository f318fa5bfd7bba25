"""The FastAPI app factory: ``create_app(settings, bus)``.

The app opens the store (SQLite, WAL) when it is built, so a bad ``--db`` fails before the server
starts. Its lifespan declares the API's side of the bus (the cell's subscription, liveliness
watcher, alert hand-over to the event loop, the task republisher) on the ``bus`` it was given, or
on a bus of its own when ``bus`` is None (closed again at shutdown), and closes the store on the
way out. One router per resource under ``/api/v1/``; OpenAPI at ``/docs`` (Swagger UI, its files served by
the app: :mod:`hdt_service.api.docs`) and ``/openapi.json``;
the dashboard at ``/``.

Usage::

    app = create_app(ApiSettings(api=ApiConfig(db=tmp / "t.db")), bus)
    with TestClient(app) as client:           # runs the lifespan
        client.post("/api/v1/tasks", json={"kind": "pick_place"},
                    headers={"Authorization": f"Bearer {app.state.token}"})
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.middleware.cors import CORSMiddleware
from fastapi.responses import JSONResponse
from fastapi.staticfiles import StaticFiles
from starlette.exceptions import HTTPException as StarletteHTTPException

from hdt_service.api.config import ApiConfig, ApiSettings, resolve_token
from hdt_service.api.context import AdaptationRunner, ApiContext
from hdt_service.api.docs import mount_docs
from hdt_service.api.live import LiveTwin
from hdt_service.api.prometheus import Registry
from hdt_service.api.routers import adaptation, cells, health, history, safety, status, tasks, twin, ws
from hdt_service.api.security import BodyLimit, RequestMetrics
from hdt_service.api.store import Store
from hdt_service.api.streams import LiveStreams
from hdt_service.api.tasks import TaskManager
from hdt_service.config import Settings
from hdt_service.twin.bus import Bus

log = logging.getLogger("hdt.api")
STATIC = Path(__file__).with_name("static")


def _section(settings: Settings) -> ApiConfig:
    return settings.api if isinstance(settings, ApiSettings) else ApiConfig()


def create_app(settings: Settings, bus: Bus | None = None, *, adaptation_runner: AdaptationRunner | None = None
               ) -> FastAPI:  # fmt: skip
    """The API app on ``bus`` (None: the lifespan opens one from ``settings`` and closes it).

    ``app.state.token`` is the bearer token (``settings.api_token``, else generated, on a loopback
    host only: :class:`~hdt_service.api.config.InsecureHostError` otherwise); ``app.state.token_generated``
    says which. ``adaptation_runner`` starts ``hdt adapt`` (None: adaptation requests answer 501).
    """
    from hdt_service import package_version

    cfg = _section(settings)
    token, generated = resolve_token(cfg, getattr(settings, "api_token", None))
    store = Store(cfg.db, cfg.synchronous)
    registry = Registry()
    ws_dropped = registry.counter("hdt_api_ws_dropped_total", "websocket frames dropped for slow clients "
                                  "(drop-oldest), by stream", ("stream",))  # fmt: skip
    ctx = ApiContext(settings=settings, config=cfg, store=store, tasks=TaskManager(store, None), registry=registry,
                     ws_dropped=ws_dropped, adaptation=adaptation_runner)  # fmt: skip
    _gauges(ctx)

    @asynccontextmanager
    async def lifespan(_app: FastAPI) -> AsyncIterator[None]:
        own = bus is None
        b = Bus(settings, service="api") if own else bus
        loop = asyncio.get_running_loop()
        republisher = None
        try:
            ctx.tasks.bus = b
            ctx.live = LiveTwin(settings, b, ctx.tasks, registry)
            streams = ctx.streams = LiveStreams(ctx.live.snapshot, twin_queue=cfg.ws_queue,
                                                alert_queue=cfg.alert_queue, max_clients=cfg.ws_max_clients,
                                                on_drop=lambda stream, n: ws_dropped.inc(n, stream=stream))  # fmt: skip
            ctx.live.alert_listeners.append(
                lambda _msg, payload: loop.call_soon_threadsafe(streams.publish_alert, payload.decode()))
            republisher = loop.create_task(_republish(ctx.tasks, cfg.task_republish_s))
            yield
        finally:
            if republisher is not None:
                republisher.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await republisher
            if ctx.streams is not None:
                await ctx.streams.close()
            if ctx.live is not None:
                ctx.live.close()
            ctx.live, ctx.streams, ctx.tasks.bus = None, None, None
            if own:
                b.close()
            if hasattr(ctx.adaptation, "close"):  # a running adaptation stops (stored failed) before the store closes
                await asyncio.to_thread(ctx.adaptation.close)
            store.close()

    app = FastAPI(title="hdt API", version=package_version(), lifespan=lifespan, docs_url=None,
                  openapi_url="/openapi.json", redoc_url=None,
                  description="Tasks, status, twin, plan, safety, history and adaptation of one hdt cell; "
                  "mutating endpoints need `Authorization: Bearer TOKEN`. Websockets: `/ws/twin?rate=HZ` "
                  "(hdt.twin_snapshot/1 frames, 1-60 Hz) and `/ws/alerts` (hdt.safety/1 frames).")  # fmt: skip
    mount_docs(app)  # /docs with its Swagger UI files served here, not from a CDN
    app.state.ctx = ctx
    app.state.token = token
    app.state.token_generated = generated
    for r in (tasks, status, twin, safety, history, adaptation, cells, health, ws):
        app.include_router(r.router)
    _errors(app)
    if cfg.cors_origins:
        app.add_middleware(CORSMiddleware, allow_origins=cfg.cors_origins, allow_methods=["GET", "POST"],
                           allow_headers=["Authorization", "Content-Type"])  # fmt: skip
    app.add_middleware(BodyLimit, max_bytes=cfg.max_body_bytes)
    app.add_middleware(RequestMetrics, registry=registry)
    app.mount("/", StaticFiles(directory=STATIC, html=True), name="dashboard")
    return app


async def _republish(manager: TaskManager, every_s: float) -> None:
    while True:
        await asyncio.sleep(every_s)
        try:
            await asyncio.to_thread(manager.republish_open)
        except Exception:
            log.exception("republishing the open tasks failed")


def _gauges(ctx: ApiContext) -> None:
    reg = ctx.registry

    def clients() -> dict[tuple[str, ...], float]:
        st = ctx.streams
        if st is None:
            return {("twin",): 0.0, ("alerts",): 0.0}
        twin = sum(len(c.clients) for c in st.twin.values())
        return {("twin",): float(twin), ("alerts",): float(len(st.alerts.clients))}

    reg.gauge("hdt_api_ws_clients", "websocket clients now, by stream", clients, ("stream",))
    reg.gauge("hdt_api_tasks", "tasks in the store, by state",
              lambda: {(k,): float(v) for k, v in ctx.store.count_by_state().items()}, ("state",))  # fmt: skip
    reg.gauge("hdt_api_task_messages_published_total", "task messages published on the bus",
              lambda: ctx.tasks.published, kind="counter")  # fmt: skip


def _errors(app: FastAPI) -> None:
    """Every error as ``{"detail": "one line"}``: validation 422 (plus ``errors``), HTTP errors as raised."""

    @app.exception_handler(RequestValidationError)
    async def invalid(_request: Request, exc: RequestValidationError) -> JSONResponse:
        errors = [{"loc": [str(p) for p in e.get("loc", ())], "msg": str(e.get("msg", "")), "type": str(e.get("type"))}
                  for e in exc.errors()[:20]]  # fmt: skip
        detail = "; ".join(f"{'.'.join(e['loc'])}: {e['msg']}" for e in errors[:5]) or "invalid request"
        return JSONResponse(status_code=422, content={"detail": detail[:2000], "errors": errors})

    @app.exception_handler(StarletteHTTPException)
    async def http_error(_request: Request, exc: StarletteHTTPException) -> JSONResponse:
        return JSONResponse(status_code=exc.status_code, content={"detail": str(exc.detail)},
                            headers=getattr(exc, "headers", None))  # fmt: skip

    @app.exception_handler(Exception)
    async def internal(request: Request, exc: Exception) -> JSONResponse:  # a bug: logged with its traceback
        log.error("internal error on %s %s", request.method, request.url.path, exc_info=exc)
        return JSONResponse(status_code=500, content={"detail": f"internal error: {type(exc).__name__}"})
