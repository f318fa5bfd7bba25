"""Command execution (fail-safe) and ``hdt serve simtwin`` as a real process on a real Zenoh session."""

from __future__ import annotations

import base64
import json
import signal
import threading
import time
from collections.abc import Iterator

import numpy as np
import pytest

from hdt_service.sim.executor import CommandExecutor, CommandRejectedError
from hdt_service.sim.human import standing_skeleton
from hdt_service.sim.robot import load_ur3
from hdt_service.skeleton.rotations import matrix_to_quat
from hdt_service.twin import schema as s
from hdt_service.twin.bus import Bus
from hdt_service.twin.testing import child_env, free_tcp_port, hub_settings, spawn, wait_for

NOW = 1_700_000_000_000_000_000


def _cmd(**kw) -> s.RobotCommand:
    return s.RobotCommand(t_ns=NOW, **kw)


@pytest.fixture
def executor() -> CommandExecutor:
    return CommandExecutor(load_ur3(), command_timeout_s=0.5)


def test_joint_position_command_is_reached_within_speed_limits(executor):
    target = executor.q + np.array([0.4, -0.3, 0.2, 0.1, 0.0, -0.2])
    executor.accept(_cmd(mode="joint_position", joint_positions=tuple(target)), 0.0)
    prev = executor.q.copy()
    for i in range(25):
        executor.tick(0.02 * (i + 1), 0.02)
        assert np.all(np.abs(executor.q - prev) <= executor.robot.v_max * 0.02 + 1e-12)
        prev = executor.q.copy()
    assert np.allclose(executor.q, target, atol=1e-9)
    assert not executor.status.protective_stop


def test_stale_command_holds_the_arm(executor):
    q0 = executor.q.copy()
    executor.accept(_cmd(mode="joint_velocity", joint_velocities=(0.5, 0, 0, 0, 0, 0)), 0.0)
    executor.tick(0.1, 0.1)
    moved = executor.q.copy()
    assert moved[0] > q0[0]
    st = executor.tick(0.7, 0.1)  # 0.7 s after the command: stale
    assert st.protective_stop and "stale" in st.reason
    assert np.array_equal(executor.q, moved) and not executor.qd.any()


def test_invalid_commands_are_rejected_and_the_arm_holds(executor):
    q0 = executor.q.copy()
    with pytest.raises(CommandRejectedError, match="6 values"):
        executor.accept(_cmd(mode="joint_position", joint_positions=(0.1, 0.2)), 0.0)
    with pytest.raises(CommandRejectedError, match="joint limits"):
        executor.accept(_cmd(mode="joint_position", joint_positions=(0, 0, 9.0, 0, 0, 0)), 0.0)
    with pytest.raises(CommandRejectedError, match="frame"):
        executor.accept(_cmd(mode="stop", frame="camera:1"), 0.0)
    st = executor.tick(0.1, 0.1)
    assert st.protective_stop and st.rejected == 3 and np.array_equal(executor.q, q0)


def test_ee_pose_command_drives_the_tcp_to_the_pose(executor):
    target = np.array([0.30, -0.10, 0.15])
    down = np.diag([1.0, -1.0, -1.0])
    executor.accept(_cmd(mode="ee_pose", ee_position=tuple(target), ee_orientation=tuple(matrix_to_quat(down))), 0.0)
    for i in range(150):
        executor.tick(0.002 * i, 0.02)
    p, R = executor.robot.tcp(executor.q)
    assert np.linalg.norm(p - target) < 1e-3 and np.abs(R - down).max() < 1e-2


def test_an_ee_pose_target_outside_the_reach_is_rejected_and_the_arm_holds(executor):
    q0 = executor.q.copy()
    with pytest.raises(CommandRejectedError, match=r"5\.\d\d m from the shoulder, outside the UR3's reach"):
        executor.accept(_cmd(mode="ee_pose", ee_position=(5.0, 0.0, 0.3), ee_orientation=(1.0, 0.0, 0.0, 0.0)), 0.0)
    st = executor.tick(0.1, 0.1)
    assert st.protective_stop and st.rejected == 1 and np.array_equal(executor.q, q0)


