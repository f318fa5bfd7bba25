"""Two cells through one router, side by side, with no crosstalk; one API serves one cell and lists both.

cell0 and cell1 each run a twin, a simulation twin, a planner (MPC) and a worker (a replayed standing worker,
cell1's 6 cm to the side, so a skeleton shows which cell it came from); the router and cell0's API are
shared processes. An outside subscriber of ``hdt/**`` checks every key: a task assigned in cell0 moves
only cell0's robot, cell1's robot holds until its own task comes, each twin answers only for its cell.
"""

from __future__ import annotations

import time
from collections.abc import Iterator

import numpy as np
import pytest
from whole_loop_cell import Cell, wait_listening, write_standing_worker

from hdt_service.services.simtwin import SimTwinConfig
from hdt_service.sim.tasks import Board
from hdt_service.twin import schema as s
from hdt_service.twin.bus import Bus
from hdt_service.twin.keys import ALL, parse_key
from hdt_service.twin.testing import free_tcp_port, wait_for

pytestmark = pytest.mark.slow
CELL1_DY = 0.06
STEP_BACK_M = 0.2
"""Both workers stand 0.2 m further from the bench than the simulator's default, their hands out of the
board's way: this test is about the cells' keys, not about working close to a worker (tests/test_faults.py)."""


class AllCells:
    """Every message on ``hdt/**``: (cell, stream, message) in arrival order."""

    def __init__(self, bus: Bus) -> None:
        self.items: list[tuple[str, str, s.Message]] = []
        bus.subscribe(ALL, self._keep, name="test all cells")

    def _keep(self, d) -> None:
        k = parse_key(d.key)
        self.items.append((k.cell, k.stream, d.message))

    def of(self, cell: str, stream: str) -> list[s.Message]:
        return [m for c, st, m in list(self.items) if c == cell and st == stream]


@pytest.fixture(scope="module")
def cells(tmp_path_factory) -> Iterator[tuple[Cell, Cell, AllCells]]:
    tmp = tmp_path_factory.mktemp("cells")
    clip = tmp / "worker.npz"
    write_standing_worker(clip)
    port = free_tcp_port()
    c0 = Cell(tmp, port, cell="cell0", clip=clip, lift=False, api=True, offset=f"{STEP_BACK_M},0,0")
    c1 = Cell(tmp, port, cell="cell1", clip=clip, lift=False, api=False, router=False, simtwin_seed=1,
              offset=f"{STEP_BACK_M},{CELL1_DY},0")  # fmt: skip
    try:
        c0.start("router")
        assert wait_listening(port, 30)
        spy_bus = Bus(c0.settings(), service="spy")
        spy = AllCells(spy_bus)
        for c in (c0, c1):
            c.up()
        assert wait_for(lambda: c0.moving() and c1.moving(), 60)
        assert wait_for(c0.api_ready, 30), c0.log("api")
        yield c0, c1, spy
        spy_bus.close()
    finally:
        c1.close()
        c0.close()


def test_a_task_in_one_cell_moves_only_that_cells_robot(cells) -> None:
    c0, c1, _ = cells
    home1 = np.array(c1.rec.last("state").ee_position)
    tid = c0.assign()
    assert wait_for(lambda: "accepted" in c0.rec.events(tid), 10), c0.rec.events(tid)
    assert wait_for(lambda: "succeeded" in c0.rec.events(tid) or "failed" in c0.rec.events(tid), 90), \
        c0.rec.events(tid)  # fmt: skip
    assert c0.rec.events(tid)[-1] == "succeeded"
    moved0 = max(np.linalg.norm(np.subtract(m.ee_position, c0.rec["state"][0][1].ee_position))
                 for _, m in c0.rec["state"])  # fmt: skip
    assert moved0 > 0.1  # cell0's arm went to the cube and the placing point
    # cell1's robot held: no task, no progress, idle commands only, its arm where it was
    assert c1.rec["progress"] == [] and c1.rec["task"] == []
    assert all(c.controller == "idle" or c.mode == "stop" for _, c in c1.rec["command"])
    drift = max(np.linalg.norm(np.asarray(m.ee_position) - home1) for _, m in c1.rec["state"][-200:])
    assert drift < 1e-3, drift


def test_each_cell_follows_its_own_task_and_never_the_others(cells) -> None:
    c0, c1, spy = cells
    task1 = c1.bus.publisher(c1.bus.keys.task("only-cell1"), congestion="block")
    task1.put(s.Task(t_ns=time.time_ns(), id="only-cell1", kind="pick_place", status="active", assignee="robot"))
    assert wait_for(lambda: "accepted" in c1.rec.events("only-cell1"), 10)
    assert wait_for(lambda: c1.rec.last("plan").controller not in ("idle", "protective_stop"), 10)
    time.sleep(1.0)
    assert "only-cell1" not in c0.rec.events() and not any(m.id == "only-cell1" for m in spy.of("cell0", "task"))
    # cell0 settles to idle (on a loaded machine its last task's final ticks may still be in the window) and
    # stays there while cell1 works: a cell following the other's task would command it the whole time
    assert wait_for(lambda: all(c.controller == "idle" or c.mode == "stop" for t, c in c0.rec["command"][-50:]), 10)


