"""Benchmark of the live planner on the bus: loop rate, skeleton-to-command latency, staleness-to-stop time.

``python bench/live_planner.py [--quick] [--json PATH]`` prints a table; the full run writes
``docs/benchmarks/live_planner.md``.

Processes, as a user starts them, over real Zenoh on loopback: ``hdt serve twin`` (the hub),
``hdt serve simtwin``, ``hdt serve planner --controller mpc --rate 50 --stale-after 0.1``, and (full run)
``hdt serve perception`` lifting a looping ``hdt replay --keypoints-only`` stream, as load, in a cell of
its own (``HDT_CELL=load``: its lifted skeletons never reach the planner). This process is the worker:
a standing person at the bench published at 30 Hz on ``hdt/<cell>/human/0/skeleton``, and the outside
subscriber that times what the planner puts on the bus (one clock for both: same machine).

Per planner configuration:

1. **task**: a pick-and-place task assigned on the bus; the loop rate is the rate of the planner's
   ``plan`` messages (one per tick) while the MPC works, with the tick intervals' percentiles;
   completion time from ``accepted`` to ``succeeded``.
2. **latency**: with the robot free to move, one skeleton in N is a worker whose hand is at the tool
   (the separation limit must stop the robot). Skeleton-to-command latency = receive time of the first
   ``stop`` command after that skeleton minus the skeleton's ``t_ns`` (set just before it is built and
   published): bus to the planner, its state, the limit, the command, the bus back.
3. **staleness**: the worker stops publishing; staleness-to-stop = receive time of the first ``stop``
   command minus (the last skeleton's ``t_ns`` + 0.1 s); then it publishes again and the time to the
   first moving command after the first fresh skeleton is the resume time.

Configurations: ``react`` (the default: a fresh skeleton is acted on at once), ``ticks only``
(``HDT_PLANNER__REACT_TO_SKELETONS=false``: skeletons wait for the next 50 Hz tick; latency only), and
``decisions 50 Hz`` (``--decision-rate 50``: the controller every tick with beta scaled by 10/50,
instead of 10 Hz decisions spread over 5 ticks; task only), and ``react, normal scheduler``
(``--realtime-priority 0``: the planner's threads without SCHED_FIFO; latency only).
"""

from __future__ import annotations

import bisect
import os
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.common import REPO, machine_info, markdown_table, parse_args, write_outputs
from hdt_service.sim.human import standing_skeleton
from hdt_service.twin import schema as s
from hdt_service.twin.bus import Bus
from hdt_service.twin.testing import child_env, free_tcp_port, node_settings, wait_for

NS = 1_000_000_000
CELL = "cell0"
WORKER_HZ = 30.0
STALE_AFTER_S = 0.1
RATE_HZ = 50.0
TARGET_P99_MS = 5.0
TARGET_STALE_MS = 100.0
TASK_TIMEOUT_S = 40.0
QUICK_TASK_TIMEOUT_S = 15.0
"""--quick: a task not done by then is taken back (the run stays within a minute)."""
SAMPLE = REPO / "pose_data" / "sample"


