"""The live planner's logic: its state from bus messages, the fail-safe, task progress, and the service on a bus."""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Iterator

import msgspec
import numpy as np
import pytest
from typer.testing import CliRunner

from hdt_service.planning.controller import Action
from hdt_service.services.planner import Planner, PlannerConfig, PlannerSettings, decision_env, plan_controller
from hdt_service.services.planner_state import NS, Limits, WorkerTracks, assess, bus_state, scene_obstacles
from hdt_service.services.planner_task import TaskTracker
from hdt_service.sim.env import HRCEnv
from hdt_service.sim.human import standing_skeleton
from hdt_service.sim.robot import load_ur3
from hdt_service.sim.tasks import STAGES
from hdt_service.skeleton.rotations import matrix_to_quat
from hdt_service.twin import schema as s
from hdt_service.twin.bus import Bus
from hdt_service.twin.testing import free_tcp_port, hub_settings, node_settings, wait_for

T0 = 1_700_000_000_000_000_000
LIMITS = Limits(robot_stale_s=0.1, watch=("simtwin", "perception"))


@pytest.fixture(scope="module")
def robot():
    return load_ur3()


def robot_state(robot, q: np.ndarray, t_ns: int, gripper: float = 1.0) -> s.RobotState:
    p, R = robot.tcp(q)
    return s.RobotState(t_ns=t_ns, model="ur3", joint_names=tuple(f"j{i}" for i in range(6)),
                        joint_positions=tuple(map(float, q)), joint_velocities=(0.0,) * 6,
                        ee_position=tuple(map(float, p)), ee_orientation=tuple(map(float, matrix_to_quat(R))),
                        gripper=gripper)


def scene(t_ns: int, target=(0.33, 0.05, 0.04), stage: str = "approach", task: str | None = "pick_place",
          contacts: tuple[str, ...] = ()) -> s.SceneState:
    return s.SceneState(t_ns=t_ns, task=task, stage=stage, target=target, place=(0.16, -0.30, 0.02),
                        obstacles=(s.Capsule(a=(0.36, -0.27, 0.0), b=(0.36, -0.27, 0.2), radius=0.03),),
                        contacts=contacts)


def skeleton(t_ns: int, joints: np.ndarray | None = None, track: str = "0", frame: str = "world") -> s.Skeleton:
    j = standing_skeleton() if joints is None else joints
    return s.skeleton_from_array(j, track=track, t_ns=t_ns, seq=0, frame=frame)


def tracks_with(*msgs: s.Skeleton, stale_after_s: float = 0.1) -> WorkerTracks:
    tr = WorkerTracks(stale_after_s=stale_after_s, forget_after_s=2.0)
    for m in msgs:
        tr.update(m)
    return tr


# ------------------------------------------------------------ the state --

def test_the_bus_state_is_the_envs_state_for_the_same_robot_worker_and_task(robot) -> None:
    env = HRCEnv("pick_place", human="static")
    env.reset(seed=3)
    for _ in range(5):
        env.step(np.array([0.5, 0.2, -0.3, 0.0, 0.0, 0.0, -1.0]))
    st = env.status
    msg_scene = s.SceneState(t_ns=T0, task="pick_place", stage=STAGES[st.stage], target=tuple(map(float, st.target)),
                             place=tuple(map(float, st.place)),
                             obstacles=tuple(s.Capsule(a=tuple(a), b=tuple(b), radius=float(r)) for (a, b), r in
                                             zip(env.obstacles.segments.tolist(), env.obstacles.radii, strict=True)),
                             plane_z=env.obstacles.plane_z)
    live = bus_state(robot, robot_state(robot, env.q, T0), msg_scene, [env.skeleton], human_fresh=True,
                     human_speed_mps=None, cap_m=env.cfg.obs_distance_cap_m, t_s=0.0)
    np.testing.assert_allclose(live.to_vector(), env.state.to_vector(), atol=1e-9)


def test_scene_capsules_become_the_envs_obstacles() -> None:
    ob = scene_obstacles(scene(T0))
    assert ob.segments.shape == (1, 2, 3) and ob.radii.tolist() == [0.03] and ob.plane_z == 0.0
    empty = scene_obstacles(s.SceneState(t_ns=T0, task=None, obstacles=(), plane_z=None))
    assert empty.segments.shape == (0, 2, 3) and empty.plane_z is None


def test_fresh_inputs_give_a_state_and_no_reason_to_stop(robot) -> None:
    now = T0 + 50_000_000
    a = assess(robot, now, robot_state(robot, robot.home_q, T0), scene(T0), tracks_with(skeleton(T0)), limits=LIMITS,
               alive={"simtwin"}, seen={"simtwin"})
    assert a.reasons == () and a.causes == () and a.state is not None and a.state.human_fresh and a.humans == 1
    assert a.state.human_age_s == pytest.approx(0.05)  # the skeleton's capture time to now
    assert a.next_stale_ns == T0 + 100_000_000  # robot state, scene and skeleton all turn stale then


