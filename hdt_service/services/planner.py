"""``hdt serve planner``: the live planner, closed loop over the bus with the simulation twin (or a robot driver).

Subscribes to the worker skeletons (``hdt/<cell>/human/*/skeleton``), object poses
(``hdt/<cell>/object/*/pose``), the robot state and the scene of the simulation twin (``robot/state``,
``scene``: P_t, P_p, stage, obstacles), the task assignments of the API (``hdt/<cell>/task/*``) and the
liveliness tokens (``hdt/<cell>/alive/*``). It builds the gymnasium env's
:class:`~hdt_service.sim.state.HRCState` from them (:func:`~hdt_service.services.planner_state.assess`:
the same ``measure_separations`` and ``observe``), runs the chosen controller
(:func:`~hdt_service.planning.factory.make_controller`: ``switcher``, ``mpc``, ``ppo``, ``hybrid``) and
publishes, every tick of its fixed rate, ``hdt/<cell>/robot/command``, ``hdt/<cell>/plan`` (the MPC's
predicted TCP path where an MPC is in charge, else the commanded next waypoints; the active controller)
and ``hdt/<cell>/safety`` (distances, alert, speed scaling, protective stop, ``human_stale``), and task
progress on ``hdt/<cell>/task/<id>/progress`` (:mod:`~hdt_service.services.planner_task`).

Rates. The controllers were trained at the env's 10 Hz with a TCP step of beta = 2 cm per decision. The
planner decides at ``decision_hz`` (10 by default, what the policies saw) and commands at ``rate_hz``
(50): each tick moves the TCP by 1/(rate/decision) of the decision's step (beta x 10 / rate per tick,
so the TCP speed is the env's 0.2 m/s at full scale), a piecewise-linear interpolation of the decision.
``decision_hz = rate_hz`` instead runs the controller every tick with beta scaled by 10 / rate
(``docs/benchmarks/live_planner.md`` compares both).

Safety. Every command, at every tick, passes the ISO/TS 15066 separation limit
(:class:`~hdt_service.planning.ssm.SeparationLimit`) with the newest state, and the fail-safe first:
a worker skeleton older than ``stale_after_s``, no worker skeleton, robot state or scene older than
``robot_stale_s`` (or never seen), or a watched service (``watch``: the simulation twin, perception)
whose liveliness token was up and is gone, make the command a protective stop (``mode="stop"``; the
gripper is left as it is). The loop wakes at the instant the next input goes stale, so the stop is on
the bus a few milliseconds after the data goes stale (``docs/benchmarks/live_planner.md``), not at the
next tick; it resumes by itself on the first pass with fresh data. With ``react_to_skeletons`` a fresh
skeleton wakes the loop at once: the limit re-runs on the current step with it and the command goes out
(the controller's own decisions keep their rate). If the planner itself dies, the robot side stops on
the missing command stream (the simulation twin's command watchdog); a planner that stops cleanly sends
a last stop command.

Without an accepted task the robot holds where it is (``ee_delta`` of zero, controller ``idle``),
still under the limit and the fail-safe. Object poses are kept (latest per id) but P_t comes from the
scene, which the simulation twin (or the cell's driver) keeps on the task's object.

Threading: bus handlers only hand data over under a lock (and wake the loop); the loop's thread owns
the controller, the arm model and every publisher.
"""

from __future__ import annotations

import contextlib
import logging
import os
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, ClassVar, Literal

import numpy as np
from pydantic import BaseModel, Field, model_validator

from hdt_service.config import Settings
from hdt_service.services.base import serve
from hdt_service.services.objects_scene import estimated_scene, object_stale_s
from hdt_service.services.planner_state import NS, Assessment, Limits, WorkerTracks, assess
from hdt_service.services.planner_task import Event, TaskTracker
from hdt_service.twin import schema as s
from hdt_service.twin.bus import Bus, Delivery

if TYPE_CHECKING:
    from hdt_service.planning.ssm import SeparationLimit
    from hdt_service.sim.robot import UR3

SERVICE = "planner"
log = logging.getLogger(f"hdt.{SERVICE}")
PLAN_CONTROLLERS = ("mpc", "ppo", "hybrid")
"""Controller names the plan message carries as they are (``switcher:<side>`` carries its side)."""
MAX_PENDING_TASKS = 64


