"""ISO/TS 15066 speed and separation monitoring (SSM), applied last to every controller's output.

The protective separation distance (ISO/TS 15066:2016, 5.5.4, eq 1) for a robot moving at
``v_r`` towards a person moving at ``v_h``::

    S_p(v_r) = S_h + S_r + S_s + C + Z_d + Z_r
    S_h = v_h (T_r + T_s)          person's travel while the robot reacts and stops
    S_r = v_r T_r                  robot's travel during its reaction time
    S_s = v_r^2 / (2 a_s)          robot's stopping distance at deceleration a_s (T_s = v_r / a_s)
    C                              intrusion distance (reach past the sensed body, ISO 13855)
    Z_d, Z_r                       position uncertainty of the person (sensing) and of the robot

``v_h`` is ISO 13855's 1.6 m/s (2.0 m/s inside 0.5 m) unless the worker is tracked, in which case
the tracked speed (plus a margin) is used. The largest robot speed with ``S_p(v) <= d`` (``d`` the
measured robot-worker gap) solves a quadratic (:func:`max_safe_speed`). ``v_r`` is the robot's
speed *towards* the worker, as ISO/TS 15066 defines it: the velocity of the robot's point nearest
the worker (through the arm's Jacobian, not only the TCP's) and of the TCP, projected on the
direction to the worker. Outside the protective distance of a standing robot, a step that moves
away is not limited and a step towards the worker is scaled down to the safe speed; inside it
(allowed speed below ``stop_speed_mps``) the robot is held (a protective stop: a robot that backs
off from a worker who is faster than it still moves into the contact). With per-capsule speeds in
the state (:attr:`HRCState.human_capsule_speeds`) this is done for each of the worker's capsules
with its own gap and speed, the tightest deciding, and a step that backs off a slow capsule is let
through from inside its protective distance (:attr:`SSMConfig.retreat_human_speed_mps`). A stale or
missing skeleton counts as a worker at the closest point of the worker zone (by default the
whole workspace: a protective stop). A capsule of joints the camera did not see comes as the
sphere that limb may be anywhere in, with its own radius (:attr:`HRCState.human_capsule_radii`,
built by the live planner: :func:`~hdt_service.services.planner_state.bus_state`).

Pure computation: no I/O. Units: metres, seconds, m/s.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field, replace

import numpy as np
from numba import njit

from hdt_service.planning.controller import Action
from hdt_service.sim.distance import capsule_distance_matrix
from hdt_service.sim.robot import UR3
from hdt_service.sim.state import HRCState

ISO13855_SPEED_MPS = 1.6
"""Approach speed of a person (ISO 13855) beyond 0.5 m, m/s."""
ISO13855_NEAR_SPEED_MPS = 2.0
"""Approach speed of a person (ISO 13855) within :data:`ISO13855_NEAR_M`, m/s."""
ISO13855_NEAR_M = 0.5
"""Separation below which ISO 13855's higher approach speed applies, metres."""
RETREAT_MIN_MPS = 0.01
"""A step backs off a capsule when both the TCP and the nearest robot point move away from it at least this fast."""
CAPSULE_SKIP_SPEED_MPS = 1.0
"""A worker capsule farther than S_p at this robot speed is not weighed (the UR3's TCP steps reach ~0.3 m/s)."""


