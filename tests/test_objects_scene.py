"""``--objects estimated``: the scene's target from estimated object poses (pure; the edits in the planner and
the simulation twin only call this)."""

from __future__ import annotations

import numpy as np

from hdt_service.services.objects_scene import estimated_scene
from hdt_service.twin import schema as s

NOW = 10_000_000_000


def _scene(task: str, stage: str = "approach") -> s.SceneState:
    return s.SceneState(t_ns=NOW, task=task, stage=stage, target=(0.4, 0.05, 0.07), place=(0.2, -0.3, 0.02),
                        board_y=0.05)


def _pose(ident: str, position, t_ns: int = NOW, confidence: float = 0.9, frame: str = "world") -> s.ObjectPose:
    return s.ObjectPose(t_ns=t_ns, id=ident, model=ident, position=position, orientation=(1.0, 0.0, 0.0, 0.0),
                        confidence=confidence, frame=frame)


def test_pick_place_target_is_the_estimated_cube_before_the_grasp_only() -> None:
    poses = {"pick_cube": _pose("pick_cube", (0.41, 0.06, 0.071))}
    assert estimated_scene(_scene("pick_place"), poses, NOW).target == (0.41, 0.06, 0.071)
    held = _scene("pick_place", stage="manipulate")
    assert estimated_scene(held, poses, NOW).target == held.target


def test_board_tasks_move_the_target_by_the_estimated_board_offset() -> None:
    poses = {"board": _pose("board", (0.4, 0.08, 0.02))}  # 3 cm further along the track than the sim says
    out = estimated_scene(_scene("button_press"), poses, NOW)
    assert out.target[0] == 0.4 and abs(out.target[1] - 0.08) < 1e-12 and out.target[2] == 0.07
    assert out.board_y == 0.08  # the scene's board is where perception saw it
    # applied again (the simulation twin, then a planner set to estimated): once, with the newer pose
    assert estimated_scene(out, poses, NOW) == out
    newer = {"board": _pose("board", (0.4, 0.09, 0.02))}
    again = estimated_scene(out, newer, NOW)
    assert abs(again.target[1] - 0.09) < 1e-12 and again.board_y == 0.09


def test_no_fresh_confident_world_estimate_means_no_target_not_the_truth() -> None:
    sc = _scene("pick_place")
    assert estimated_scene(sc, {}, NOW).target is None
    stale = {"pick_cube": _pose("pick_cube", (0.41, 0.06, 0.07), t_ns=NOW - 2_000_000_000)}
    assert estimated_scene(sc, stale, NOW, stale_s=0.5).target is None
    assert estimated_scene(sc, stale, NOW, stale_s=2.5).target is not None
    late = {"pick_cube": _pose("pick_cube", (0.41, 0.06, 0.07), t_ns=NOW - 2_100_000_000)}
    assert estimated_scene(sc, late, NOW).target is None  # the default: the twin's 2 s for object poses
    unsure = {"pick_cube": _pose("pick_cube", (0.41, 0.06, 0.07), confidence=0.1)}
    assert estimated_scene(sc, unsure, NOW).target is None
    camera = {"pick_cube": _pose("pick_cube", (0.41, 0.06, 0.07), frame="camera:top")}
    assert estimated_scene(sc, camera, NOW).target is None
    assert estimated_scene(s.SceneState(t_ns=NOW, task=None), {}, NOW).target is None


def test_the_planner_with_objects_estimated_steers_to_the_estimate() -> None:
    """A planner built with ``objects = "estimated"`` takes P_t from the cube's estimated pose, else holds."""
    import time

    from hdt_service.services.planner import Planner, PlannerConfig, PlannerSettings
    from hdt_service.sim.robot import load_ur3
    from hdt_service.twin.bus import Bus
    from hdt_service.twin.testing import free_tcp_port, hub_settings
    from tests.test_planner import Constant, robot_state, scene, skeleton

    robot = load_ur3()
    port = free_tcp_port()
    for mode in ("estimated", "scene"):
        settings = hub_settings(port).extend(PlannerSettings, planner=PlannerConfig(controller="mpc", objects=mode,
                                                                                     watch=()))
        with Bus(settings, service="planner", hub=True) as bus:
            planner = Planner(settings, bus, controller=Constant([0.0] * 6))
            now = time.time_ns()
            planner._robot_state = robot_state(robot, robot.home_q, now)
            planner._scene = scene(now, target=(0.33, 0.05, 0.04))
            planner.tracks.update(skeleton(now))
            planner.objects["pick_cube"] = _pose("pick_cube", (0.35, 0.02, 0.045), t_ns=now)
            planner.step()
            got = tuple(planner.last_assessment.state.p_target)
            if mode == "estimated":
                assert got == (0.35, 0.02, 0.045)
                planner.objects.clear()  # no estimate: nothing to reach (P_t = the TCP), never the truth
                planner.step()
                assert np.allclose(planner.last_assessment.state.p_target, planner.last_assessment.state.p_gripper)
            else:
                assert got == (0.33, 0.05, 0.04)
            planner.close()


def test_the_simtwin_with_objects_estimated_publishes_the_estimate_and_keeps_its_cube() -> None:
    from hdt_service.services.simtwin import SimTwin, SimTwinConfig, SimTwinSettings
    from hdt_service.twin.bus import Bus
    from hdt_service.twin.testing import free_tcp_port, hub_settings, node_settings, wait_for

    port = free_tcp_port()
    settings = hub_settings(port).extend(SimTwinSettings, simtwin=SimTwinConfig(objects="estimated"))
    scenes: list[s.SceneState] = []
    with Bus(settings, service="simtwin", hub=True) as hub, Bus(node_settings(port), service="test") as node:
        sim = SimTwin(settings, hub)
        try:
            node.subscribe(node.keys.scene, lambda d: scenes.append(d.message), expected=s.SceneState)
            assert node.wait_connected(10)
            cube = sim.task.obj.copy()
            # tick until the first scene arrives: the router may learn of the subscription after the first put
            assert wait_for(lambda: (sim.tick(0.02), scenes)[1], 5)
            assert scenes[-1].target is None  # no estimate yet: no target
            import time

            est = (float(cube[0]) + 0.01, float(cube[1]) - 0.005, float(cube[2]))
            pub = node.publisher(node.keys.object_pose("pick_cube"), congestion="block")
            assert wait_for(lambda: (pub.put(_pose("pick_cube", est, t_ns=time.time_ns())), "pick_cube" in
                                     sim._in.poses)[1], 5)
            n = len(scenes)
            sim.tick(0.02)
            assert wait_for(lambda: len(scenes) > n, 5)
            assert scenes[-1].target == est
            assert np.allclose(sim.task.obj[[0, 2]], cube[[0, 2]])  # the sim's cube was not moved to the estimate
        finally:
            sim.close()


def test_object_poses_go_stale_when_the_twin_says() -> None:
    from hdt_service.config import Settings
    from hdt_service.services.objects_scene import object_stale_s

    assert object_stale_s(Settings()) == 2.0
    assert object_stale_s(Settings(stale_s=3.0)) == 3.0
    assert object_stale_s(Settings(stale_limits={"object_pose": 0.7})) == 0.7
