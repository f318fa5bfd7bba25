"""The MPC (QP on Pinocchio kinematics, OSQP) and the A-IPPO switcher."""

from __future__ import annotations

import numpy as np
import pytest

from hdt_service.eval.episodes import run_episode
from hdt_service.planning.controller import Action
from hdt_service.planning.mpc import MPCConfig, MPCController
from hdt_service.planning.switcher import SwitchConfig, Switcher
from hdt_service.sim.env import HRCEnv
from hdt_service.sim.human import StaticHuman, standing_skeleton
from hdt_service.sim.state import HRCState


@pytest.mark.parametrize("task", ["pick_place", "button_press", "drawer_open"])
def test_mpc_finishes_each_task_on_a_near_straight_path_without_a_worker(task) -> None:
    env = HRCEnv(task, human="none")
    r = run_episode(env, MPCController(env.cfg, task=task), seed=3)
    assert r.success and not r.collision
    assert r.deviation_m < 0.04


def test_mpc_keeps_its_margin_to_a_worker_in_the_way() -> None:
    worker = standing_skeleton()
    worker[16] = [0.26, 0.0, 0.10]  # right hand resting on the board's track, in front of the robot
    worker[15] = [0.40, -0.05, 0.25]
    env = HRCEnv("button_press", human=StaticHuman(worker), max_steps=150)
    cfg = MPCConfig(human_margin_m=0.05)
    r = run_episode(env, MPCController(env.cfg, cfg, task="button_press"), seed=0)
    assert not r.collision and r.min_d_rh_m > 0.0


def test_the_path_cost_is_the_target_pull_plus_the_pull_across_the_stage_line() -> None:
    """``e^T Q e - 2 qref^T e`` equals ``q_pos |p + e - x_ref|^2 + w_path |P (p + e - a)|^2`` up to a constant."""
    rng = np.random.default_rng(0)
    cfg = MPCConfig(w_path=100.0, path_fade_m=0.0)
    mpc = MPCController(config=cfg)
    a, goal, p = np.array([0.15, 0.0, 0.30]), np.array([0.33, 0.08, 0.04]), np.array([0.20, 0.05, 0.22])
    mpc._stage_start = a
    ref = goal - p + rng.normal(0, 0.01, (cfg.horizon, 3))
    Q, qref = mpc._position_cost(p, goal, ref)
    u = (goal - a) / np.linalg.norm(goal - a)
    P = np.eye(3) - np.outer(u, u)

    def direct(e: np.ndarray, k: int) -> float:
        return cfg.q_pos * float(np.sum((e - ref[k]) ** 2)) + cfg.w_path * float(np.sum((P @ (p + e - a)) ** 2))

    for k in (0, cfg.horizon - 1):
        e0, e1 = rng.normal(0, 0.05, 3), rng.normal(0, 0.05, 3)
        quad = [float(e @ Q @ e - 2 * qref[k] @ e) for e in (e0, e1)]
        assert quad[1] - quad[0] == pytest.approx(direct(e1, k) - direct(e0, k), rel=1e-9, abs=1e-12)
    # it fades out at the goal (half of it at half the fade distance), and is the isotropic pull alone
    # before a stage has begun
    fading = MPCController(config=MPCConfig(w_path=100.0, path_fade_m=0.05))
    assert np.allclose(fading._position_cost(goal, goal, ref)[0], cfg.q_pos * np.eye(3))
    fading._stage_start = a
    assert np.allclose(fading._position_cost(goal, goal, ref)[0], cfg.q_pos * np.eye(3))
    half = goal - 0.025 * u
    assert np.allclose(fading._position_cost(half, goal, ref)[0], cfg.q_pos * np.eye(3) + 50.0 * P)


def test_the_path_pull_keeps_a_detour_round_a_worker_closer_to_the_stage_line() -> None:
    """The button's deviation came from going round the worker's hand: the pull halves the detour's offset."""
    worker = standing_skeleton()
    worker[16] = [0.26, 0.0, 0.10]  # right hand resting on the board's track, in front of the robot
    worker[15] = [0.40, -0.05, 0.25]
    dev = {}
    for w in (0.0, 100.0):
        env = HRCEnv("button_press", human=StaticHuman(worker), max_steps=150)
        cfg = MPCConfig(human_margin_m=0.05, w_path=w)
        r = run_episode(env, MPCController(env.cfg, cfg, task="button_press"), seed=0)
        assert not r.collision and r.min_d_rh_m > 0.05
        dev[w] = r.deviation_m
    assert dev[100.0] < 0.75 * dev[0.0]


def test_mpc_steps_stay_within_the_joint_speed_limits() -> None:
    env = HRCEnv("pick_place", human="none")
    env.reset(seed=1)
    mpc = MPCController(env.cfg)
    for _ in range(20):
        mpc.act(env.state)
        assert np.all(np.abs(mpc._last_dq) <= env.robot.v_max * env.dt + 1e-6)
        env.step(mpc.act(env.state).to_array())