@dataclass(frozen=True)
class SSMConfig:
    """The constants of the separation limit.

    Attributes:
        reaction_time_s: T_r, sensing + decision + the robot's reaction (one 10 Hz control period,
            plus a 50 ms sensing latency), seconds.
        sensing_latency_s: the part of ``reaction_time_s`` that is the skeleton's age (capture to
            decision), seconds. A state whose skeleton is older (:attr:`HRCState.human_age_s`, measured by
            the live planner, which accepts skeletons up to its 0.1 s staleness limit) adds the worker's
            travel over the excess to S_h, ``v_h (age - sensing_latency_s)``: ISO/TS 15066's T_r covers
            the sensing as it is, not as budgeted. The robot's own term S_r keeps ``reaction_time_s``
            (its state is fresh). The env's states carry no age: nothing changes there.
        stop_decel_mps2: a_s, the TCP's deceleration in a protective (category 2) stop, m/s^2
            (the UR3 stops from 0.25 m/s within ~0.1 s).
        intrusion_m: C, reach of a hand past its tracked capsule, metres (the capsules already
            cover the hand, so this is small).
        human_uncertainty_m: Z_d, position uncertainty of the tracked worker, metres.
        robot_uncertainty_m: Z_r, position uncertainty of the robot, metres.
        tracked: use the tracked worker speed (plus ``speed_margin_mps``) instead of ISO 13855's
            1.6 / 2.0 m/s, when the state carries one.
        speed_margin_mps: added to a tracked speed (a tracker lags a sudden start).
        speed_hold_s: a tracked speed is the fastest the worker (each capsule) moved over the last this
            many seconds (0: the latest speed alone). A limb that moved fast a moment ago can again: with
            the latest speed alone, the demo's perceived worker (``hdt eval planner --human recorded:``, 100
            episodes, seeds 100-199) touched the moving arm in 2 episodes, once with a hand that sped up from
            0.45 to 1.9 m/s within one 0.1 s period after moving at up to 2.7 m/s (its fastest joint) in the
            0.3 s before; held over 0.3 s, in 1 (a limb slow until it jumped 0.29 m in one period, faster
            than any hold foresees). The cost on the HMM worker: 7 % more steps for the MPC, 6 % for the
            switcher (200 episodes, seeds 1000-1199). Until a worker has been tracked this long
            (:attr:`HRCState.human_tracked_s`) it has no such history: it is weighed with ISO 13855's
            1.6 / 2.0 m/s instead.
        stop_speed_mps: below this allowed speed the robot is held (protective stop), m/s.
        warning_factor: an alert ``warning`` when the gap is within this factor of S_p at full speed.
        retreat_human_speed_mps: inside a worker capsule's protective distance, a step that does not
            approach that capsule is let through when the capsule's tracked speed is at most this
            (m/s, before the margin) and the gap exceeds C + Z_d + Z_r (closer, the worker may already be
            touching the arm): the arm backs off a torso resting beside it instead of standing there
            for good. A faster capsule (a worker walking at the robot) still means a hold, since a
            worker faster than the arm walks into a retreating robot. Needs per-capsule speeds
            (:attr:`HRCState.human_capsule_speeds`); 0 disables it.
        worker_zone_lo, worker_zone_hi: the box a worker may be anywhere in when the skeleton is
            stale or missing (world metres); the default covers the robot's whole workspace, so a
            lost worker means a protective stop.
    """

    reaction_time_s: float = 0.15
    sensing_latency_s: float = 0.05
    stop_decel_mps2: float = 2.5
    intrusion_m: float = 0.02
    human_uncertainty_m: float = 0.02
    robot_uncertainty_m: float = 0.005
    tracked: bool = True
    speed_margin_mps: float = 0.1
    speed_hold_s: float = 0.3
    stop_speed_mps: float = 0.005
    warning_factor: float = 2.0
    retreat_human_speed_mps: float = 0.1
    worker_zone_lo: tuple[float, float, float] = (-1.0, -1.0, -1.0)
    worker_zone_hi: tuple[float, float, float] = (1.0, 1.0, 1.5)

    def __post_init__(self) -> None:
        for name in ("reaction_time_s", "stop_decel_mps2"):
            if not getattr(self, name) > 0:
                raise ValueError(f"SSMConfig.{name} must be > 0, got {getattr(self, name)}")
        for name in ("intrusion_m", "human_uncertainty_m", "robot_uncertainty_m", "speed_margin_mps",
                     "speed_hold_s", "stop_speed_mps", "retreat_human_speed_mps", "sensing_latency_s"):
            if getattr(self, name) < 0:
                raise ValueError(f"SSMConfig.{name} must be >= 0, got {getattr(self, name)}")
        if self.sensing_latency_s > self.reaction_time_s:
            raise ValueError(f"SSMConfig.sensing_latency_s ({self.sensing_latency_s}) is part of reaction_time_s "
                             f"({self.reaction_time_s}) and cannot exceed it")


def human_speed_bound(cfg: SSMConfig, gap_m: float, tracked_mps: float | None) -> float:
    """v_h, m/s: the tracked speed plus the margin, else ISO 13855's 1.6 m/s (2.0 m/s within 0.5 m)."""
    if cfg.tracked and tracked_mps is not None and math.isfinite(tracked_mps):
        return max(tracked_mps, 0.0) + cfg.speed_margin_mps
    return ISO13855_NEAR_SPEED_MPS if gap_m < ISO13855_NEAR_M else ISO13855_SPEED_MPS