def test_an_ee_delta_that_leaves_the_reach_is_rejected(executor):
    with pytest.raises(CommandRejectedError, match=r"ee_delta target .* outside the UR3's reach"):
        executor.accept(_cmd(mode="ee_delta", ee_delta=(0.0, 3.0, 0.0, 0.0, 0.0, 0.0)), 0.0)


def test_the_reach_sphere_holds_every_configuration_of_the_arm(executor):
    r = executor.robot
    for q in np.random.default_rng(0).uniform(r.q_lower, r.q_upper, (500, 6)):
        assert np.linalg.norm(r.tcp(q)[0] - executor.reach_centre) <= executor.reach_m


# ------------------------------------------------------------ the service --

@pytest.fixture
def simtwin() -> Iterator[tuple[Bus, object]]:
    """This process is the hub; a real ``hdt serve simtwin`` connects to it."""
    port = free_tcp_port()
    bus = Bus(hub_settings(port), service="tester", hub=True)
    proc = spawn(["-m", "hdt_service.cli", "serve", "simtwin", "--rate", "50", "--command-timeout", "0.6"],
                 child_env(port, listen=False, extra={"HDT_SKELETON_STALE_S": "5"}))
    try:
        watcher = bus.watch_alive()
        if not wait_for(lambda: "simtwin" in watcher.services() or proc.poll() is not None, 60):
            pytest.fail("simtwin never came up")
        assert proc.poll() is None, proc.communicate()[1][-3000:]
        yield bus, proc
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            proc.communicate(timeout=20)
        bus.close()


def _skeleton(joints: np.ndarray, seq: int) -> s.Skeleton:
    return s.Skeleton(t_ns=time.time_ns(), seq=seq, track="0", joints=tuple(map(tuple, joints.tolist())),
                      confidence=(1.0,) * 17)


def test_simtwin_mirrors_skeleton_executes_command_and_publishes_state(simtwin):
    bus, _ = simtwin
    states, scenes, safety, lock = [], [], [], threading.Lock()

    def keep(into):
        def handler(d):
            with lock:
                into.append(d.message)
        return handler

    bus.subscribe(bus.keys.robot_state, keep(states), expected=s.RobotState)
    bus.subscribe(bus.keys.scene, keep(scenes), expected=s.SceneState)
    bus.subscribe(bus.keys.safety, keep(safety), expected=s.SafetyState)
    assert wait_for(lambda: len(states) > 3, 15), "no robot state from the simtwin"
    q0 = np.array(states[-1].joint_positions)
    target = q0 + np.array([0.3, 0.0, -0.2, 0.0, 0.0, 0.0])
    skel = bus.publisher(bus.keys.skeleton("0"), congestion="block")
    cmd = bus.publisher(bus.keys.robot_command, congestion="block")
    for i in range(30):  # 1.5 s of a 10 Hz controller
        skel.put(_skeleton(standing_skeleton(), i))
        cmd.put(s.RobotCommand(t_ns=time.time_ns(), seq=i, mode="joint_position",
                               joint_positions=tuple(map(float, target)), controller="test"))
        time.sleep(0.05)
    assert wait_for(lambda: np.allclose(states[-1].joint_positions, target, atol=1e-6), 5), states[-1]
    last = states[-1]
    assert last.model == "ur3" and len(last.link_positions) == 6 and last.seq > states[0].seq
    status = json.loads(bus.query(bus.keys.sim_status)[0])
    assert status["mode"] == "joint_position" and status["d_rh"] is not None and status["d_rh"] > 0
    assert not status["contacts"]

    assert not last.protective_stop

    # the worker's wrist on the tool: a contact, reported in the scene
    tcp = np.array(last.ee_position)
    inside = standing_skeleton()
    inside += tcp - inside[16]
    skel.put(_skeleton(inside, 100))
    assert wait_for(lambda: any(any("human" in c for c in m.contacts) for m in scenes), 5), scenes[-1:]

    # the command stream went quiet: the robot side reports its protective stop and holds
    assert wait_for(lambda: states[-1].protective_stop and "stale" in states[-1].stop_reason, 5), states[-1]
    held = np.array(states[-1].joint_positions)
    n = len(states)
    assert wait_for(lambda: len(states) > n + 10, 5)
    assert np.allclose(states[-1].joint_positions, held)
    assert safety == []  # the planner owns the safety stream, not the simulation twin


