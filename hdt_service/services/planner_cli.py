"""``hdt serve planner`` (mounted by ``hdt_service/cli.py``).

Only typer is imported here; the controllers (torch, OSQP, Pinocchio) load inside the command.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from hdt_service.services.cli_options import Connect, Listen, endpoint_fields


def serve_planner(
    controller: Annotated[str | None, typer.Option(help="switcher (MPC far, PPO near), mpc, ppo or hybrid "
                                                   "[default: switcher]")] = None,
    rate: Annotated[float | None, typer.Option(help="loop rate, Hz: commands, plan, safety [default: 50]")] = None,
    stale_after: Annotated[float | None, typer.Option(help="seconds after which a worker skeleton is stale: "
                                                      "protective stop [default: 0.1]")] = None,
    task: Annotated[str | None, typer.Option(help="the task it runs: pick_place, button_press or drawer_open "
                                             "[default: pick_place]")] = None,
    decision_rate: Annotated[float | None, typer.Option(help="controller decisions per second; each decision's "
                                                        "step is spread over the ticks between [default: 10, as "
                                                        "the policies were trained]")] = None,
    robot_stale_after: Annotated[float | None, typer.Option(help="seconds after which robot state or scene is "
                                                            "stale: protective stop [default: 0.1]")] = None,
    policy: Annotated[Path | None, typer.Option(help="PPO policy folder for ppo, and the switcher's near side "
                                                "when given [default: the shipped models/policies/<task>/ppo]")] = None,
    hybrid_policy: Annotated[Path | None, typer.Option(help="hybrid policy folder, also the switcher's near side "
                                                       "by default [default: the shipped "
                                                       "models/policies/<task>/hybrid]")] = None,
    objects: Annotated[str | None, typer.Option(help="P_t from the scene (scene) or from the object estimator's "
                                                "poses on hdt/<cell>/object/<id>/pose (estimated) [default: "
                                                "scene]")] = None,
    realtime_priority: Annotated[int | None, typer.Option(help="SCHED_FIFO priority of the loop and bus threads, 1-99 "
                                                          "(needs CAP_SYS_NICE; without it: normal scheduling, "
                                                          "said once); 0: normal scheduling [default: 10]")] = None,
    listen: Listen = None,
    connect: Connect = None,
) -> None:
    """Run the live planner: skeletons, robot state, scene and tasks in; robot command, plan, safety and task
    progress out, at a fixed rate, under the separation limit and the fail-safe.

    Options set the planner section (HDT_PLANNER__*, TOML [planner]) over the environment; the bus comes from
    HDT_CELL, HDT_ZENOH_MODE, HDT_ZENOH_CONNECT (default tcp/127.0.0.1:7447; or --connect) and HDT_ZENOH_LISTEN
    (or --listen). A stale worker skeleton, a missing robot state or scene, or a lost simtwin / perception
    liveliness token stops the robot; it resumes when fresh data returns.
    """
    from hdt_service.config import validation_message
    from hdt_service.planning.factory import make_controller
    from hdt_service.planning.ppo import PolicyError
    from hdt_service.services import planner
    from hdt_service.services.planner_task import task_kind

    given: dict[str, Any] = {
        "controller": controller, "rate_hz": rate, "stale_after_s": stale_after, "decision_hz": decision_rate,
        "task": task_kind(task) if task is not None else None, "robot_stale_s": robot_stale_after,
        "policy": policy, "hybrid_policy": hybrid_policy, "objects": objects, "realtime_priority": realtime_priority,
    }
    try:
        settings = planner.PlannerSettings(**endpoint_fields(listen, connect))
        section = {**settings.planner.model_dump(), **{k: v for k, v in given.items() if v is not None}}
        settings = settings.model_copy(update={"planner": planner.PlannerConfig.model_validate(section)})
        cfg = settings.planner
        ctrl = make_controller(cfg.controller, cfg.task, planner.decision_env(cfg), policy=cfg.policy,
                               hybrid_policy=cfg.hybrid_policy)
    except PolicyError as e:
        raise typer.BadParameter(f"--controller {controller or 'switcher'}: {e}; or --controller mpc, which needs "
                                 "no policy") from None
    except ValueError as e:  # pydantic's ValidationError included
        msg = validation_message(e)  # a check across fields has no location: name the section
        raise typer.BadParameter(f"planner: {msg[2:].removeprefix('Value error, ')}" if msg.startswith(": ")
                                 else msg) from None

    def build(settings, bus):
        return planner.Planner(settings, bus, controller=ctrl)

    try:
        planner.serve(build, settings, name=planner.SERVICE)
    except Exception as e:  # zenoh.ZError and the like: say what failed, exit non-zero
        raise typer.TyperException(f"hdt serve planner: {type(e).__name__}: {e}") from None