def protective_distance(cfg: SSMConfig, v_robot: float, v_human: float) -> float:
    """S_p, metres, for a robot at ``v_robot`` and a person at ``v_human`` (m/s), ISO/TS 15066 eq 1."""
    t_s = v_robot / cfg.stop_decel_mps2
    s_h = v_human * (cfg.reaction_time_s + t_s)
    s_r = v_robot * cfg.reaction_time_s
    s_s = v_robot * v_robot / (2.0 * cfg.stop_decel_mps2)
    return s_h + s_r + s_s + cfg.intrusion_m + cfg.human_uncertainty_m + cfg.robot_uncertainty_m


def max_safe_speed(cfg: SSMConfig, gap_m: float, v_human: float) -> float:
    """The largest robot speed v (m/s) with S_p(v) <= ``gap_m``; 0 when even a standing robot is too close.

    S_p(v) = v^2 / (2 a) + v (T_r + v_h / a) + (v_h T_r + C + Z_d + Z_r): the positive root.
    """
    a = 1.0 / (2.0 * cfg.stop_decel_mps2)
    b = cfg.reaction_time_s + v_human / cfg.stop_decel_mps2
    c = protective_distance(cfg, 0.0, v_human) - gap_m
    if c >= 0.0:
        return 0.0
    return (-b + math.sqrt(b * b - 4.0 * a * c)) / (2.0 * a)


def late_s(cfg: SSMConfig, state: HRCState) -> float:
    """How much older the state's skeleton is than the reaction time budgets for (seconds, >= 0; 0 unmeasured)."""
    age = state.human_age_s
    return age - cfg.sensing_latency_s if age is not None and age > cfg.sensing_latency_s else 0.0


def _stop_why(gap: float, state: HRCState, late: float) -> str:
    why = f"gap {gap:.3f} m within the protective distance of a standing robot"
    if late:
        why = f"{why} (skeleton {1e3 * state.human_age_s:.0f} ms old)"
    n = state.unseen_capsule_count()  # the live planner's spheres of unseen limbs (see the module docstring)
    if n:
        why = f"{why}; {n} capsule{'s' if n > 1 else ''} of joints the camera did not see weighed as spheres"
    return why


def _zone_gap(cfg: SSMConfig, p: np.ndarray) -> float:
    """Distance from ``p`` to the worker zone box, metres (0 inside it)."""
    lo, hi = np.asarray(cfg.worker_zone_lo), np.asarray(cfg.worker_zone_hi)
    return float(np.linalg.norm(np.maximum(np.maximum(lo - p, p - hi), 0.0)))


@dataclass(frozen=True)
class SafetyDecision:
    """What the limit did to one action.

    Attributes:
        gap_m: the robot-worker gap used (measured, or the worker zone's when the worker is unknown).
        human_speed_mps: v_h used.
        robot_speed_mps: the commanded TCP speed before the limit.
        allowed_speed_mps: the largest safe speed at this gap.
        separation_limit_m: S_p at the commanded speed (with a late skeleton, the worker's travel over the
            lateness included: :attr:`SSMConfig.sensing_latency_s`).
        speed_scale: factor applied to the step, in [0, 1].
        protective_stop: the robot is held.
        alert: ``clear``, ``warning``, ``slow`` or ``stop`` (the bus's alert levels).
        reason: why (for the safety message).
    """

    gap_m: float
    human_speed_mps: float
    robot_speed_mps: float
    allowed_speed_mps: float
    separation_limit_m: float
    speed_scale: float
    protective_stop: bool
    alert: str
    reason: str = ""


