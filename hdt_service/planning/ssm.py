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
(allowed speed below ``stop_speed_mps``) the robot is held whatever it was told (a protective
stop: a robot that backs off from a worker who is faster than it still moves into the contact). A stale or
missing skeleton counts as a worker at the closest point of the worker zone (by default the
whole workspace: a protective stop).

Pure computation: no I/O. Units: metres, seconds, m/s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from hdt_service.planning.controller import Action
from hdt_service.sim.robot import UR3
from hdt_service.sim.state import HRCState

ISO13855_SPEED_MPS = 1.6
"""Approach speed of a person (ISO 13855) beyond 0.5 m, m/s."""
ISO13855_NEAR_SPEED_MPS = 2.0
"""Approach speed of a person (ISO 13855) within :data:`ISO13855_NEAR_M`, m/s."""
ISO13855_NEAR_M = 0.5
"""Separation below which ISO 13855's higher approach speed applies, metres."""


@dataclass(frozen=True)
class SSMConfig:
    """The constants of the separation limit.

    Attributes:
        reaction_time_s: T_r, sensing + decision + the robot's reaction (one 10 Hz control period,
            plus a 50 ms sensing latency), seconds.
        stop_decel_mps2: a_s, the TCP's deceleration in a protective (category 2) stop, m/s^2
            (the UR3 stops from 0.25 m/s within ~0.1 s).
        intrusion_m: C, reach of a hand past its tracked capsule, metres (the capsules already
            cover the hand, so this is small).
        human_uncertainty_m: Z_d, position uncertainty of the tracked worker, metres.
        robot_uncertainty_m: Z_r, position uncertainty of the robot, metres.
        tracked: use the tracked worker speed (plus ``speed_margin_mps``) instead of ISO 13855's
            1.6 / 2.0 m/s, when the state carries one.
        speed_margin_mps: added to a tracked speed (a tracker lags a sudden start).
        stop_speed_mps: below this allowed speed the robot is held (protective stop), m/s.
        warning_factor: an alert ``warning`` when the gap is within this factor of S_p at full speed.
        worker_zone_lo, worker_zone_hi: the box a worker may be anywhere in when the skeleton is
            stale or missing (world metres); the default covers the robot's whole workspace, so a
            lost worker means a protective stop.
    """

    reaction_time_s: float = 0.15
    stop_decel_mps2: float = 2.5
    intrusion_m: float = 0.02
    human_uncertainty_m: float = 0.02
    robot_uncertainty_m: float = 0.005
    tracked: bool = True
    speed_margin_mps: float = 0.1
    stop_speed_mps: float = 0.005
    warning_factor: float = 2.0
    worker_zone_lo: tuple[float, float, float] = (-1.0, -1.0, -1.0)
    worker_zone_hi: tuple[float, float, float] = (1.0, 1.0, 1.5)

    def __post_init__(self) -> None:
        for name in ("reaction_time_s", "stop_decel_mps2"):
            if not getattr(self, name) > 0:
                raise ValueError(f"SSMConfig.{name} must be > 0, got {getattr(self, name)}")
        for name in ("intrusion_m", "human_uncertainty_m", "robot_uncertainty_m", "speed_margin_mps",
                     "stop_speed_mps"):
            if getattr(self, name) < 0:
                raise ValueError(f"SSMConfig.{name} must be >= 0, got {getattr(self, name)}")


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
        separation_limit_m: S_p at the commanded speed.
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

    def approach_speed(self, state: HRCState, action: Action) -> float:
        """The commanded speed towards the worker, m/s (the full TCP speed when the direction is unknown)."""
        if action.stop:
            return 0.0
        step = action.delta[:3] * self.beta_pos_m
        full = float(np.linalg.norm(step)) / self.control_dt_s
        if not state.human_fresh or state.p_human is None or state.p_robot_human is None:
            return full
        n = state.p_human - state.p_robot_human
        norm = float(np.linalg.norm(n))
        if norm < 1e-6:  # touching: no direction to tell away from towards
            return full
        n /= norm
        v = [float(step @ n) / self.control_dt_s]
        if self.robot is not None and state.q is not None and state.robot_capsule_human >= 0:
            r = self.robot
            r.forward(state.q)
            J = r.tcp_jacobian()
            twist = np.concatenate([step, action.delta[3:] * self.beta_rot_rad])
            dq = J.T @ np.linalg.solve(J @ J.T + 1e-4 * np.eye(6), twist)  # the IK's damped least squares
            v.append(float(n @ (r.point_jacobian(state.robot_capsule_human, state.p_robot_human) @ dq))
                     / self.control_dt_s)
        return max(max(v), 0.0)

    def decide(self, state: HRCState, action: Action) -> SafetyDecision:
        """The decision for ``action`` in ``state`` (see the module docstring)."""
        cfg = self.config
        v_cmd = self.approach_speed(state, action)
        if state.human_fresh:
            gap = state.d_rh_true if state.d_rh_true is not None else state.d_rh
            why = ""
        else:
            gap = _zone_gap(cfg, state.p_gripper)
            why = "worker unknown (skeleton stale or missing): assumed at the closest point of the worker zone"
        v_h = human_speed_bound(cfg, gap, state.human_speed_mps if state.human_fresh else None)
        allowed = math.inf if gap == math.inf else max_safe_speed(cfg, gap, v_h)  # no worker: no limit
        s_p = protective_distance(cfg, v_cmd, v_h)
        if allowed < cfg.stop_speed_mps:
            return SafetyDecision(gap, v_h, v_cmd, allowed, s_p, 0.0, True, "stop",
                                  why or f"gap {gap:.3f} m within the protective distance of a standing robot")
        # moving away (v_cmd <= 0) is not limited; scaling a step towards the worker scales its approach speed
        scale = 1.0 if v_cmd <= allowed else allowed / v_cmd
        if scale < 1.0:
            alert = "slow"
        elif gap < cfg.warning_factor * protective_distance(cfg, self.beta_pos_m / self.control_dt_s, v_h):
            alert = "warning"
        else:
            alert = "clear"
        return SafetyDecision(gap, v_h, v_cmd, allowed, s_p, scale, False, alert, why)

    def limit(self, state: HRCState, action: Action) -> tuple[Action, SafetyDecision]:
        """``action`` with its step scaled to the safe speed, or a hold; and the decision."""
        d = self.decide(state, action)
        if d.protective_stop:
            return Action.hold(action.controller, closed=action.closes), d
        if d.speed_scale >= 1.0:
            return action, d
        delta = action.delta * d.speed_scale  # the whole step: a turning wrist moves the links too
        return replace(action, delta=delta, speed_scale=action.speed_scale * d.speed_scale), d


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
        self.last = None

    def act(self, state: HRCState) -> Action:
        action, self.last = self.limit.limit(state, self.controller.act(state))
        return action
