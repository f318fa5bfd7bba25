"""Faults of the running loop: services as processes, clients of one router, real Zenoh, SQLite and MuJoCo.

One cell for the module (tests/whole_loop_cell.py): router, twin, simulation twin, perception lifting a
camera's 2D keypoints of a standing worker, the planner (MPC), the API. In order:

* the API is killed (SIGKILL) while the robot works on a task assigned through it: the robot side carries
  on and finishes it; the restarted API has the task as it was (the store) and learns how it ended (it
  offers the open task again, the planner answers with its outcome);
* perception is killed mid-task: a protective stop is on the bus within 100 ms of the worker's skeleton
  going stale, and the robot resumes and finishes when perception is back;
* the router is killed and started again: every service is back on the bus within 2 s (measured per stream);
* a burst of malformed messages on every key of the cell: every service keeps running and answering.
"""

from __future__ import annotations

import contextlib
import json
import time
from collections.abc import Iterator

import pytest
from whole_loop_cell import Cell, wait_listening, write_standing_worker

from hdt_service.twin.bus import Bus
from hdt_service.twin.testing import free_tcp_port, wait_for

pytestmark = pytest.mark.slow
STALE_AFTER_S = 0.1
RECONNECT_LIMIT_S = 2.0


@pytest.fixture(scope="module")
def cell(tmp_path_factory) -> Iterator[Cell]:
    tmp = tmp_path_factory.mktemp("faults")
    clip = tmp / "worker.npz"
    write_standing_worker(clip)
    c = Cell(tmp, free_tcp_port(), clip=clip, planner=("--controller", "mpc", "--stale-after", str(STALE_AFTER_S)))
    try:
        c.up()
        assert wait_for(c.moving, 60), c.rec.last("safety")  # the worker is tracked: the robot may move
        assert wait_for(c.api_ready, 30), c.log("api")
        yield c
    finally:
        c.close()


def _fresh_task_fixture(cell: Cell) -> None:
    """Restart the simulation twin: a new pick-and-place fixture (a finished one is not offered again)."""
    cell.kill("simtwin")
    cell.start("simtwin")
    assert wait_for(lambda: "simtwin" in cell.watcher.services(), 60), cell.log("simtwin")
    assert wait_for(lambda: cell.rec.last("scene").stage == "approach", 10)


def test_killing_the_api_leaves_the_robot_working_and_the_task_intact_after_restart(cell: Cell) -> None:
    tid = cell.assign()
    assert wait_for(lambda: cell.task(tid)["state"] == "running", 10), cell.task(tid)
    before = cell.task(tid)
    cell.kill("api")
    t_kill = time.time_ns()
    states = cell.rec.count("state")
    assert wait_for(lambda: cell.rec.count("state") > states + 50, 5)  # the simulation twin carries on
    # the planner finishes the task with the API down
    assert wait_for(lambda: "succeeded" in cell.rec.events(tid) or "failed" in cell.rec.events(tid), 90), \
        cell.rec.events(tid)  # fmt: skip
    assert cell.rec.events(tid)[-1] == "succeeded", cell.rec["progress"]
    assert any(t > t_kill and m.stage != before["stage"] for t, m in cell.rec["progress"])

    cell.start("api")
    assert wait_for(cell.api_ready, 30), cell.log("api")
    after = cell.task(tid)  # from the store: the task as it was when the API died
    assert {k: after[k] for k in ("id", "kind", "created_ns", "assignee")} == \
        {k: before[k] for k in ("id", "kind", "created_ns", "assignee")}  # fmt: skip
    assert after["state"] in ("running", "succeeded"), after
    # the API offers its open task again, the planner tells it how it ended
    assert wait_for(lambda: cell.task(tid)["state"] == "succeeded", 15), (cell.task(tid), cell.rec.events(tid))


def test_killing_perception_mid_task_stops_the_robot_within_100_ms_and_it_resumes(cell: Cell) -> None:
    _fresh_task_fixture(cell)
    tid = cell.assign()
    assert wait_for(lambda: "accepted" in cell.rec.events(tid), 10), cell.rec.events(tid)
    assert wait_for(lambda: cell.moving() and cell.rec.last("scene").stage in ("grasp", "execute"), 60), \
        cell.rec.events(tid)  # fmt: skip
    t_kill = time.time_ns()
    cell.kill("perception")
    assert wait_for(lambda: cell.rec.last("command").mode == "stop", 2)
    time.sleep(0.5)
    last_skeleton = max(m.t_ns for _, m in cell.rec["skeleton"])
    stale_ns = last_skeleton + int(STALE_AFTER_S * 1e9)
    # The stop that lasts: the first of the unbroken run of stop commands the bus ends with. (On a loaded host a
    # skeleton can arrive late enough for a stop of a tick before it, which the next one lifts: the first stop
    # after the last skeleton's frame time was that one in 1 of 6 runs beside two busy processes, 2026-12-25.)
    commands = cell.rec["command"]
    run = len(commands)
    while run > 0 and commands[run - 1][1].mode == "stop":
        run -= 1
    assert run < len(commands), commands[-1]  # the bus ends stopped
    first_stop = commands[run][0]
    print(f"perception killed: protective stop on the bus {(first_stop - t_kill) / 1e6:.1f} ms after the kill, "
          f"{(first_stop - stale_ns) / 1e6:.1f} ms after the last skeleton went stale")
    assert (first_stop - stale_ns) / 1e6 <= 100.0
    assert cell.rec.last("safety").protective_stop

    cell.start("perception")
    assert wait_for(cell.moving, 60), cell.log("perception")
    assert wait_for(lambda: "succeeded" in cell.rec.events(tid) or "failed" in cell.rec.events(tid), 90), \
        cell.rec.events(tid)  # fmt: skip
    assert cell.rec.events(tid)[-1] == "succeeded", cell.rec["progress"]
    assert not any(m.collision for _, m in cell.rec["safety"])


