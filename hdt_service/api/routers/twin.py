"""``/api/v1/twin`` (the latest snapshot) and ``/api/v1/plan`` (the current planned path)."""

from __future__ import annotations

from fastapi import APIRouter, Depends, Response

from hdt_service.api import models as m
from hdt_service.api.context import ApiContext, context
from hdt_service.api.routers.status import builtins
from hdt_service.twin import schema as s

router = APIRouter(tags=["twin"])


@router.get("/api/v1/twin", response_model=m.TwinSnapshotModel, summary="The twin's latest snapshot")
async def twin(ctx: ApiContext = Depends(context)) -> Response:
    """Every stream's latest message with its age and staleness, the drop counters and the live services:
    the ``hdt.twin_snapshot/1`` message that ``hdt/<cell>/twin`` answers, as the API holds it."""
    return Response(s.encode(ctx.require_live().snapshot()), media_type="application/json")


@router.get("/api/v1/plan", response_model=m.PlanView, tags=["plan"], summary="The current planned path")
async def plan(ctx: ApiContext = Depends(context)) -> m.PlanView:
    """The planner's latest ``hdt/<cell>/plan`` (end-effector waypoints, controller, horizon); ``plan`` is
    None until a planner publishes one."""
    live = ctx.require_live()
    msg, age, stale = live.latest(live.bus.keys.plan)
    return m.PlanView(plan=builtins(msg), age_s=age, stale=stale, planner_alive="planner" in live.services())
