"""The live loop end to end: twin, simulation twin, planner and a replayed worker as processes over real Zenoh.

A pick-and-place task assigned on the bus completes with no collision; killing the worker's replay while
the robot carries the cube puts a protective stop on the bus within 100 ms of the skeleton going stale
(timed here, by an outside subscriber), the arm holds with the cube in the gripper, and it goes on when the
replay restarts; killing the planner stops the robot by the simulation twin's command watchdog.
"""

from __future__ import annotations

import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from whole_loop_cell import Recorder

from hdt_service.data.h36m import save_3d
from hdt_service.sim.human import standing_skeleton
from hdt_service.twin import schema as s
from hdt_service.twin.bus import Bus
from hdt_service.twin.testing import child_env, free_tcp_port, node_settings, spawn, wait_for

STALE_AFTER_S = 0.1
WORKER_HZ = 30


def write_worker_clip(path: Path) -> None:
    """A worker standing at the bench, swaying 1 cm at 0.5 Hz: 2 s at 30 Hz that loop without a jump."""
    t = np.arange(2 * WORKER_HZ) / WORKER_HZ
    sway = 0.01 * np.sin(2 * np.pi * 0.5 * t)
    frames = standing_skeleton()[None] + np.stack([0 * t, sway, 0 * t], axis=1)[:, None, :]
    save_3d(path, {"S1": {"Stand": frames.astype(np.float32)}}, joints=17)


def _stop(proc: subprocess.Popen, sig=signal.SIGTERM) -> str:
    if proc.poll() is None:
        proc.send_signal(sig)
    try:
        return proc.communicate(timeout=20)[1][-2000:]
    except subprocess.TimeoutExpired:
        proc.kill()
        return proc.communicate()[1][-2000:]


@pytest.mark.slow
def test_a_task_on_the_bus_completes_and_a_lost_worker_stops_the_robot_within_100_ms(tmp_path: Path) -> None:
    clip = tmp_path / "worker.npz"
    write_worker_clip(clip)
    port = free_tcp_port()
    node = child_env(port, listen=False)
    replay_args = ["-m", "hdt_service.cli", "replay", f"h36m:{clip}", "--subject", "S1", "--action", "Stand",
                   "--rate", str(WORKER_HZ), "--loop", "--wait", "30"]
    procs = {"twin": spawn(["-m", "hdt_service.cli", "serve", "twin"], child_env(port, listen=True))}
    procs["simtwin"] = spawn(["-m", "hdt_service.cli", "serve", "simtwin", "--rate", "50", "--command-timeout", "0.3"],
                             node)
    procs["planner"] = spawn(["-m", "hdt_service.cli", "serve", "planner", "--controller", "mpc", "--rate", "50",
                              "--stale-after", str(STALE_AFTER_S)], node)
    procs["replay"] = spawn(replay_args, node)
    bus = Bus(node_settings(port), service="tester")
    logs: dict[str, str] = {}
    try:
        rec = Recorder(bus)
        watcher = bus.watch_alive()
        up = {"twin", "simtwin", "planner", "replay"}
        assert wait_for(lambda: up <= set(watcher.services()) or any(p.poll() is not None for p in procs.values()),
                        120), f"services up: {watcher.services()}"
        assert all(p.poll() is None for p in procs.values())

        def moving() -> bool:
            cmd = rec.last("command")
            return cmd is not None and cmd.mode != "stop"

        assert wait_for(moving, 30), rec.last("command")  # the worker is tracked: the idle robot may move

        task = bus.publisher(bus.keys.task("e2e"), congestion="block")
        task.put(s.Task(t_ns=time.time_ns(), id="e2e", kind="pick_place", status="active", assignee="robot"))
        assert wait_for(lambda: "accepted" in rec.events(), 10), rec.events()

        # the robot carries the cube: the worker's stream dies
        assert wait_for(lambda: any(m.stage == "execute" for _, m in rec["progress"]) or "failed" in rec.events(),
                        60), rec.events()
        assert "failed" not in rec.events(), rec["progress"]
        procs["replay"].kill()
        procs["replay"].wait(10)
        assert wait_for(lambda: rec.last("command").mode == "stop", 2)
        last_skeleton_ns = max(m.t_ns for _, m in rec["skeleton"])
        stale_ns = last_skeleton_ns + int(STALE_AFTER_S * 1e9)
        first_stop = min(t for t, c in rec["command"] if c.mode == "stop" and t > last_skeleton_ns)
        print(f"protective stop on the bus {(first_stop - stale_ns) / 1e6:.1f} ms after the skeleton went stale")
        assert (first_stop - stale_ns) / 1e6 <= 100.0, f"stop {(first_stop - stale_ns) / 1e6:.1f} ms after staleness"

        # it holds, cube in the gripper, whatever time passes
        time.sleep(1.0)
        after = [c for t, c in rec["command"] if t > first_stop]
        assert after and all(c.mode == "stop" for c in after)
        held = [m for t, m in rec["state"] if t > first_stop + 200_000_000]
        assert len(held) > 10 and all(np.allclose(m.joint_positions, held[0].joint_positions) for m in held)
        assert all(m.gripper < 0.5 for m in held)
        assert rec.last("safety").human_stale and rec.last("safety").protective_stop
        assert "succeeded" not in rec.events()

        # the worker comes back: the robot resumes by itself and finishes the task
        procs["replay"] = spawn(replay_args, node)
        assert wait_for(moving, 30), rec.last("safety")
        assert wait_for(lambda: "succeeded" in rec.events() or "failed" in rec.events(), 60), rec.events()
        assert rec.events()[-1] == "succeeded", rec["progress"]

        safety = [m for _, m in rec["safety"]]
        assert not any(m.collision for m in safety)
        assert min(m.d_rh for m in safety if m.d_rh is not None) > 0.0
        assert not any("human" in c for _, m in rec["scene"] for c in m.contacts)

        # the planner dies: the robot side stops on the missing command stream
        procs["planner"].kill()
        procs["planner"].wait(10)
        assert wait_for(lambda: rec.last("state").protective_stop and "stale" in rec.last("state").stop_reason, 5)
    finally:
        bus.close()
        for name in ("replay", "planner", "simtwin", "twin"):
            logs[name] = _stop(procs[name])
    print({k: v[-600:] for k, v in logs.items()})
