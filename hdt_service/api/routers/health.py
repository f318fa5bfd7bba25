"""``/healthz`` (the process answers), ``/readyz`` (bus connected, store writable), ``/metrics`` (Prometheus)."""

from __future__ import annotations

from fastapi import APIRouter, Depends
from fastapi.responses import JSONResponse, PlainTextResponse

from hdt_service.api import models as m
from hdt_service.api.context import ApiContext, context

router = APIRouter(tags=["health"])


@router.get("/healthz", response_model=m.Health, summary="Liveness: the server answers")
async def healthz() -> m.Health:
    return m.Health(ok=True)


@router.get("/readyz", response_model=m.Health, responses={503: {"model": m.Health, "description": "not ready"}},
            summary="Readiness: bus connected and store writable")  # fmt: skip
def readyz(ctx: ApiContext = Depends(context)) -> JSONResponse:
    checks = {"bus": ctx.live is not None and ctx.live.connected(), "store": ctx.store.writable()}
    failed = [k for k, ok in checks.items() if not ok]
    detail = "" if not failed else "not ready: " + ", ".join(
        {"bus": "no Zenoh peer or router connected", "store": f"the store {ctx.store.path} is not writable"}[k]
        for k in failed)  # fmt: skip
    body = m.Health(ok=not failed, checks=checks, detail=detail)
    return JSONResponse(status_code=503 if failed else 200, content=body.model_dump())


@router.get("/metrics", response_class=PlainTextResponse, summary="Prometheus metrics")
async def metrics(ctx: ApiContext = Depends(context)) -> PlainTextResponse:
    """Requests and their durations, bus message counts, latencies and drops, websocket clients and
    dropped frames, tasks by state."""
    return PlainTextResponse(ctx.registry.render(), media_type="text/plain; version=0.0.4; charset=utf-8")
