"""ISO/TS 15066 speed and separation monitoring against hand-computed cases, and against a worker who walks in."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from hdt_service.planning.controller import Action
from hdt_service.planning.ssm import (
    Limited,
    SeparationLimit,
    SSMConfig,
    human_speed_bound,
    max_safe_speed,
    protective_distance,
)
from hdt_service.sim.state import HRCState

# T_r = 0.1 s, a_s = 2 m/s^2, C = 0.05, Z_d = 0.02, Z_r = 0.01 (round numbers for hand calculation)
CFG = SSMConfig(reaction_time_s=0.1, stop_decel_mps2=2.0, intrusion_m=0.05, human_uncertainty_m=0.02,
                robot_uncertainty_m=0.01, tracked=False)


def test_protective_distance_of_a_standing_robot_is_the_persons_reaction_travel_plus_margins() -> None:
    # S_p(0) = 1.6 * 0.1 + 0 + 0 + 0.05 + 0.02 + 0.01 = 0.24 m
    assert protective_distance(CFG, 0.0, 1.6) == pytest.approx(0.24)


def test_protective_distance_at_speed_matches_iso_ts_15066_eq_1() -> None:
    # v_r = 0.5 m/s, v_h = 1.6 m/s: T_s = 0.25 s; S_h = 1.6 * 0.35 = 0.56; S_r = 0.05; S_s = 0.0625; + 0.08
    assert protective_distance(CFG, 0.5, 1.6) == pytest.approx(0.56 + 0.05 + 0.0625 + 0.08)


def test_max_safe_speed_is_where_the_protective_distance_meets_the_gap() -> None:
    gap = protective_distance(CFG, 0.5, 1.6)
    assert max_safe_speed(CFG, gap, 1.6) == pytest.approx(0.5)
    assert max_safe_speed(CFG, 0.24, 1.6) == 0.0  # exactly the standing robot's distance
    assert max_safe_speed(CFG, 0.10, 1.6) == 0.0


def test_iso_13855_speeds_apply_to_an_untracked_worker() -> None:
    assert human_speed_bound(CFG, 0.8, tracked_mps=0.1) == 1.6
    assert human_speed_bound(CFG, 0.4, tracked_mps=0.1) == 2.0  # within 0.5 m
    tracked = SSMConfig(tracked=True, speed_margin_mps=0.1)
    assert human_speed_bound(tracked, 0.4, tracked_mps=0.15) == pytest.approx(0.25)
    assert human_speed_bound(tracked, 0.4, tracked_mps=None) == 2.0  # no speed measured: ISO's


def _state(gap: float, *, fresh: bool = True, speed: float | None = None) -> HRCState:
    """A TCP at the origin, the worker's nearest point straight ahead along +x at ``gap``."""
    z = np.zeros(3)
    return HRCState(z, np.array([1.0, 0.0, 0.0]), np.array([gap, 0.0, 0.0]), z, d_ro=1.0, d_rh=gap, d_gt=1.0,
                    d_gp=0.0, human_fresh=fresh, d_rh_true=gap, human_speed_mps=speed,
                    p_human=np.array([gap, 0.0, 0.0]), p_robot_human=z)


def _towards(fraction: float = 1.0) -> Action:
    return Action(np.array([fraction, 0.0, 0.0, 0.0, 0.0, 0.0]), -1.0, controller="test")


def test_a_step_towards_the_worker_is_scaled_to_the_safe_speed() -> None:
    limit = SeparationLimit(CFG, beta_pos_m=0.05, control_dt_s=0.1)  # full step: 0.5 m/s
    gap = protective_distance(CFG, 0.3, 1.6)  # 0.5325 m: beyond 0.5 m, so ISO 13855's 1.6 m/s applies
    action, d = limit.limit(_state(gap), _towards())
    assert d.robot_speed_mps == pytest.approx(0.5) and d.allowed_speed_mps == pytest.approx(0.3)
    assert d.speed_scale == pytest.approx(0.6) and d.alert == "slow" and not d.protective_stop
    assert action.delta[0] == pytest.approx(0.6)


def test_inside_the_standing_robots_distance_the_robot_is_held() -> None:
    limit = SeparationLimit(CFG, beta_pos_m=0.05, control_dt_s=0.1)
    action, d = limit.limit(_state(0.2), _towards())
    assert action.stop and d.protective_stop and d.alert == "stop"
    back, d_back = limit.limit(_state(0.2), _towards(-1.0))  # even backing off: the worker may be faster
    assert back.stop and d_back.protective_stop