# ------------------------------------------------------------ processes --
class Services:
    """The service processes of one run; stderr to files (a long run must not fill a pipe)."""

    def __init__(self, port: int, folder: Path) -> None:
        self.port, self.folder = port, folder
        self.procs: dict[str, subprocess.Popen] = {}

    def start(self, name: str, args: list[str], *, listen: bool = False, extra: dict[str, str] | None = None) -> None:
        env = child_env(self.port, listen=listen, extra={"HDT_CELL": CELL, **(extra or {})})
        log = (self.folder / f"{name}.log").open("w")
        self.procs[name] = subprocess.Popen([sys.executable, "-m", "hdt_service.cli", *args], env=env,
                                            stdout=subprocess.DEVNULL, stderr=log, text=True)

    def stop(self, name: str) -> str:
        p = self.procs.pop(name, None)
        if p is not None and p.poll() is None:
            p.send_signal(signal.SIGTERM)
            try:
                p.wait(20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        return self.log(name)

    def log(self, name: str) -> str:
        path = self.folder / f"{name}.log"
        return path.read_text() if path.exists() else ""

    def close(self) -> None:
        for name in list(self.procs):
            self.stop(name)


# -------------------------------------------------------- worker, observer --
class Worker:
    """A standing worker at 30 Hz; ``paused`` stops the stream, ``near_next`` sends one with the hand at ``tool``."""

    def __init__(self, bus: Bus) -> None:
        self.pub = bus.publisher(bus.keys.skeleton("0"), congestion="block")
        self.base = standing_skeleton()
        self.paused = threading.Event()
        self.near_next = threading.Event()
        self.tool: np.ndarray | None = None
        self.sent: list[tuple[int, bool]] = []  # (t_ns, near)
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        period, seq = 1.0 / WORKER_HZ, 0
        nxt = time.perf_counter()
        while not self._stop.is_set():
            nxt += period
            if not self.paused.is_set():
                near = self.near_next.is_set() and self.tool is not None
                joints = self.base + (self.tool - self.base[16]) if near else self.base
                t_ns = time.time_ns()
                self.pub.put(s.skeleton_from_array(joints, track="0", t_ns=t_ns, seq=seq))
                with self._lock:
                    self.sent.append((t_ns, near))
                if near:
                    self.near_next.clear()
                seq += 1
            self._stop.wait(max(nxt - time.perf_counter(), 0.0))

    def last_sent_ns(self) -> int:
        with self._lock:
            return self.sent[-1][0]

    def sent_since(self, t_ns: int) -> list[tuple[int, bool]]:
        with self._lock:  # a bisection: a scan of minutes of sends would hold the GIL against the timed threads
            return self.sent[bisect.bisect_right(self.sent, (t_ns, True)) :]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2)


class Observer:
    """The outside subscriber: commands, plans, robot state and task progress with their receive times."""

    def __init__(self, bus: Bus) -> None:
        self.lock = threading.Lock()
        self.commands: list[tuple[int, str]] = []
        self.command_t: dict[bool, list[int]] = {True: [], False: []}  # receive times of stop / moving commands
        self.command_sent: dict[int, int] = {}  # a command's receive time -> its t_ns
        self.plans: list[int] = []
        self.progress: list[tuple[int, str, str]] = []  # (receive ns, task id, event)
        self.safety: list[tuple[int, bool, float | None, str]] = []
        self.stop_kind_at: dict[int, str] = {}  # a stop's safety message t_ns -> its reason's kind
        self.state: s.RobotState | None = None
        self.bus = bus
        k = bus.keys
        bus.subscribe(k.robot_command, self._on_command, expected=s.RobotCommand, name="bench commands")
        bus.subscribe(k.plan, self._on_plan, expected=s.Plan, name="bench plans")
        bus.subscribe(k.task_progresses, self._on_progress, expected=s.TaskProgress, name="bench progress")
        bus.subscribe(k.robot_state, self._on_state, expected=s.RobotState, name="bench state")
        bus.subscribe(k.safety, self._on_safety, expected=s.SafetyState, name="bench safety")

    def _on_safety(self, d) -> None:
        m = d.message
        with self.lock:
            self.safety.append((d.t_recv_ns, m.protective_stop, m.d_rh, stop_kind(m.reason)))
            if m.protective_stop:  # a pass's command and safety message carry the same t_ns
                self.stop_kind_at[m.t_ns] = stop_kind(m.reason)

    def _on_command(self, d) -> None:
        with self.lock:
            self.commands.append((d.t_recv_ns, d.message.mode))
            self.command_t[d.message.mode == "stop"].append(d.t_recv_ns)
            self.command_sent[d.t_recv_ns] = d.message.t_ns

    def _on_plan(self, d) -> None:
        with self.lock:
            self.plans.append(d.t_recv_ns)

    def _on_progress(self, d) -> None:
        with self.lock:
            self.progress.append((d.t_recv_ns, d.message.id, d.message.event))

    def _on_state(self, d) -> None:
        self.state = d.message

    def reset(self) -> None:
        with self.lock:
            self.commands, self.plans, self.progress, self.safety, self.state = [], [], [], [], None
            self.command_t, self.command_sent, self.stop_kind_at = {True: [], False: []}, {}, {}

    def moving(self) -> bool:
        with self.lock:
            return bool(self.commands) and self.commands[-1][1] != "stop"

    def first_command(self, after_ns: int, stop: bool) -> int | None:
        """The receive time of the first stop (or moving) command received after ``after_ns``, or None.

        A bisection of the receive times (one subscription's, in arrival order): the phases poll this
        every 10 ms, and a scan of minutes of commands would hold the GIL for milliseconds against this
        process's own Zenoh callbacks, delaying the receive stamps it measures."""
        with self.lock:
            times = self.command_t[stop]
            i = bisect.bisect_right(times, after_ns)
            return times[i] if i < len(times) else None

    def first_stop_for(self, after_ns: int, kind: str) -> int | None:
        """The receive time of the first stop command received after ``after_ns`` whose pass gave the stop
        reason ``kind`` (:func:`stop_kind`); None if none has arrived (or its safety message has not yet)."""
        with self.lock:
            times = self.command_t[True]
            for t in times[bisect.bisect_right(times, after_ns) :]:
                k = self.stop_kind_at.get(self.command_sent[t])
                if k == kind:
                    return t
            return None

    def moving_at(self, t_ns: int) -> bool:
        """Whether the last command received before ``t_ns`` was a moving one."""
        with self.lock:
            i = bisect.bisect_left(self.commands, (t_ns, ""))
            return i > 0 and self.commands[i - 1][1] != "stop"

    def plans_between(self, t0: int, t1: int) -> np.ndarray:
        with self.lock:
            return np.array([t for t in self.plans if t0 <= t <= t1], dtype=np.int64)

    def safety_between(self, t0: int, t1: int) -> dict[str, Any]:
        """Fraction of safety messages with a protective stop, its commonest reason, and the smallest d_rh."""
        with self.lock:
            rows = [r for r in self.safety if t0 <= r[0] <= t1]
        stops = [r[3] for r in rows if r[1]]
        gaps = [r[2] for r in rows if r[2] is not None]
        top = max(set(stops), key=stops.count) if stops else ""
        return {"stop_fraction": len(stops) / len(rows) if rows else float("nan"), "top_stop_reason": top,
                "min_d_rh_m": min(gaps) if gaps else float("nan")}

    def event(self, ident: str, name: str) -> int | None:
        with self.lock:
            return next((t for t, i, e in self.progress if i == ident and e == name), None)