def test_a_restarted_router_has_every_service_back_within_2_s(cell: Cell) -> None:
    cell.kill("router")
    time.sleep(0.5)
    cell.start("router")
    assert wait_listening(cell.port, 10), cell.log("router")
    t_up = time.time_ns()
    streams = {"simtwin": "state", "planner": "command", "perception": "skeleton", "camera": "keypoints"}
    firsts: dict[str, float] = {}

    def back() -> bool:
        for service, stream in streams.items():
            if service not in firsts:
                after = [t for t, _ in cell.rec[stream] if t > t_up]
                if after:
                    firsts[service] = (after[0] - t_up) / 1e9
        if "twin" not in firsts:
            try:
                cell.bus.snapshot(timeout=0.2)
                firsts["twin"] = (time.time_ns() - t_up) / 1e9
            except (LookupError, RuntimeError):
                pass
        if "api" not in firsts:
            with cell.http() as c:
                try:
                    status = c.get("/api/v1/status", timeout=0.5).json()
                    if status["robot"]["state"] is not None and not status["robot"]["stale"]:
                        firsts["api"] = (time.time_ns() - t_up) / 1e9
                except Exception:
                    pass
        if "tokens" not in firsts and {"twin", "simtwin", "planner", "perception", "api", "replay"} <= set(
                cell.watcher.services()):
            firsts["tokens"] = (time.time_ns() - t_up) / 1e9
        return len(firsts) == len(streams) + 3

    wait_for(back, 10, interval=0.01)
    print("back on the bus after the router restart, s:", json.dumps({k: round(v, 3) for k, v in firsts.items()}))
    assert len(firsts) == len(streams) + 3, firsts
    assert max(firsts.values()) <= RECONNECT_LIMIT_S, firsts
    assert cell.dead() is None


MALFORMED: list[bytes] = [
    b"", b"{", b"\xff\xfe\x00garbage", b"null", b"[]", b'"a string"', b"1e999",
    b'{"schema": "hdt.skeleton/1"}',
    b'{"schema": "hdt.nonsense/9", "t_ns": 1}',
    b'{"schema": "hdt.robot_command/1", "t_ns": 1, "seq": 1, "frame": "world", "mode": "joint", '
    b'"joint_positions": [NaN, 1e400, -Infinity]}',
    b'{"schema": "hdt.robot_state/1", "t_ns": -5, "model": 3}',
    b"[" * 5000 + b"]" * 5000,
    b"x" * (2 << 20),
]  # fmt: skip


def test_a_burst_of_malformed_messages_on_every_key_stops_nothing(cell: Cell) -> None:
    k = cell.bus.keys
    keys = [k.skeleton("0"), k.keypoints2d("0"), k.object_pose("pick_cube"), k.robot_state, k.robot_command,
            k.plan, k.safety, k.scene, k.task("x"), k.task_progress("x"), f"{k.root}/human/0", f"{k.root}/x/y"]
    snap0 = cell.bus.snapshot()
    sent = 0
    # The flood comes from a client of its own, as an outside one would, not from the session whose recorder
    # judges the services: when that session published and undeclared here, its own wildcard subscriptions
    # (human/*/skeleton) sometimes heard nothing more while the twin and a new session heard every skeleton
    # (2 of 4 runs beside two busy processes, 2026-12-25; CI's failure that day), a Zenoh client's quirk, not
    # the services'. Our services never undeclare a publisher while they run (Bus caches them).
    with Bus(cell.settings(), service="flood") as flood:
        pubs = {key: flood.session.declare_publisher(key) for key in keys}
        for _ in range(10):
            for pub in pubs.values():
                for payload in MALFORMED:
                    pub.put(payload)
                    sent += 1
            time.sleep(0.01)
        for pub in pubs.values():
            pub.undeclare()
    for q in (k.twin, k.sim_status, k.sim_render):  # bad query parameters on the queryables
        for params in ("", "camera=nope", "depth=maybe", "?;;==", "x" * 5000):
            with contextlib.suppress(RuntimeError):  # an error reply is an answer
                cell.bus.query(f"{q}?{params}" if params else q, timeout=1.0)
    time.sleep(1.0)
    assert cell.dead() is None, cell.log(cell.dead())
    # every publisher still publishes (the seconds each took are printed; a failure shows the services' logs)
    t_flood = time.monotonic()
    resumed: dict[str, float] = {}
    for stream in ("state", "command", "skeleton", "keypoints"):
        ok = wait_for(lambda s=stream: any(t > time.time_ns() - 200_000_000 for t, _ in cell.rec[s][-5:]), 10)
        resumed[stream] = round(time.monotonic() - t_flood, 2)
        assert ok, (stream, resumed, {n: cell.log(n) for n in ("perception", "camera", "router")})
    print("publishing again after the flood (s after the queries that follow it):", resumed)
    snap = cell.bus.snapshot()
    dropped = sum(snap.drops.values()) - sum(snap0.drops.values())
    print(f"{sent} malformed messages sent; the twin counted {dropped} drops")
    assert dropped > 0 and snap.received > snap0.received
    assert {"twin", "simtwin", "planner", "perception", "api", "replay"} <= set(cell.watcher.services())
    assert cell.api_ready()
    with cell.http() as c:
        assert c.get("/api/v1/status").status_code == 200
    # the loop goes on: the robot moves again (within seconds: on a busy host a skeleton may be a tick stale
    # at any one instant, a protective stop that the next fresh one lifts; the clean-clone run of 2026-12-24
    # caught one right at a single-instant check)
    assert wait_for(cell.moving, 10), cell.rec.last("safety")