class PlannerConfig(BaseModel):
    """The planner's section (``HDT_PLANNER__*``, TOML ``[planner]``).

    Attributes:
        controller: ``switcher`` (MPC far from the worker, PPO near), ``mpc``, ``ppo`` or ``hybrid``
            (PPO residual on the MPC); the learned ones load ``models/policies/<task>/{ppo,hybrid}``
            unless ``policy`` / ``hybrid_policy`` name a folder.
        task: the task this planner runs (assignments of another kind fail with a reason).
        rate_hz: the loop's fixed rate: commands, plan and safety per second.
        decision_hz: controller decisions per second (see the module docstring), at most ``rate_hz``.
        stale_after_s: a worker skeleton older than this is stale: protective stop (seconds; the
            planner's own limit, tighter than ``HDT_SKELETON_STALE_S``).
        robot_stale_s: robot state or scene older than this: protective stop, seconds.
        watch: services whose liveliness token, once seen up, must stay up.
        track_forget_s: a worker track silent this long has left the cell (seconds); until then its
            stale skeleton keeps the robot stopped even when other workers are fresh.
        react_to_skeletons: a fresh skeleton re-runs the limit and commands at once (see the module docstring).
        task_timeout_s: an accepted task not done within this many seconds fails.
        policy, hybrid_policy: policy folders for the ``ppo`` side and the ``hybrid``.
        status_interval_s: seconds between status log lines.
        objects: ``scene`` (P_t as the scene says) or ``estimated`` (P_t from the object estimator's poses,
            :func:`hdt_service.services.objects_scene.estimated_scene`).
        warm_up: before the planner declares itself up, drive the controller and the limit through a
            short simulated episode (:func:`hdt_service.planning.factory.warm_up`): numba compiles their
            kernels on first use, 20 s on a fresh install, which would otherwise be the first live decision.
        realtime_priority: the loop's thread and the bus's (Zenoh's, the subscriptions') run under Linux's
            ``SCHED_FIFO`` at this priority (1-99; 0: the normal scheduler), as a robot's control loop does, so
            that the other processes of a busy machine do not stand between a skeleton and its command (see
            :func:`realtime`). It needs ``CAP_SYS_NICE`` (root, or the capability in the container:
            ``docker/compose.yaml`` grants it); without it the planner says so once and runs under the normal
            scheduler. Measured in ``docs/benchmarks/live_planner.md``. These threads only sleep between passes
            and samples, so they cannot take a core from the others for longer than a pass.
    """

    controller: Literal["switcher", "mpc", "ppo", "hybrid"] = "switcher"
    task: Literal["pick_place", "button_press", "drawer_open"] = "pick_place"
    rate_hz: float = Field(50.0, gt=0.0, le=1000.0)
    decision_hz: float = Field(10.0, gt=0.0, le=1000.0)
    stale_after_s: float = Field(0.1, gt=0.0)
    robot_stale_s: float = Field(0.1, gt=0.0)
    watch: tuple[str, ...] = ("simtwin", "perception")
    track_forget_s: float = Field(2.0, gt=0.0)
    react_to_skeletons: bool = True
    task_timeout_s: float = Field(300.0, gt=0.0)
    policy: Path | None = None
    hybrid_policy: Path | None = None
    status_interval_s: float = Field(10.0, gt=0.0)
    objects: Literal["scene", "estimated"] = "scene"
    warm_up: bool = True
    realtime_priority: int = Field(10, ge=0, le=99)

    @model_validator(mode="after")
    def _decisions_within_ticks(self) -> PlannerConfig:
        if self.decision_hz > self.rate_hz:
            raise ValueError(f"decision_hz ({self.decision_hz}) must not exceed rate_hz ({self.rate_hz})")
        return self

    @property
    def substeps(self) -> int:
        """Ticks per decision."""
        return max(1, round(self.rate_hz / self.decision_hz))


class PlannerSettings(Settings):
    """Bus settings plus the planner's section."""

    planner: PlannerConfig = Field(default_factory=PlannerConfig)


def decision_env(cfg: PlannerConfig):
    """The env config the controllers decide with: the env's, at ``decision_hz`` with beta scaled to keep its speed."""
    from hdt_service.sim.env import EnvConfig

    base = EnvConfig()
    f = base.control_hz / cfg.decision_hz
    return replace(base, control_hz=cfg.decision_hz, beta_pos_m=base.beta_pos_m * f, beta_rot_rad=base.beta_rot_rad * f)


