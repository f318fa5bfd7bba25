"""``/api/v1/tasks``: assign a task, list and filter them, read one and its events, cancel it."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Body, Depends, HTTPException, Query

from hdt_service.api import models as m
from hdt_service.api.context import ApiContext, context
from hdt_service.api.security import require_token
from hdt_service.api.tasks import TaskConflictError, view

router = APIRouter(prefix="/api/v1/tasks", tags=["tasks"])
AUTH_ERRORS = {401: {"model": m.ErrorBody, "description": "no bearer token"},
               403: {"model": m.ErrorBody, "description": "wrong token"}}  # fmt: skip
NOT_FOUND = {404: {"model": m.ErrorBody, "description": "no such task"}}
TimeQuery = Annotated[int | None, Query(ge=0, le=2**63 - 1, description="epoch nanoseconds")]


@router.post("", status_code=201, response_model=m.TaskView, dependencies=[Depends(require_token)],
             responses=AUTH_ERRORS, summary="Assign a task")  # fmt: skip
def create_task(req: m.TaskCreate, ctx: ApiContext = Depends(context)) -> m.TaskView:
    """Store the task (``queued``), publish it on ``hdt/<cell>/task/<id>`` and answer it with its ``id``."""
    return view(ctx.tasks.create(req))


@router.get("", response_model=m.TaskList, summary="List tasks, newest first")
async def list_tasks(
    ctx: ApiContext = Depends(context),
    state: Annotated[list[m.TaskState] | None, Query(description="one or more states")] = None,
    kind: m.TaskKind | None = None,
    assignee: m.ApiAssignee | None = None,
    since_ns: TimeQuery = None,
    until_ns: TimeQuery = None,
    limit: Annotated[int, Query(ge=1, le=1000)] = 100,
    offset: Annotated[int, Query(ge=0, le=1_000_000)] = 0,
) -> m.TaskList:
    """Filter by state, kind, assignee and creation time ``[since_ns, until_ns)``."""
    rows = ctx.tasks.store.tasks(states=state or (), kind=kind, assignee=assignee, since_ns=since_ns,
                                 until_ns=until_ns, limit=limit, offset=offset)  # fmt: skip
    return m.TaskList(tasks=[view(r) for r in rows], limit=limit, offset=offset)


@router.get("/{task_id}", response_model=m.TaskView, responses=NOT_FOUND, summary="One task")
async def get_task(task_id: str, ctx: ApiContext = Depends(context)) -> m.TaskView:
    row = ctx.tasks.store.task(task_id)
    if row is None:
        raise HTTPException(404, f"no task {task_id[:80]!r}")
    return view(row)


@router.get("/{task_id}/events", response_model=list[m.TaskEventView], responses=NOT_FOUND,
            summary="The task's event history")  # fmt: skip
async def task_events(task_id: str, ctx: ApiContext = Depends(context)) -> list[m.TaskEventView]:
    if ctx.tasks.store.task(task_id) is None:
        raise HTTPException(404, f"no task {task_id[:80]!r}")
    return [m.TaskEventView(id=e.id, t_ns=e.t_ns, event=e.event, state=e.state, detail=e.detail)
            for e in ctx.tasks.store.events(task_id)]  # fmt: skip


@router.post("/{task_id}/cancel", response_model=m.TaskView, dependencies=[Depends(require_token)],
             responses={**AUTH_ERRORS, **NOT_FOUND, 409: {"model": m.ErrorBody, "description": "already finished"}},
             summary="Cancel a task that has not finished")  # fmt: skip
def cancel_task(task_id: str, body: Annotated[m.TaskCancel | None, Body()] = None,
                ctx: ApiContext = Depends(context)) -> m.TaskView:  # fmt: skip
    """Mark it ``cancelled`` and publish that (the planner drops it)."""
    try:
        row = ctx.tasks.cancel(task_id, body.reason if body else "")
    except TaskConflictError as e:
        raise HTTPException(409, str(e)) from None
    if row is None:
        raise HTTPException(404, f"no task {task_id[:80]!r}")
    return view(row)