def stop_kind(reason: str) -> str:
    """The kind of a safety message's stop reason (the planner's wording, grouped)."""
    for needle, kind in (("protective distance", "separation limit"), ("worker", "worker stale"),
                         ("robot state", "robot state / scene"), ("scene", "robot state / scene"),
                         ("liveliness", "liveliness lost")):
        if needle in reason:
            return kind
    return reason[:40]


# --------------------------------------------------------------- phases --
def start_simtwin(svc: Services, watcher, obs: Observer, seed: int) -> None:
    """A fresh simulation twin (its task fixture seeded: board start and speed), up and commanded."""
    if "simtwin" in svc.procs:
        svc.stop("simtwin")
        wait_for(lambda: "simtwin" not in watcher.services(), 10)
    svc.start("simtwin", ["serve", "simtwin", "--rate", "50", "--seed", str(seed)])
    if not wait_for(lambda: "simtwin" in watcher.services(), 120):
        raise RuntimeError(f"simtwin did not come up:\n{svc.log('simtwin')[-2000:]}")
    t = time.time_ns()
    if not wait_for(lambda: obs.first_command(t, stop=False) is not None, 30):
        raise RuntimeError(f"the planner never let the robot move:\n{svc.log('planner')[-2000:]}")


def task_trial(bus: Bus, obs: Observer, ident: str, timeout_s: float) -> dict[str, Any]:
    """One pick-and-place task assigned on the bus, until it succeeds or fails (or ``timeout_s``)."""
    t0 = time.time_ns()
    bus.publisher(bus.keys.task(ident), congestion="block").put(
        s.Task(t_ns=t0, id=ident, kind="pick_place", status="active", assignee="robot"))
    ended = wait_for(lambda: obs.event(ident, "succeeded") or obs.event(ident, "failed"), timeout_s, 0.05)
    accepted, done = obs.event(ident, "accepted") or t0, obs.event(ident, "succeeded")
    end = done or time.time_ns()
    if not ended:  # the planner works on one task at a time: take this one back before the next
        bus.publisher(bus.keys.task(ident), congestion="block").put(
            s.Task(t_ns=time.time_ns(), id=ident, kind="pick_place", status="cancelled", assignee="robot"))
        wait_for(lambda: obs.event(ident, "failed"), 5, 0.05)
    return {"succeeded": done is not None, "completion_s": (done - accepted) / NS if done else float("nan"),
            "ticks_ns": obs.plans_between(accepted, end), **obs.safety_between(accepted, end)}


