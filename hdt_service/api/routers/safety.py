"""``/api/v1/safety``: distances, alert level and protective stop now, and the incidents before."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, Query

from hdt_service.api import models as m
from hdt_service.api.context import ApiContext, context
from hdt_service.api.routers.status import builtins
from hdt_service.api.store import IncidentRow

router = APIRouter(prefix="/api/v1/safety", tags=["safety"])
TimeQuery = Annotated[int | None, Query(ge=0, le=2**63 - 1, description="epoch nanoseconds")]


def incident_view(r: IncidentRow) -> m.IncidentView:
    duration = None if r.t_end_ns is None else max(0.0, (r.t_end_ns - r.t_start_ns) / 1e9)
    return m.IncidentView(id=r.id, t_start_ns=r.t_start_ns, t_end_ns=r.t_end_ns, duration_s=duration, alert=r.alert,
                          protective_stop=r.protective_stop, min_d_rh=r.min_d_rh, reason=r.reason)  # fmt: skip


@router.get("", response_model=m.SafetyView, summary="Safety now and recent incidents")
async def safety(ctx: ApiContext = Depends(context), limit: Annotated[int, Query(ge=1, le=1000)] = 20) -> m.SafetyView:
    """The planner's latest ``hdt/<cell>/safety`` (d_rh, d_ro, separation limit, alert, speed scaling,
    protective stop) and the ``limit`` most recent incidents."""
    live = ctx.require_live()
    msg, age, stale = live.latest(live.bus.keys.safety)
    incidents = [incident_view(r) for r in ctx.store.incidents(limit=limit)]
    return m.SafetyView(current=builtins(msg), age_s=age, stale=stale, incidents=incidents,
                        protective_stops=sum(i.protective_stop for i in incidents))  # fmt: skip


@router.get("/incidents", response_model=list[m.IncidentView], summary="Safety incidents, newest first")
async def incidents(ctx: ApiContext = Depends(context), since_ns: TimeQuery = None, until_ns: TimeQuery = None,
              limit: Annotated[int, Query(ge=1, le=1000)] = 100) -> list[m.IncidentView]:  # fmt: skip
    """Intervals with an alert above ``clear`` or a protective stop that started in ``[since_ns, until_ns)``."""
    return [incident_view(r) for r in ctx.store.incidents(since_ns=since_ns, until_ns=until_ns, limit=limit)]