@dataclass
class SeparationLimit:
    """The ISO/TS 15066 limit as a filter on actions: ``limit(state, action) -> (action, decision)``.

    Args:
        config: :class:`SSMConfig`.
        beta_pos_m, beta_rot_rad: the env's step factors (an action's step is ``beta * delta``).
        control_dt_s: the control period, seconds (step / period = commanded speed).
        robot: the arm model, for the speed of its point nearest the worker (default: the TCP's
            speed alone, which misses an elbow swinging faster than the tool).
    """

    config: SSMConfig = field(default_factory=SSMConfig)
    beta_pos_m: float = 0.02
    control_dt_s: float = 0.1
    beta_rot_rad: float = 0.1
    robot: UR3 | None = None
    _speeds: deque = field(default_factory=deque, init=False, repr=False)  # (t_s, fastest joint, capsules)

    def forget(self) -> None:
        """Forget the held speeds (see :meth:`_held`): a new episode, or the end of a warm-up."""
        self._speeds.clear()

    def _held(self, state: HRCState) -> HRCState:
        """``state`` with its tracked speeds raised to the fastest of the last ``speed_hold_s`` (see SSMConfig),
        or untracked while the worker has been tracked for less than that (:attr:`HRCState.human_tracked_s`).

        While young, a state's speeds still go into the memory: the first state old enough is weighed with
        the fastest speeds of its whole hold window.
        """
        held = self._hold_speeds(state)
        if self._young(state) and held.human_speed_mps is not None:
            # a speed with less history than the hold window does not bound the next period: a clip or a
            # worker that appears mid-reach moved at 0.2 m/s over the one period seen and at 2 m/s in the
            # next (``hdt adapt`` drawer, W04 at 0.6 m: 3 of 400 episodes touched the arm in their first 0.3 s)
            return replace(held, human_speed_mps=None, human_capsule_speeds=None)
        return held

    def _young(self, state: HRCState) -> bool:
        """The worker has been tracked for less than ``speed_hold_s`` (an unknown age is not young)."""
        return state.human_tracked_s is not None and state.human_tracked_s < self.config.speed_hold_s - 1e-6

    def _hold_speeds(self, state: HRCState) -> HRCState:
        """:meth:`_held`'s memory: ``state`` with the fastest tracked speeds of the last ``speed_hold_s``.

        Keyed on ``state.t_s``: a state of the same time replaces the last one (the live planner limits
        every tick; tests limit unrelated states at t = 0), an earlier time starts afresh (a new
        episode), and so does another worker count; a state without a finite time is weighed alone (and
        clears the memory: nothing could ever age out of it). An untracked speed (None, NaN) stays untracked.
        """
        hold = self.config.speed_hold_s
        if hold <= 0 or not state.human_fresh or state.human_speed_mps is None or not math.isfinite(state.t_s):
            self._speeds.clear()
            return state
        caps = None if state.human_capsule_speeds is None else np.asarray(state.human_capsule_speeds, np.float64)
        mem, t = self._speeds, state.t_s
        if mem and (t < mem[-1][0] or (mem[-1][2] is None) != (caps is None)
                    or (caps is not None and mem[-1][2].shape != caps.shape)):
            mem.clear()
        if mem and t == mem[-1][0]:
            mem.pop()
        mem.append((t, float(state.human_speed_mps), caps))
        while mem[0][0] < t - hold - 1e-6:  # a speed exactly speed_hold_s old still counts (t_s sums 0.1 s steps)
            mem.popleft()
        if len(mem) == 1:
            return state
        speed = state.human_speed_mps
        if math.isfinite(speed):  # an untracked speed now stays untracked
            speed = max(m[1] for m in mem if math.isfinite(m[1]))
        held_caps = None
        if caps is not None:  # fmax skips NaN (untracked then) unless all are; NaN now stays NaN
            held_caps = np.where(np.isfinite(caps), np.fmax.reduce([m[2] for m in mem], axis=0), caps)
        return replace(state, human_speed_mps=speed, human_capsule_speeds=held_caps)

    def _twist_dq(self, state: HRCState, action: Action, *, at_q: bool = False) -> np.ndarray | None:
        """The joint step (6,) the IK's damped least squares makes of ``action`` at ``state.q`` (None: no arm model).

        ``at_q``: the arm model's last ``forward`` was at ``state.q`` already (it is not run again)."""
        if self.robot is None or state.q is None:
            return None
        r = self.robot
        if not at_q:
            r.forward(state.q)
        J = r.tcp_jacobian()
        twist = np.concatenate([action.delta[:3] * self.beta_pos_m, action.delta[3:] * self.beta_rot_rad])
        return J.T @ np.linalg.solve(J @ J.T + 1e-4 * np.eye(6), twist)

    def _directed(self, step: np.ndarray, dq: np.ndarray | None, p_human: np.ndarray, p_robot: np.ndarray,
                  capsule: int) -> float:
        """Signed speed (m/s) of the TCP and of the robot point ``p_robot`` on ``capsule`` towards ``p_human``.

        The larger of the two (negative: both move away). When the two points touch there is no
        direction to tell away from towards: the full speed.
        """
        jac = self.robot.point_jacobian(capsule, p_robot) if dq is not None and capsule >= 0 else None
        n = p_human - p_robot
        norm = float(np.linalg.norm(n))
        if norm < 1e-6:
            v = float(np.linalg.norm(step))
            return max(v, float(np.linalg.norm(jac @ dq)) if jac is not None else 0.0) / self.control_dt_s
        n = n / norm
        v = float(step @ n)
        if jac is not None:
            v = max(v, float(n @ (jac @ dq)))
        return v / self.control_dt_s

    def approach_speed(self, state: HRCState, action: Action) -> float:
        """The commanded speed towards the worker's closest point, m/s (full TCP speed if the direction is unknown)."""
        if action.stop:
            return 0.0
        step = action.delta[:3] * self.beta_pos_m
        if not state.human_fresh or state.p_human is None or state.p_robot_human is None:
            return float(np.linalg.norm(step)) / self.control_dt_s
        dq = self._twist_dq(state, action) if state.robot_capsule_human >= 0 else None
        return max(self._directed(step, dq, state.p_human, state.p_robot_human, state.robot_capsule_human), 0.0)

    def _capsule_terms(self, state: HRCState, action: Action) -> list[tuple[float, float, float]] | None:
        """``(gap m, v_h m/s, v_r m/s)`` for every worker capsule within reach, or None without the data.

        Each capsule is weighed with its own gap, its own tracked speed (:attr:`HRCState.human_capsule_speeds`)
        and the robot's speed towards it: a torso resting beside the arm and a hand moving 20 cm
        away are two cases of ISO/TS 15066's S_p, not one case with the torso's gap and the hand's speed.
        Capsules farther than S_p at :data:`CAPSULE_SKIP_SPEED_MPS` (beyond any speed the arm reaches in
        one step) cannot limit anything and are skipped.
        """
        cfg = self.config
        caps, speeds = state.human_capsules, state.human_capsule_speeds
        if (self.robot is None or state.q is None or caps is None or speeds is None or not cfg.tracked
                or len(caps) != len(speeds) or not len(caps)):
            return None
        r = self.robot
        r.forward(state.q)
        seg = r.segments.copy()
        hrad = state.human_radii()
        caps = np.ascontiguousarray(caps, dtype=np.float64)
        gaps, s_, t_ = capsule_distance_matrix(seg, r.capsule_radii, caps, hrad)
        v_h = np.maximum(np.asarray(speeds, dtype=np.float64), 0.0) + cfg.speed_margin_mps
        moving = not action.stop
        late = late_s(cfg, state)  # a late skeleton: every capsule may have come v_h * late nearer
        # the joint step only where some capsule is near enough to weigh (the kernel's ``keep``)
        skip = protective_distance(cfg, CAPSULE_SKIP_SPEED_MPS, v_h) + (v_h * late if late else 0.0)
        near = bool(np.any(~(gaps.min(axis=0) >= skip)))
        dq = self._twist_dq(state, action, at_q=True) if moving and near else None
        gap, v_h, v_r = _capsule_terms_kernel(
            gaps, s_, t_, seg, caps, v_h, protective_distance(cfg, CAPSULE_SKIP_SPEED_MPS, 0.0),
            cfg.reaction_time_s + late + CAPSULE_SKIP_SPEED_MPS / cfg.stop_decel_mps2, dq is not None,
            action.delta[:3] * self.beta_pos_m, np.zeros(6) if dq is None else dq, r.data.J,
            np.asarray(r._cap_joint, dtype=np.int64), self.control_dt_s)
        if late:
            gap = gap - v_h * late
        return list(zip(gap.tolist(), v_h.tolist(), v_r.tolist(), strict=True))

    def decide(self, state: HRCState, action: Action) -> SafetyDecision:
        """The decision for ``action`` in ``state`` (see the module docstring)."""
        cfg = self.config
        terms = self._capsule_terms(state, action) if state.human_fresh else None
        if terms is not None:
            return self._decide_capsules(state, action, terms)
        v_cmd = self.approach_speed(state, action)
        late = 0.0
        if state.human_fresh:
            gap = state.d_rh_true if state.d_rh_true is not None else state.d_rh
            why = ""
            late = late_s(cfg, state)
        else:
            gap = _zone_gap(cfg, state.p_gripper)
            why = "worker unknown (skeleton stale or missing): assumed at the closest point of the worker zone"
        v_h = human_speed_bound(cfg, gap, state.human_speed_mps if state.human_fresh else None)
        net = gap - v_h * late if late else gap  # the worker may have come this much nearer since its skeleton
        allowed = math.inf if gap == math.inf else max_safe_speed(cfg, net, v_h)  # no worker: no limit
        s_p = protective_distance(cfg, v_cmd, v_h) + v_h * late
        if allowed < cfg.stop_speed_mps:
            return SafetyDecision(gap, v_h, v_cmd, allowed, s_p, 0.0, True, "stop", why or _stop_why(gap, state, late))
        # moving away (v_cmd <= 0) is not limited; scaling a step towards the worker scales its approach speed
        scale = 1.0 if v_cmd <= allowed else allowed / v_cmd
        if scale < 1.0:
            alert = "slow"
        elif net < cfg.warning_factor * protective_distance(cfg, self.beta_pos_m / self.control_dt_s, v_h):
            alert = "warning"
        else:
            alert = "clear"
        return SafetyDecision(gap, v_h, v_cmd, allowed, s_p, scale, False, alert, why)

    def _decide_capsules(self, state: HRCState, action: Action, terms: list[tuple[float, float, float]]
                         ) -> SafetyDecision:
        """:meth:`decide` with one S_p per worker capsule: the tightest one decides."""
        cfg = self.config
        gap0 = state.d_rh_true if state.d_rh_true is not None else state.d_rh
        v_full = self.beta_pos_m / self.control_dt_s
        worst = (math.inf, 1.0, gap0, human_speed_bound(cfg, gap0, state.human_speed_mps), 0.0)
        warning = retreat = False
        # within C + Z_d + Z_r the worker may already touch the arm: no backing off there, only a hold
        sensed = cfg.intrusion_m + cfg.human_uncertainty_m + cfg.robot_uncertainty_m
        for gap, v_h, v_r in terms:
            allowed = max_safe_speed(cfg, gap, v_h)
            if allowed >= cfg.stop_speed_mps:
                scale = 1.0 if v_r <= allowed else allowed / v_r  # moving away (v_r <= 0) is not limited
            elif (v_r <= -RETREAT_MIN_MPS and gap > sensed and not action.stop
                  and v_h - cfg.speed_margin_mps <= cfg.retreat_human_speed_mps):
                scale, retreat = 1.0, True  # backing off a slow capsule from inside its protective distance
            else:
                scale = 0.0
            warning |= gap < cfg.warning_factor * protective_distance(cfg, v_full, v_h)
            if (scale, allowed) < (worst[1], worst[0]):
                worst = (allowed, scale, gap, v_h, v_r)
        allowed, scale, gap, v_h, v_r = worst
        v_r = max(v_r, 0.0)  # reported as the approach speed: moving away approaches at 0
        late = late_s(cfg, state)
        if late and terms:  # the terms' gaps are net of the worker's travel since its skeleton: report both parts
            gap, s_p = gap + v_h * late, protective_distance(cfg, v_r, v_h) + v_h * late
        else:
            s_p = protective_distance(cfg, v_r, v_h)
        if scale == 0.0:
            return SafetyDecision(gap, v_h, v_r, allowed, s_p, 0.0, True, "stop", _stop_why(gap, state, late))
        if retreat:
            return SafetyDecision(gap, v_h, v_r, allowed, s_p, scale, False, "slow",
                                  "backing off a slow worker from inside the protective distance")
        if not terms:  # every capsule clear even at full speed
            return SafetyDecision(gap0, worst[3], 0.0, math.inf, protective_distance(cfg, 0.0, worst[3]), 1.0, False,
                                  "warning" if warning else "clear")
        alert = "slow" if scale < 1.0 else ("warning" if warning else "clear")
        return SafetyDecision(gap, v_h, v_r, allowed, s_p, scale, False, alert)

    def limit(self, state: HRCState, action: Action) -> tuple[Action, SafetyDecision]:
        """``action`` with its step scaled to the safe speed, or a hold; and the decision.

        The worker's tracked speeds are held over ``speed_hold_s`` first (:meth:`_held`): ``limit`` is
        called once per control step (or tick) of one cell, in time order.
        """
        held = self._held(state)
        d = self.decide(held, action)
        if d.speed_scale < 1.0 and state.human_speed_mps is not None and self._young(state):
            young = (f"worker tracked for {state.human_tracked_s:.2f} s < {self.config.speed_hold_s} s: "
                     "ISO 13855's speed")
            d = replace(d, reason=f"{d.reason}; {young}" if d.reason else young)
        if d.protective_stop:
            return Action.hold(action.controller, closed=action.closes), d
        if d.speed_scale >= 1.0:
            return action, d
        delta = action.delta * d.speed_scale  # the whole step: a turning wrist moves the links too
        return replace(action, delta=delta, speed_scale=action.speed_scale * d.speed_scale), d