def task_phase(svc: Services, watcher, obs: Observer, seeds: range, timeout_s: float) -> dict[str, Any]:
    """One task per seed, each on a fresh simulation twin; rates pooled over the trials' working windows."""
    trials = []
    for seed in seeds:
        start_simtwin(svc, watcher, obs, seed)
        trials.append(task_trial(obs.bus, obs, f"bench-{seed}", timeout_s))
    done = [tr["completion_s"] for tr in trials if tr["succeeded"]]
    ticks = [tr.pop("ticks_ns") for tr in trials]
    iv = np.concatenate([np.diff(x) for x in ticks if len(x) > 1]) / 1e6
    span = sum((x[-1] - x[0]) / NS for x in ticks if len(x) > 1)
    return {"trials": len(trials), "succeeded": len(done), "completion_median_s": float(np.median(done)) if done
            else float("nan"), "completion_max_s": float(np.max(done)) if done else float("nan"),
            "rate_hz": float(sum(len(x) - 1 for x in ticks if len(x) > 1) / span) if span else float("nan"),
            "interval_p50_ms": float(np.percentile(iv, 50)), "interval_p99_ms": float(np.percentile(iv, 99)),
            "interval_max_ms": float(iv.max()), "late_ticks": float(np.mean(iv > 1.5e3 / RATE_HZ)),
            "stop_fraction": float(np.mean([tr["stop_fraction"] for tr in trials])),
            "top_stop_reason": max((tr["top_stop_reason"] for tr in trials if tr["top_stop_reason"]),
                                   key=[tr["top_stop_reason"] for tr in trials].count, default=""),
            "min_d_rh_m": float(min(tr["min_d_rh_m"] for tr in trials)), "per_trial": trials}


def latency_phase(worker: Worker, obs: Observer, n: int) -> dict[str, Any]:
    """``n`` onsets: moving robot, one skeleton with the hand at the tool, the first stop command after it.

    Only onsets at which the robot was moving count: if the last command before the skeleton was a stop
    (the separation limit holding the arm near the standing worker), the next stop says nothing about the
    reaction to this skeleton (``already_stopped``)."""
    lat, missed, already = [], 0, 0
    for _ in range(n):
        if not wait_for(obs.moving, 5):
            missed += 1
            continue
        time.sleep(0.2)
        worker.tool = np.asarray(obs.state.ee_position)
        t_before = time.time_ns()
        worker.near_next.set()
        if not wait_for(lambda t=t_before: any(near for _, near in worker.sent_since(t)), 2):
            missed += 1
            continue
        t_near = next(t for t, near in worker.sent_since(t_before) if near)
        if not wait_for(lambda t=t_near: obs.first_command(t, stop=True) is not None, 1):
            missed += 1
            continue
        if not obs.moving_at(t_near):
            already += 1
            continue
        lat.append((obs.first_command(t_near, stop=True) - t_near) / 1e6)
    return {"samples": len(lat), "missed": missed, "already_stopped": already, **_percentiles(np.array(lat)),
            "raw_ms": [round(v, 3) for v in lat]}


def staleness_phase(worker: Worker, obs: Observer, n: int) -> dict[str, Any]:
    """``n`` trials: the worker goes quiet until the stop command, then comes back until the robot moves.

    The stop timed is the first one whose pass gave "worker stale" as its reason (a separation-limit stop
    near the standing worker in between is not the answer to staleness); the resume is timed from the
    first skeleton sent after the worker came back (``moved_early``: a moving command before it, which
    would be the planner moving on stale data, is counted, never skipped)."""
    stale, resume, missed, early = [], [], 0, 0
    for _ in range(n):
        if not wait_for(obs.moving, 5):
            missed += 1
            worker.paused.clear()
            continue
        time.sleep(0.1)
        worker.paused.set()
        time.sleep(0.002)
        last = worker.last_sent_ns()
        if not wait_for(lambda t=last: obs.first_stop_for(t, "worker stale") is not None, 2):
            missed += 1
            worker.paused.clear()
            continue
        stale.append((obs.first_stop_for(last, "worker stale") - (last + int(STALE_AFTER_S * NS))) / 1e6)
        time.sleep(0.05)
        back = time.time_ns()
        worker.paused.clear()
        if wait_for(lambda t=back: obs.first_command(t, stop=False) is not None, 2):
            moved, sent = obs.first_command(back, stop=False), worker.sent_since(back)
            if not sent or sent[0][0] > moved:
                early += 1
                continue
            resume.append((moved - sent[0][0]) / 1e6)
    return {"samples": len(stale), "missed": missed, "moved_early": early, **_percentiles(np.array(stale)),
            "resume_p50_ms": float(np.median(resume)) if resume else float("nan"),
            "resume_max_ms": float(np.max(resume)) if resume else float("nan"),
            "raw_ms": [round(v, 3) for v in stale], "resume_raw_ms": [round(v, 3) for v in resume]}


