"""MuJoCo twin of the cell: mirroring, contacts, physics mode, cameras with perception's conventions."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from hdt_service.sim.human import HUMAN_CAPSULE_NAMES, skeleton_capsules, standing_skeleton
from hdt_service.sim.robot import load_ur3
from hdt_service.sim.scene import Scene, SceneCameraError, build_scene_spec, look_at_camera
from hdt_service.sim.tasks import Board, ButtonPress


@pytest.fixture(scope="module")
def scene():
    with Scene(task="button_press") as s:
        yield s


@pytest.mark.parametrize("task", ["button_press", "drawer_open", "pick_place", None])
def test_every_task_cell_compiles(task):
    model = build_scene_spec(task=task).compile()
    assert model.body("board").id >= 0 and model.geom("pillar").id >= 0


def test_sync_mirrors_the_robot_pose(scene):
    ur3 = load_ur3()
    q = ur3.home_q + 0.2
    scene.sync(q, closed=False, board_y=0.05, skeleton=None)
    site = scene.model.site("tcp").id
    assert np.allclose(scene.data.site_xpos[site], ur3.tcp(q)[0], atol=1e-9)


def test_sync_places_the_worker_capsules_on_the_skeleton(scene):
    sk = standing_skeleton()
    scene.sync(load_ur3().home_q, False, 0.0, sk)
    seg = skeleton_capsules(sk)
    for k, name in enumerate(HUMAN_CAPSULE_NAMES):
        g = scene.model.geom(f"human_{name}").id
        centre, half = scene.data.geom_xpos[g], scene.model.geom_size[g, 1]
        axis = scene.data.geom_xmat[g].reshape(3, 3)[:, 2]
        assert np.allclose(centre, seg[k].mean(axis=0), atol=1e-9)
        ends = sorted([tuple(centre + half * axis), tuple(centre - half * axis)])
        assert np.allclose(ends, sorted(map(tuple, seg[k])), atol=1e-6)


def test_board_and_button_follow_the_task_state(scene):
    board, task = Board(), ButtonPress()
    board.reset(np.random.default_rng(0))
    cap = task.reset(np.random.default_rng(0), board).target
    task.update(cap - [0, 0, 0.008], False, 0.0)
    scene.sync(load_ur3().home_q, False, board.y, None, task)
    body = scene.model.body("button_cap").id
    assert scene.data.xpos[body][1] == pytest.approx(board.y)
    assert scene.data.qpos[scene._adr["button_press"]] == pytest.approx(-0.008)


def test_a_worker_inside_the_robot_is_reported_as_contact(scene):
    ur3 = load_ur3()
    sk = standing_skeleton()
    scene.sync(ur3.home_q, False, 0.0, sk)
    assert not [c for c in scene.contacts() if "human" in c.geom1 + c.geom2]
    tcp = ur3.tcp(ur3.home_q)[0]
    sk = sk + (tcp - sk[16])  # put the worker's right wrist on the tool centre point
    scene.sync(ur3.home_q, False, 0.0, sk)
    hits = [c for c in scene.contacts() if "human" in c.geom1 + c.geom2]
    assert hits and all(c.distance < 0 for c in hits)


def test_physics_mode_servos_to_the_commanded_joints():
    with Scene(task=None) as s:
        target = s.robot.home_q + np.array([0.3, -0.2, 0.2, 0.0, 0.1, 0.0])
        s.step_physics(target, closed=True, seconds=3.0)
        assert np.isfinite(s.data.qpos).all()
        assert np.abs(s.arm_q - target).max() < 0.02


def test_cameras_mujoco_cannot_render_exactly_are_refused():
    cam = look_at_camera("skewed", np.array([1.0, 0.0, 1.0]), np.zeros(3))
    off = type(cam)(**{**cam.__dict__, "center": cam.center + 20})
    with pytest.raises(SceneCameraError, match="skewed"):
        build_scene_spec(cameras=(off,))


RENDER_CHECK = textwrap.dedent("""
    import sys
    import numpy as np
    from hdt_service.sim.scene import Scene, RenderUnavailableError
    with Scene(task="pick_place") as s:
        s.hide_human()
        s.sync(s.robot.home_q, False, 0.0, None)
        try:
            rgb = s.render_rgb("top")
            depth = s.render_depth("top")
        except RenderUnavailableError as e:
            print(e)
            sys.exit(77)
        cam = s.cameras["top"]
        assert rgb.shape == (cam.res_h, cam.res_w, 3) and rgb.dtype == np.uint8
        # bench points off the robot and fixtures: rendered depth = camera z, at the projected pixel
        for p in ([0.55, 0.35, 0.0], [0.05, -0.45, 0.0], [0.55, -0.40, 0.0]):
            u, v = np.round(cam.project_world(np.array(p))).astype(int)
            z = cam.world_to_camera(np.array(p))[2]
            assert abs(depth[v, u] - z) < 0.01, (p, u, v, depth[v, u], z)
        # the green placing pad appears where the camera model projects it
        u, v = np.round(cam.project_world(np.array([0.16, -0.30, 0.0]))).astype(int)
        r, g, b = rgb[v, u].astype(int)
        assert g > r + 30 and g > b + 30, rgb[v, u]
    from hdt_service.sim.env import HRCEnv
    env = HRCEnv("drawer_open", human="static", render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (240, 320, 3) and frame.std() > 5
    env.close()
    print("ok")
""")


def test_rendered_rgb_and_depth_follow_the_camera_conventions():
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    proc = subprocess.run([sys.executable, "-c", RENDER_CHECK], capture_output=True, text=True, timeout=120, env=env)
    if proc.returncode == 77:
        pytest.skip(f"no OpenGL backend for offscreen rendering: {proc.stdout.strip()}")
    assert proc.returncode == 0, proc.stdout + proc.stderr