def test_mpc_lifts_a_sideways_step_it_would_otherwise_refuse_at_the_bench() -> None:
    """The live demo's deadlock: the arm low over the bench (4.9 mm), every sideways step lowering a link.

    The step was refused at every length and the arm stood still while the worker stayed; lifted it goes.
    """
    from hdt_service.sim.state import measure_separations

    env = HRCEnv("pick_place", human="none")
    env.reset(seed=0)
    mpc = MPCController(env.cfg, task="pick_place")
    q = np.array([-1.30991, -2.48995, 3.02496, -2.10994, -1.30180, -2.96094])  # the demo's, from the bus
    p, R = mpc.robot.tcp(q)
    now = measure_separations(mpc.robot, q, (), mpc.obstacles).d_ro
    assert now < 0.006
    away = np.array([-1.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    step = mpc._keep_clear(q, p, R, away)
    assert step[0] == -1.0 and step[2] > 0  # the sideways part kept, lifted
    q_next = mpc.robot.ik_step(q, p + env.cfg.beta_pos_m * step[:3], R, dt=mpc.dt)
    assert measure_separations(mpc.robot, q_next, (), mpc.obstacles).d_ro >= now
    mpc._R_cmd = None
    down = np.array([0.0, 0.0, -1.0, 0.0, 0.0, 0.0])  # nowhere to go but into the bench: held, not lifted
    assert not mpc._keep_clear(q, p, R, down).any()
    mpc._R_cmd = None
    fine = np.array([1.0, 0.0, 0.0, 0.0, 0.0, 0.0])  # a step that keeps the clearance is not changed
    assert mpc._keep_clear(q, p, R, fine).tolist() == fine.tolist()
    # The demo's second deadlock: folded over the bench with a commanded orientation carried over from held
    # steps (11 degrees off the one reached), every step's IK turned a link down. The check now starts from
    # the orientation reached, so the same step goes (lifted).
    import pinocchio as pin

    q2 = np.array([-1.024, -3.389, 3.012, -1.427, -1.354, -2.509])
    p2, R2 = mpc.robot.tcp(q2)
    mpc._R_cmd = pin.exp3(np.array([-0.1709, -0.0161, -0.0916])) @ R2
    step = mpc._keep_clear(q2, p2, R2, np.array([0.3, 0.2, 0.0, 0.0, 0.0, 0.0]))
    assert step.any() and step[2] >= 0
    mpc._R_cmd = pin.exp3(np.radians(40.0) * np.array([0.0, 1.0, 0.0])) @ R2  # a stale mirror, far off
    mpc._keep_clear(q2, p2, R2, np.array([0.3, 0.2, 0.0, 0.0, 0.2, 0.0]))
    # the mirror now starts at the pose reached and turns by at most one command step
    assert np.linalg.norm(pin.log3(mpc._R_cmd @ R2.T)) <= env.cfg.beta_rot_rad * np.sqrt(3) + 1e-9


def _reach_with_a_jittering_worker(cfg: MPCConfig, steps: int = 60) -> tuple[float, float]:
    """Closest approach to the cube (m) and the gap to the worker kept (m), the worker standing still 0.75 m
    from the robot but read at 0.8 m/s per capsule (a lifted skeleton's jitter, as in the live demo)."""
    import pinocchio as pin

    from hdt_service.sim.state import measure_separations, observe

    env = HRCEnv("pick_place", human="none")
    env.reset(seed=0)
    worker = standing_skeleton(stand_xy=np.array([0.75, 0.0]))
    mpc = MPCController(env.cfg, cfg, task="pick_place")
    r, q = mpc.robot, env.q.copy()
    target, place = np.array([0.33, 0.0, 0.04]), np.array([0.16, -0.3, 0.02])
    closest, gap = np.inf, np.inf
    for _ in range(steps):
        sep = measure_separations(r, q, (worker,), mpc.obstacles)
        gap = min(gap, sep.d_rh)
        state = observe(sep, target, place, 0, False, q=q, human_speed_mps=0.8,
                        human_capsule_speeds=np.full(8, 0.8))
        closest = min(closest, state.d_gt)
        d = mpc.act(state).delta
        if d.any():  # the env's step: the TCP pose reached plus the step, one IK step
            p, R = r.tcp(q)
            q = r.ik_step(q, p + env.cfg.beta_pos_m * d[:3], pin.exp3(env.cfg.beta_rot_rad * d[3:]) @ R, dt=env.dt)
    return closest, gap


def test_a_jittering_worker_at_a_distance_does_not_wall_the_cube_off() -> None:
    """The live demo's timeouts: margins grown by the worker's read speed over the whole horizon.

    A worker 0.75 m away, standing still but read at 0.8 m/s (0.9 with the limit's margin), grew the margin by
    0.81 m at the horizon's end; the arm never reached the cube. Without that growth (the default) it does, and
    keeps its margin.
    """
    closest, gap = _reach_with_a_jittering_worker(MPCConfig())
    assert closest < 0.01 and gap > 0.2
    closest_grown, _ = _reach_with_a_jittering_worker(MPCConfig(worker_travel_s=0.9))
    assert closest_grown > 0.1


def test_mpc_needs_the_joint_angles() -> None:
    env = HRCEnv("pick_place", human="none")
    env.reset(seed=0)
    v = env.state.to_vector()
    with pytest.raises(ValueError, match="joint angles"):
        MPCController(env.cfg).act(HRCState.from_vector(v))


class _Fixed:
    def __init__(self, name: str, x: float) -> None:
        self.name, self.x = name, x

    def reset(self, seed=None) -> None:
        pass

    def act(self, state):
        return Action(np.array([self.x, 0, 0, 0, 0, 0]), -1.0, controller=self.name)


def _at(gap: float) -> HRCState:
    z = np.zeros(3)
    return HRCState(z, z, z, z, d_ro=0.01, d_rh=gap, d_gt=0.0, d_gp=0.0)


def test_switcher_hands_over_inside_the_threshold_and_back_only_past_the_hysteresis() -> None:
    sw = Switcher(_Fixed("mpc", 1.0), _Fixed("ppo", -1.0), SwitchConfig(threshold_m=0.2, hysteresis_m=0.05,
                                                                          smoothing=1))
    sides = [sw.act(_at(g)).controller for g in (0.5, 0.19, 0.22, 0.24, 0.26, 0.5)]
    assert sides == ["switcher:mpc", "switcher:ppo", "switcher:ppo", "switcher:ppo", "switcher:mpc", "switcher:mpc"]
    assert sw.switches == 2


def test_switcher_ignores_the_bench_under_a_grasp_by_default() -> None:
    sw = Switcher(_Fixed("mpc", 1.0), _Fixed("ppo", -1.0))
    assert sw.act(_at(1.0)).controller == "switcher:mpc"  # d_ro = 1 cm, d_rh = 1 m


def test_switcher_smooths_the_step_across_a_switch() -> None:
    sw = Switcher(_Fixed("mpc", 1.0), _Fixed("ppo", -1.0), SwitchConfig(smoothing=2))
    sw.act(_at(1.0))
    a = sw.act(_at(0.1))
    assert a.delta[0] == pytest.approx(0.0)  # mean of +1 (mpc) and -1 (ppo)


def test_switcher_passes_the_smoothed_step_through_the_mpcs_bench_check() -> None:
    """The mean of the buffer's steps was sent unchecked: in replayed demo-worker episodes it put a link 1 mm
    into the bench 4 times in 20. The arm here is folded low over the bench (the demo's joints)."""
    from hdt_service.sim.state import measure_separations, observe

    env = HRCEnv("pick_place", human="none")
    mpc = MPCController(env.cfg, task="pick_place")
    q = np.array([-1.30991, -2.48995, 3.02496, -2.10994, -1.30180, -2.96094])
    sep = measure_separations(mpc.robot, q, (), mpc.obstacles)
    assert sep.d_ro < 0.006
    state = observe(sep, np.array([0.33, 0.0, 0.04]), np.array([0.16, -0.3, 0.02]), 0, False, q=q, cap_m=2.0)
    p, R = mpc.robot.tcp(q)

    def d_ro_after(step: np.ndarray) -> float:
        q_next = mpc.robot.ik_step(q, p + env.cfg.beta_pos_m * step[:3], R, dt=mpc.dt)
        return measure_separations(mpc.robot, q_next, (), mpc.obstacles).d_ro

    class Down(_Fixed):  # decisions the check has not seen: down and sideways, towards the bench
        def act(self, state):
            return Action(np.array([-0.5, 0.0, -1.0, 0.0, 0.0, 0.0]), -1.0, controller=self.name)

    assert d_ro_after(Down("far", 0.0).act(state).delta) < sep.d_ro
    sw = Switcher(Down("far", 0.0), _Fixed("near", -1.0), SwitchConfig(smoothing=2))
    sw.far.reclear = mpc.reclear  # the far side's check is the MPC's (the switcher's far side is an MPC)
    sw.act(state)
    assert d_ro_after(sw.act(state).delta) >= sep.d_ro


def test_a_lost_worker_counts_as_close_for_the_switcher() -> None:
    sw = Switcher(_Fixed("mpc", 1.0), _Fixed("ppo", -1.0), SwitchConfig(smoothing=1))
    z = np.zeros(3)
    lost = HRCState(z, z, z, z, d_ro=1.0, d_rh=2.0, d_gt=0.0, d_gp=0.0, human_fresh=False)
    assert sw.act(lost).controller == "switcher:ppo"