def tick_limit(cfg: PlannerConfig, robot: UR3) -> tuple[tuple[float, float], SeparationLimit]:
    """``((metres, radians) per tick at full scale, the separation limit)`` of a planner ticking at
    ``cfg.rate_hz``: the env's TCP speed (beta x control rate) spread over the ticks, the limit on that period."""
    from hdt_service.planning.ssm import SeparationLimit, SSMConfig
    from hdt_service.sim.env import EnvConfig

    env = EnvConfig()
    beta = (env.beta_pos_m * env.control_hz / cfg.rate_hz, env.beta_rot_rad * env.control_hz / cfg.rate_hz)
    return beta, SeparationLimit(SSMConfig(), beta[0], 1.0 / cfg.rate_hz, beta[1], robot)


def plan_controller(name: str) -> str:
    """The plan's controller literal of a controller name (``switcher:ppo`` -> ``ppo``; others ``geometric``)."""
    side = name.rsplit(":", 1)[-1]
    return side if side in PLAN_CONTROLLERS else "geometric"


def mpc_in_charge(ctrl):
    """The MPC whose prediction is the robot's path now (the switcher's far side, a hybrid's base), or None."""
    from hdt_service.planning.mpc import MPCController
    from hdt_service.planning.switcher import Switcher

    if isinstance(ctrl, Switcher):
        ctrl = ctrl.far if ctrl.active == "far" else ctrl.near
    if isinstance(ctrl, MPCController):
        return ctrl
    base = getattr(ctrl, "base", None)
    return base if isinstance(base, MPCController) else None


def human_contact(scene: s.SceneState | None) -> str:
    """The scene's robot-worker contacts, comma-separated ('' for none)."""
    return "" if scene is None else ", ".join(c for c in scene.contacts if "human" in c)


