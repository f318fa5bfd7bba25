"""``/api/v1/adaptation``: adapt the policy on a recorded interval (``hdt adapt``), and see the result.

A request names an interval of skeleton times (and optionally the indexed recording that holds it,
``/api/v1/history/recordings``); ``hdt serve api`` hands the app a runner
(:class:`~hdt_service.api.adaptation_runner.SubprocessAdaptation`) that converts the interval
(``hdt data from-recording``) and runs ``hdt adapt`` on it in the background: 202 with the stored
request, then ``GET /api/v1/adaptation/{id}`` shows its stage and progress and, at the end,
``hdt adapt``'s ``results.json`` (before / after on the held-out clips). 409 while another runs; 404 /
422 when no recording covers the interval or its file is missing (stored as failed, nothing runs).
An app built without a runner stores the request (state ``unavailable``) and answers 501 with its id.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, HTTPException, Path, Query
from fastapi.responses import JSONResponse

from hdt_service.api import models as m
from hdt_service.api.context import AdaptationBusyError, AdaptationRequestError, ApiContext, context
from hdt_service.api.routers.tasks import AUTH_ERRORS
from hdt_service.api.security import require_token
from hdt_service.api.store import AdaptationRow

router = APIRouter(prefix="/api/v1/adaptation", tags=["adaptation"])
UNAVAILABLE = ("this API was started without an adaptation runner: the request is recorded (id {id}) and will not "
               "run; see GET /api/v1/adaptation/{id}")  # fmt: skip


def adaptation_view(r: AdaptationRow) -> m.AdaptationView:
    return m.AdaptationView(**r.__dict__)


@router.post("", status_code=202, response_model=m.AdaptationView, dependencies=[Depends(require_token)],
             responses={**AUTH_ERRORS, 409: {"model": m.ErrorBody, "description": "an adaptation is running"},
                        404: {"model": m.ErrorBody, "description": "no indexed recording covers the interval"},
                        501: {"model": m.ErrorBody, "description": "no adaptation runner (request recorded)"}},
             summary="Start hdt adapt on a recorded interval")  # fmt: skip
def start(req: m.AdaptationCreate, ctx: ApiContext = Depends(context)) -> m.AdaptationView | JSONResponse:
    if req.t_end_ns <= req.t_start_ns:
        raise HTTPException(422, "t_end_ns must be after t_start_ns")
    request = req.model_dump()
    if ctx.adaptation is None:
        row = ctx.store.add_adaptation(request, "unavailable", "no adaptation runner in this API")
        return JSONResponse(status_code=501, content={"detail": UNAVAILABLE.format(id=row.id), "id": row.id})
    row = ctx.store.add_adaptation(request, "running", "started")
    try:
        ctx.adaptation.start(row.id, request, ctx.store)
    except AdaptationBusyError as e:
        ctx.store.update_adaptation(row.id, "failed", f"not started: {e}")
        raise HTTPException(409, f"an adaptation is already running: {e}") from None
    except AdaptationRequestError as e:
        ctx.store.update_adaptation(row.id, "failed", f"not started: {e}")
        raise HTTPException(e.status, f"{e} (request {row.id} stored as failed)") from None
    return adaptation_view(ctx.store.adaptation(row.id) or row)


@router.get("", response_model=list[m.AdaptationView], summary="Adaptation requests, newest first")
async def list_adaptations(ctx: ApiContext = Depends(context),
                     limit: Annotated[int, Query(ge=1, le=1000)] = 100) -> list[m.AdaptationView]:  # fmt: skip
    return [adaptation_view(r) for r in ctx.store.adaptations(limit)]


@router.get("/{ident}", response_model=m.AdaptationView,
            responses={404: {"model": m.ErrorBody, "description": "no such request"}},
            summary="One adaptation request and its result")  # fmt: skip
async def get_adaptation(ident: Annotated[int, Path(ge=1, le=2**62)], ctx: ApiContext = Depends(context)
                   ) -> m.AdaptationView:  # fmt: skip
    row = ctx.store.adaptation(ident)
    if row is None:
        raise HTTPException(404, f"no adaptation request {ident}")
    return adaptation_view(row)