def test_far_from_the_worker_nothing_changes() -> None:
    limit = SeparationLimit(CFG, beta_pos_m=0.05, control_dt_s=0.1)
    action, d = limit.limit(_state(3.0), _towards())
    assert d.speed_scale == 1.0 and d.alert == "clear" and action.delta[0] == 1.0


def test_moving_away_is_not_limited_outside_the_stop_zone() -> None:
    limit = SeparationLimit(CFG, beta_pos_m=0.05, control_dt_s=0.1)
    gap = protective_distance(CFG, 0.05, 1.6)  # a forward step would be scaled to 0.05 m/s
    action, d = limit.limit(_state(gap), _towards(-1.0))
    assert d.robot_speed_mps == 0.0 and d.speed_scale == 1.0 and action.delta[0] == -1.0


def test_a_stale_worker_counts_as_close_and_stops_the_robot() -> None:
    limit = SeparationLimit(SSMConfig(), beta_pos_m=0.02, control_dt_s=0.1)
    action, d = limit.limit(_state(3.0, fresh=False), _towards())
    assert action.stop and d.protective_stop and "unknown" in d.reason and d.gap_m == 0.0


def test_a_worker_zone_away_from_the_robot_lets_it_move_slowly_when_the_worker_is_lost() -> None:
    zone = SSMConfig(worker_zone_lo=(0.6, -1.0, -1.0), worker_zone_hi=(2.0, 1.0, 2.0))
    limit = SeparationLimit(zone, beta_pos_m=0.02, control_dt_s=0.1)
    _, d = limit.limit(_state(3.0, fresh=False), _towards())
    assert d.gap_m == pytest.approx(0.6) and not d.protective_stop


def test_a_worker_walking_straight_in_never_touches_a_moving_robot() -> None:
    """The worker closes at 1.6 m/s along x; each control step the limit decides, then both move."""
    cfg = SSMConfig(tracked=True)
    limit = SeparationLimit(cfg, beta_pos_m=0.02, control_dt_s=0.1)
    human_x, robot_x, dt = 2.0, 0.0, 0.1
    touched_while_moving = False
    for _ in range(40):
        gap = human_x - robot_x
        action, _ = limit.limit(_state(gap, speed=1.6), _towards())
        step = 0.0 if action.stop else action.delta[0] * 0.02
        robot_x += step
        human_x = max(human_x - 1.6 * dt, robot_x - 0.05)  # walks on into the robot
        touched_while_moving |= (human_x - robot_x) <= 0.0 and step > 0.0
    assert not touched_while_moving
    assert action.stop  # it ends held, with the worker against it


def test_limited_runs_the_controller_and_keeps_the_last_decision() -> None:
    class Ahead:
        name = "ahead"

        def reset(self, seed=None) -> None:
            pass

        def act(self, state):
            return _towards()

    ctrl = Limited(Ahead(), SeparationLimit(CFG, beta_pos_m=0.05, control_dt_s=0.1))
    assert ctrl.act(_state(0.1)).stop and ctrl.last.protective_stop and ctrl.name == "ahead"


# -- one protective distance per worker capsule (the real UR3 and the worker's eight capsules) --------

def _capsule_state(torso_gap: float, torso_speed: float, hand_speed: float) -> tuple[HRCState, float, np.ndarray]:
    """The UR3 at home; the worker's torso capsule beside the tool at about ``torso_gap``, every other capsule
    (a moving hand among them) 0.4 m farther out. Returns the state, the torso's true gap and the unit
    direction from the tool to the torso."""
    from hdt_service.sim.distance import min_separation
    from hdt_service.sim.human import HUMAN_RADII
    from hdt_service.sim.robot import load_ur3

    robot = load_ur3()
    q = robot.home_q.copy()
    robot.forward(q)
    tcp = robot.tcp_pos.copy()
    out = np.array([1.0, 0.0, 0.0])
    caps = np.zeros((8, 2, 3))
    for k in range(8):
        c = tcp + out * (0.4 + torso_gap + 0.3)
        caps[k] = [c - [0, 0, 0.05], c + [0, 0, 0.05]]
    caps[0] = [tcp + out * 0.5 - [0, 0, 0.2], tcp + out * 0.5 + [0, 0, 0.2]]
    for _ in range(3):  # slide the torso in along x until its gap is torso_gap
        sep0 = min_separation(robot.segments, robot.capsule_radii, caps[:1], HUMAN_RADII[:1])
        caps[0] -= out * (sep0.distance - torso_gap)
    sep = min_separation(robot.segments, robot.capsule_radii, caps, HUMAN_RADII)
    assert sep.index_b == 0 and sep.distance == pytest.approx(torso_gap, abs=1e-6)  # the torso is the closest
    speeds = np.full(8, hand_speed)
    speeds[0] = torso_speed
    z = np.zeros(3)
    state = HRCState(tcp, tcp + out, sep.point_b, z, d_ro=1.0, d_rh=sep.distance, d_gt=1.0, d_gp=1.0,
                     q=q, human_capsules=caps, d_rh_true=sep.distance, human_speed_mps=max(torso_speed, hand_speed),
                     human_capsule_speeds=speeds, p_human=sep.point_b, p_robot_human=sep.point_a,
                     robot_capsule_human=sep.index_a)
    return state, sep.distance, out