class Planner:
    """The service's state and loop (see the module docstring) on an injected bus.

    Args:
        settings: bus settings and the ``planner`` section (:class:`PlannerConfig`).
        bus: an open bus; the planner declares its publishers and subscriptions on it.
        controller: a ready controller (tests); default :func:`make_controller` of the section.
    """

    name: ClassVar[str] = SERVICE
    hub: ClassVar[bool] = False

    def __init__(self, settings: Settings, bus: Bus, controller=None) -> None:
        from hdt_service.planning.factory import make_controller
        from hdt_service.sim.robot import load_ur3

        self.settings = settings
        self.cfg = cfg = settings.planner if isinstance(settings, PlannerSettings) else PlannerConfig()
        self.bus = bus
        self.env = decision_env(cfg)
        self.controller = controller or make_controller(cfg.controller, cfg.task, self.env, policy=cfg.policy,
                                                        hybrid_policy=cfg.hybrid_policy)
        self.robot = load_ur3()
        self.beta_tick, self.limit = tick_limit(cfg, self.robot)
        self.limits = Limits(cfg.robot_stale_s, tuple(cfg.watch))
        self._object_stale_s = object_stale_s(settings)
        if cfg.warm_up:  # compile the kernels now, not in the first live decision
            from hdt_service.planning.factory import warm_up

            try:
                log.info("controller %s warmed up in %.1f s", self.controller.name,
                         warm_up(self.controller, cfg.task, self.env, limit=self.limit))
            except Exception as e:  # a failing controller is the loop's to stop for (a protective stop), not fatal here
                log.warning("controller %s failed while warming up: %s: %s", self.controller.name,
                            type(e).__name__, e)
        self.tracker = TaskTracker(cfg.task, cfg.task_timeout_s)
        self.tracks = WorkerTracks(cfg.stale_after_s, cfg.track_forget_s)
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._robot_state: s.RobotState | None = None
        self._scene: s.SceneState | None = None
        self._tasks_in: deque[s.Task] = deque(maxlen=MAX_PENDING_TASKS)
        self.objects: dict[str, s.ObjectPose] = {}
        self._seen: set[str] = set()
        self._t0_ns = time.time_ns()
        self._action = None  # the last decision (normalised eq-15 action) or None: idle
        self._decision_t_ns = 0
        self._substep = 0
        self._stopped = True
        self._failsafe = True
        self._deadline_ns: int | None = None
        self._fault = ""  # why the last decision failed ('' if it did not): a stop until the next one
        self._fault_logged = -float("inf")
        self._seq = {"command": 0, "plan": 0, "safety": 0, "progress": 0}
        self.ticks = self.reactions = self.stops = 0
        self.decision_ms: deque[float] = deque(maxlen=1000)
        self.reaction_ms: deque[float] = deque(maxlen=1000)  # skeleton received (Zenoh) -> its command sent
        self.reaction_wait_ms: deque[float] = deque(maxlen=1000)  # ... -> the pass that answers it begins
        self._skeleton_recv_ns = 0
        self._reacted_to = 0
        self.last_assessment: Assessment | None = None
        k = bus.keys
        self._cmd_pub = bus.publisher(k.robot_command, congestion="block")
        self._plan_pub = bus.publisher(k.plan)
        self._safety_pub = bus.publisher(k.safety)
        self.alive = bus.watch_alive()
        # inline: the skeleton reaches the loop without a worker thread in between (the reaction is timed)
        bus.subscribe(k.skeletons, self._on_skeleton, expected=s.Skeleton, name="planner skeletons", inline=True)
        bus.subscribe(k.robot_state, self._on_robot_state, expected=s.RobotState, name="planner robot state")
        bus.subscribe(k.scene, self._on_scene, expected=s.SceneState, name="planner scene")
        bus.subscribe(k.objects, self._on_object, expected=s.ObjectPose, name="planner objects")
        bus.subscribe(k.tasks, self._on_task, expected=s.Task, name="planner tasks")

    # -- bus handlers (subscription worker threads): hand over only ---------
    def _on_skeleton(self, d: Delivery) -> None:
        with self._lock:
            fresh = self.tracks.update(d.message)
            if fresh:
                self._skeleton_recv_ns = d.t_recv_ns
        if fresh and self.cfg.react_to_skeletons:
            self._wake.set()

    def _on_robot_state(self, d: Delivery) -> None:
        with self._lock:
            if self._robot_state is None or d.message.t_ns >= self._robot_state.t_ns:
                self._robot_state = d.message

    def _on_scene(self, d: Delivery) -> None:
        with self._lock:
            if self._scene is None or d.message.t_ns >= self._scene.t_ns:
                self._scene = d.message

    def _on_object(self, d: Delivery) -> None:
        with self._lock:
            if d.message.id in self.objects or len(self.objects) < MAX_PENDING_TASKS:
                self.objects[d.message.id] = d.message

    def _on_task(self, d: Delivery) -> None:
        with self._lock:
            self._tasks_in.append(d.message)

    # -- one pass of the loop (its thread) ---------------------------------
    def step(self, *, tick: bool = True, skeleton: bool = False) -> Assessment:
        """One pass: assess the inputs; on a tick also the tasks, a decision when due and the plan; always command
        and safety. ``tick=False`` is a reaction between ticks: to a fresh skeleton (``skeleton``, timed in
        :attr:`reaction_ms`) or to an input going stale."""
        now_ns = time.time_ns()
        alive = set(self.alive.services())
        self._seen |= alive
        with self._lock:
            scene = self._scene
            if scene is not None and self.cfg.objects == "estimated":
                scene = estimated_scene(scene, self.objects, now_ns, self._object_stale_s)
            tasks = list(self._tasks_in) if tick else []
            if tick:
                self._tasks_in.clear()
            a = assess(self.robot, now_ns, self._robot_state, scene, self.tracks, limits=self.limits, alive=alive,
                       seen=self._seen, cap_m=self.env.obs_distance_cap_m, t0_ns=self._t0_ns)
        self.last_assessment, self._deadline_ns = a, a.next_stale_ns
        contact = human_contact(scene) if a.state is not None and scene is not None else ""
        if tick:
            self._follow_tasks(tasks, scene, now_ns, contact)
            resumed = self._failsafe and not a.reasons  # fresh data again: decide on it, not on the old state
            if self._substep == 0 or resumed:
                self._decide(a)
        cmd, decision, reason, causes = self._command(a, now_ns)
        self._cmd_pub.put(cmd)
        recv = self._skeleton_recv_ns
        if skeleton and recv > self._reacted_to:
            self._reacted_to = recv
            self.reaction_ms.append((time.time_ns() - recv) / 1e6)
            self.reaction_wait_ms.append(max(now_ns - recv, 0) / 1e6)
        self._stopped = cmd.mode == "stop"
        self._failsafe = bool(a.reasons)
        self.stops += self._stopped
        self._publish_safety(a, cmd, decision, reason, causes, contact, now_ns)
        if tick:
            self._publish_plan(a, cmd, now_ns)
            self._substep = (self._substep + 1) % self.cfg.substeps
            self.ticks += 1
        else:
            self.reactions += 1
        return a

    def _follow_tasks(self, tasks: list[s.Task], scene: s.SceneState | None, now_ns: int, contact: str) -> None:
        events: list[Event] = []
        for task in tasks:
            events += self.tracker.offer(task, scene, now_ns)
        moving = not self._stopped
        events += self.tracker.update(scene, now_ns, contact if moving else "")
        for ev in events:
            if ev.event == "accepted":
                self.controller.reset(0)
                self._substep = 0  # decide at once
            self._seq["progress"] += 1
            msg = ev.message(now_ns, self._seq["progress"], self.cfg.controller)
            self.bus.publisher(self.bus.keys.task_progress(ev.id)).put(msg)
            log.info("task %s (%s): %s%s%s", ev.id, ev.kind, ev.event, f", stage {ev.stage}" if ev.stage else "",
                     f": {ev.reason}" if ev.reason else "")

    def _decide(self, a: Assessment) -> None:
        self._substep = 0
        if not self.tracker.working or a.state is None:
            self._action, self._fault = None, ""
            return
        t = time.perf_counter()
        try:
            self._action, self._fault = self.controller.act(a.state), ""
        except Exception as e:  # a controller bug must not end the safety loop: stop, say why, try again next time
            self._action, self._fault = None, f"controller {self.controller.name} failed: {type(e).__name__}: {e}"
            if time.monotonic() - self._fault_logged >= 5.0:
                self._fault_logged = time.monotonic()
                log.exception("decision failed; protective stop until a decision succeeds")
        self.decision_ms.append((time.perf_counter() - t) * 1e3)
        self._decision_t_ns = time.time_ns()

    def _command(self, a: Assessment, now_ns: int):
        """The command of this pass, the limit's decision (None without a state), the stop reason ('' if none)
        and the stop's causes (:data:`~hdt_service.twin.schema.StopCause`, () if none)."""
        from hdt_service.planning.controller import Action

        action = self._action
        decision = None
        limited = None
        if a.state is not None:
            limited, decision = self.limit.limit(a.state, action or Action(np.zeros(6), controller="idle"))
        seq = self._seq["command"] = self._seq["command"] + 1
        name = action.controller if action is not None else self.cfg.controller
        reasons = (*a.reasons, self._fault) if self._fault else a.reasons
        if reasons or limited is None or limited.stop:
            reason = "; ".join(reasons) if reasons else (decision.reason if decision else "no state")
            causes = [*a.causes, *(["controller"] if self._fault else [])]
            if limited is None and not causes:
                causes.append("inputs_stale")  # no state without a reason: not reached today (assess says why)
            elif limited is not None and limited.stop:  # the limit held it: for a measured gap, or an unknown worker
                causes.append("controller" if not decision.protective_stop
                              else "separation" if a.state.human_fresh else "worker_unknown")
            # a protective stop holds the arm and leaves the gripper as it is (a held object stays held)
            return s.RobotCommand(t_ns=now_ns, seq=seq, mode="stop", speed_scale=0.0, controller=name[:64]), \
                decision, reason, tuple(dict.fromkeys(causes))
        if action is None:  # idle: hold the pose, not a protective stop
            return s.RobotCommand(t_ns=now_ns, seq=seq, mode="ee_delta", ee_delta=(0.0,) * 6,
                                  speed_scale=limited.speed_scale, controller="idle"), decision, "", ()
        cmd = limited.to_command(now_ns, seq, beta_pos_m=self.beta_tick[0], beta_rot_rad=self.beta_tick[1])
        return cmd, decision, "", ()

    def _publish_safety(self, a: Assessment, cmd: s.RobotCommand, decision, reason: str, causes: tuple[str, ...],
                        contact: str, now_ns: int) -> None:
        st = a.state
        stop = cmd.mode == "stop"
        self._seq["safety"] += 1
        self._safety_pub.put(s.SafetyState(
            t_ns=now_ns, seq=self._seq["safety"],
            d_rh=max(st.d_rh_true, 0.0) if st is not None and a.humans else None,
            d_ro=max(st.d_ro_true, 0.0) if st is not None and np.isfinite(st.d_ro_true) else None,
            separation_limit=min(decision.separation_limit_m, 1e4) if decision else 0.0,
            alert="stop" if stop else decision.alert, protective_stop=stop, speed_scale=cmd.speed_scale,
            human_stale=a.human_stale, collision=bool(contact), reason=reason[:256], stop_causes=causes))

    def _publish_plan(self, a: Assessment, cmd: s.RobotCommand, now_ns: int) -> None:
        self._seq["plan"] += 1
        task = self.tracker.active.id if self.tracker.active is not None else None
        base = {"seq": self._seq["plan"], "task": task}
        st = a.state
        if cmd.mode == "stop" or self._action is None or st is None:
            hold = (s.Waypoint(position=tuple(map(float, st.p_gripper))),) if st is not None else ()
            self._plan_pub.put(s.Plan(t_ns=now_ns, controller="protective_stop" if cmd.mode == "stop" else "idle",
                                      waypoints=hold, horizon_s=0.0, **base))
            return
        controller = plan_controller(self._action.controller)
        mpc = mpc_in_charge(self.controller)
        path = getattr(mpc, "predicted_tcp", None)
        if path is not None:
            dt = 1.0 / self.cfg.decision_hz
            wps = tuple(s.Waypoint(position=tuple(map(float, p)), t_s=(i + 1) * dt) for i, p in enumerate(path))
            self._plan_pub.put(s.Plan(t_ns=self._decision_t_ns, controller=controller, waypoints=wps,
                                      horizon_s=len(path) * dt, **base))
            return
        left, dt = self.cfg.substeps - self._substep, 1.0 / self.cfg.rate_hz
        step = np.asarray(cmd.ee_delta[:3])
        wps = tuple(s.Waypoint(position=tuple(map(float, st.p_gripper + (i + 1) * step)), t_s=(i + 1) * dt)
                    for i in range(left))
        self._plan_pub.put(s.Plan(t_ns=now_ns, controller=controller, waypoints=wps, horizon_s=left * dt, **base))

    # -- the loop ------------------------------------------------------------
    def run(self, stop: threading.Event) -> None:
        """Tick at ``rate_hz`` until ``stop`` is set; react between ticks (see the module docstring)."""
        cfg = self.cfg
        log.info("planner: %s on %s, %.0f Hz (decisions %.0f Hz), skeletons stale after %.3f s; commands on %s",
                 self.controller.name, cfg.task, cfg.rate_hz, cfg.decision_hz, cfg.stale_after_s,
                 self.bus.keys.robot_command)
        period = 1.0 / cfg.rate_hz
        next_tick = time.monotonic()
        next_status = next_tick + cfg.status_interval_s
        normal: list[tuple[int, int, os.sched_param]] = []
        try:
            normal = realtime(cfg.realtime_priority)
            while not stop.is_set():
                now = time.monotonic()
                if now >= next_tick:
                    self.step(tick=True)
                    next_tick += period
                    if time.monotonic() - next_tick > 1.0:  # fell far behind (machine busy): do not catch up
                        next_tick = time.monotonic()
                    if now >= next_status:
                        next_status = now + cfg.status_interval_s
                        log.info(self.status_line())
                    continue
                wait = next_tick - now
                deadline = self._deadline_ns
                if deadline is not None:
                    wait = min(wait, max((deadline - time.time_ns()) / NS, 0.0) + 0.0005)
                woke = self._wake.wait(wait)
                if woke:
                    self._wake.clear()
                if stop.is_set():
                    break
                stale_now = deadline is not None and time.time_ns() > deadline
                if (woke or stale_now) and time.monotonic() < next_tick:
                    self.step(tick=False, skeleton=woke)
        finally:  # also when a pass fails: the robot holds now, not at its command watchdog
            self._final_stop()
            restore_scheduler(normal)  # the threads go back to the schedulers they came with (a test's, a caller's)

    def _final_stop(self) -> None:
        """A clean exit holds the robot at once (the robot side would stop only at its command watchdog)."""
        self._seq["command"] += 1
        self._cmd_pub.put(s.RobotCommand(t_ns=time.time_ns(), seq=self._seq["command"], mode="stop", speed_scale=0.0,
                                         controller=self.cfg.controller))
        log.info("stopping: %s", self.status_line())

    def status_line(self) -> str:
        a = self.last_assessment
        dec = ", ".join(f"{what} p50 {np.percentile(ms, 50):.2f} ms, p99 {np.percentile(ms, 99):.2f} ms"
                        for what, ms in (("decision", self.decision_ms), ("reaction", self.reaction_ms),
                                         ("reaction wait", self.reaction_wait_ms)) if len(ms))
        dec = dec or "no decisions"
        task = self.tracker.active.id if self.tracker.active is not None else "none"
        why = "; ".join(a.reasons) if a is not None and a.reasons else "-"
        return (f"{self.ticks} ticks, {self.reactions} reactions, {self.stops} stop commands; {dec}; task {task}; "
                f"objects {len(self.objects)}; stop reasons now: {why}")

    def close(self) -> None:
        """Nothing of its own to release: publishers and subscriptions close with the bus."""


