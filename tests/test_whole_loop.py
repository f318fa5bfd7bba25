"""The whole loop end to end, as `hdt up` runs it: every service its own process, a Zenoh client of one router.

Perception lifts the bundled recorded worker (pose_data/demo: a real clip of a worker reaching into the
robot's workspace, seen by one camera, published at 50 Hz as the camera would); a pick-and-place task
is assigned through the HTTP API. Asserted: lifted skeletons flow; the switcher hands over to the learned
policy near the worker and back; the task completes with no collision (contact with a moving robot); the
dashboard's websocket (/ws/twin) carries the twin with the robot, the worker and the task's stage.
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from itertools import pairwise

import pytest
from websockets.sync.client import connect
from whole_loop_cell import DEMO, Cell

from hdt_service.twin.testing import free_tcp_port, wait_for

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def cell(tmp_path_factory) -> Iterator[Cell]:
    c = Cell(tmp_path_factory.mktemp("whole_loop"), free_tcp_port(), clip=DEMO / "data_3d_h36m.npz",
             subject="W04", action="PickPlace 00", planner=("--controller", "switcher"))  # fmt: skip
    try:
        c.up()
        assert wait_for(c.api_ready, 30), c.log("api")
        yield c
    finally:
        c.close()


def test_a_task_assigned_through_the_api_completes_around_the_recorded_worker(cell: Cell) -> None:
    assert wait_for(lambda: any(m.source == "perception" for _, m in cell.rec["skeleton"][-5:]), 60), \
        cell.log("perception")  # fmt: skip
    tid = cell.assign()
    t0 = time.monotonic()
    # the recorded worker keeps reaching into the cell: the task took 26-137 s in the runs of 2026-12-15
    assert wait_for(lambda: cell.task(tid)["state"] in ("succeeded", "failed", "cancelled"), 240), \
        (cell.task(tid), cell.rec.events(tid))  # fmt: skip
    print(f"task {cell.task(tid)['state']} {time.monotonic() - t0:.1f} s after it was assigned")
    assert cell.task(tid)["state"] == "succeeded", (cell.task(tid), cell.rec.events(tid))
    assert cell.rec.events(tid)[0] == "accepted" and cell.rec.events(tid)[-1] == "succeeded"

    skeletons = [m for _, m in cell.rec["skeleton"]]
    assert len(skeletons) > 500 and all(m.source == "perception" and m.frame == "world" for m in skeletons)
    controllers = [m.controller for _, m in cell.rec["plan"]]
    assert "mpc" in controllers and "ppo" in controllers, set(controllers)  # far: MPC, near: the policy
    moving = [c for c in controllers if c not in ("idle", "protective_stop")]
    switches = sum(a != b for a, b in pairwise(moving))
    assert switches >= 2, switches  # handed over to the policy and back
    safety = [m for _, m in cell.rec["safety"]]
    near = min(m.d_rh for m in safety if m.d_rh is not None)
    print(f"{switches} controller switches; closest robot-worker separation {near:.3f} m")
    assert near < 0.20  # the worker came within the switcher's threshold
    # no contact with a moving robot; the worker reaching into the held arm is allowed (ISO/TS 15066) and counted apart
    # (the planner's safety stream flags every worker contact of the MuJoCo scene, with the hold it was in)
    assert not any(m.collision and not m.protective_stop for m in safety)


def test_the_dashboards_websocket_carries_the_twin(cell: Cell) -> None:
    frames = []
    with connect(f"ws://127.0.0.1:{cell.api_port}/ws/twin?rate=10", open_timeout=10) as ws:
        deadline = time.monotonic() + 10
        while len(frames) < 5 and time.monotonic() < deadline:
            frames.append(json.loads(ws.recv(timeout=5)))
    assert len(frames) == 5
    last = frames[-1]
    assert last["schema"] == "hdt.twin_snapshot/1" and last["cell"] == "cell0"
    streams = last["streams"]
    assert {"hdt/cell0/robot/state", "hdt/cell0/scene", "hdt/cell0/plan", "hdt/cell0/safety"} <= set(streams)
    assert any(k.endswith("/skeleton") and v["message"]["source"] == "perception" for k, v in streams.items())
    assert streams["hdt/cell0/scene"]["message"]["stage"] == "done"  # the finished task, as the dashboard shows it
    assert {"twin", "simtwin", "perception", "planner", "api"} <= set(last["alive"])
    assert frames[-1]["t_ns"] > frames[0]["t_ns"]
