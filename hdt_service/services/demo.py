"""``hdt demo``: the whole loop on this one machine, every service its own process, on bundled data.

**The loop** (:func:`run_loop`): a Zenoh router (``hdt serve router``, loopback) and, each as its own
process and a Zenoh client of it (the topology of ``hdt up`` and ``docker/compose.yaml``), the twin, the
MuJoCo simulation twin, perception (``ac-hpe``, causal stream) lifting the 2D keypoints of the bundled
recorded clip (``pose_data/demo``: a real worker at a bench, seen by one camera, published at 50 Hz as the
camera would), the planner (the switcher: MPC far from the worker, the learned policy near), the API with
its dashboard, and a Rerun recorder. Once the worker is tracked, a pick-and-place task is assigned through
the HTTP API (``POST /api/v1/tasks``) while the worker moves through the robot's workspace. The demo's own
subscriber measures what the loop does; it stops after the task and at least one pass of the clip (or on
Ctrl-C; ``live`` keeps running until then).

``<out>/summary.json`` = ``{"task_result", "collisions", "min_separation_m", "controller_switches",
"protective_stops", "latency_ms": {stage: {"p50", "p99", "n"}}, "loop": {...}, "run": {...}, "lifters":
{...}}`` (``collisions``: contacts with a moving robot, as in the evaluation tables; the worker touching
the arm in a protective stop is ``loop.contacts_while_stopped``) beside ``live.rrd`` (the Rerun
recording), ``services.log`` (every service's log, prefixed), ``twin_snapshot.json`` and ``summary.md``.
With ``lifters``, every shipped lifter is also scored offline on the bundled synthetic sample
(:func:`evaluate_lifters`, ``<out>/eval/``).

Before any of it, the router's port is checked (:func:`hub_settings`).
"""

from __future__ import annotations

import contextlib
import json
import logging
import re
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any
from urllib.parse import quote

import numpy as np

from hdt_service.config import Settings

log = logging.getLogger("hdt.demo")
REPO = Path(__file__).resolve().parents[2]
SAMPLE = REPO / "pose_data" / "sample"


@dataclass
class DemoResult:
    """What the demo measured (m, ms, counts); written as ``summary.json`` (:func:`summary_json`).

    ``loop``: :func:`run_loop`'s result; ``lifters``: mean metrics (mm) per model; ``run``: which build ran
    and when (``version``, ``commit``, ``started`` and ``finished`` as ISO 8601 UTC, ``seconds``).
    """

    run: dict[str, Any] = field(default_factory=dict)
    loop: dict[str, Any] = field(default_factory=dict)
    lifters: dict[str, dict[str, float]] = field(default_factory=dict)


# --------------------------------------------------------------- 1. lifters --


def evaluate_lifters(out: Path, sample: Path, subject: str = "S9", progress: bool = True
                     ) -> dict[str, dict[str, float]]:  # fmt: skip
    """Score every shipped lifter on ``subject`` of ``sample``; ``{model: mean metrics (mm)}``.

    Writes ``<out>/eval/<model>/`` (every ``per_action.png`` on one y scale, so the bars compare across
    models) and ``<out>/eval/models.png`` (P1 per action, one bar per model). ``progress``: a bar
    over the models on stderr.
    """
    from tqdm import tqdm

    from hdt_service.data.h36m import load_2d, load_3d
    from hdt_service.eval import h36m as ev
    from hdt_service.eval.report import axis_top_mm, plot_models, write_report
    from hdt_service.perception.lifter.registry import KNOWN, load_lifter, models_dir
    from hdt_service.skeleton.camera import load_cameras

    gt = load_3d(sample / "data_3d_h36m.npz")
    d2 = load_2d(sample / "data_2d_h36m_gt.npz")
    rig = load_cameras(sample / "cameras.json")
    shipped = [name for name in KNOWN if (models_dir() / f"{name}.pt").is_file()]
    for name in sorted(set(KNOWN) - set(shipped)):
        log.warning("lifter %s is not shipped in %s; skipped", name, models_dir())
    evals: dict[str, ev.EvalResult] = {}
    bar = tqdm(shipped, desc="lifters", unit="model", disable=not progress)
    for name in bar:
        bar.set_postfix_str(name)
        clips = ev.score_lifter(gt, d2, rig, [subject], [0, 1, 2, 3], load_lifter(name), progress=False)
        per_action, mean = ev.aggregate(clips)
        inputs = {"data_3d": str(sample / "data_3d_h36m.npz"), "model": name, "subjects": [subject],
                  "cameras": [0, 1, 2, 3]}  # fmt: skip
        evals[name] = ev.EvalResult(per_action, mean, inputs)
        log.info("lifter %-12s P1 %.1f mm  P2 %.1f mm", name, mean["p1_mm"], mean["p2_mm"])
    top = axis_top_mm(list(evals.values()))
    for name, result in evals.items():
        write_report(result, out / "eval" / name, f"{name} on {subject}", ymax=top)
    if evals:
        plot_models(evals, out / "eval" / "models.png", title=f"P1 (MPJPE) per action on {subject}, by model")
    return {name: dict(r.mean) for name, r in evals.items()}