def realtime(priority: int) -> list[tuple[int, int, os.sched_param]]:
    """Put this process's threads under ``SCHED_FIFO`` at ``priority`` (see ``PlannerConfig.realtime_priority``).

    Every thread that exists now: the loop's (the caller), Zenoh's (a skeleton is handled on its receive
    thread) and the subscriptions'. Their work is short and they sleep between samples; threads started
    later, and children forked later (``SCHED_RESET_ON_FORK``), get the normal scheduler. A loop that is not
    its process's main thread (a planner embedded in another program, a test) moves only its own thread.

    Returns each thread's scheduler before, ``(thread id, policy, param)``, for :func:`restore_scheduler`;
    empty when ``priority`` is 0 or the system refuses (no ``CAP_SYS_NICE``, not Linux), which is logged once.
    """
    if priority <= 0:
        return []
    if not all(hasattr(os, n) for n in ("sched_setscheduler", "SCHED_FIFO", "SCHED_RESET_ON_FORK")):  # not Linux
        log.warning("real-time priority %d asked for, but this system has no SCHED_FIFO: normal scheduling", priority)
        return []
    param = os.sched_param(priority)
    me = threading.get_native_id()
    service = threading.current_thread() is threading.main_thread()  # `hdt serve planner`: the process is ours
    try:
        tasks = os.listdir("/proc/self/task") if service else []
    except OSError:  # no /proc mounted: the loop's own thread only
        tasks = []
    others = [int(n) for n in tasks if n.isdigit() and int(n) != me]
    before: list[tuple[int, int, os.sched_param]] = []
    for tid in (me, *others):  # the caller first: if it may not, none may
        try:
            was = (tid, os.sched_getscheduler(tid), os.sched_getparam(tid))
            os.sched_setscheduler(tid, os.SCHED_FIFO | os.SCHED_RESET_ON_FORK, param)
        except ProcessLookupError:  # a thread that ended meanwhile
            continue
        except OSError as e:
            if tid != me:
                continue
            log.warning("loop not at real-time priority %d (%s; it needs CAP_SYS_NICE): normal scheduling, so "
                        "other processes on a busy machine can delay commands by milliseconds", priority, e.strerror)
            return []
        before.append(was)
    log.info("%s at real-time priority %d (SCHED_FIFO)",
             f"loop and bus threads ({len(before)})" if service else "loop thread", priority)
    return before


def restore_scheduler(before: list[tuple[int, int, os.sched_param]]) -> None:
    """Give the threads of :func:`realtime` back the schedulers they had (those still running)."""
    for tid, policy, param in before:
        with contextlib.suppress(ProcessLookupError):
            os.sched_setscheduler(tid, policy, param)


def run(settings: Settings, stop: threading.Event | None = None,
        on_ready: Callable[[Planner], None] | None = None) -> None:
    """Run the planner until ``stop`` is set (SIGINT / SIGTERM set it when ``stop`` is None)."""
    serve(Planner, settings, name=SERVICE, stop=stop, on_ready=on_ready)
