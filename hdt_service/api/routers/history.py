"""``/api/v1/history``: past tasks and safety interactions with their durations; the recording index."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, HTTPException, Query

from hdt_service.api import models as m
from hdt_service.api.context import ApiContext, context
from hdt_service.api.routers.safety import incident_view
from hdt_service.api.routers.tasks import AUTH_ERRORS, TimeQuery
from hdt_service.api.security import require_token
from hdt_service.api.tasks import view

router = APIRouter(prefix="/api/v1/history", tags=["history"])


@router.get("", response_model=m.HistoryView, summary="Past tasks and safety interactions")
async def history(ctx: ApiContext = Depends(context), since_ns: TimeQuery = None, until_ns: TimeQuery = None,
            limit: Annotated[int, Query(ge=1, le=1000)] = 100) -> m.HistoryView:  # fmt: skip
    """Finished tasks (by creation time) and safety incidents (by start) in ``[since_ns, until_ns)``, newest
    first, each with its start, end and duration."""
    items = []
    for r in ctx.store.tasks(states=("succeeded", "failed", "cancelled"), since_ns=since_ns, until_ns=until_ns,
                             limit=limit):  # fmt: skip
        t = view(r)
        start = t.started_ns if t.started_ns is not None else t.created_ns
        items.append(m.HistoryItem(type="task", id=t.id, t_start_ns=start, t_end_ns=t.finished_ns,
                                   duration_s=t.duration_s, summary=f"{t.kind} ({t.assignee}): {t.state}"
                                   + (f", {t.reason}" if t.reason else "")))  # fmt: skip
    for r in ctx.store.incidents(since_ns=since_ns, until_ns=until_ns, limit=limit):
        i = incident_view(r)
        dist = "" if i.min_d_rh is None else f", closest {i.min_d_rh:.2f} m"
        items.append(m.HistoryItem(type="incident", id=str(i.id), t_start_ns=i.t_start_ns, t_end_ns=i.t_end_ns,
                                   duration_s=i.duration_s, summary=f"alert {i.alert}"
                                   + (" with protective stop" if i.protective_stop else "") + dist))  # fmt: skip
    items.sort(key=lambda x: x.t_start_ns, reverse=True)
    return m.HistoryView(items=items[:limit])


@router.get("/recordings", response_model=list[m.RecordingView], summary="The recording index")
async def recordings(ctx: ApiContext = Depends(context), since_ns: TimeQuery = None, until_ns: TimeQuery = None,
               limit: Annotated[int, Query(ge=1, le=1000)] = 100) -> list[m.RecordingView]:  # fmt: skip
    return [m.RecordingView(**r.__dict__) for r in ctx.store.recordings(since_ns=since_ns, until_ns=until_ns,
                                                                         limit=limit)]  # fmt: skip


@router.post("/recordings", status_code=201, response_model=m.RecordingView, dependencies=[Depends(require_token)],
             responses=AUTH_ERRORS, summary="Add a recording to the index")  # fmt: skip
def add_recording(req: m.RecordingCreate, ctx: ApiContext = Depends(context)) -> m.RecordingView:
    """Index a bus recording (e.g. from ``clients/record.py``) by the interval it covers; the file is not read."""
    if req.t_end_ns <= req.t_start_ns:
        raise HTTPException(422, "t_end_ns must be after t_start_ns")
    r = ctx.store.add_recording(req.path, req.t_start_ns, req.t_end_ns, req.note)
    return m.RecordingView(**r.__dict__)