def test_simtwin_publishes_the_task_scene_a_planner_needs(simtwin):
    bus, _ = simtwin
    scenes = []
    bus.subscribe(bus.keys.scene, lambda d: scenes.append(d.message), expected=s.SceneState)
    assert wait_for(lambda: len(scenes) > 5, 15), "no scene from the simtwin"
    first, last = scenes[0], scenes[-1]
    assert last.task == "pick_place" and last.stage == "approach"
    assert last.target is not None and last.place is not None and len(last.obstacles) == 1
    # the board moves (5-10 cm/s) and the cube on it with the board
    assert last.board_y != first.board_y and 0.05 <= abs(last.board_velocity) <= 0.10
    assert last.target[1] - first.target[1] == pytest.approx(last.board_y - first.board_y, abs=1e-9)


def test_simtwin_renders_on_request(simtwin):
    bus, _ = simtwin
    try:
        reply = json.loads(bus.query(bus.keys.sim_render + "?camera=overview", timeout=20)[0])
    except RuntimeError as e:
        if "RenderUnavailable" in str(e):
            pytest.skip(f"no OpenGL backend in the simtwin process: {e}")
        raise
    import cv2

    img = cv2.imdecode(np.frombuffer(base64.b64decode(reply["data_b64"]), np.uint8), cv2.IMREAD_COLOR)
    assert reply["format"] == "png" and img.shape == (reply["height"], reply["width"], 3)
    assert img.std() > 5  # a scene, not a blank frame


def test_bad_render_parameters_get_an_error_reply_naming_them_and_no_traceback(simtwin):
    bus, proc = simtwin
    for query, named in (("?camera=nope", "camera='nope'"), ("?depth=banana", "depth='banana'"),
                         ("?zoom=2", "'zoom'")):
        with pytest.raises(RuntimeError, match=f"refused: .*{named}"):
            bus.query(bus.keys.sim_render + query, timeout=20)
    proc.send_signal(signal.SIGTERM)
    _out, err = proc.communicate(timeout=20)
    assert "Traceback" not in err and "refused 1 queries on hdt/cell0/sim/render" in err


@pytest.mark.parametrize("warm_up", [True, False])
def test_the_renderers_are_made_before_the_twin_is_up_not_in_its_first_render_query(warm_up: bool) -> None:
    """A first render makes a GL context (0.5-1 s alone, seconds beside a starting cell) on the tick thread."""
    from hdt_service.services.simtwin import SimTwin, SimTwinConfig, SimTwinSettings
    from hdt_service.twin.testing import hub_settings

    settings = hub_settings(free_tcp_port()).extend(SimTwinSettings, simtwin=SimTwinConfig(warm_up=warm_up))
    with Bus(settings, service="simtwin", hub=True) as bus:
        twin = SimTwin(settings, bus)
        try:
            made = set(twin.scene._renderers)
            sizes = {(c.res_w, c.res_h) for c in twin.scene.cameras.values()}
            assert made == (sizes if warm_up else set())
            assert len(sizes) >= 2  # the overview and the bench camera differ: one renderer each
        finally:
            twin.close()


def test_a_twin_that_cannot_render_still_starts_and_says_so(monkeypatch, caplog) -> None:
    from hdt_service.services.simtwin import SimTwin
    from hdt_service.sim.scene import RenderUnavailableError, Scene
    from hdt_service.twin.testing import hub_settings

    def no_gl(self, camera: str):
        raise RenderUnavailableError("offscreen rendering unavailable (no backend)")

    monkeypatch.setattr(Scene, "render_depth", no_gl)
    settings = hub_settings(free_tcp_port())
    with Bus(settings, service="simtwin", hub=True) as bus:
        twin = SimTwin(settings, bus)
        try:
            twin.tick(0.02)  # it ticks and publishes like any twin
            assert twin.seq == 1
        finally:
            twin.close()
    assert "renderers not warmed up: offscreen rendering unavailable" in caplog.text