def _limit_for_arm() -> SeparationLimit:
    from hdt_service.sim.robot import load_ur3

    return SeparationLimit(SSMConfig(), beta_pos_m=0.02, control_dt_s=0.1, robot=load_ur3())


def _step(direction: np.ndarray) -> Action:
    return Action(np.concatenate([direction, np.zeros(3)]), -1.0, controller="test")


def test_a_resting_torso_beside_the_arm_is_weighed_with_its_own_speed_not_a_moving_hands() -> None:
    cfg = SSMConfig()
    state, gap, _ = _capsule_state(0.08, torso_speed=0.0, hand_speed=0.3)
    # hand-computed: the torso's v_h is 0 + 0.1 m/s, S_p(0) = 0.1 * 0.15 + 0.045 = 0.06 m < 0.08 m: it may move
    assert protective_distance(cfg, 0.0, 0.1) == pytest.approx(0.06)
    _, d = _limit_for_arm().limit(state, _step(np.array([0.0, 1.0, 0.0])))
    assert not d.protective_stop and d.gap_m == pytest.approx(gap)
    # one speed for the whole body (the hand's 0.3 m/s at the torso's gap): S_p(0) = 0.4 * 0.15 + 0.045 = 0.105 m
    whole = replace(state, human_capsule_speeds=None)
    _, d_whole = _limit_for_arm().limit(whole, _step(np.array([0.0, 1.0, 0.0])))
    assert d_whole.protective_stop


def test_a_step_towards_a_capsule_is_scaled_to_that_capsules_safe_speed() -> None:
    cfg = SSMConfig()
    state, gap, out = _capsule_state(0.09, torso_speed=0.05, hand_speed=0.0)
    action, d = _limit_for_arm().limit(state, _step(out))
    allowed = max_safe_speed(cfg, gap, 0.05 + cfg.speed_margin_mps)
    assert d.allowed_speed_mps == pytest.approx(allowed) and d.alert == "slow"
    assert d.robot_speed_mps * d.speed_scale == pytest.approx(allowed, rel=1e-6)
    assert action.delta[0] == pytest.approx(d.speed_scale)


def test_a_skeleton_older_than_the_sensing_budget_adds_the_workers_travel_since_to_s_h() -> None:
    # T_r = 0.1 s of which 0.05 s is the skeleton's age; a 0.15 s old skeleton is 0.1 s late: at 1.6 m/s
    # the worker may be 0.16 m nearer than measured
    cfg = replace(CFG, sensing_latency_s=0.05)
    limit = SeparationLimit(cfg, beta_pos_m=0.05, control_dt_s=0.1)
    gap = 0.9
    _, d = limit.limit(replace(_state(gap), human_age_s=0.15), _towards())
    assert d.allowed_speed_mps == pytest.approx(max_safe_speed(cfg, gap - 0.16, 1.6))
    assert d.separation_limit_m == pytest.approx(protective_distance(cfg, 0.5, 1.6) + 0.16)
    assert d.gap_m == gap  # reported as measured
    for age in (None, 0.0, 0.05):  # within the budget (or not measured: the env): as before
        _, d0 = limit.limit(replace(_state(gap), human_age_s=age), _towards())
        assert d0.allowed_speed_mps == max_safe_speed(cfg, gap, 1.6)
    # a gap the standing robot clears by less than the worker's late travel: a hold, and the reason says why
    near = protective_distance(cfg, 0.0, 1.6) + 0.1
    assert not limit.limit(_state(near), _towards())[1].protective_stop
    held, d_late = limit.limit(replace(_state(near), human_age_s=0.15), _towards())
    assert held.stop and "skeleton 150 ms old" in d_late.reason