def _percentiles(ms: np.ndarray) -> dict[str, float]:
    if not len(ms):
        return {"p50_ms": float("nan"), "p90_ms": float("nan"), "p99_ms": float("nan"), "max_ms": float("nan")}
    return {"p50_ms": float(np.percentile(ms, 50)), "p90_ms": float(np.percentile(ms, 90)),
            "p99_ms": float(np.percentile(ms, 99)), "max_ms": float(ms.max())}


def planner_summary(log: str) -> str:
    """The planner's last status line (ticks, reactions, decision times)."""
    lines = [ln for ln in log.splitlines() if "hdt.planner: stopping:" in ln]
    return lines[-1].split("stopping: ", 1)[1] if lines else ""


# ------------------------------------------------------------------ run --
def run_config(svc: Services, watcher, obs: Observer, worker: Worker, *, name: str, planner_args: list[str],
               extra: dict[str, str], phases: dict[str, float]) -> dict[str, Any]:
    """A fresh planner, then the phases (each task on a fresh simtwin); the planner's own summary from its log."""
    svc.start("planner", ["serve", "planner", "--controller", "mpc", "--rate", str(RATE_HZ), "--stale-after",
                          str(STALE_AFTER_S), *planner_args], extra=extra)
    if not wait_for(lambda: "planner" in watcher.services(), 120):
        raise RuntimeError(f"the planner did not come up:\n{svc.log('planner')[-2000:]}")
    obs.reset()
    try:
        out: dict[str, Any] = {"config": name}
        if "task" in phases:
            out["task"] = task_phase(svc, watcher, obs, range(int(phases["task"])), phases["task_timeout_s"])
        else:
            start_simtwin(svc, watcher, obs, 0)
        if "latency" in phases:
            out["latency"] = latency_phase(worker, obs, int(phases["latency"]))
        if "staleness" in phases:
            out["staleness"] = staleness_phase(worker, obs, int(phases["staleness"]))
    finally:
        out_log = svc.stop("planner")
        svc.stop("simtwin")
        wait_for(lambda: not ({"simtwin", "planner"} & set(watcher.services())), 10)
    out["planner"] = planner_summary(out_log)
    out["scheduler"] = "SCHED_FIFO" if "(SCHED_FIFO)" in out_log else "normal"  # the planner says which it got
    return out


def start_perception_load(svc: Services) -> None:
    """Perception lifting a looping 2D stream, in its own cell (CPU load; its skeletons never reach the planner)."""
    load = {"HDT_CELL": "load"}
    svc.start("perception", ["serve", "perception", "--cameras-file", str(SAMPLE / "cameras.json"), "--subject",
                             "S9"], extra=load)
    svc.start("perception-replay", ["replay", f"h36m:{SAMPLE / 'data_3d_h36m.npz'}", "--subject", "S9", "--action",
                                    "Walk", "--camera", "0", "--keypoints-only", "--loop", "--wait", "60"], extra=load)