@njit(cache=True)
def _capsule_terms_kernel(gaps, s_, t_, seg, caps, v_h, skip_base, skip_per_vh, moving, step, dq, J, cap_joint,
                          dt):  # pragma: no cover - compiled
    """:meth:`SeparationLimit._capsule_terms`' pairs in one compiled pass (a dozen numpy calls on (8, 3) arrays
    cost more than the arithmetic): ``(gap, v_h, v_r)`` of the worker capsules within reach.

    ``gaps``, ``s_``, ``t_`` (robot capsules, worker capsules): :func:`capsule_distance_matrix`; ``v_h``: each
    worker capsule's speed bound, m/s; a capsule is skipped when its gap is at least S_p at
    :data:`CAPSULE_SKIP_SPEED_MPS` = ``skip_base + v_h * skip_per_vh`` (an untracked, NaN, speed is never
    skipped). ``v_r`` (0 unless ``moving``): :meth:`SeparationLimit._directed` for the pair's closest points,
    the larger of the TCP ``step``'s and the robot point's speed towards the worker point, m/s; the point's
    velocity is ``J_v dq + (J_omega dq) x p`` over the joints up to its capsule's (``J``: Pinocchio's
    world-frame joint Jacobians at the last ``forward``; ``dq`` the joint step), what
    ``UR3.point_jacobian(capsule, p) @ dq`` gives pair by pair.
    """
    nr, nh = gaps.shape
    out_gap, out_vh, out_vr = np.empty(nh), np.empty(nh), np.empty(nh)
    k = 0
    for j in range(nh):
        i = 0
        for ii in range(1, nr):  # the first smallest, as np.argmin
            if gaps[ii, j] < gaps[i, j]:
                i = ii
        g = gaps[i, j]
        if g >= skip_base + v_h[j] * skip_per_vh:
            continue
        vr = 0.0
        if moving:
            s, tt = s_[i, j], t_[i, j]
            pa = seg[i, 0] + s * (seg[i, 1] - seg[i, 0])
            pb = caps[j, 0] + tt * (caps[j, 1] - caps[j, 0])
            lin = np.zeros(3)
            w = np.zeros(3)
            for c in range(min(cap_joint[i], 6)):  # the joints that move this point
                for r in range(3):
                    lin[r] += J[r, c] * dq[c]
                    w[r] += J[3 + r, c] * dq[c]
            jv = np.empty(3)
            jv[0] = lin[0] + w[1] * pa[2] - w[2] * pa[1]
            jv[1] = lin[1] + w[2] * pa[0] - w[0] * pa[2]
            jv[2] = lin[2] + w[0] * pa[1] - w[1] * pa[0]
            n = pb - pa
            norm = np.sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2])
            if norm < 1e-6:  # touching: no direction to tell away from towards, the full speed
                v = np.sqrt(step[0] * step[0] + step[1] * step[1] + step[2] * step[2])
                v_jac = np.sqrt(jv[0] * jv[0] + jv[1] * jv[1] + jv[2] * jv[2])
            else:
                v = (n[0] * step[0] + n[1] * step[1] + n[2] * step[2]) / norm
                v_jac = (n[0] * jv[0] + n[1] * jv[1] + n[2] * jv[2]) / norm
            vr = max(v, v_jac) / dt
        out_gap[k], out_vh[k], out_vr[k] = g, v_h[j], vr
        k += 1
    return out_gap[:k], out_vh[:k], out_vr[:k]


class Limited:
    """A controller whose every action passes the separation limit last (a Controller itself).

    Args:
        controller: the decision maker.
        limit: the :class:`SeparationLimit`.

    :attr:`last` holds the last :class:`SafetyDecision` (for the safety stream and the metrics).
    """

    def __init__(self, controller, limit: SeparationLimit) -> None:
        self.controller = controller
        self.limit = limit
        self.name = controller.name
        self.last: SafetyDecision | None = None

    def reset(self, seed: int | None = None) -> None:
        self.controller.reset(seed)
        self.limit.forget()
        self.last = None

    def act(self, state: HRCState) -> Action:
        action, self.last = self.limit.limit(state, self.controller.act(state))
        return action
