"""``hdt serve simtwin``: the MuJoCo twin of the cell on the bus.

Subscribes to the worker skeletons (``hdt/<cell>/human/*/skeleton``), object
poses (``hdt/<cell>/object/*/pose``: ``board`` sets the board on its track,
``pick_cube`` the cube) and robot commands (``hdt/<cell>/robot/command``);
mirrors them in the MuJoCo scene (:class:`hdt_service.sim.scene.Scene`);
executes the commands on the simulated UR3 (:class:`hdt_service.sim.executor.CommandExecutor`:
stale or invalid command -> hold, a protective stop); runs the task fixture (the moving board and
the task's stage machine, :mod:`hdt_service.sim.tasks`, as the gymnasium env runs them). Every
tick it publishes ``hdt/<cell>/robot/state`` (with the robot side's protective stop and its
reason) and ``hdt/<cell>/scene`` (task, stage, P_t, P_p, obstacles, board, simulated contacts):
so a planner on the bus builds the same :class:`~hdt_service.sim.state.HRCState` as the env.
It never publishes ``hdt/<cell>/safety``: the planner owns that key.
Separations (d_rh, d_ro) come from :func:`~hdt_service.sim.state.measure_separations`, the
function the env and the planner use.

Two queryables (``Keys.sim_render`` / ``Keys.sim_status`` of the bus's key space):

* ``hdt/<cell>/sim/render?camera=overview;depth=0`` -> JSON ``{"camera", "width",
  "height", "format": "png" | "png16_mm", "data_b64"}`` (RGB PNG, or depth as
  16-bit PNG in millimetres); an error reply where no OpenGL backend exists, and one
  naming the parameter for an unknown camera, a ``depth`` that is not a boolean or an
  unknown parameter;
* ``hdt/<cell>/sim/status`` -> JSON: executor mode, protective stop and reason,
  d_rh / d_ro (metres), current contacts, counters.

Threading: bus handlers only hand data over under a lock; the tick loop owns the
scene (and the renderer's GL context), so render queries wait for the loop.
"""

from __future__ import annotations

import base64
import json
import logging
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass, field
from typing import ClassVar, Literal
from urllib.parse import parse_qsl

import numpy as np
from pydantic import BaseModel, Field

from hdt_service.config import Settings
from hdt_service.services.base import serve
from hdt_service.services.objects_scene import estimated_scene, object_stale_s
from hdt_service.sim.robot import ARM_LINKS
from hdt_service.sim.tasks import STAGES
from hdt_service.twin import schema as s
from hdt_service.twin.bus import BadQueryError, Bus, Delivery
from hdt_service.twin.keys import Keys

SERVICE = "simtwin"
log = logging.getLogger(f"hdt.{SERVICE}")
_TRUE, _FALSE = frozenset({"1", "true", "yes", "on"}), frozenset({"0", "false", "no", "off"})
JOINT_NAMES = ("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", "wrist_2_joint",
               "wrist_3_joint")


def sim_keys(keys: Keys) -> dict[str, str]:
    """The simtwin's queryable keys (``render``, ``status``), from the bus's key space."""
    return {"render": keys.sim_render, "status": keys.sim_status}


class SimTwinConfig(BaseModel):
    """The simulation twin's section (``HDT_SIMTWIN__*``, TOML ``[simtwin]``).

    Attributes:
        rate_hz: tick rate: command execution, mirroring, robot-state and scene publishing.
        command_timeout_s: a command older than this is stale: the arm holds (protective stop).
        task: fixture on the board (``pick_place``, ``button_press``, ``drawer_open``, or ``None``).
        physics: run MuJoCo dynamics (position servos) instead of kinematic mirroring.
        render_timeout_s: how long a render query waits for the tick loop.
        seed: seed of the task fixture (board start and speed).
        objects: ``truth`` (object poses on the bus move the sim's board and cube) or ``estimated``
            (the sim's objects stay the world the cameras see; the published scene's P_t comes from the
            estimator's poses, :func:`hdt_service.services.objects_scene.estimated_scene`).
        warm_up: before the twin declares itself up, make the renderer of each camera resolution and render
            once (depth and colour): the first render makes a GL context, and it would otherwise run in the
            first render query, on the tick thread, stopping the robot state for as long.
    """

    rate_hz: float = Field(50.0, gt=0.0, le=1000.0)
    command_timeout_s: float = Field(0.5, gt=0.0)
    task: Literal["pick_place", "button_press", "drawer_open"] | None = "pick_place"
    physics: bool = False
    render_timeout_s: float = Field(5.0, gt=0.0)
    seed: int = Field(0, ge=0)
    objects: Literal["truth", "estimated"] = "truth"
    warm_up: bool = True