def test_a_late_skeleton_shrinks_every_capsules_gap_by_its_own_travel() -> None:
    cfg = SSMConfig()
    state, gap, out = _capsule_state(0.12, torso_speed=0.05, hand_speed=0.0)
    late = 0.08  # the skeleton 0.13 s old, 0.05 s budgeted
    _, d = _limit_for_arm().limit(replace(state, human_age_s=cfg.sensing_latency_s + late), _step(out))
    v_h = 0.05 + cfg.speed_margin_mps
    assert d.allowed_speed_mps == pytest.approx(max_safe_speed(cfg, gap - v_h * late, v_h))
    assert d.gap_m == pytest.approx(gap)
    _, d0 = _limit_for_arm().limit(state, _step(out))
    assert d0.allowed_speed_mps == pytest.approx(max_safe_speed(cfg, gap, v_h))
    assert d.allowed_speed_mps < d0.allowed_speed_mps


def test_the_sensing_budget_is_part_of_the_reaction_time() -> None:
    with pytest.raises(ValueError, match="sensing_latency_s"):
        SSMConfig(reaction_time_s=0.1, sensing_latency_s=0.2)
    with pytest.raises(ValueError, match="sensing_latency_s"):
        SSMConfig(sensing_latency_s=-0.01)


def test_inside_a_resting_capsules_protective_distance_the_arm_may_back_off_but_not_close_in() -> None:
    state, gap, out = _capsule_state(0.05, torso_speed=0.0, hand_speed=0.0)
    assert gap < 0.06  # inside S_p(0) of the resting torso
    limit = _limit_for_arm()
    back, d_back = limit.limit(state, _step(-out))
    assert not back.stop and not d_back.protective_stop and "backing off" in d_back.reason
    closer, d_closer = limit.limit(state, _step(out))
    assert closer.stop and d_closer.protective_stop


def test_inside_a_moving_capsules_protective_distance_the_arm_is_held_even_backing_off() -> None:
    state, _, out = _capsule_state(0.05, torso_speed=0.5, hand_speed=0.0)  # walking in, faster than the arm
    back, d = _limit_for_arm().limit(state, _step(-out))
    assert back.stop and d.protective_stop


def test_a_capsule_that_moved_fast_a_moment_ago_counts_as_fast_for_speed_hold_s() -> None:
    """The torso 8 cm from the arm: free at rest (S_p(0) 0.06 m), held at 0.6 m/s (0.15 m). After the fast step
    the limit keeps the fast speed for ``speed_hold_s`` (0.3 s): a limb that just moved fast can again."""
    limit, step = _limit_for_arm(), _step(np.array([0.0, 1.0, 0.0]))
    fast, _, _ = _capsule_state(0.08, torso_speed=0.6, hand_speed=0.0)
    rest, _, _ = _capsule_state(0.08, torso_speed=0.0, hand_speed=0.0)
    decisions = [limit.limit(replace(s, t_s=t), step)[1].protective_stop
                 for s, t in ((fast, 0.0), (rest, 0.1), (rest, 0.2), (rest, 0.3), (rest, 0.4))]
    assert decisions == [True, True, True, True, False]  # held until the fast speed is 0.4 s old
    assert limit.limit(replace(fast, t_s=0.5), step)[1].protective_stop
    # an earlier time is a new episode, and a second call at the same time replaces the first: no memory
    assert not limit.limit(replace(rest, t_s=0.0), step)[1].protective_stop
    limit.limit(replace(fast, t_s=1.0), step)
    assert not limit.limit(replace(rest, t_s=1.0), step)[1].protective_stop
    # a state without a finite time is weighed on its own speed, and starts the memory afresh
    limit.limit(replace(fast, t_s=2.0), step)
    assert not limit.limit(replace(rest, t_s=float("nan")), step)[1].protective_stop
    assert not limit.limit(replace(rest, t_s=2.1), step)[1].protective_stop
    # without the hold only the latest speed counts
    no_hold = SeparationLimit(SSMConfig(speed_hold_s=0.0), beta_pos_m=0.02, control_dt_s=0.1, robot=limit.robot)
    no_hold.limit(replace(fast, t_s=0.0), step)
    assert not no_hold.limit(replace(rest, t_s=0.1), step)[1].protective_stop