def main() -> int:
    args = parse_args(__doc__.splitlines()[0])
    n = 20 if args.quick else 100
    tasks = {"task": 1, "task_timeout_s": QUICK_TASK_TIMEOUT_S} if args.quick else \
        {"task": 5, "task_timeout_s": TASK_TIMEOUT_S}
    configs = [("react", [], {}, {**tasks, "latency": n, "staleness": n})]
    if not args.quick:
        configs += [("ticks only", [], {"HDT_PLANNER__REACT_TO_SKELETONS": "false"}, {"latency": n}),
                    ("react, normal scheduler", ["--realtime-priority", "0"], {}, {"latency": n}),
                    ("decisions 50 Hz", ["--decision-rate", "50"], {}, tasks)]
    load_before = os.getloadavg()[0]
    port = free_tcp_port()
    results: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="hdt-live-planner-") as tmp:
        svc = Services(port, Path(tmp))
        svc.start("twin", ["serve", "twin"], listen=True)
        perception = not args.quick
        if perception:
            start_perception_load(svc)
        bus = Bus(node_settings(port, cell=CELL), service="bench")
        try:
            watcher, obs, worker = bus.watch_alive(), Observer(bus), Worker(bus)
            for name, pargs, extra, phases in configs:
                print(f"config {name}: {', '.join(f'{k} {v}' for k, v in phases.items())}", flush=True)
                results.append(run_config(svc, watcher, obs, worker, name=name, planner_args=pargs, extra=extra,
                                          phases=phases))
            worker.close()
            perception_status = [ln for ln in svc.log("perception").splitlines() if "status:" in ln][-1:]
        finally:
            bus.close()
            svc.close()
    load_after = os.getloadavg()[0]
    machine = machine_info(("eclipse-zenoh", "msgspec", "numpy", "daqp", "pin"))
    body = report(results, perception, perception_status, load_before, load_after)
    print(body)
    path = write_outputs("live_planner", args, {"results": results, "perception_load": perception,
                                                "load_avg_1min": [load_before, load_after]}, body, machine)
    if path:
        print(f"wrote {path}")
    return 0


def report(results: list[dict[str, Any]], perception: bool, perception_status: list[str], load_before: float,
           load_after: float) -> str:
    rows_rate, rows_lat, rows_stale = [], [], []
    for r in results:
        if "task" in r:
            t = r["task"]
            keys = ("completion_median_s", "completion_max_s", "rate_hz", "interval_p50_ms", "interval_p99_ms",
                    "interval_max_ms", "late_ticks", "stop_fraction", "top_stop_reason", "min_d_rh_m")
            rows_rate.append({"config": r["config"], "tasks succeeded": f"{t['succeeded']} / {t['trials']}",
                              **{k: t[k] for k in keys}})
        if "latency" in r:
            lat = r["latency"]
            rows_lat.append({"config": r["config"], "samples": lat["samples"], "missed": lat["missed"],
                             "already stopped": lat["already_stopped"],
                             "p50 ms": lat["p50_ms"], "p90 ms": lat["p90_ms"], "p99 ms": lat["p99_ms"],
                             "max ms": lat["max_ms"],
                             "p99 / target": lat["p99_ms"] / TARGET_P99_MS})
        if "staleness" in r:
            st = r["staleness"]
            rows_stale.append({"config": r["config"], "trials": st["samples"], "missed": st["missed"],
                               "moved before a fresh skeleton": st["moved_early"],
                               "p50 ms": st["p50_ms"], "p90 ms": st["p90_ms"], "p99 ms": st["p99_ms"],
                               "max ms": st["max_ms"],
                               "max / target": st["max_ms"] / TARGET_STALE_MS, "resume p50 ms": st["resume_p50_ms"],
                               "resume max ms": st["resume_max_ms"]})
    load = ("`hdt serve perception` (ac-hpe, causal) lifting a looping 50 Hz keypoint stream in a cell of its own "
            "ran throughout as load" if perception else "no perception load (--quick)")
    parts = [
        f"Processes over Zenoh on loopback (peer mode, multicast off): twin (hub), simtwin at 50 Hz, planner "
        f"`--controller mpc --rate {RATE_HZ:g} --stale-after {STALE_AFTER_S:g}`, this script as the worker (a standing "
        f"person at {WORKER_HZ:g} Hz) and the outside subscriber; {load}. Targets: 50 Hz held, skeleton-to-command "
        f"p99 <= {TARGET_P99_MS:g} ms, staleness-to-stop <= {TARGET_STALE_MS:g} ms every time.\n",
        "## Loop rate during pick-and-place tasks\n",
        "One task per simulation-twin seed (board start and speed), each on a fresh simtwin, assigned on the bus. The "
        "rate of the planner's `plan` messages (one per tick) as received, from `accepted` to `succeeded` (or "
        f"{TASK_TIMEOUT_S:g} s), pooled over the tasks; `late_ticks`: fraction of intervals over 1.5 periods; "
        "`stop_fraction`: safety messages with a protective stop while working.\n",
        markdown_table(rows_rate),
        "## Skeleton-to-command latency\n",
        "A skeleton with the worker's hand at the tool, sent while the robot may move: its `t_ns` to the receive time "
        "of the first `stop` command (the separation limit's answer to it). `already stopped`: onsets at which the "
        "last command before the skeleton was a stop (the arm held near the standing worker), left out: the next "
        "stop would not be the answer to this skeleton.\n",
        markdown_table(rows_lat),
        "## Staleness to protective stop\n",
        f"The worker goes quiet: the last skeleton's `t_ns` + {STALE_AFTER_S:g} s to the receive time of the first "
        "`stop` command whose pass names the stale worker as its reason (a separation-limit stop in between is "
        "not the answer to staleness); then resume: the first fresh skeleton to the first moving command "
        "(`moved before a fresh skeleton`: moving commands before any fresh skeleton, a failure if not 0).\n",
        markdown_table(rows_stale),
        "## Reading the numbers\n",
        *reading(results),
        "",
        "## The planner's own account\n",
        *[f"- {r['config']}: {r['planner']}" for r in results],
        *([f"- perception (load): {perception_status[0].split('status: ', 1)[-1]}"] if perception_status else []),
        "",
        f"Load average (1 min) before / after: {load_before:.2f} / {load_after:.2f} (2 cores; the benchmark's own "
        "services and the perception load count).\n",
    ]
    return "\n".join(parts)