@pytest.mark.parametrize(("what", "reason"), [("robot", "robot state missing"), ("scene", "scene missing")])
def test_a_missing_robot_state_or_scene_stops_the_robot(robot, what, reason) -> None:
    a = assess(robot, T0, None if what == "robot" else robot_state(robot, robot.home_q, T0),
               None if what == "scene" else scene(T0), tracks_with(skeleton(T0)), limits=LIMITS, alive=(), seen=())
    assert reason in a.reasons and a.state is None and a.causes == ("inputs_stale",)


def test_a_robot_state_older_than_its_limit_stops_the_robot(robot) -> None:
    now = T0 + 150_000_000
    a = assess(robot, now, robot_state(robot, robot.home_q, T0), scene(now), tracks_with(skeleton(now)),
               limits=LIMITS, alive=(), seen=())
    assert [r for r in a.reasons if r.startswith("robot state stale (0.150 s")] and a.state is None


def test_a_stale_skeleton_stops_the_robot_but_keeps_the_state(robot) -> None:
    now = T0 + 120_000_000
    a = assess(robot, now, robot_state(robot, robot.home_q, now), scene(now), tracks_with(skeleton(T0)),
               limits=LIMITS, alive=(), seen=())
    assert a.human_stale and a.humans == 0 and any("worker skeleton stale" in r for r in a.reasons)
    assert a.causes == ("worker_unknown",)
    assert a.state is not None and not a.state.human_fresh  # the controller sees "worker unknown", as in training


def test_no_skeleton_at_all_is_a_worker_unknown(robot) -> None:
    a = assess(robot, T0, robot_state(robot, robot.home_q, T0), scene(T0), tracks_with(), limits=LIMITS, alive=(),
               seen=())
    assert a.reasons == ("no worker skeleton",) and a.human_stale and a.causes == ("worker_unknown",)


def test_a_tracked_worker_gone_stale_stops_the_robot_even_beside_a_fresh_one(robot) -> None:
    now = T0 + 300_000_000
    tr = tracks_with(skeleton(T0, track="a"), skeleton(now, track="b"))
    a = assess(robot, now, robot_state(robot, robot.home_q, now), scene(now), tr, limits=LIMITS, alive=(), seen=())
    assert a.human_stale and any("track a" in r for r in a.reasons)
    later = now + 2_100_000_000  # track a left the cell long ago: forgotten
    tr.update(skeleton(later, track="b"))
    a = assess(robot, later, robot_state(robot, robot.home_q, later), scene(later), tr, limits=LIMITS, alive=(),
               seen=())
    assert a.reasons == () and not a.human_stale


def test_a_lost_liveliness_token_stops_the_robot_one_never_seen_does_not(robot) -> None:
    args = (robot, T0, robot_state(robot, robot.home_q, T0), scene(T0), tracks_with(skeleton(T0)))
    assert assess(*args, limits=LIMITS, alive=set(), seen=set()).reasons == ()
    a = assess(*args, limits=LIMITS, alive={"perception"}, seen={"simtwin", "perception"})
    assert a.reasons == ("simtwin liveliness lost",) and a.causes == ("service_lost",)


