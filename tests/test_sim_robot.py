"""UR3 model: Pinocchio and MuJoCo agree, IK reaches, capsules bound the meshes, servos hold."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from hdt_service.sim.robot import ARM_LINKS, _place_points, load_ur3, robot_spec


@pytest.fixture(scope="module")
def ur3():
    return load_ur3()


@pytest.fixture(scope="module")
def mj(ur3):
    model = robot_spec(ur3).compile()
    return model, mujoco.MjData(model)


def test_pinocchio_and_mujoco_agree_on_link_poses(ur3, mj):
    model, data = mj
    rng = np.random.default_rng(0)
    worst = 0.0
    for _ in range(50):
        q = rng.uniform(ur3.q_lower, ur3.q_upper)
        data.qpos[:6] = q
        mujoco.mj_kinematics(model, data)
        for name, (p, R) in ur3.link_poses(q).items():
            if name == "tcp":
                i = model.site(name).id
                p_mj, R_mj = data.site_xpos[i], data.site_xmat[i].reshape(3, 3)
            else:
                i = model.body(name).id
                p_mj, R_mj = data.xpos[i], data.xmat[i].reshape(3, 3)
            worst = max(worst, float(np.abs(p_mj - p).max()), float(np.abs(R_mj - R).max()))
    assert worst < 1e-6


def test_mujoco_model_has_every_arm_link_and_the_gripper(mj):
    model, _ = mj
    for name in (*ARM_LINKS, "tool0", "finger_l", "finger_r"):
        assert model.body(name).id >= 0
    assert model.nu == 8  # six arm joints + two fingers


def test_fast_forward_matches_pinocchio_frames(ur3):
    q = ur3.home_q + 0.3
    poses = ur3.link_poses(q)
    ur3.forward(q)
    assert np.allclose(ur3.tcp_pos, poses["tcp"][0], atol=1e-12)
    assert np.allclose(ur3.tcp_rot, poses["tcp"][1], atol=1e-12)


def test_ik_reaches_a_pose_in_the_workspace(ur3):
    target, down = np.array([0.30, 0.10, 0.12]), np.diag([1.0, -1.0, -1.0])
    q = ur3.home_q.copy()
    for _ in range(100):
        q = ur3.ik_step(q, target, down, dt=0.1)
    p, R = ur3.tcp(q)
    assert np.linalg.norm(p - target) < 1e-4
    assert np.abs(R - down).max() < 1e-3


def test_ik_step_respects_joint_speed_limits(ur3):
    q0 = ur3.home_q.copy()
    q1 = ur3.ik_step(q0, np.array([0.0, 0.35, 0.1]), None, dt=0.01)
    assert np.all(np.abs(q1 - q0) <= ur3.v_max * 0.01 + 1e-12)


def test_capsules_contain_every_mesh_vertex(ur3):
    from hdt_service.sim.distance import segment_closest_points

    for link, (verts, _) in ur3.meshes.items():
        caps = [c for c in ur3.capsules if c.link == link]
        inside = np.zeros(len(verts), bool)
        for c in caps:
            d, _, _ = segment_closest_points(verts, verts, np.broadcast_to(c.a, verts.shape),
                                             np.broadcast_to(c.b, verts.shape))
            inside |= d <= c.radius + 1e-9
        assert inside.all(), f"{link}: {np.sum(~inside)} vertices outside its capsules"


def test_position_servos_hold_the_home_pose_without_blowing_up(ur3, mj):
    model, data = mj
    mujoco.mj_resetData(model, data)
    data.qpos[:6] = data.ctrl[:6] = ur3.home_q
    for _ in range(1000):
        mujoco.mj_step(model, data)
    assert np.isfinite(data.qpos).all()
    assert np.abs(data.qpos[:6] - ur3.home_q).max() < 0.01


def test_compiled_chain_is_bit_identical_to_pinocchios_joint_poses(ur3):
    # the env's observations (and the shipped policies trained on them) rest on these exact numbers
    import pinocchio as pin

    assert ur3._fk_chain is not None  # the UR3 is a chain of revolute joints about frame axes
    rng = np.random.default_rng(0)
    data = ur3.model.createData()
    for q in rng.uniform(ur3.q_lower, ur3.q_upper, (200, 6)):
        pin.forwardKinematics(ur3.model, data, q)
        H = np.array([data.oMi[j].homogeneous for j in range(ur3.model.njoints)])
        ur3.forward(q)
        assert np.array_equal(ur3.segments, _place_points(H, ur3._cap_joint, ur3._cap_local))
        Ht = H[ur3._tcp_joint]
        assert np.array_equal(ur3.tcp_pos, Ht[:3, :3] @ ur3._tcp_p + Ht[:3, 3])
        assert np.array_equal(ur3.tcp_rot, Ht[:3, :3] @ ur3._tcp_R)


def test_ik_step_reuses_forward_only_at_the_same_joint_values(ur3):
    target, down = np.array([0.30, 0.10, 0.12]), np.diag([1.0, -1.0, -1.0])
    q = ur3.home_q + 0.1
    ur3.forward(q)
    fresh = ur3.ik_step(q.copy(), target, down, dt=0.1)  # a copy: equal values reuse the Jacobians
    ur3.forward(ur3.home_q)  # another configuration in between: ik_step must recompute at q
    assert np.array_equal(ur3.ik_step(q, target, down, dt=0.1), fresh)


def test_the_compiled_jacobian_and_rotation_maps_are_pinocchios(ur3):
    # the env's one-call step (command, IK, kinematics) rests on these instead of Pinocchio's calls
    import pinocchio as pin

    from hdt_service.sim.robot import _exp3, _log3

    rng = np.random.default_rng(1)
    for q in rng.uniform(ur3.q_lower, ur3.q_upper, (100, 6)):
        seg, tcp, rot, J = ur3.forward_jacobian(q)
        ur3.forward(q)
        assert np.allclose(seg, ur3.segments, atol=1e-12) and np.allclose(tcp, ur3.tcp_pos, atol=1e-12)
        assert np.allclose(rot, ur3.tcp_rot, atol=1e-12) and np.allclose(J, ur3.tcp_jacobian(), atol=1e-12)
    for scale in (1e-9, 1e-5, 1e-3, 0.3, 1.5, 3.0):
        for w in rng.normal(size=(20, 3)):
            w = w / np.linalg.norm(w) * scale
            assert np.allclose(_exp3(w), pin.exp3(w), atol=1e-12)
            R = pin.exp3(w)
            assert np.allclose(_log3(R), pin.log3(R), atol=1e-9)
    # a half turn: the axis from the symmetric part, either sign
    R = pin.exp3(np.array([0.0, np.pi, 0.0]))
    assert np.allclose(np.abs(_log3(R)), [0.0, np.pi, 0.0], atol=1e-9)


def test_the_damped_least_squares_step_solves_its_system(ur3):
    from hdt_service.sim.robot import _dls_step

    rng = np.random.default_rng(2)
    for q in rng.uniform(ur3.q_lower / 2, ur3.q_upper / 2, (50, 6)):
        J = ur3.forward_jacobian(q)[3]
        err = rng.normal(size=6) * 0.01
        want = J.T @ np.linalg.solve(J @ J.T + 1e-2 * np.eye(6), err)  # unclipped, unscaled
        got = _dls_step(q, J, err, 1e-2, np.full(6, np.inf), np.full(6, -np.inf), np.full(6, np.inf)) - q
        assert np.allclose(got, want, atol=1e-12)
        # the speed limit scales the whole step down, keeping its direction
        slow = _dls_step(q, J, err, 1e-2, np.full(6, 1e-4), np.full(6, -np.inf), np.full(6, np.inf)) - q
        assert np.abs(slow).max() == pytest.approx(1e-4) and np.allclose(slow / 1e-4, want / np.abs(want).max())


def test_forward_jacobian_without_the_compiled_chain_is_the_same_and_bad_joints_are_refused(ur3, monkeypatch):
    rng = np.random.default_rng(3)
    qs = rng.uniform(ur3.q_lower, ur3.q_upper, (20, 6))
    compiled = [ur3.forward_jacobian(q) for q in qs]
    monkeypatch.setattr(ur3, "kinematics", None)  # a chain the compiled kernel cannot take: Pinocchio's path
    for q, want in zip(qs, compiled, strict=True):
        for got, ref in zip(ur3.forward_jacobian(q), want, strict=True):
            assert np.allclose(got, ref, atol=1e-12)
    monkeypatch.undo()
    with pytest.raises(ValueError, match=r"shape \(6,\)"):
        ur3.forward_jacobian(np.zeros(5))