# ------------------------------------------------------------ 2. live twin --


DEFAULT_PORT = 7447
"""Zenoh's standard port: the demo's hub listens there unless told otherwise or it is taken."""


class DemoError(ValueError):
    """The demo cannot start as asked; the message names the flag or variable to change."""


def _tcp_host_port(endpoint: str) -> tuple[str, int] | None:
    """``(host, port)`` of an IPv4/hostname ``tcp/HOST:PORT`` endpoint, else None (not checked)."""
    m = re.fullmatch(r"tcp/([^:/\[\]]+):(\d+)", endpoint.strip())
    return (m[1], int(m[2])) if m else None


def hub_settings(port: int | None) -> Settings:
    """The demo hub's settings, checked before any work is done.

    ``port`` (``--port``), else ``HDT_ZENOH_LISTEN``: the user chose it, so a taken port is a
    :class:`DemoError` that says which flag to change. Else :data:`DEFAULT_PORT`, or a free port
    when that one is taken (a warning says which).
    """
    from hdt_service.twin.ports import free_tcp_port, port_free

    taken = "is taken (is zenohd or `hdt serve twin` running?)"
    base = Settings()
    if port is None and not base.zenoh_listen:
        port = DEFAULT_PORT
        if not port_free(port):
            port = free_tcp_port()
            log.warning("tcp/127.0.0.1:%d %s: the demo's hub uses port %d", DEFAULT_PORT, taken, port)
    elif port is not None:
        if not port_free(port):
            raise DemoError(f"tcp/127.0.0.1:{port} {taken}: pass a free --port, or leave --port out and the demo "
                            "picks one")  # fmt: skip
    elif (hp := _tcp_host_port(base.zenoh_listen[0])) is not None and not port_free(hp[1], hp[0]):
        raise DemoError(f"HDT_ZENOH_LISTEN={base.zenoh_listen[0]} {taken}: pass a free --port, or unset "
                        "HDT_ZENOH_LISTEN and the demo picks one")  # fmt: skip
    if port is not None:
        return base.model_copy(update={"zenoh_listen": [f"tcp/127.0.0.1:{port}"], "zenoh_connect": []})
    return base


# ------------------------------------------------------------- 2. the loop --

CLIP_SECONDS = 966 / 50
"""Length of the bundled clip (``pose_data/demo``): the demo runs at least this long."""
STAGES = ("keypoints_to_skeleton", "skeleton_to_command", "command_to_state", "keypoints_to_command")
"""Latency stages, all timed by the demo's own subscriber (receive times on one clock): a 2D frame's time
to its skeleton's arrival; a skeleton's arrival to the next robot command's; a command's to the next robot
state's; and the whole way, the 2D frame's time to the command that followed its skeleton."""
HOLD_GAP_S = 0.5
"""Longest gap between two safety states that still counts as held time (the planner publishes at 50 Hz)."""
_KEEP = 200_000
"""Samples kept per latency stage (a --live run keeps the newest)."""