class SimTwinSettings(Settings):
    """Bus settings plus the simulation twin's section."""

    simtwin: SimTwinConfig = Field(default_factory=SimTwinConfig)


@dataclass
class _Inputs:
    """What the bus handlers hand to the tick loop (guarded by the service lock)."""

    skeleton: np.ndarray | None = None
    skeleton_t_ns: int = 0
    skeleton_track: str = ""
    board_y: float | None = None
    cube: np.ndarray | None = None
    commands: list = field(default_factory=list)
    renders: list[tuple[dict, Future]] = field(default_factory=list)
    unmapped_objects: set[str] = field(default_factory=set)
    poses: dict[str, s.ObjectPose] = field(default_factory=dict)


class SimTwin:
    """The service's state and tick (see the module docstring) on an injected bus.

    Args:
        settings: bus settings and the ``simtwin`` section (:class:`SimTwinConfig`).
        bus: an open bus; the twin declares its publishers, subscriptions and queryables on it.
    """

    name: ClassVar[str] = SERVICE
    hub: ClassVar[bool] = False

    def __init__(self, settings: Settings, bus: Bus) -> None:
        from hdt_service.sim.executor import CommandExecutor
        from hdt_service.sim.robot import load_ur3
        from hdt_service.sim.scene import Scene
        from hdt_service.sim.state import cell_obstacles
        from hdt_service.sim.tasks import TASKS, Board

        self.settings = settings
        self.cfg = settings.simtwin if isinstance(settings, SimTwinSettings) else SimTwinConfig()
        self.bus = bus
        self.robot = load_ur3()
        self.scene = Scene(self.robot, task=self.cfg.task)
        self.executor = CommandExecutor(self.robot, self.cfg.command_timeout_s)
        self.obstacles = cell_obstacles()
        self.board = Board()
        self.task = TASKS[self.cfg.task]() if self.cfg.task else None
        rng = np.random.default_rng(self.cfg.seed)
        self.board.reset(rng)
        self.status = self.task.reset(rng, self.board) if self.task else None
        self._lock = threading.Lock()
        self._in = _Inputs()
        self.seq = 0
        self.d_rh: float | None = None
        self.d_ro: float | None = None
        self.contacts: list = []
        self.commands_received = 0
        self._rejections_logged = 0.0
        self._t0 = time.monotonic()
        self._object_stale_s = object_stale_s(settings)
        k = bus.keys
        self._state_pub = bus.publisher(k.robot_state)
        self._scene_pub = bus.publisher(k.scene)
        bus.subscribe(k.skeletons, self._on_skeleton, expected=s.Skeleton, name="simtwin skeletons")
        bus.subscribe(k.objects, self._on_object, expected=s.ObjectPose, name="simtwin objects")
        bus.subscribe(k.robot_command, self._on_command, expected=s.RobotCommand, name="simtwin commands")
        keys = sim_keys(k)
        bus.serve_queryable(keys["render"], self._answer_render)
        bus.serve_queryable(keys["status"], self._answer_status)
        if self.cfg.warm_up:
            self._warm_up_renderers()

    def _warm_up_renderers(self) -> None:
        """Render each camera resolution once, depth and colour, so no live query pays for a GL context.

        Measured here (2026-12-25, one process, a one-off timing): the bench camera's first depth render 515 ms, the
        next ones 23 ms, the overview's first colour render 1.0 s. In a fresh `hdt demo`, with the cell's other
        services starting beside it, the first depth query of the object estimator waited past its 5 s
        timeout, the tick loop with it. Without a GL backend nothing is warmed: render queries answer an error
        (as they would anyway) and the twin runs.
        """
        t0 = time.perf_counter()
        done: set[tuple[int, int]] = set()
        try:
            for name, cam in self.scene.cameras.items():
                if (cam.res_w, cam.res_h) not in done:
                    done.add((cam.res_w, cam.res_h))
                    self.scene.render_depth(name)
                    self.scene.render_rgb(name)
        except Exception as e:  # RenderUnavailableError and any GL failure: warming is optional, the twin runs
            log.warning("renderers not warmed up: %s", e)
            return
        log.info("renderers warmed up in %.1f s (%d resolutions)", time.perf_counter() - t0, len(done))

    @property
    def board_y(self) -> float:
        return self.board.y

    # -- bus handlers (subscription worker threads): hand over only ---------
    def _on_skeleton(self, d: Delivery) -> None:
        msg: s.Skeleton = d.message
        if msg.frame != "world":
            log.warning("skeleton %s in frame %s ignored: the twin mirrors world skeletons", msg.track, msg.frame)
            return
        with self._lock:
            if msg.t_ns >= self._in.skeleton_t_ns:  # the most recent skeleton of any track is the worker
                self._in.skeleton = np.asarray(msg.joints, dtype=np.float64)
                self._in.skeleton_t_ns, self._in.skeleton_track = msg.t_ns, msg.track

    def _on_object(self, d: Delivery) -> None:
        msg: s.ObjectPose = d.message
        with self._lock:
            if self.cfg.objects == "estimated":  # estimates steer the scene's target, never the sim's truth
                self._in.poses[msg.id] = msg
            elif msg.id == "board":
                self._in.board_y = float(msg.position[1])
            elif msg.id == "pick_cube":
                self._in.cube = np.asarray(msg.position, dtype=np.float64)
            elif msg.id not in self._in.unmapped_objects:
                self._in.unmapped_objects.add(msg.id)
                log.info("object %r has no body in the sim scene; ignored", msg.id)

    def _on_command(self, d: Delivery) -> None:
        with self._lock:
            self._in.commands.append(d.message)

    # -- tick (the loop's thread owns the scene) ------------------------------
    def now_s(self) -> float:
        return time.monotonic() - self._t0

    def tick(self, dt: float) -> None:
        """Execute, mirror, advance the task, measure and publish one step of ``dt`` seconds."""
        from hdt_service.sim.executor import CommandRejectedError

        now = self.now_s()
        with self._lock:
            inp = self._in
            commands, renders, inp.commands, inp.renders = inp.commands, inp.renders, [], []
            skeleton, board_y, cube, inp.board_y = inp.skeleton, inp.board_y, inp.cube, None
        for cmd in commands:
            self.commands_received += 1
            try:
                self.executor.accept(cmd, now)
            except CommandRejectedError as e:
                self._log_rejection(e)
        status = self.executor.tick(now, dt)
        board_dy = self._move_board(board_y, dt)
        self._mirror(skeleton, cube, dt)
        self._measure(skeleton)
        if self.task is not None:
            self.status = self.task.update(self.robot.tcp_pos, self.executor.gripper < 0.5, board_dy)
        self._publish_state(status)
        self._publish_scene()
        for params, fut in renders:
            try:
                fut.set_result(self._render(params))
            except Exception as e:  # reported to the querier by the queryable
                fut.set_exception(e)

    def _log_rejection(self, e: Exception) -> None:
        """One warning per second at most: a producer sending bad commands at 50 Hz must not flood the log."""
        now = time.monotonic()
        if now - self._rejections_logged >= 1.0:
            self._rejections_logged = now
            log.warning("command rejected, holding (%d rejected so far): %s", self.executor.status.rejected, e)

    def _move_board(self, board_y: float | None, dt: float) -> float:
        """The board's displacement this tick, metres: mirrored from the bus when a pose came, else simulated."""
        if board_y is None:
            return self.board.step(dt)
        dy, self.board.y = board_y - self.board.y, board_y
        return dy

    def _mirror(self, skeleton: np.ndarray | None, cube: np.ndarray | None, dt: float) -> None:
        sc = self.scene
        closed = self.executor.gripper < 0.5
        sc.set_task(self.board.y, self.task)
        if self.cfg.physics:
            if skeleton is None:
                sc.hide_human()
            else:
                sc.set_human(skeleton)
            sc.step_physics(self.executor.q, closed, dt)
            self.executor.q = sc.arm_q  # measured joints are the truth in physics mode
        else:
            if cube is not None:
                sc.set_cube(cube)
            sc.sync(self.executor.q, closed, self.board.y, skeleton)

    def _measure(self, skeleton: np.ndarray | None) -> None:
        from hdt_service.sim.state import measure_separations

        sep = measure_separations(self.robot, self.executor.q, () if skeleton is None else (skeleton,),
                                  self.obstacles)
        self.separations = sep
        # the messages carry non-negative distances; an overlap is a contact, reported as 0
        self.d_ro = max(sep.d_ro, 0.0)
        self.d_rh = None if skeleton is None else max(sep.d_rh, 0.0)
        self.contacts = [c for c in self.scene.contacts() if _robot_touches_world(c)]

    def _publish_state(self, status) -> None:
        from hdt_service.skeleton.rotations import matrix_to_quat

        p, R = self.robot.tcp(self.executor.q)
        d, m = self.scene.data, self.scene.model
        links = tuple(tuple(float(v) for v in d.xpos[m.body(n).id]) for n in ARM_LINKS)
        self.seq += 1
        self._state_pub.put(s.RobotState(
            t_ns=time.time_ns(), seq=self.seq, model="ur3", joint_names=JOINT_NAMES,
            joint_positions=tuple(float(v) for v in self.executor.q),
            joint_velocities=tuple(float(v) for v in self.executor.qd),
            ee_position=tuple(float(v) for v in p), ee_orientation=tuple(float(v) for v in matrix_to_quat(R)),
            gripper=min(max(self.executor.gripper, 0.0), 1.0), link_names=ARM_LINKS, link_positions=links,
            protective_stop=status.protective_stop, stop_reason=status.reason[:256]))

    def _publish_scene(self) -> None:
        st, ob = self.status, self.obstacles

        def vec(v) -> tuple[float, float, float] | None:
            return None if v is None else (float(v[0]), float(v[1]), float(v[2]))

        msg = s.SceneState(
            t_ns=time.time_ns(), seq=self.seq, task=self.cfg.task, stage=STAGES[st.stage] if st else "approach",
            target=vec(st.target) if st else None, place=vec(st.place) if st else None,
            obstacles=tuple(s.Capsule(a=vec(a), b=vec(b), radius=float(r))
                            for (a, b), r in zip(ob.segments, ob.radii, strict=True)),
            plane_z=ob.plane_z, board_y=float(self.board.y), board_velocity=float(self.board.velocity),
            contacts=tuple(sorted({_contact_name(c) for c in self.contacts}))[:64])
        if self.cfg.objects == "estimated":
            with self._lock:
                poses = dict(self._in.poses)
            msg = estimated_scene(msg, poses, msg.t_ns, self._object_stale_s)
        self._scene_pub.put(msg)

    # -- queries -------------------------------------------------------------
    def _answer_render(self, parameters: str) -> bytes:
        params = self._render_params(parameters)
        fut: Future = Future()
        with self._lock:
            self._in.renders.append((params, fut))
        return fut.result(timeout=self.cfg.render_timeout_s)

    def _render_params(self, parameters: str) -> dict:
        """``camera`` (a scene camera, default ``overview``) and ``depth`` (a boolean, default off), checked.

        Anything else, an unknown camera or a ``depth`` that is not a boolean is a :class:`BadQueryError`
        naming the parameter, answered as an error reply.
        """
        params = dict(parse_qsl(parameters.replace(";", "&"), keep_blank_values=True))
        unknown = sorted(set(params) - {"camera", "depth"})
        if unknown:
            raise BadQueryError(f"unknown render parameter {unknown[0]!r} (known: camera, depth)")
        camera = params.get("camera", "overview")
        if camera not in self.scene.cameras:
            raise BadQueryError(f"camera={camera!r}: no such camera (cameras: {', '.join(sorted(self.scene.cameras))})")
        depth = params.get("depth", "0").lower()
        if depth not in _TRUE | _FALSE:
            raise BadQueryError(f"depth={params['depth']!r}: not a boolean (1/0, true/false, yes/no)")
        return {"camera": camera, "depth": depth in _TRUE}

    def _render(self, params: dict) -> bytes:
        import cv2

        camera = params["camera"]
        if params["depth"]:
            depth = self.scene.render_depth(camera)
            ok, png = cv2.imencode(".png", np.clip(depth * 1000.0, 0, 65535).astype(np.uint16))
            fmt = "png16_mm"
        else:
            rgb = self.scene.render_rgb(camera)
            ok, png = cv2.imencode(".png", rgb[:, :, ::-1])
            fmt = "png"
        if not ok:
            raise RuntimeError("PNG encoding failed")
        cam = self.scene.cameras[camera]
        return json.dumps({"camera": camera, "width": cam.res_w, "height": cam.res_h, "format": fmt,
                           "data_b64": base64.b64encode(png.tobytes()).decode()}).encode()

    def _answer_status(self, parameters: str) -> bytes:
        st = self.executor.status
        return json.dumps({
            "mode": st.mode, "protective_stop": st.protective_stop, "reason": st.reason, "rejected": st.rejected,
            "commands_received": self.commands_received, "seq": self.seq, "d_rh": self.d_rh, "d_ro": self.d_ro,
            "contacts": [c.__dict__ for c in self.contacts], "q": [float(v) for v in self.executor.q],
            "task": self.cfg.task, "stage": STAGES[self.status.stage] if self.status else None,
        }).encode()

    def run(self, stop: threading.Event) -> None:
        """Tick at ``rate_hz`` until ``stop`` is set (a far-behind loop skips ahead rather than catching up)."""
        log.info("simtwin: robot state on %s, scene on %s, render on %s", self.bus.keys.robot_state,
                 self.bus.keys.scene, sim_keys(self.bus.keys)["render"])
        period = 1.0 / self.cfg.rate_hz
        next_t = time.monotonic()
        while not stop.is_set():
            self.tick(period)
            next_t += period
            delay = next_t - time.monotonic()
            if delay < -1.0:  # fell far behind (machine busy): do not try to catch up
                next_t = time.monotonic()
            stop.wait(max(delay, 0.0))

    def close(self) -> None:
        """Release the MuJoCo scene and its renderer (bus entities close with the bus)."""
        self.scene.close()


_ROBOT_BODIES = {*ARM_LINKS, "base_link", "tool0", "finger_l", "finger_r"}


def _contact_name(c) -> str:
    """``robot body - other geom`` of a robot contact."""
    return f"{c.body1}-{c.geom2}" if c.body1 in _ROBOT_BODIES else f"{c.body2}-{c.geom1}"


def _robot_touches_world(c) -> bool:
    """A contact between a robot geom and the worker or the scene (not robot-robot, not robot-base on bench)."""
    return (c.body1 in _ROBOT_BODIES) != (c.body2 in _ROBOT_BODIES)


def run(settings: Settings, stop: threading.Event | None = None,
        on_ready: Callable[[SimTwin], None] | None = None) -> None:
    """Run the simtwin until ``stop`` is set (SIGINT / SIGTERM set it when ``stop`` is None)."""
    serve(SimTwin, settings, name=SERVICE, stop=stop, on_ready=on_ready)