def test_a_worker_tracked_for_less_than_speed_hold_s_is_weighed_with_iso_13855s_speed() -> None:
    """The resting torso 8 cm from the arm is free once tracked (S_p(0) = 0.1 * 0.15 + 0.045 = 0.06 m); seen for
    less than 0.3 s it is weighed at ISO 13855's 2.0 m/s (within 0.5 m): S_p(0) = 2.0 * 0.15 + 0.045 = 0.345 m."""
    step = _step(np.array([0.0, 1.0, 0.0]))
    rest, _, _ = _capsule_state(0.08, torso_speed=0.0, hand_speed=0.0)
    fast, _, _ = _capsule_state(0.08, torso_speed=0.6, hand_speed=0.0)
    assert protective_distance(SSMConfig(), 0.0, 2.0) == pytest.approx(0.345)
    young = _limit_for_arm().limit(replace(rest, human_tracked_s=0.2), step)[1]
    assert young.protective_stop and young.human_speed_mps == 2.0
    assert "worker tracked for 0.20 s < 0.3 s: ISO 13855's speed" in young.reason  # the safety message says why
    assert not _limit_for_arm().limit(replace(rest, human_tracked_s=0.3), step)[1].protective_stop
    assert not _limit_for_arm().limit(rest, step)[1].protective_stop  # no age known: the speeds as they are
    # the young states' speeds still count in the hold: the fast first period holds the arm until it is 0.4 s old
    limit = _limit_for_arm()
    stops = [limit.limit(replace(s, t_s=t, human_tracked_s=t), step)[1].protective_stop
             for s, t in ((fast, 0.0), (rest, 0.1), (rest, 0.2), (rest, 0.3), (rest, 0.4))]
    assert stops == [True, True, True, True, False]


def test_the_compiled_capsule_terms_agree_with_the_pair_by_pair_definition() -> None:
    """Every capsule's (gap, v_h, v_r) of the compiled pass against the definition written out: the closest robot
    capsule's gap, the capsule's speed plus the margin, and the larger of the TCP step's and the robot point's
    speed (its capsule's ``point_jacobian`` times the damped-least-squares joint step) towards the worker point;
    over states and steps of real episodes (the HMM worker, the MPC), a skipped capsule being one beyond S_p at
    CAPSULE_SKIP_SPEED_MPS."""
    from hdt_service.planning.factory import make_controller
    from hdt_service.planning.ssm import CAPSULE_SKIP_SPEED_MPS
    from hdt_service.sim.distance import capsule_distance_matrix
    from hdt_service.sim.env import HRCEnv
    from hdt_service.sim.human import HUMAN_RADII

    env = HRCEnv("pick_place", "hmm")
    ctrl = make_controller("mpc", "pick_place", env.cfg)
    lim = _limit_for_arm()
    cfg, r = lim.config, lim.robot
    rng = np.random.default_rng(3)
    checked = moving = 0
    env.reset(seed=11)
    ctrl.reset(11)
    for _ in range(120):
        st = env.state
        a = ctrl.act(st)
        for action in (a, Action(rng.uniform(-1, 1, 6), -1.0, controller="test"), Action.hold("test")):
            terms = lim._capsule_terms(st, action)
            if st.human_capsules is None or st.human_capsule_speeds is None:  # untracked: no per-capsule terms
                assert terms is None
                continue
            r.forward(st.q)
            seg = r.segments.copy()
            caps = np.asarray(st.human_capsules, dtype=np.float64)
            gaps, s_, t_ = capsule_distance_matrix(seg, r.capsule_radii, caps, np.tile(HUMAN_RADII, len(caps) // 8))
            dq = lim._twist_dq(st, action)
            want = []
            for j in range(len(caps)):
                i = int(np.argmin(gaps[:, j]))
                v_h = max(float(st.human_capsule_speeds[j]), 0.0) + cfg.speed_margin_mps
                if gaps[i, j] >= protective_distance(cfg, CAPSULE_SKIP_SPEED_MPS, v_h):
                    continue
                v_r = 0.0
                if not action.stop:
                    p_r = seg[i, 0] + s_[i, j] * (seg[i, 1] - seg[i, 0])
                    p_h = caps[j, 0] + t_[i, j] * (caps[j, 1] - caps[j, 0])
                    n = (p_h - p_r) / np.linalg.norm(p_h - p_r)
                    r.forward(st.q)
                    v_r = max(float(n @ (action.delta[:3] * lim.beta_pos_m)),
                              float(n @ (r.point_jacobian(i, p_r) @ dq))) / lim.control_dt_s
                    moving += 1
                want.append((float(gaps[i, j]), v_h, v_r))
            assert np.allclose(np.array(terms).reshape(-1, 3), np.array(want).reshape(-1, 3), rtol=0, atol=1e-12)
            checked += len(want)
        env.step(a.to_array())
    assert checked > 50 and moving > 20  # the worker came within reach, with the arm moving