class LoopMetrics:
    """What the demo's subscriber measures on the bus, updated per message (thread-safe, bounded memory).

    Latencies pair messages by their arrival times (stamped on Zenoh's thread when a sample arrives), not by
    the order the subscriptions' worker threads handle them in, which differs between streams on a busy
    machine: a skeleton's arrival with the first command arriving at or after it, and so on. The
    command stages count the skeletons that arrive after the first command (the loop closed).
    """

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self._skel_recv: deque[int] = deque(maxlen=_KEEP)
        self._skel_frame: deque[int] = deque(maxlen=_KEEP)
        self._cmd_recv: deque[int] = deque(maxlen=_KEEP)
        self._state_recv: deque[int] = deque(maxlen=_KEEP)
        self._pose_age: deque[float] = deque(maxlen=_KEEP)
        self.counts: dict[str, int] = dict.fromkeys(("keypoints", "skeletons", "commands", "states", "plans",
                                                     "safety", "object_poses"), 0)  # fmt: skip
        self.approach_scenes = self.approach_without_target = 0
        self.task_assigned_ns: int | None = None  # approach scenes count from here (the services were up)
        self.first_skeleton_ns: int | None = None
        self.min_separation_m: float | None = None
        self.last_d_rh: float | None = None
        self.collisions = 0  # contacts with a moving robot (the project's collision)
        self.contacts_while_stopped = 0  # the worker touching the arm in a protective stop (ISO/TS 15066 allows it)
        self.protective_stops = 0
        self.task_finished_ns: int | None = None  # the task's end (receive clock): hold time counts up to here
        self._causes: dict[str, dict[str, float]] = {}  # per stop cause: onsets, held seconds (all, in the task)
        self._last_safety: tuple[int, int, tuple[str, ...]] | None = None  # (t_recv, t_ns, causes) of the last
        self.controller_switches = 0
        self.human_contacts = 0
        self.controllers: dict[str, int] = {}
        self._stop = self._collision = self._contact = self._stopped_contact = False
        self._controller: str | None = None

    def keypoints(self, t_recv: int, msg) -> None:
        with self.lock:
            self.counts["keypoints"] += 1

    def skeleton(self, t_recv: int, msg) -> None:
        with self.lock:
            self.counts["skeletons"] += 1
            if msg.source != "perception":
                return
            self.first_skeleton_ns = self.first_skeleton_ns or t_recv
            self._skel_recv.append(t_recv)
            self._skel_frame.append(msg.t_ns)

    def command(self, t_recv: int, msg) -> None:
        with self.lock:
            self.counts["commands"] += 1
            self._cmd_recv.append(t_recv)

    def state(self, t_recv: int, msg) -> None:
        with self.lock:
            self.counts["states"] += 1
            self._state_recv.append(t_recv)

    def latencies_ms(self) -> dict[str, np.ndarray]:
        """Per stage (:data:`STAGES`), the latencies in ms (see the class docstring for the pairing)."""
        with self.lock:
            skel = np.asarray(self._skel_recv, dtype=np.int64)
            frame = np.asarray(self._skel_frame, dtype=np.int64)
            cmd = np.sort(np.asarray(self._cmd_recv, dtype=np.int64))
            state = np.sort(np.asarray(self._state_recv, dtype=np.int64))

        def next_after(times: np.ndarray, sorted_after: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            i = np.searchsorted(sorted_after, times, side="left")
            ok = i < len(sorted_after)
            return sorted_after[i[ok]], ok

        out = {"keypoints_to_skeleton": (skel - frame) / 1e6}
        # Only skeletons that arrive once the planner commands: before the task is assigned perception
        # already streams but no command follows, and the first command would be paired with seconds-old skeletons.
        live = skel >= cmd[0] if len(cmd) else np.zeros(len(skel), dtype=bool)
        c_next, ok = next_after(skel[live], cmd)
        out["skeleton_to_command"] = (c_next - skel[live][ok]) / 1e6
        out["keypoints_to_command"] = (c_next - frame[live][ok]) / 1e6
        s_next, ok = next_after(cmd, state)
        out["command_to_state"] = (s_next - cmd[ok]) / 1e6
        return {k: out[k] for k in STAGES}

    def safety(self, t_recv: int, msg) -> None:
        with self.lock:
            self.counts["safety"] += 1
            self.last_d_rh = msg.d_rh
            if msg.d_rh is not None:
                self.min_separation_m = msg.d_rh if self.min_separation_m is None else min(self.min_separation_m,
                                                                                            msg.d_rh)  # fmt: skip
            self.protective_stops += msg.protective_stop and not self._stop
            self._count_causes(t_recv, msg)
            moving, stopped = msg.collision and not msg.protective_stop, msg.collision and msg.protective_stop
            self.collisions += moving and not self._collision
            self.contacts_while_stopped += stopped and not self._stopped_contact
            self._stop, self._collision, self._stopped_contact = msg.protective_stop, moving, stopped

    def _count_causes(self, t_recv: int, msg) -> None:
        """Per stop cause, the stops it started or joined and the time it held the arm (planner's clock).

        A cause's stop begins with the first safety state that names it; the time from one state to the next
        counts for every cause of the earlier one (at most :data:`HOLD_GAP_S`: a planner that went silent
        is not holding on the bus's word). In the task: from its assignment to its end, by receive time.
        """
        causes = tuple(msg.stop_causes) if msg.protective_stop else ()
        if msg.protective_stop and not causes:
            causes = ("unstated",)  # a planner older than ``stop_causes``
        last = self._last_safety
        before = last[2] if last is not None else ()
        for c in causes:
            row = self._causes.setdefault(c, {"stops": 0, "held_s": 0.0, "held_in_task_s": 0.0})
            row["stops"] += c not in before
        if last is not None and before:
            dt = min(max((msg.t_ns - last[1]) / 1e9, 0.0), HOLD_GAP_S)
            start, end = self.task_assigned_ns, self.task_finished_ns
            in_task = start is not None and last[0] >= start and (end is None or last[0] <= end)
            for c in before:
                self._causes[c]["held_s"] += dt
                self._causes[c]["held_in_task_s"] += dt if in_task else 0.0
        self._last_safety = (t_recv, msg.t_ns, causes)

    def plan(self, t_recv: int, msg) -> None:
        with self.lock:
            self.counts["plans"] += 1
            c = msg.controller
            self.controllers[c] = self.controllers.get(c, 0) + 1
            if c in ("idle", "protective_stop", ""):
                return  # holding is not a controller of its own: a switch is MPC <-> PPO (or hybrid)
            self.controller_switches += self._controller is not None and c != self._controller
            self._controller = c

    def object_pose(self, t_recv: int, msg) -> None:
        with self.lock:
            self.counts["object_poses"] += 1
            self._pose_age.append((t_recv - msg.t_ns) / 1e6)  # its depth frame's time to here: render + estimate

    def scene(self, t_recv: int, msg) -> None:
        with self.lock:
            # with estimated objects, no fresh estimate means no target; counted while the task runs: before
            # it, the simulation twin's scene waits in "approach" while the estimator is still starting
            assigned = self.task_assigned_ns
            if msg.stage == "approach" and assigned is not None and t_recv >= assigned:
                self.approach_scenes += 1
                self.approach_without_target += msg.target is None
            contact = any("human" in c for c in msg.contacts)
            self.human_contacts += contact and not self._contact
            self._contact = contact

    def summary(self) -> dict[str, Any]:
        """``collisions``, ``min_separation_m``, ``controller_switches``, ``protective_stops``, ``latency_ms``
        per stage (``p50``, ``p99``, ``n``), plus the message counts and controller ticks."""
        lat = {stage: _percentiles(a) for stage, a in self.latencies_ms().items()}
        with self.lock:
            return {"collisions": self.collisions, "contacts_while_stopped": self.contacts_while_stopped,
                    "min_separation_m": None if self.min_separation_m is None
                    else round(float(self.min_separation_m), 4), "controller_switches": self.controller_switches,
                    "protective_stops": self.protective_stops, "latency_ms": lat, "human_contacts": self.human_contacts,
                    "stop_causes": {c: {"stops": int(r["stops"]), "held_s": round(r["held_s"], 2),
                                        "held_in_task_s": round(r["held_in_task_s"], 2)}
                                    for c, r in sorted(self._causes.items(), key=lambda kv: -kv[1]["held_s"])},
                    "messages": dict(self.counts), "plan_controllers": dict(self.controllers),
                    "approach_without_target": round(self.approach_without_target / self.approach_scenes, 4)
                    if self.approach_scenes else None, "object_pose_age_ms": _percentiles(self._pose_age)}  # fmt: skip


def _percentiles(values) -> dict[str, Any]:
    """``{"p50", "p99", "n"}`` of ``values`` (ms, 2 decimals; None without values)."""
    a = np.asarray(values, dtype=np.float64)
    if not len(a):
        return {"p50": None, "p99": None, "n": 0}
    return {"p50": round(float(np.percentile(a, 50)), 2), "p99": round(float(np.percentile(a, 99)), 2), "n": len(a)}


def subscribe_metrics(bus, metrics: LoopMetrics) -> None:
    """Feed ``metrics`` from the cell's streams on ``bus`` (receive times on this process's clock)."""
    from hdt_service.twin import schema as s

    k = bus.keys
    for key, cls, fn in ((f"{k.root}/human/*/keypoints2d", s.Keypoints2D, metrics.keypoints),
                         (k.skeletons, s.Skeleton, metrics.skeleton),
                         (k.robot_command, s.RobotCommand, metrics.command),
                         (k.robot_state, s.RobotState, metrics.state), (k.safety, s.SafetyState, metrics.safety),
                         (k.plan, s.Plan, metrics.plan), (k.scene, s.SceneState, metrics.scene),
                         (k.objects, s.ObjectPose, metrics.object_pose)):  # fmt: skip
        bus.subscribe(key, lambda d, fn=fn: fn(d.t_recv_ns, d.message), expected=cls, name=f"demo {cls.short}")


@dataclass
class LoopOptions:
    """How the loop runs.

    Attributes:
        port: the router's loopback port (None: :func:`hub_settings` picks, as before).
        api_port: the API's port (None: 8000, or a free one when 8000 is taken).
        headless: no Rerun web viewer, no browser; the recording is written either way.
        live: keep running after the task until ``stop`` is set (Ctrl-C).
        task_timeout_s: the task counts as ``timeout`` if not finished this long after it was assigned.
        up_timeout_s: how long the services get to come up (model loading on a busy machine).
        objects: run the object estimator (``hdt serve objects`` on the simulation twin's bench depth camera,
            :data:`~hdt_service.services.up.OBJECTS_RATE_HZ`), and the simulation twin and the planner with
            ``objects = "estimated"``: the task's target is the estimated cube, not the simulation's truth
            (the loop on perception alone). False: no estimator, the target from the simulation.
        screenshots: folder for ``dashboard.png``, taken while the task runs with the worker close
            (:mod:`~hdt_service.services.demo_shots`); None: no picture.
    """

    port: int | None = None
    api_port: int | None = None
    headless: bool = True
    live: bool = False
    task_timeout_s: float = 150.0
    up_timeout_s: float = 180.0
    screenshots: Path | None = None
    objects: bool = True


SHOT_NEAR_M = 0.25
"""The dashboard's picture is taken once the worker is this close to the robot during the task (metres)."""


def _free_or(port: int) -> int:
    from hdt_service.twin.ports import free_tcp_port, port_free

    return port if port_free(port) else free_tcp_port()


def run_loop(out: Path, opts: LoopOptions, stop: threading.Event, say: Callable[[str], None] = log.info
             ) -> dict[str, Any]:  # fmt: skip
    """The whole loop as processes: router, twin, simulation twin, perception on the bundled clip's camera,
    planner (switcher), API with its dashboard, Rerun recorder; a pick-and-place task assigned through the
    HTTP API while the recorded worker moves through the robot's workspace. Returns the summary's loop part
    (``task_result`` and :meth:`LoopMetrics.summary`), also after ``stop`` (``task_result`` "interrupted").
    """
    import secrets

    import httpx

    from hdt_service.services import up as u
    from hdt_service.twin.bus import Bus

    hub = hub_settings(opts.port)
    port = int(hub.zenoh_listen[0].rsplit(":", 1)[1])
    api_port = opts.api_port or _free_or(8000)
    token = secrets.token_urlsafe(24)
    (out / "api.db").unlink(missing_ok=True)  # a fresh store: no task of an earlier run is offered again
    env = {"HDT_API__DB": str(out / "api.db"), "HDT_API__PORT": str(api_port), "HDT_CELL": hub.cell}
    names = ["twin", "simtwin", "perception", "planner", "api", "camera", *(["objects"] if opts.objects else [])]
    children = u.plan(names, port, api_token=token, extra_env=env)
    viz = ["viz", "--save", str(out / "live.rrd")]
    viewer = None
    if not opts.headless:
        web, grpc = _free_or(9090), _free_or(9877)
        viz += ["--serve", "--web-port", str(web), "--grpc-port", str(grpc)]
        viewer = f"http://127.0.0.1:{web}/?url={quote(f'rerun+http://127.0.0.1:{grpc}/proxy', safe='')}"
    # The recorder runs niced: on a busy machine the real-time loop (perception, planner, simulation) comes first.
    children.append(u.Child("viz", u.hdt_argv(*viz), dict(children[1].env), nice=10))
    dashboard = f"http://127.0.0.1:{api_port}/#token={token}"
    logfile = open(out / "services.log", "w")  # noqa: SIM115 (closed below, after the pumps)
    sup = u.Supervisor(children, logfile, kill_after_s=15.0)
    sup.before_start = lambda name: None if name == "router" else u.wait_listening(port)
    metrics = LoopMetrics()
    result: dict[str, Any] = {"task_result": "interrupted"}
    node = hub.model_copy(update={"zenoh_mode": "client", "zenoh_connect": [f"tcp/127.0.0.1:{port}"],
                                  "zenoh_listen": []})  # fmt: skip
    t0 = time.monotonic()
    try:
        sup.start()
        say(f"services starting (router tcp/127.0.0.1:{port}); their logs: {out / 'services.log'}")
        with Bus(node, service="demo") as bus:
            subscribe_metrics(bus, metrics)
            watcher = bus.watch_alive()
            want = {"twin", "simtwin", "perception", "planner", "api", "replay", "viz", *(["objects"] if opts.objects
                                                                                          else [])}  # fmt: skip
            deadline = time.monotonic() + opts.up_timeout_s
            while not stop.is_set() and not want <= set(watcher.services()):
                sup.poll()
                if time.monotonic() > deadline:
                    raise RuntimeError(f"services not up after {opts.up_timeout_s:.0f} s: missing "
                                       f"{sorted(want - set(watcher.services()))} (see {out / 'services.log'})")
                stop.wait(0.2)
            say(f"dashboard: {dashboard}")
            say(f"API token: {token}")
            if viewer:
                say(f"Rerun web viewer: {viewer}")
            while not stop.is_set() and metrics.first_skeleton_ns is None:  # the worker is tracked
                sup.poll()
                stop.wait(0.1)
            if stop.is_set():
                return {**result, **metrics.summary()}
            result["services_up_s"] = round(time.monotonic() - t0, 1)
            with httpx.Client(base_url=f"http://127.0.0.1:{api_port}", timeout=10.0,
                              headers={"Authorization": f"Bearer {token}"}) as http:  # fmt: skip
                r = http.post("/api/v1/tasks", json={"kind": "pick_place", "description": "hdt demo"})
                r.raise_for_status()
                task_id = r.json()["id"]
                t_assigned = time.monotonic()
                metrics.task_assigned_ns = time.time_ns()
                say(f"task {task_id} (pick and place) assigned through POST /api/v1/tasks")
                state = "queued"
                clip_end = t_assigned + CLIP_SECONDS
                shot: threading.Thread | None = None
                while not stop.wait(0.25):
                    sup.poll()
                    near = metrics.last_d_rh is not None and metrics.last_d_rh < SHOT_NEAR_M
                    if opts.screenshots and shot is None and state == "running" and (
                            near or time.monotonic() - t_assigned > CLIP_SECONDS / 2):
                        shot = threading.Thread(target=_dashboard_shot, args=(dashboard, opts.screenshots, say),
                                                daemon=True)  # fmt: skip
                        shot.start()
                    if state not in ("succeeded", "failed", "cancelled"):
                        state = http.get(f"/api/v1/tasks/{task_id}").json()["state"]
                        if state in ("succeeded", "failed", "cancelled"):
                            metrics.task_finished_ns = time.time_ns()
                            result.update(task_result=state, task_seconds=round(time.monotonic() - t_assigned, 1))
                            say(f"task {task_id}: {state} after {result['task_seconds']} s")
                        elif time.monotonic() - t_assigned > opts.task_timeout_s:
                            metrics.task_finished_ns = time.time_ns()
                            result.update(task_result="timeout", task_seconds=opts.task_timeout_s)
                            say(f"task {task_id}: not finished within {opts.task_timeout_s:.0f} s")
                            state = "timeout"
                    finished = state in ("succeeded", "failed", "cancelled", "timeout")
                    if finished and not opts.live and time.monotonic() >= clip_end:
                        break
                if shot is not None:
                    shot.join(60)
                result["task_id"] = task_id
                result["task"] = http.get(f"/api/v1/tasks/{task_id}").json()
            with contextlib.suppress(LookupError, RuntimeError):
                from hdt_service.twin import schema as s

                (out / "twin_snapshot.json").write_bytes(s.encode(bus.snapshot(timeout=2.0)))
    finally:
        sup.stop()
        logfile.close()
    result.update(metrics.summary())
    result.update(seconds=round(time.monotonic() - t0, 1), dashboard=dashboard.split("#")[0],
                  rerun_recording=str(out / "live.rrd"), restarts={c.name: c.restarts for c in children})  # fmt: skip
    return result

# ---------------------------------------------------------------- summary --


def summary_markdown(res: DemoResult) -> str:
    """The human-readable summary of one demo run."""
    run, lp = res.run, res.loop
    lines = ["# hdt demo", "", f"hdt {run.get('version')} (commit {run.get('commit') or 'unknown'}), started "
             f"{run.get('started')}, {run.get('seconds', 0):.0f} s", "",
             "## The loop (every service its own process, Zenoh clients of one router)", ""]  # fmt: skip
    if lp:
        lat = lp.get("latency_ms", {})
        lines += [
            f"- task (pick and place, assigned through the HTTP API): **{lp.get('task_result')}**"
            + (f" after {lp['task_seconds']} s" if "task_seconds" in lp else ""),
            f"- collisions: {lp.get('collisions')}; minimum separation robot-worker: {lp.get('min_separation_m')} m; "
            f"protective stops: {lp.get('protective_stops')}; controller switches (MPC <-> PPO): "
            f"{lp.get('controller_switches')}",
            *(["- what held the arm (protective stops it started or joined, seconds held, of them in the task): "
               + "; ".join(f"{c} {r['stops']} stops, {r['held_s']} s ({r['held_in_task_s']} s)"
                           for c, r in lp["stop_causes"].items())] if lp.get("stop_causes") else []),
            f"- messages heard: {', '.join(f'{k} {v}' for k, v in lp.get('messages', {}).items())}",
            *([f"- the task's target came from the estimated cube; no fresh estimate (no target, the robot "
               f"holds) in {100 * lp['approach_without_target']:.0f} % of the approach; an estimate's age on "
               f"arrival (depth frame to bus: render and estimate) p50 {lp['object_pose_age_ms']['p50']} ms, p99 "
               f"{lp['object_pose_age_ms']['p99']} ms"]
              if lp.get("messages", {}).get("object_poses") and lp.get("approach_without_target") is not None
              else []),
            "", "| latency stage | p50 ms | p99 ms | samples |", "|---|---|---|---|",
            *[f"| {k} | {v['p50']} | {v['p99']} | {v['n']} |" for k, v in lat.items()],
            "", f"- Rerun recording: `{lp.get('rerun_recording')}` (open with `rerun {lp.get('rerun_recording')}`)",
            f"- services' logs: `{Path(lp.get('rerun_recording', '.')).parent / 'services.log'}`",
        ]  # fmt: skip
    if res.lifters:
        lines += ["", "## Lifters on the bundled sample (S9, 4 cameras, camera frame)", "",
                  "| model | P1 mm | P2 mm | N-MPJPE mm | MPJVE mm/frame |", "|---|---|---|---|---|"]  # fmt: skip
        for name, m in res.lifters.items():
            lines.append(f"| {name} | {m['p1_mm']:.1f} | {m['p2_mm']:.1f} | {m['n_mpjpe_mm']:.1f} | "
                         f"{m['mpjve_mm']:.2f} |")  # fmt: skip
        lines += ["", "Per action: `eval/<model>/per_action.png` (one y scale), side by side: `eval/models.png`."]
    return "\n".join(lines) + "\n"


def summary_json(res: DemoResult) -> dict[str, Any]:
    """``summary.json``: the loop's figures at the top level (the issue's layout), then ``run`` and ``lifters``."""
    lp = dict(res.loop)
    top = {k: lp.pop(k, None) for k in ("task_result", "collisions", "min_separation_m", "controller_switches",
                                        "protective_stops", "latency_ms")}  # fmt: skip
    return {**top, "loop": lp, "run": res.run, "lifters": res.lifters}


def _dashboard_shot(url: str, folder: Path, say: Callable[[str], None]) -> None:
    from hdt_service.services import demo_shots

    try:
        say(f"dashboard picture: {demo_shots.dashboard(url, folder / 'dashboard.png')}")
    except Exception as e:  # a missing browser must not stop the loop
        say(f"no dashboard picture: {type(e).__name__}: {e}")


def run(out: Path, port: int | None = None, sample: Path = SAMPLE, progress: bool = True, *, lifters: bool = False,
        headless: bool = True, live: bool = False, api_port: int | None = None, stop: threading.Event | None = None,
        say: Callable[[str], None] = log.info, screenshots: Path | None = None, objects: bool = True
        ) -> DemoResult:  # fmt: skip
    """The loop (:func:`run_loop`), then with ``lifters`` the shipped lifters on the sample; writes
    ``summary.json`` and ``summary.md`` into ``out``; with ``screenshots``, ``dashboard.png`` (during the task)
    and ``rerun.png`` (the recording, after) into that folder.

    The router's port is checked first (:func:`hub_settings`): a taken port the user chose is a
    :class:`DemoError` before any work. ``stop`` (set by Ctrl-C in ``hdt demo``) ends the loop early.
    """
    from hdt_service import build_info

    hub_settings(port)  # checked before anything starts
    out.mkdir(parents=True, exist_ok=True)
    stop = stop or threading.Event()
    started, t0 = datetime.now(UTC), time.monotonic()
    res = DemoResult(run={**build_info(), "started": started.isoformat(timespec="seconds")})
    try:
        res.loop = run_loop(out, LoopOptions(port=port, api_port=api_port, headless=headless, live=live,
                                             screenshots=screenshots, objects=objects), stop, say)  # fmt: skip
        if screenshots is not None and not stop.is_set():
            from hdt_service.services import demo_shots

            try:
                say(f"Rerun picture: {demo_shots.rerun_view(out / 'live.rrd', screenshots / 'rerun.png')}")
            except Exception as e:
                say(f"no Rerun picture: {type(e).__name__}: {e}")
        if lifters and not stop.is_set():
            say(f"lifters on {sample}")
            res.lifters = evaluate_lifters(out, sample, progress=progress)
    finally:
        res.run.update(finished=datetime.now(UTC).isoformat(timespec="seconds"),
                       seconds=round(time.monotonic() - t0, 1))  # fmt: skip
        (out / "summary.json").write_text(json.dumps(summary_json(res), indent=1))
        (out / "summary.md").write_text(summary_markdown(res))
    return res