def test_no_message_of_one_cell_appears_under_the_other_cells_keys(cells) -> None:
    c0, c1, spy = cells
    for cell, dy in (("cell0", 0.0), ("cell1", CELL1_DY)):
        pelvis_y = np.array([m.joints[0][1] for m in spy.of(cell, "skeleton")])
        assert len(pelvis_y) > 100
        assert np.all(np.abs(pelvis_y - dy) < 0.02), (cell, pelvis_y.min(), pelvis_y.max())  # sway is 1 cm
    for cell in ("cell0", "cell1"):
        seqs = [m.seq for m in spy.of(cell, "robot_state")]
        assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs), cell  # one publisher per key
        # one board, moving smoothly: between two scenes it moved at most its top speed times the ticks
        # between them (scenes are published with congestion "drop", so a loaded machine skips some; a second
        # publisher's board, elsewhere on its track, would jump)
        scenes = spy.of(cell, "scene")
        ticks = np.diff([m.seq for m in scenes])
        boards = np.diff([m.board_y for m in scenes])
        assert np.all(ticks > 0), cell
        step = Board.speed_range[1] / SimTwinConfig().rate_hz
        assert np.all(np.abs(boards) <= step * ticks + 1e-9), (cell, np.max(np.abs(boards) / ticks), step)
    assert {m.id for m in spy.of("cell1", "task")} == {"only-cell1"}
    assert "only-cell1" not in {m.id for m in spy.of("cell0", "task")}
    # each twin answers for its own cell, from its own streams
    snap0, snap1 = c0.bus.snapshot(), c1.bus.snapshot()
    assert snap0.cell == "cell0" and all(k.startswith("hdt/cell0/") for k in snap0.streams)
    assert snap1.cell == "cell1" and all(k.startswith("hdt/cell1/") for k in snap1.streams)


def test_the_api_serves_its_cell_and_lists_both(cells) -> None:
    c0, _, _ = cells
    with c0.http() as h:
        listing = h.get("/api/v1/cells").json()
        status = h.get("/api/v1/status").json()
    assert listing["served"] == "cell0"
    by = {c["cell"]: c for c in listing["cells"]}
    assert set(by) == {"cell0", "cell1"}
    assert by["cell0"]["served"] and not by["cell1"]["served"]
    assert {"twin", "simtwin", "planner", "api", "replay"} <= set(by["cell0"]["alive"])
    assert {"twin", "simtwin", "planner", "replay"} <= set(by["cell1"]["alive"]) and "api" not in by["cell1"]["alive"]
    assert status["cell"] == "cell0"


def test_two_routers_in_a_mesh_carry_a_cells_messages_and_tokens_between_their_clients(tmp_path) -> None:
    """Machines of a plant: `hdt serve router` on each, one connecting to the other (docs/deployment.md)."""
    import subprocess

    from whole_loop_cell import hdt

    pa, pb = free_tcp_port(), free_tcp_port()
    env = {**__import__("os").environ, "HDT_ZENOH_MULTICAST_SCOUTING": "false"}
    routers = [subprocess.Popen(hdt("serve", "router", "--listen", f"tcp/127.0.0.1:{pa}"), env=env,
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]  # fmt: skip
    try:
        assert wait_listening(pa, 30)
        routers.append(subprocess.Popen(hdt("serve", "router", "--listen", f"tcp/127.0.0.1:{pb}", "--connect",
                                            f"tcp/127.0.0.1:{pa}"), env=env, stdout=subprocess.DEVNULL,
                                        stderr=subprocess.DEVNULL))  # fmt: skip
        assert wait_listening(pb, 30)
        from hdt_service.config import Settings

        def client(port: int) -> Bus:
            return Bus(Settings(zenoh_mode="client", zenoh_connect=[f"tcp/127.0.0.1:{port}"], zenoh_listen=[]),
                       service="mesh")  # fmt: skip

        with client(pa) as a, client(pb) as b:
            got: list[s.RobotState] = []
            b.subscribe(b.keys.robot_state, lambda d: got.append(d.message), expected=s.RobotState)
            a.declare_alive("simtwin")
            pub = a.publisher(a.keys.robot_state, congestion="block")
            assert pub.wait_matched(10)  # B's subscription reached A's side through the routers

            def state(i: int) -> s.RobotState:
                return s.RobotState(t_ns=time.time_ns(), seq=i, model="ur3", joint_names=("j",), joint_positions=(0.0,),
                                    joint_velocities=(0.0,), ee_position=(0.3, 0.0, 0.2),
                                    ee_orientation=(1.0, 0.0, 0.0, 0.0))  # fmt: skip

            # the first samples may go while the routers still set up the route: probe until one arrives
            assert wait_for(lambda: bool(pub.put(state(0))) and bool(got), 10, interval=0.05)
            n0 = len(got)
            for i in range(1, 21):
                pub.put(state(i))
                time.sleep(0.01)
            assert wait_for(lambda: len(got) >= n0 + 20, 5), len(got) - n0
            assert [m.seq for m in got[-20:]] == list(range(1, 21))
            assert wait_for(lambda: "simtwin" in b.alive_services(), 5)
    finally:
        for r in routers:
            r.terminate()
            r.wait(10)
