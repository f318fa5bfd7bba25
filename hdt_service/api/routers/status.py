"""``/api/v1/status``: robot, worker, services and current task at a glance."""

from __future__ import annotations

import time

import msgspec
from fastapi import APIRouter, Depends

from hdt_service.api import models as m
from hdt_service.api.context import ApiContext, context
from hdt_service.api.tasks import view
from hdt_service.twin import schema as s

router = APIRouter(prefix="/api/v1/status", tags=["status"])


def builtins(msg: s.Message | None) -> dict | None:
    """A bus message as plain JSON data, for the models generated from its Struct."""
    return None if msg is None else msgspec.to_builtins(msg)


@router.get("", response_model=m.StatusView, summary="Robot, worker, services and current task")
async def status(ctx: ApiContext = Depends(context)) -> m.StatusView:
    """The robot (joints, end effector, gripper, controller in use, speed scaling), the worker's tracks and
    when each was last seen, which services are alive, and the task being worked on."""
    live = ctx.require_live()
    keys = live.bus.keys
    robot, robot_age, robot_stale = live.latest(keys.robot_state)
    plan, _, _ = live.latest(keys.plan)
    safety, _, _ = live.latest(keys.safety)
    now = time.time_ns()
    humans = []
    for entry in live.state.entries(now).values():
        msg = entry.message
        if isinstance(msg, s.Skeleton):
            humans.append(m.HumanTrack(track=msg.track, last_seen_ns=msg.t_ns, age_s=entry.age_s, stale=entry.stale,
                                       source=msg.source, mean_confidence=sum(msg.confidence) / len(msg.confidence)))
    alive = live.services()
    current = ctx.tasks.current()
    return m.StatusView(
        t_ns=now, cell=ctx.settings.cell,
        robot=m.RobotStatus(state=builtins(robot), age_s=robot_age, stale=robot_stale,
                            controller=plan.controller if isinstance(plan, s.Plan) else None,
                            speed_scale=safety.speed_scale if isinstance(safety, s.SafetyState) else None),
        humans=humans,
        services=m.ServiceStatus(alive=alive, **{n: n in alive for n in ("planner", "twin", "perception", "simtwin")}),
        current_task=None if current is None else view(current, now),
        queued=ctx.tasks.store.count_by_state().get("queued", 0),
    )  # fmt: skip