def reading(results: list[dict[str, Any]]) -> list[str]:
    """Bullets comparing the configurations, from the numbers of this run."""
    by = {r["config"]: r for r in results}
    out = []
    react, ticks = by.get("react", {}).get("latency"), by.get("ticks only", {}).get("latency")
    if react and ticks:
        out.append(f"- Acting on each fresh skeleton at once: p50 {react['p50_ms']:.1f} ms against "
                   f"{ticks['p50_ms']:.1f} ms when a skeleton waits for the next 50 Hz tick (p99 {react['p99_ms']:.1f}"
                   f" / {ticks['p99_ms']:.1f} ms).")
    normal = by.get("react, normal scheduler", {}).get("latency")
    if react and normal:
        got = by["react"].get("scheduler", "normal")
        fifo = f"p50 {react['p50_ms']:.1f}, p99 {react['p99_ms']:.1f} ms"
        plain = f"p50 {normal['p50_ms']:.1f}, p99 {normal['p99_ms']:.1f} ms"
        out.append(f"- The planner's loop and bus threads at the default `--realtime-priority 10` (they got the "
                   f"{got} scheduler): {fifo}; under the normal scheduler (`--realtime-priority 0`) {plain}: on "
                   "2 cores shared with perception, the other processes stood between a skeleton and its command.")
    inside = re.search(r"reaction p50 ([\d.]+) ms, p99 ([\d.]+) ms", by.get("react", {}).get("planner", ""))
    if react and inside:
        out.append(f"- Inside the planner, skeleton received to command sent (its own account, every reaction of "
                   f"the run): p50 {inside[1]} ms, p99 {inside[2]} ms; the rest of the end-to-end figure is the two "
                   "bus hops and this process's threads, on 2 cores shared at the load average below.")
    stale = by.get("react", {}).get("staleness")
    if stale:
        out.append(f"- Staleness to stop: max {stale['max_ms']:.1f} ms over {stale['samples']} trials; the loop "
                   "sleeps until the instant the newest skeleton turns stale, so the stop does not wait for a tick.")
    slow, fast = by.get("react", {}).get("task"), by.get("decisions 50 Hz", {}).get("task")
    if slow and fast:
        def how(t: dict[str, Any]) -> str:
            return (f"{t['succeeded']} of {t['trials']} tasks done (median {t['completion_median_s']:.1f} s), "
                    f"protective stop in {100 * t['stop_fraction']:.0f} % of the ticks (mostly: "
                    f"{t['top_stop_reason'] or '-'}), closest to the worker {100 * t['min_d_rh_m']:.1f} cm")
        out.append(f"- Decisions at 10 Hz spread over 5 ticks (the default: the rate the policies were trained at, "
                   f"the MPC's 10-step horizon 1 s): {how(slow)}. The controller at every tick with beta x 10/50 "
                   f"(horizon 0.2 s): {how(fast)}.")
    return out


if __name__ == "__main__":
    sys.exit(main())