def test_worker_speed_comes_from_the_last_skeletons() -> None:
    j = standing_skeleton()
    moved = j.copy()
    moved[16] += [0.0, 0.01, 0.0]  # the right wrist, 1 cm in 1/30 s
    tr = tracks_with(skeleton(T0, j), skeleton(T0 + NS // 30, moved))
    assert tr.speed_mps(T0 + NS // 30) == pytest.approx(0.3, rel=1e-6)
    assert tracks_with(skeleton(T0, j)).speed_mps(T0) is None  # one skeleton: no speed, ISO 13855's then
    gap = tracks_with(skeleton(T0, j), skeleton(T0 + NS, moved))  # a second between them: too long to tell
    assert gap.speed_mps(T0 + NS) is None


def test_worker_speed_is_taken_over_the_baseline_so_frame_jitter_does_not_read_as_motion() -> None:
    """50 Hz skeletons of a resting worker whose wrist jitters 3 mm frame to frame, and then one who moves."""
    j = standing_skeleton()
    rest = [skeleton(T0 + k * NS // 50, j + [0.0, 0.003 * (k % 2), 0.0]) for k in range(11)]  # 0.2 s
    tr = tracks_with(*rest)
    now = T0 + 10 * NS // 50
    # frame to frame that jitter reads 0.003 / 0.02 = 0.15 m/s; over the 0.1 s baseline (k = 5 -> 10) 0.03 m/s
    assert tr.speed_mps(now) == pytest.approx(0.03, rel=1e-6)
    walk = tracks_with(*[skeleton(T0 + k * NS // 50, j + [0.004 * k, 0.0, 0.0]) for k in range(11)])  # 0.2 m/s
    assert walk.speed_mps(now) == pytest.approx(0.2, rel=1e-6)
    caps = walk.capsule_speeds(now)
    assert caps.shape == (8,) and np.all(caps >= 0.2 - 1e-9)


def test_how_long_a_worker_is_tracked_is_skeleton_time_and_restarts_when_the_track_was_lost(robot) -> None:
    j = standing_skeleton()
    frames = [skeleton(T0 + k * NS // 30, j) for k in range(10)]  # 0.3 s at 30 Hz
    tr = tracks_with(*frames)
    now = T0 + 9 * NS // 30
    assert tr.tracked_s(now) == pytest.approx(0.3)
    assert tr.tracked_s(now + NS) is None  # no fresh track
    # a second worker who just arrived is the youngest: the state carries their age
    tr.update(skeleton(now, j + [0.0, 0.5, 0.0], track="1"))
    assert tr.tracked_s(now) == 0.0
    a = assess(robot, now, robot_state(robot, robot.home_q, now), scene(now), tr, limits=LIMITS, alive=(), seen=())
    assert a.state.human_tracked_s == 0.0
    # stale for 0.15 s (shorter than a speed is taken across, 0.2 s) and back: the age goes on
    short = tracks_with(*frames)
    short.update(skeleton(now + 15 * NS // 100, j))
    assert short.tracked_s(now + 15 * NS // 100) == pytest.approx(0.45)
    # lost for longer and seen again: tracked from the new skeleton on
    back = T0 + 2 * NS
    tr.update(skeleton(back, j))
    tr.update(skeleton(back + NS // 10, j))
    assert tr.tracked_s(back + NS // 10) == pytest.approx(0.1)


def unseen(msg: s.Skeleton, *joints: int) -> s.Skeleton:
    """``msg`` with ``joints`` flagged as the camera did not see them (their confidence 0)."""
    flags = [i in joints for i in range(17)]
    conf = tuple(0.0 if f else c for f, c in zip(flags, msg.confidence, strict=True))
    return msgspec.structs.replace(msg, missing=tuple(flags), confidence=conf)


def test_a_hand_the_camera_did_not_see_is_weighed_anywhere_its_forearm_reaches(robot) -> None:
    """The worker at the bench, the robot at home: seen, the right hand is 0.22 m off and the arm may move;
    unseen, the sphere around the elbow that hand may be in reaches the arm, and the limit holds it."""
    from hdt_service.planning.mpc import MPCController
    from hdt_service.planning.ssm import SeparationLimit
    from hdt_service.sim.human import HUMAN_RADII
    from hdt_service.sim.human.body import BONE_MAX_M, J

    j = standing_skeleton()
    moved = j.copy()
    moved[J["r_elbow"]] += [0.0, 0.0, 0.01]  # the elbow 1 cm up in 0.1 s: 0.1 m/s; the wrist still
    now = T0 + NS // 10

    def state(*joints: int):
        tr = tracks_with(unseen(skeleton(T0, j), *joints), unseen(skeleton(now, moved), *joints))
        a = assess(robot, now, robot_state(robot, robot.home_q, now), scene(now), tr, limits=LIMITS, alive=(),
                   seen=())
        assert a.reasons == ()
        return a.state, tr

    seen, _ = state()
    hidden, tr = state(J["r_wrist"])
    assert seen.human_capsule_radii is None and seen.d_rh > 0.2
    fore, hand = 6, 7  # the right forearm and hand capsules
    forearm = max(float(np.linalg.norm(moved[J["r_wrist"]] - moved[J["r_elbow"]])), float(BONE_MAX_M[J["r_wrist"]]))
    np.testing.assert_allclose(hidden.human_capsules[[fore, hand]], np.broadcast_to(moved[J["r_elbow"]], (2, 2, 3)))
    assert hidden.human_capsule_radii[hand] == pytest.approx(HUMAN_RADII[hand] + 1.2 * (forearm + 0.08))
    np.testing.assert_array_equal(hidden.human_capsule_radii[:fore], HUMAN_RADII[:fore])
    assert hidden.d_rh < 0.0 < seen.d_rh  # the controllers' gap is the sphere's too
    speeds = tr.capsule_speeds(now)  # the spheres move with the elbow; the seen capsules as before
    assert speeds[fore] == pytest.approx(0.1) and speeds[hand] == pytest.approx(0.1)
    plain = tracks_with(skeleton(T0, j), skeleton(now, moved)).capsule_speeds(now)
    np.testing.assert_allclose(speeds[:fore], plain[:fore])
    toward = Action(np.array([1.0, 0.0, -0.5, 0.0, 0.0, 0.0]), False)
    limit = SeparationLimit(robot=robot)
    assert not limit.decide(seen, toward).protective_stop
    held = limit.decide(hidden, toward)
    assert held.protective_stop and "2 capsules of joints the camera did not see weighed as spheres" in held.reason
    assert np.isfinite(MPCController().act(hidden).delta).all()  # the planner plans round the sphere
    # every joint unseen: nothing of the worker was observed, the skeleton is not taken (the track goes stale)
    assert not WorkerTracks().update(unseen(skeleton(T0, j), *range(17)))


def test_skeletons_outside_the_world_frame_or_out_of_order_are_ignored() -> None:
    tr = tracks_with(skeleton(T0 + 10))
    assert not tr.update(skeleton(T0 + 20, frame="camera:1"))
    assert not tr.update(skeleton(T0))
    assert tr.newest_t_ns() == T0 + 10


# --------------------------------------------------------- task progress --

def _task(status="active", kind="pick_place", ident="t1", assignee="robot") -> s.Task:
    return s.Task(t_ns=T0, id=ident, kind=kind, status=status, assignee=assignee)


def test_a_task_is_accepted_follows_the_scene_stages_and_succeeds() -> None:
    tt = TaskTracker("pick_place")
    events = tt.offer(_task(kind="pick-place"), scene(T0), T0)
    assert [(e.event, e.stage) for e in events] == [("accepted", "approach")] and tt.working
    assert [(e.event, e.stage) for e in tt.update(scene(T0, stage="manipulate"), T0)] == [("stage", "manipulate")]
    assert tt.update(scene(T0, stage="manipulate"), T0) == []
    done = tt.update(scene(T0, stage="done"), T0)
    assert [(e.event, e.stage) for e in done] == [("succeeded", "done")] and not tt.working
    assert done[0].message(T0, 1, "mpc").progress == 1.0
    # the same assignment again (an assigner that missed the end, e.g. an API restarted meanwhile): told again
    assert [(e.event, e.stage) for e in tt.offer(_task(), scene(T0, stage="done"), T0)] == [("succeeded", "done")]
    assert tt.offer(_task(status="done"), scene(T0, stage="done"), T0) == []  # closed by the assigner: nothing


@pytest.mark.parametrize(("task", "scene_msg", "reason"), [
    (_task(kind="drawer_open"), scene(T0), "this planner runs pick_place"),
    (_task(), scene(T0, stage="done"), "already done in the cell"),
    (_task(), scene(T0, task="button_press"), "the cell runs button_press"),
])
def test_a_task_the_planner_cannot_do_fails_with_the_reason(task, scene_msg, reason) -> None:
    events = TaskTracker("pick_place").offer(task, scene_msg, T0)
    assert events[-1].event == "failed" and reason in events[-1].reason


def test_a_second_task_while_busy_fails_and_tasks_for_the_human_are_not_taken() -> None:
    tt = TaskTracker("pick_place")
    tt.offer(_task(), scene(T0), T0)
    assert "busy with task t1" in tt.offer(_task(ident="t2"), scene(T0), T0)[0].reason
    assert tt.offer(_task(ident="t3", assignee="human"), scene(T0), T0) == []


def test_pause_holds_cancel_fails_and_the_time_limit_fails() -> None:
    tt = TaskTracker("pick_place", timeout_s=10.0)
    tt.offer(_task(), scene(T0), T0)
    tt.offer(_task(status="paused"), scene(T0), T0)
    assert not tt.working and tt.active is not None
    tt.offer(_task(status="active"), scene(T0), T0)
    assert tt.working
    assert tt.offer(_task(status="cancelled"), scene(T0), T0)[0].reason == "cancelled by the assigner"
    tt.offer(_task(ident="t2"), scene(T0), T0)
    late = tt.update(scene(T0), T0 + 11 * NS)
    assert late[0].event == "failed" and "not done within 10 s" in late[0].reason


def test_a_contact_with_the_worker_fails_the_task() -> None:
    tt = TaskTracker("pick_place")
    tt.offer(_task(), scene(T0), T0)
    ev = tt.update(scene(T0), T0, collision="wrist_3_link-human_r_hand")
    assert ev[0].event == "failed" and "collision with the worker" in ev[0].reason


# ------------------------------------------------------------- rates --

def test_decisions_at_10_hz_keep_the_envs_step_and_ticks_divide_it() -> None:
    cfg = PlannerConfig(rate_hz=50.0, decision_hz=10.0)
    env = decision_env(cfg)
    assert (env.control_hz, env.beta_pos_m, cfg.substeps) == (10.0, 0.02, 5)
    fast = PlannerConfig(rate_hz=50.0, decision_hz=50.0)
    assert decision_env(fast).beta_pos_m == pytest.approx(0.004) and fast.substeps == 1
    with pytest.raises(ValueError, match="must not exceed rate_hz"):
        PlannerConfig(rate_hz=20.0, decision_hz=50.0)


def test_the_plan_names_the_side_in_charge() -> None:
    assert [plan_controller(n) for n in ("mpc", "switcher:ppo", "switcher:mpc", "hybrid", "scripted")] == \
        ["mpc", "ppo", "mpc", "hybrid", "geometric"]


def test_the_mpc_keeps_the_tcp_path_it_predicts() -> None:
    from hdt_service.planning.mpc import MPCController

    env = HRCEnv("pick_place", human="static")
    env.reset(seed=0)
    mpc = MPCController(env.cfg)
    assert mpc.predicted_tcp is None
    mpc.act(env.state)
    path = mpc.predicted_tcp
    assert path.shape == (mpc.cfg.horizon, 3)
    # the path starts at the TCP and heads for the target
    assert np.linalg.norm(path[0] - env.state.p_gripper) < 0.05
    assert np.linalg.norm(path[-1] - env.state.p_target) < np.linalg.norm(path[0] - env.state.p_target)


# ------------------------------------------------- the service on a bus --

class Constant:
    """A controller that always steps the TCP along one direction (for the service's plumbing)."""

    name = "mpc"

    def __init__(self, delta) -> None:
        self.delta = np.asarray(delta, dtype=np.float64)
        self.acts = 0

    def reset(self, seed=None) -> None:
        self.acts = 0

    def act(self, state) -> Action:
        self.acts += 1
        return Action(self.delta, 1.0, controller="mpc")


class FakeCell:
    """A robot side on the hub's bus: robot state and scene at 50 Hz, a worker at 30 Hz, until told to stop."""

    def __init__(self, bus: Bus, robot) -> None:
        self.bus, self.robot = bus, robot
        self.robot_on, self.worker_on, self.stop = threading.Event(), threading.Event(), threading.Event()
        self.robot_on.set()
        self.worker_on.set()
        self.last_skeleton_ns = 0
        self.joints = standing_skeleton()
        self.unseen: tuple[int, ...] = ()  # joints published as the camera did not see them
        self._threads = [threading.Thread(target=self._robot, daemon=True),
                         threading.Thread(target=self._worker, daemon=True)]
        for t in self._threads:
            t.start()

    def _robot(self) -> None:
        state_pub, scene_pub = self.bus.publisher(self.bus.keys.robot_state), self.bus.publisher(self.bus.keys.scene)
        while not self.stop.wait(0.02):
            if self.robot_on.is_set():
                now = time.time_ns()
                state_pub.put(robot_state(self.robot, self.robot.home_q, now, gripper=0.0))
                scene_pub.put(scene(now))

    def _worker(self) -> None:
        pub = self.bus.publisher(self.bus.keys.skeleton("0"))
        while not self.stop.wait(1 / 30):
            if self.worker_on.is_set():
                self.last_skeleton_ns = time.time_ns()
                msg = skeleton(self.last_skeleton_ns, self.joints)
                pub.put(unseen(msg, *self.unseen) if self.unseen else msg)

    def close(self) -> None:
        self.stop.set()
        for t in self._threads:
            t.join(2)


@pytest.fixture
def live(robot, request) -> Iterator[tuple[Bus, FakeCell, Planner, list, int]]:
    """A hub bus with a fake robot side, and a planner (constant controller, or the param) on a bus of its own."""
    port = free_tcp_port()
    hub = Bus(hub_settings(port), service="hub", hub=True)
    cell = FakeCell(hub, robot)
    settings = node_settings(port).extend(PlannerSettings, planner=PlannerConfig(controller="mpc"))
    node = Bus(settings, service="planner")
    controller = getattr(request, "param", None) or Constant([-1.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    planner = Planner(settings, node, controller=controller)
    commands: list[tuple[int, s.RobotCommand]] = []
    hub.subscribe(hub.keys.robot_command, lambda d: commands.append((d.t_recv_ns, d.message)), expected=s.RobotCommand)
    stop = threading.Event()
    runner = threading.Thread(target=planner.run, args=(stop,))
    runner.start()
    try:
        yield hub, cell, planner, commands, port
    finally:
        stop.set()
        runner.join(10)
        cell.close()
        node.close()
        hub.close()


def _moving(commands) -> bool:
    return bool(commands) and commands[-1][1].mode != "stop"


def test_the_planner_holds_idle_then_moves_the_tcp_by_the_ticks_share_of_the_step(live) -> None:
    hub, _cell, planner, commands, _port = live
    assert wait_for(lambda: _moving(commands), 10), commands[-1:]
    assert commands[-1][1].controller == "idle" and not any(commands[-1][1].ee_delta)
    hub.publisher(hub.keys.task("t1")).put(_task())
    assert wait_for(lambda: commands[-1][1].controller == "mpc", 10)
    cmd = commands[-1][1]
    assert cmd.mode == "ee_delta" and cmd.ee_delta[0] == pytest.approx(-0.004)  # 2 cm per 10 Hz decision / 5 ticks
    assert planner.controller.acts >= 1


def test_a_stale_skeleton_puts_a_stop_on_the_bus_within_100_ms_and_the_planner_resumes(live) -> None:
    hub, cell, _planner, commands, _port = live
    safety = []
    hub.subscribe(hub.keys.safety, lambda d: safety.append(d.message), expected=s.SafetyState)
    assert wait_for(lambda: _moving(commands), 10)
    for _trial in range(3):
        cell.worker_on.clear()
        assert wait_for(lambda: commands[-1][1].mode == "stop", 2)
        # the unknown worker holds the arm, and only it (the limit's worker-zone stop is not a separation)
        assert wait_for(lambda: safety and safety[-1].protective_stop, 2)
        assert safety[-1].stop_causes == ("worker_unknown",), safety[-1]
        stale_ns = cell.last_skeleton_ns + int(0.1 * NS)
        first = next(t for t, c in commands if c.mode == "stop" and t > cell.last_skeleton_ns)
        assert (first - stale_ns) / 1e6 <= 100.0
        assert commands[-1][1].gripper is None  # the stop leaves the gripper as it is
        cell.worker_on.set()
        assert wait_for(lambda: _moving(commands), 2)


def test_a_loop_that_fails_puts_a_last_stop_on_the_bus(robot) -> None:
    port = free_tcp_port()
    hub = Bus(hub_settings(port), service="hub", hub=True)
    cell = FakeCell(hub, robot)
    settings = node_settings(port).extend(PlannerSettings, planner=PlannerConfig(controller="mpc"))
    node = Bus(settings, service="planner")
    planner = Planner(settings, node, controller=Constant([-1.0, 0.0, 0.0, 0.0, 0.0, 0.0]))
    commands: list[tuple[int, s.RobotCommand]] = []
    hub.subscribe(hub.keys.robot_command, lambda d: commands.append((d.t_recv_ns, d.message)), expected=s.RobotCommand)
    failed: list[BaseException] = []

    def run() -> None:
        try:
            planner.run(threading.Event())
        except RuntimeError as e:
            failed.append(e)

    runner = threading.Thread(target=run)
    runner.start()
    try:
        assert wait_for(lambda: _moving(commands), 10)

        def broken(*_a, **_k) -> None:
            raise RuntimeError("plan publisher gone")

        planner._publish_plan = broken  # the next tick fails after it has commanded a move
        runner.join(10)
        assert failed and "plan publisher gone" in str(failed[0])
        assert wait_for(lambda: commands[-1][1].mode == "stop", 2)  # held now, not at the robot's watchdog
    finally:
        runner.join(10)
        cell.close()
        node.close()
        hub.close()


def test_a_missing_robot_state_stops_the_robot_and_fresh_state_resumes_it(live) -> None:
    _hub, cell, planner, commands, _port = live
    assert wait_for(lambda: _moving(commands), 10)
    cell.robot_on.clear()
    assert wait_for(lambda: commands[-1][1].mode == "stop", 2)
    assert any(r.startswith("robot state stale") for r in planner.last_assessment.reasons)
    cell.robot_on.set()
    assert wait_for(lambda: _moving(commands), 2)


def test_a_lost_simtwin_liveliness_token_stops_the_robot(live) -> None:
    _hub, _cell, planner, commands, port = live
    assert wait_for(lambda: _moving(commands), 10)
    with Bus(node_settings(port), service="simtwin") as sim:
        sim.declare_alive()
        assert wait_for(lambda: "simtwin" in planner.alive.services(), 5)
        n = len(commands)
        assert wait_for(lambda: len(commands) > n + 3, 5)  # a few ticks saw the token up
        assert _moving(commands)
    assert wait_for(lambda: commands[-1][1].mode == "stop", 5)
    assert "simtwin liveliness lost" in planner.last_assessment.reasons


def test_while_the_separation_limit_holds_the_robot_the_controller_keeps_its_rate(live, robot) -> None:
    hub, cell, planner, commands, _port = live
    safety = []
    hub.subscribe(hub.keys.safety, lambda d: safety.append(d.message), expected=s.SafetyState)
    assert wait_for(lambda: _moving(commands), 10)
    hub.publisher(hub.keys.task("t1")).put(_task())
    assert wait_for(lambda: commands[-1][1].controller == "mpc", 10)
    tcp = robot.tcp(robot.home_q)[0]
    cell.joints = standing_skeleton() + (tcp - standing_skeleton()[16])  # the worker's hand on the tool
    assert wait_for(lambda: commands[-1][1].mode == "stop", 2)
    assert not planner.last_assessment.reasons  # the limit's stop, not the fail-safe's
    assert wait_for(lambda: safety and safety[-1].stop_causes == ("separation",), 2), safety[-1:]
    acts, t0 = planner.controller.acts, time.monotonic()
    time.sleep(1.0)
    rate = (planner.controller.acts - acts) / (time.monotonic() - t0)
    assert commands[-1][1].mode == "stop" and rate < 15  # 10 Hz decisions, not one per tick


def test_an_unseen_hand_on_the_bus_holds_the_arm_until_the_camera_sees_it_again(live) -> None:
    """The worker at the bench, seen: the arm moves. The skeletons then say the right wrist is not seen: the
    sphere that hand may be in reaches the arm, the limit holds it and says why; seen again, the arm moves."""
    from hdt_service.sim.human.body import J

    hub, cell, planner, commands, _port = live
    safety = []
    hub.subscribe(hub.keys.safety, lambda d: safety.append(d.message), expected=s.SafetyState)
    hub.publisher(hub.keys.task("t1")).put(_task())
    assert wait_for(lambda: _moving(commands) and commands[-1][1].controller == "mpc", 10), commands[-1:]
    cell.unseen = (J["r_wrist"],)
    assert wait_for(lambda: commands[-1][1].mode == "stop", 2)
    assert not planner.last_assessment.reasons  # the limit's stop, not the fail-safe's
    assert wait_for(lambda: safety and safety[-1].stop_causes == ("separation",), 2), safety[-1:]
    assert "capsules of joints the camera did not see weighed as spheres" in safety[-1].reason
    cell.unseen = ()
    assert wait_for(lambda: _moving(commands), 3), safety[-1:]


class Failing(Constant):
    """A controller whose decisions raise (a bug), until told otherwise."""

    def __init__(self) -> None:
        super().__init__([-1.0, 0.0, 0.0, 0.0, 0.0, 0.0])
        self.failing = True

    def act(self, state) -> Action:
        if self.failing:
            raise RuntimeError("solver exploded")
        return super().act(state)


@pytest.mark.parametrize("live", [Failing()], indirect=True)
def test_a_failing_controller_is_a_protective_stop_not_the_end_of_the_loop(live) -> None:
    hub, _cell, planner, commands, _port = live
    safety = []
    hub.subscribe(hub.keys.safety, lambda d: safety.append(d.message), expected=s.SafetyState)
    assert wait_for(lambda: _moving(commands), 10)  # idle: no decisions yet
    hub.publisher(hub.keys.task("t1")).put(_task())
    assert wait_for(lambda: safety and "solver exploded" in safety[-1].reason, 10)
    assert safety[-1].stop_causes == ("controller",) and safety[-1].protective_stop
    # the pass's command went out before its safety message, but on another key: its own subscription
    # thread may hand it over a moment after the safety message's
    assert wait_for(lambda: commands[-1][1].mode == "stop", 2)
    planner.controller.failing = False
    assert wait_for(lambda: commands[-1][1].controller == "mpc" and _moving(commands), 5)


def test_the_planner_publishes_safety_and_plan_every_tick(live) -> None:
    hub, _cell, _planner, commands, _port = live
    safety, plans = [], []
    hub.subscribe(hub.keys.safety, lambda d: safety.append(d.message), expected=s.SafetyState)
    hub.subscribe(hub.keys.plan, lambda d: plans.append(d.message), expected=s.Plan)
    assert wait_for(lambda: _moving(commands) and len(plans) > 50, 10)
    last = safety[-1]
    assert last.d_rh is not None and last.d_rh > 0 and not last.human_stale and not last.protective_stop
    assert last.stop_causes == ()
    assert plans[-1].controller == "idle"
    hub.publisher(hub.keys.task("t1")).put(_task())
    assert wait_for(lambda: plans[-1].controller == "mpc" and plans[-1].waypoints, 10)
    assert plans[-1].task == "t1" and plans[-1].waypoints[0].t_s == pytest.approx(0.02)


# --------------------------------------------------------------- CLI --

@pytest.mark.parametrize(("args", "message"), [
    (["--rate", "0"], "rate_hz"),
    (["--rate", "20", "--decision-rate", "50"], "must not exceed"),
    (["--task", "welding"], "task"),
    (["--controller", "ppo", "--policy", "/nonexistent/policy"], "--controller mpc, which needs no policy"),
])
def test_serve_planner_refuses_bad_options_in_one_line(args, message) -> None:
    from hdt_service.cli import app

    res = CliRunner().invoke(app, ["serve", "planner", *args])
    assert res.exit_code == 2 and message in res.output and "Traceback" not in res.output


def test_serve_planner_takes_its_flags_over_the_environment(monkeypatch) -> None:
    from hdt_service.cli import app
    from hdt_service.services import planner

    monkeypatch.setenv("HDT_PLANNER__RATE_HZ", "25")
    monkeypatch.setenv("HDT_PLANNER__STALE_AFTER_S", "0.2")
    got: list = []
    monkeypatch.setattr(planner, "serve", lambda build, settings, **kw: got.append(settings))
    res = CliRunner().invoke(app, ["serve", "planner", "--controller", "mpc", "--rate", "40", "--task", "pick-place",
                                   "--connect", "tcp/127.0.0.1:17003"])
    assert res.exit_code == 0, res.output
    cfg = got[0].planner
    assert (cfg.controller, cfg.rate_hz, cfg.stale_after_s, cfg.task) == ("mpc", 40.0, 0.2, "pick_place")
    assert got[0].zenoh_connect == ["tcp/127.0.0.1:17003"]


# -- the loop's scheduler ---------------------------------------------------------------------------------------

def _in_thread(fn):
    out: dict = {}
    t = threading.Thread(target=lambda: out.update(result=fn()))
    t.start()
    t.join(10)
    return out["result"]


FIFO = {getattr(os, "SCHED_FIFO", -1), getattr(os, "SCHED_FIFO", -1) | getattr(os, "SCHED_RESET_ON_FORK", 0)}
"""SCHED_FIFO as sched_getscheduler reports it, with or without the reset-on-fork flag."""


def _sched(tid: int = 0) -> tuple[int, int]:
    return os.sched_getscheduler(tid), os.sched_getparam(tid).sched_priority


def test_realtime_priority_in_an_embedded_planner_moves_only_its_own_thread_and_gives_it_back(caplog) -> None:
    """A loop that is not the main thread (embedded, as here): with CAP_SYS_NICE (root here) its thread runs under
    SCHED_FIFO at the priority, no other thread of the process and no child it starts does, and the returned
    schedulers restore it; without the capability the planner says so and nothing changes."""
    import subprocess
    import sys

    from hdt_service.services.planner import realtime, restore_scheduler

    def inside():
        before = _sched()
        got = realtime(7)
        during = _sched()
        main_during = _sched(threading.main_thread().native_id)
        child = subprocess.run([sys.executable, "-c", "import os; print(os.sched_getscheduler(0))"],
                               capture_output=True, text=True, check=True).stdout.strip()
        restore_scheduler(got)
        return before, got, during, main_during, int(child), _sched()

    main_before = _sched()
    with caplog.at_level("INFO", logger="hdt.planner"):
        before, got, during, main_during, child, after = _in_thread(inside)
    assert before == (os.SCHED_OTHER, 0) and after == before and child == os.SCHED_OTHER
    assert main_during == main_before  # the process's other threads keep theirs
    if got:
        assert len(got) == 1 and during[0] in FIFO and during[1] == 7
        assert "loop thread at real-time priority 7 (SCHED_FIFO)" in caplog.text
    else:
        assert during == before and "needs CAP_SYS_NICE" in caplog.text
    assert _sched() == main_before
    assert realtime(0) == [] and _sched() == main_before  # 0: the normal scheduler, untouched


def test_realtime_priority_in_the_planner_service_moves_its_bus_threads_too() -> None:
    """`hdt serve planner`'s loop is its process's main thread: every thread there at the start (Zenoh's, a
    worker's) goes to SCHED_FIFO with it and back with it; a thread started later keeps the normal scheduler."""
    import json
    import subprocess
    import sys
    import textwrap

    code = textwrap.dedent("""
        import json, os, threading, time
        from hdt_service.services.planner import realtime, restore_scheduler
        def sched(tid):
            return [os.sched_getscheduler(tid), os.sched_getparam(tid).sched_priority]
        ev = threading.Event()
        worker = threading.Thread(target=ev.wait, daemon=True)
        worker.start()
        got = realtime(9)
        later = threading.Thread(target=ev.wait, daemon=True)
        later.start()
        out = {"moved": len(got), "main": sched(0), "worker": sched(worker.native_id), "later": sched(later.native_id)}
        restore_scheduler(got)
        out["main_after"], out["worker_after"] = sched(0), sched(worker.native_id)
        ev.set()
        print(json.dumps(out))
    """)
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout.strip().splitlines()[-1])
    normal = [os.SCHED_OTHER, 0]
    assert out["main_after"] == normal and out["worker_after"] == normal
    assert out["later"] == normal  # SCHED_RESET_ON_FORK: a thread started later does not inherit it
    if out["moved"]:  # CAP_SYS_NICE (root here)
        assert out["moved"] >= 2 and out["main"][0] in FIFO and out["worker"][0] in FIFO
        assert out["main"][1] == out["worker"][1] == 9
    else:
        assert out["main"] == normal and out["worker"] == normal


def test_the_planner_cli_takes_a_realtime_priority_and_refuses_one_out_of_range() -> None:
    from hdt_service.cli import app

    result = CliRunner().invoke(app, ["serve", "planner", "--realtime-priority", "100", "--controller", "mpc"])
    assert result.exit_code != 0 and "realtime_priority" in result.output.replace("-", "_")
    assert PlannerConfig(realtime_priority=0).realtime_priority == 0
    with pytest.raises(ValueError):
        PlannerConfig(realtime_priority=-1)
